"""Write the app's OpenAPI document as YAML: ``python -m service.openapi_export openapi.yaml``.

The committed ``openapi.yaml`` is the HTTP contract; a test regenerates it and fails when it
differs. The document does not depend on the settings (limits and keys are runtime values), so it
is generated from a throw-away app that touches no database. Keys are sorted so that the output is
stable; run with ``--check`` to compare without writing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml


def build_spec() -> dict[str, Any]:
    """The OpenAPI document of :func:`service.app.create_app`, as plain JSON types."""
    from service.app import create_app
    from service.settings import Settings

    app = create_app(Settings(database_url="sqlite://", workers=0))
    return json.loads(json.dumps(app.openapi()))


def spec_yaml(spec: dict[str, Any] | None = None) -> str:
    """YAML text of ``spec`` (default :func:`build_spec`), keys sorted."""
    return yaml.safe_dump(
        build_spec() if spec is None else spec,
        sort_keys=True,
        allow_unicode=True,
        default_flow_style=False,
        width=100,
    )


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    parser = argparse.ArgumentParser(
        prog="python -m service.openapi_export",
        description="Write the phasedna OpenAPI document as YAML.",
    )
    parser.add_argument(
        "output", nargs="?", default="-", help="output file (default '-': standard output)"
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="do not write; exit 1 when OUTPUT differs from the app's spec",
    )
    args = parser.parse_args(argv)
    text = spec_yaml()
    if args.check:
        if args.output == "-":
            parser.error("--check needs an OUTPUT file to compare with")
        path = Path(args.output)
        current = path.read_text(encoding="utf-8") if path.exists() else None
        if current != text:
            print(
                f"{path} is out of date; regenerate it with "
                f"`python -m service.openapi_export {path}`",
                file=sys.stderr,
            )
            return 1
        return 0
    if args.output == "-":
        sys.stdout.write(text)
    else:
        Path(args.output).write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
