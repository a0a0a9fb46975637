"""The new user's first visit, played in headless Chromium, and the README's screenshots.

Starts ``phasedna serve`` on a fresh SQLite file, opens http://127.0.0.1:PORT/, uploads the
shared kitten (``submesh/kitten.obj``: the kitten and four stray tetrahedra, which the upload
drops as stray components and records as a repair) and three
other meshes of the shared data folder into the collection ``demo`` and two more into
``patches`` through the page's file picker, waits until their descriptors are done, opens the
kitten's page and saves

    bench/figures/page-collection.png   the collection browser, its collection menu set to demo
    bench/figures/page-mesh.png         the kitten's page: eigenfunction 6 with its zeros, the
                                        repairs row, spectral flow, characteristic cycles,
                                        neighbours

    .venv/bin/python bench/page_screenshots.py [--data ../shared/data]

Skips (exit 0) when the data folder or chromium is absent.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import shutil
import socket
import subprocess
import sys
import tempfile
import time

import httpx

ROOT = pathlib.Path(__file__).resolve().parent
DATA = ROOT.parent.parent / "shared" / "data"
MESHES = ("submesh/kitten.obj", "LaPy/torus.off", "MeshesRA/24.off", "potpourri3d/bunny_small.ply")
OTHER = ("PatchEncoder/eight.off", "PatchEncoder/genus3.off")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", type=pathlib.Path, default=DATA)
    ap.add_argument("--out", type=pathlib.Path, default=ROOT / "figures")
    args = ap.parse_args()
    files = [args.data / m for m in MESHES]
    other = [args.data / m for m in OTHER]
    chromium = shutil.which("chromium")
    if not all(f.exists() for f in files + other) or chromium is None:
        print("skipped: the shared meshes or chromium are missing", file=sys.stderr)
        return 0
    from playwright.sync_api import sync_playwright

    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        script = pathlib.Path(sys.executable).parent / "phasedna"
        server = subprocess.Popen(
            [
                str(script),
                "serve",
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
                "--db",
                f"sqlite:///{tmp}/page.db",
                "--workers",
                "2",
                "--log-level",
                "warning",
            ],
            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
        )
        try:
            for _ in range(200):
                try:
                    if httpx.get(base + "/healthz", timeout=2).status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.3)
            with sync_playwright() as pw:
                browser = pw.chromium.launch(
                    executable_path=chromium,
                    args=["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
                )
                page = browser.new_page(viewport={"width": 1280, "height": 900})
                page.goto(base + "/")
                page.fill("#upload-collection", "patches")
                page.set_input_files("#file-input", [str(f) for f in other])
                page.wait_for_function(
                    "document.querySelectorAll('#upload-log li[data-mesh-id]')"
                    f".length === {len(other)}",
                    timeout=300_000,
                )
                page.fill("#upload-collection", "demo")
                page.set_input_files("#file-input", [str(f) for f in files])
                n = len(files) + len(other)
                page.wait_for_function(
                    "document.querySelectorAll('#upload-log li[data-status=\"done\"]').length"
                    f" === {n}",
                    timeout=900_000,
                )
                page.click("#refresh")
                page.wait_for_function(
                    "document.querySelectorAll('#filter-collection option').length === 3"
                )
                page.select_option("#filter-collection", "demo")
                page.wait_for_function(
                    "document.getElementById('mesh-grid').dataset.collection === 'demo'"
                )
                page.wait_for_function(
                    "[...document.querySelectorAll('#mesh-grid img')]"
                    ".every(i => i.complete && i.naturalWidth > 0)"
                )
                page.wait_for_timeout(500)
                args.out.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(args.out / "page-collection.png"))
                page.click("#mesh-grid .mesh-card:has-text('kitten')")
                page.wait_for_selector(
                    "#eig-info[data-state='ready'][data-phases^='1.5708']", timeout=300_000
                )
                print("opens on", page.inner_text("#eig-info"))
                page.select_option("#eig-index", "6")
                page.wait_for_selector(
                    "#eig-info[data-state='ready'][data-index='6']", timeout=300_000
                )
                page.click("#nodal-button")
                page.wait_for_selector("#nodal-list[data-cycles]", timeout=300_000)
                page.wait_for_selector("#spectrum-img[data-loaded]", timeout=300_000)
                page.wait_for_selector(".kind-block .mesh-card img", timeout=300_000)
                page.wait_for_function(
                    "[...document.querySelectorAll('.kind-block img')]"
                    ".every(i => i.complete && i.naturalWidth > 0)",
                    timeout=300_000,
                )
                page.wait_for_timeout(1500)
                page.screenshot(path=str(args.out / "page-mesh.png"), full_page=True)
                print(page.inner_text("#eig-info"))
                print(page.inner_text("#nodal-list"))
                browser.close()
        finally:
            server.terminate()
            server.wait(60)
    print(f"wrote {args.out / 'page-collection.png'} and {args.out / 'page-mesh.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
