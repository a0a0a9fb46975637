"""``phasedna bench --db URL --collection NAME [--ablation] [--fit]``: leave-one-out retrieval
benchmark of a labelled collection, per descriptor kind, with the Princeton Shape Benchmark
metrics; the calibrated kinds ranked under the collection's calibration. ``--ablation``: mAP of
every combination of the default kind's blocks; ``--fit``: block weights chosen by
cross-validation with whole classes held out (reports the held-out mAP only)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from service.commands import (
    CliError,
    add_command,
    add_db_option,
    command_settings,
    require_existing_sqlite,
)


def register(subparsers: Any) -> None:
    parser = add_command(
        subparsers,
        "bench",
        run,
        "retrieval benchmark of a labelled collection in a database",
        "Leave-one-out retrieval over the labelled meshes of a collection for each "
        "descriptor kind (Euclidean distance, as the search uses): nearest neighbour, "
        "first and second tier, E-measure, DCG, mean average precision and "
        "precision-recall curves. Writes report.json, report.md, pr.png and "
        "config.json (the descriptor configuration) into --out.",
    )
    add_db_option(parser, required=True)
    parser.add_argument("--collection", required=True, metavar="NAME", help="collection name")
    parser.add_argument(
        "--kinds",
        nargs="+",
        metavar="KIND",
        default=None,
        help="descriptor kinds (default: every kind of the configuration)",
    )
    parser.add_argument(
        "--out", metavar="DIR", default=None, help="report folder (default: bench-<collection>)"
    )
    parser.add_argument(
        "--ablation",
        action="store_true",
        help="also report mAP for every combination of the blocks of --ablation-kind (each "
        "block in its calibrated units): what each block buys on this collection",
    )
    parser.add_argument(
        "--fit",
        action="store_true",
        help="also choose block weights by cross-validation that keeps whole classes out of "
        "the fitting folds; reports the held-out mAP, never the fitted one",
    )
    parser.add_argument(
        "--ablation-kind",
        metavar="KIND",
        default="blocks",
        help="calibrated kind whose blocks --ablation and --fit use (default blocks)",
    )


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from service.commands.migrate import open_storage
    from service.retrieval.benchmark import BenchmarkError, format_table, run_benchmark
    from service.store.storage import StorageError

    settings = command_settings(database_url=args.db, workers=0)
    require_existing_sqlite(args.db)
    out = Path(args.out if args.out else f"bench-{args.collection}")
    storage = open_storage(settings)
    try:
        result, paths = run_benchmark(storage, args.collection, args.kinds, out)
        extra = _block_study(storage, result.data, args) if args.ablation or args.fit else {}
    except BenchmarkError as exc:
        raise CliError(str(exc), status=2) from exc
    except StorageError as exc:
        raise CliError(exc.message, status=2) from exc
    except ValueError as exc:  # e.g. --out names a file
        raise CliError(str(exc), status=2) from exc
    finally:
        storage.close()
    assert paths is not None
    data = result.data
    (out / "config.json").write_text(
        json.dumps(
            {"config_hash": storage.config_hash, "config": json.loads(storage.config.to_json())},
            indent=2,
        )
        + "\n",
        encoding="utf-8",
    )
    n_classes = len(set(data.labels))
    print(
        f"collection {data.collection!r}: {data.n_meshes} labelled meshes in {n_classes} "
        f"classes, descriptor config {storage.config_hash[:12]}"
    )
    if data.n_unlabelled or data.n_incomplete:
        print(
            f"left out: {data.n_unlabelled} unlabelled, {data.n_incomplete} without all "
            "requested descriptors"
        )
    print(format_table(result.results))
    if extra:
        report = json.loads(paths.json.read_text(encoding="utf-8"))
        report.update(extra)
        paths.json.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
        for line in _block_lines(extra):
            print(line)
    print(f"report: {paths.json}, {paths.markdown}, {paths.pr_png}")
    return 0


def _block_study(storage: Any, data: Any, args: argparse.Namespace) -> dict[str, Any]:
    """The ``ablation`` / ``fit`` fields of report.json for ``--ablation`` / ``--fit``."""
    from service.retrieval.ablation import ablation, fit_weights
    from service.retrieval.benchmark import BenchmarkError
    from solver.blocks import CALIBRATED_KINDS, kind_blocks

    kind = args.ablation_kind
    if kind not in CALIBRATED_KINDS:
        raise BenchmarkError(
            f"--ablation-kind {kind!r} is not a calibrated kind; choose from {list(CALIBRATED_KINDS)}"
        )
    if kind not in data.vectors:
        raise BenchmarkError(f"kind {kind!r} was not benchmarked; add it to --kinds")
    blocks = kind_blocks(storage.config, kind)
    x, labels = data.vectors[kind], list(data.labels)
    out: dict[str, Any] = {}
    if args.ablation:
        out["ablation"] = {
            "kind": kind,
            "rows": [{"blocks": list(names), "map": m} for names, m in ablation(x, blocks, labels)],
        }
    if args.fit:
        try:
            fit = fit_weights(x, blocks, labels)
        except ValueError as exc:
            raise BenchmarkError(f"collection {data.collection!r}: {exc}") from exc
        out["fit"] = {
            "kind": kind,
            "cv_map": fit.cv_map,
            "equal_weights_map": fit.equal_map,
            "fold_weights": fit.fold_weights,
            "folds": fit.folds,
        }
    return out


def _block_lines(extra: dict[str, Any]) -> list[str]:
    lines = []
    if "ablation" in extra:
        lines += ["", f"blocks of {extra['ablation']['kind']} (calibrated, equal weight): mAP"]
        lines += [f"  {' + '.join(r['blocks'])}: {r['map']:.3f}" for r in extra["ablation"]["rows"]]
    if "fit" in extra:
        f = extra["fit"]
        lines += [
            "",
            f"block weights fitted with whole classes held out ({len(f['folds'])} folds): "
            f"held-out mAP {f['cv_map']:.3f} (equal weights on the same folds "
            f"{f['equal_weights_map']:.3f})",
        ]
        lines += [f"  fold {i + 1}: {w}" for i, w in enumerate(f["fold_weights"])]
    return lines
