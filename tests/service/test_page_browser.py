"""The web page in a real headless Chromium (Debian's ``chromium``, driven by playwright) against
a real ``phasedna serve`` (uvicorn, worker process, SQLite file): upload with and without the API
key, a bad file's message, job progress, the collection browser, a mesh page with its neighbours,
the phase slider moving the 3D picture, search by a query mesh; no request leaves 127.0.0.1."""

from __future__ import annotations

import io
import os
import shutil
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pytest

from solver import shapes
from tests.service.api_support import API_KEY, obj_bytes, running_server

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
if not os.path.exists(CHROMIUM):
    if os.environ.get("CI"):
        raise RuntimeError("the browser tests need Debian's chromium package; .ci/run installs it")
    pytest.skip("chromium is not installed (apt-get install chromium)", allow_module_level=True)

sync_api = pytest.importorskip("playwright.sync_api")

TIMEOUT_MS = 240_000


def _pixels(png: bytes) -> np.ndarray:
    from matplotlib.image import imread

    return np.asarray(imread(io.BytesIO(png), format="png"))[..., :3]


def _write_meshes(folder: Path) -> dict[str, Path]:
    meshes = {
        "torus_a.obj": shapes.torus(R=1.0, r=0.4, nu=20, nv=10),
        "torus_b.obj": shapes.torus(R=1.0, r=0.42, nu=24, nv=12),
        "sphere.obj": shapes.sphere(subdivisions=2),
    }
    paths = {}
    for name, (v, f) in meshes.items():
        paths[name] = folder / name
        paths[name].write_bytes(obj_bytes(v, f))
    paths["broken.obj"] = folder / "broken.obj"
    paths["broken.obj"].write_bytes(b"this is not a mesh\n")
    return paths


def test_upload_browse_compare_and_turn_the_phase(tmp_path):
    files = _write_meshes(tmp_path)
    env = {"PHASEDNA_API_KEY": API_KEY}
    db = f"sqlite:///{tmp_path / 'page.db'}"
    with running_server(db, tmp_path, workers=1, env=env, name="page") as server, \
            sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=CHROMIUM,
            args=["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        page = browser.new_page(viewport={"width": 1280, "height": 1000})
        outside: list[str] = []
        seen: list[str] = []

        def guard(route):
            url = route.request.url
            seen.append(url)
            host = urlsplit(url).hostname
            if url.startswith(("data:", "blob:")) or host == "127.0.0.1":
                route.continue_()
            else:
                outside.append(url)
                route.abort()

        page.route("**/*", guard)
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(server.base_url + "/")
        page.wait_for_selector("body[data-ready='1']")

        # without the key the server refuses the write, and the page says why
        page.set_input_files("#file-input", str(files["sphere.obj"]))
        refused = page.wait_for_selector("#upload-log li[data-status='error']")
        assert "unauthorized" in refused.inner_text() and "API key" in refused.inner_text()

        page.fill("#api-key", API_KEY)
        page.dispatch_event("#api-key", "change")
        page.fill("#upload-label", "torus")
        page.set_input_files("#file-input", [str(files["torus_a.obj"]), str(files["torus_b.obj"])])
        page.fill("#upload-label", "")
        page.wait_for_function("document.querySelectorAll('#upload-log li').length === 3")
        page.fill("#upload-label", "sphere")
        page.set_input_files("#file-input", str(files["sphere.obj"]))
        page.set_input_files("#file-input", str(files["broken.obj"]))
        bad = page.wait_for_selector("#upload-log li[data-file='broken.obj'][data-status='error']")
        assert "unsupported_format" in bad.inner_text() and "HTTP 415" in bad.inner_text()
        page.wait_for_function(
            "document.querySelectorAll('#upload-log li[data-status=\"done\"]').length === 3",
            timeout=TIMEOUT_MS)

        # the collection: three cards with thumbnails; the label filter keeps the sphere
        page.click("#refresh")
        page.wait_for_function("document.querySelectorAll('#mesh-grid .mesh-card').length === 3")
        page.wait_for_function("[...document.querySelectorAll('#mesh-grid img')]"
                               ".every(i => i.complete && i.naturalWidth === 160)")
        assert page.inner_text("#page-info") == "1–3 of 3"
        page.fill("#filter-label", "sphere")
        page.wait_for_function("document.querySelectorAll('#mesh-grid .mesh-card').length === 1")
        assert "sphere.obj" in page.inner_text("#mesh-grid")
        page.fill("#filter-label", "torus")
        page.wait_for_function("document.querySelectorAll('#mesh-grid .mesh-card').length === 2")

        # a torus's page: topology, neighbours of every kind, the eigenfunction at phase pi/2
        page.click("#mesh-grid .mesh-card:has-text('torus_a.obj')")
        page.wait_for_selector("#eig-info[data-state='ready'][data-phases^='1.5708']",
                               timeout=TIMEOUT_MS)
        assert "genus" in page.inner_text("#mesh-topology")
        row = page.inner_text("#mesh-topology tr:has-text('repairs')")
        assert "none" in row  # used as stored
        page.wait_for_selector(".kind-block .mesh-card", timeout=TIMEOUT_MS)
        first = page.inner_text(".kind-block[data-kind='ext_shapedna'] .mesh-card >> nth=0")
        assert "torus_b.obj" in first and "distance" in first
        assert page.locator(".kind-block").count() >= 2
        page.wait_for_selector("#spectrum-img[data-loaded]", timeout=TIMEOUT_MS)

        before = page.locator("#viewer canvas").screenshot()
        old_phases = page.get_attribute("#eig-info", "data-phases")
        page.eval_on_selector(".phase-slider[data-generator='0']",
                              "s => { s.value = '3.1416'; s.dispatchEvent(new Event('input')); }")
        page.wait_for_function(
            f"(() => {{ const e = document.getElementById('eig-info'); return "
            f"e.dataset.state === 'ready' && e.dataset.phases !== '{old_phases}'; }})()",
            timeout=TIMEOUT_MS)
        page.wait_for_timeout(300)
        after = page.locator("#viewer canvas").screenshot()
        a, b = _pixels(before), _pixels(after)
        assert a.shape == b.shape
        changed = np.abs(a - b).max(axis=2) > 0.05
        assert changed.mean() > 0.02, f"only {changed.mean():.2%} of the picture changed"
        assert page.get_attribute("#eig-info", "data-phases").startswith("3.1416")

        # search by an uploaded query mesh: the tori come first
        page.set_input_files("#query-file", str(files["torus_b.obj"]))
        page.select_option("#query-kind", "ext_shapedna")
        page.click("#query-button")
        page.wait_for_selector("#query-results .mesh-card", timeout=TIMEOUT_MS)
        top = page.inner_text("#query-results .mesh-card >> nth=0")
        assert "torus_b.obj" in top
        page.screenshot(path=str(tmp_path / "mesh-page.png"), full_page=True)
        browser.close()
    assert not outside, outside
    assert seen and all(urlsplit(u).hostname == "127.0.0.1" for u in seen
                        if not u.startswith(("data:", "blob:")))
    assert not errors, errors
