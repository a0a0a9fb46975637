"""The web page in a real headless Chromium (Debian's ``chromium``, driven by playwright) against
a real ``phasedna serve`` (uvicorn, worker process, SQLite file): upload with and without the API
key, a bad file's message, job progress, the collection browser, a mesh page with its neighbours,
the phase slider moving the 3D picture, search by a query mesh; no request leaves 127.0.0.1.
Collections side by side (the selector, the collection on each card, the default kind first,
stale results cleared, the layout at 360 px), and the shared data's five-component kitten (the
picker past its zero modes, its zeros, its characteristic cycles)."""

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
DATA = Path(
    os.environ.get("PHASEDNA_DATA") or Path(__file__).resolve().parents[3] / "shared" / "data"
)
LAUNCH_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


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
    with (
        running_server(db, tmp_path, workers=1, env=env, name="page") as server,
        sync_api.sync_playwright() as pw,
    ):
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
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
            timeout=TIMEOUT_MS,
        )
        done = page.inner_text("#upload-log li[data-file='sphere.obj'][data-status='done']")
        assert done.endswith("vertices · open"), done  # a separator before the link

        # the collection: three cards with thumbnails; the label filter keeps the sphere
        page.click("#refresh")
        page.wait_for_function("document.querySelectorAll('#mesh-grid .mesh-card').length === 3")
        page.wait_for_function(
            "[...document.querySelectorAll('#mesh-grid img')]"
            ".every(i => i.complete && i.naturalWidth === 160)"
        )
        assert page.inner_text("#page-info") == "1–3 of 3"
        page.fill("#filter-label", "sphere")
        page.wait_for_function("document.querySelectorAll('#mesh-grid .mesh-card').length === 1")
        assert "sphere.obj" in page.inner_text("#mesh-grid")
        page.fill("#filter-label", "torus")
        page.wait_for_function("document.querySelectorAll('#mesh-grid .mesh-card').length === 2")

        # a torus's page: topology, neighbours of every kind, the eigenfunction at phase pi/2
        page.click("#mesh-grid .mesh-card:has-text('torus_a.obj')")
        page.wait_for_selector(
            "#eig-info[data-state='ready'][data-phases^='1.5708']", timeout=TIMEOUT_MS
        )
        assert "genus" in page.inner_text("#mesh-topology")
        row = page.inner_text("#mesh-topology tr:has-text('repairs')")
        assert "none" in row  # used as stored
        page.wait_for_selector(".kind-block .mesh-card", timeout=TIMEOUT_MS)
        first = page.inner_text(".kind-block[data-kind='canon_shapedna'] .mesh-card >> nth=0")
        assert "torus_b.obj" in first and "distance" in first
        assert page.locator(".kind-block").count() >= 2
        page.wait_for_selector("#spectrum-img[data-loaded]", timeout=TIMEOUT_MS)

        before = page.locator("#viewer canvas").screenshot()
        old_phases = page.get_attribute("#eig-info", "data-phases")
        page.eval_on_selector(
            ".phase-slider[data-generator='0']",
            "s => { s.value = '3.1416'; s.dispatchEvent(new Event('input')); }",
        )
        page.wait_for_function(
            f"(() => {{ const e = document.getElementById('eig-info'); return "
            f"e.dataset.state === 'ready' && e.dataset.phases !== '{old_phases}'; }})()",
            timeout=TIMEOUT_MS,
        )
        page.wait_for_timeout(300)
        after = page.locator("#viewer canvas").screenshot()
        a, b = _pixels(before), _pixels(after)
        assert a.shape == b.shape
        changed = np.abs(a - b).max(axis=2) > 0.05
        assert changed.mean() > 0.02, f"only {changed.mean():.2%} of the picture changed"
        assert page.get_attribute("#eig-info", "data-phases").startswith("3.1416")

        # search by an uploaded query mesh: the tori come first
        page.set_input_files("#query-file", str(files["torus_b.obj"]))
        page.select_option("#query-kind", "canon_shapedna")
        page.click("#query-button")
        page.wait_for_selector("#query-results .mesh-card", timeout=TIMEOUT_MS)
        top = page.inner_text("#query-results .mesh-card >> nth=0")
        assert "torus_b.obj" in top
        page.screenshot(path=str(tmp_path / "mesh-page.png"), full_page=True)
        browser.close()
    assert not outside, outside
    assert seen and all(
        urlsplit(u).hostname == "127.0.0.1" for u in seen if not u.startswith(("data:", "blob:"))
    )
    assert not errors, errors


def _guarded_page(pw, width: int = 1280, height: int = 1000):
    """A browser page that aborts (and records) every request leaving 127.0.0.1, and records
    the page's script errors."""
    browser = pw.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
    page = browser.new_page(viewport={"width": width, "height": height})
    page.outside, page.errors = [], []

    def guard(route):
        url = route.request.url
        if url.startswith(("data:", "blob:")) or urlsplit(url).hostname == "127.0.0.1":
            route.continue_()
        else:
            page.outside.append(url)
            route.abort()

    page.route("**/*", guard)
    page.on("pageerror", lambda exc: page.errors.append(str(exc)))
    return browser, page


def _scroll_width(page) -> int:
    return int(page.evaluate("document.documentElement.scrollWidth"))


def test_collections_side_by_side(tmp_path):
    files = _write_meshes(tmp_path)
    db = f"sqlite:///{tmp_path / 'collections.db'}"
    with (
        running_server(db, tmp_path, workers=1, name="collections") as server,
        sync_api.sync_playwright() as pw,
    ):
        import httpx

        default_kind = httpx.get(server.base_url + "/v1/config").json()["default_kind"]
        browser, page = _guarded_page(pw)
        page.goto(server.base_url + "/")
        page.wait_for_selector("body[data-ready='1']")
        page.fill("#upload-collection", "alpha")
        page.set_input_files("#file-input", str(files["torus_a.obj"]))
        page.wait_for_selector("#upload-log li[data-file='torus_a.obj']")
        page.fill("#upload-collection", "beta")
        page.set_input_files("#file-input", [str(files["torus_b.obj"]), str(files["sphere.obj"])])
        page.wait_for_function(
            "document.querySelectorAll('#upload-log li[data-status=\"done\"]').length === 3",
            timeout=TIMEOUT_MS,
        )
        page.click("#refresh")
        page.wait_for_function(
            "document.querySelectorAll('#filter-collection option').length === 3"
        )
        options = page.eval_on_selector_all(
            "#filter-collection option", "os => os.map(o => [o.value, o.textContent])"
        )
        assert options == [
            ["", "all collections (3)"],
            ["alpha", "alpha (1)"],
            ["beta", "beta (2)"],
        ]
        page.wait_for_function("document.querySelectorAll('#mesh-grid .mesh-card').length === 3")
        cards = page.eval_on_selector_all(
            "#mesh-grid .mesh-card", "cs => cs.map(c => c.dataset.collection)"
        )
        assert sorted(cards) == ["alpha", "beta", "beta"]
        # each thumbnail has its "drawing…" note until the picture is there, then only that
        page.wait_for_function(
            "[...document.querySelectorAll('#mesh-grid .thumb')]"
            ".every(t => t.dataset.state === 'ready')",
            timeout=TIMEOUT_MS,
        )
        assert not page.locator("#mesh-grid .thumb-note").first.is_visible()

        page.select_option("#filter-collection", "beta")
        page.wait_for_function("document.getElementById('mesh-grid').dataset.collection === 'beta'")
        texts = page.eval_on_selector_all("#mesh-grid .mesh-card", "cs => cs.map(c => c.innerText)")
        assert len(texts) == 2 and all("collection: beta" in t for t in texts), texts
        assert not any("torus_a.obj" in t for t in texts)
        assert page.inner_text("#page-info") == "1–2 of 2"
        page.select_option("#filter-collection", "alpha")
        page.wait_for_function(
            "document.getElementById('mesh-grid').dataset.collection"
            " === 'alpha' && document.querySelectorAll('#mesh-grid "
            ".mesh-card').length === 1"
        )
        assert "torus_a.obj" in page.inner_text("#mesh-grid")
        # the upload field suggests the collections that exist
        names = page.eval_on_selector_all("#collection-names option", "os => os.map(o => o.value)")
        assert names == ["alpha", "beta"]

        # a mesh of beta: its neighbours are beta's, the default kind first and selected
        page.select_option("#filter-collection", "beta")
        page.wait_for_function("document.getElementById('mesh-grid').dataset.collection === 'beta'")
        page.click("#mesh-grid .mesh-card:has-text('torus_b.obj')")
        page.wait_for_selector(".kind-block .mesh-card", timeout=TIMEOUT_MS)
        kinds = page.eval_on_selector_all(".kind-block", "bs => bs.map(b => b.dataset.kind)")
        assert kinds[0] == default_kind and len(kinds) == len(set(kinds)) >= 2
        assert "(the default kind)" in page.inner_text(".kind-block >> nth=0")
        assert page.eval_on_selector("#query-kind", "s => s.value") == default_kind
        assert page.eval_on_selector("#query-kind", "s => s.options[0].value") == default_kind
        neighbours = page.inner_text("#neighbors")
        assert "sphere.obj" in neighbours and "torus_a.obj" not in neighbours

        # a search, then a failed one: the old results go
        page.set_input_files("#query-file", str(files["torus_a.obj"]))
        page.click("#query-button")
        page.wait_for_selector("#query-results[data-state='done'] .mesh-card", timeout=TIMEOUT_MS)
        page.set_input_files("#query-file", str(files["broken.obj"]))
        page.click("#query-button")
        page.wait_for_selector(
            "#query-results[data-state='error']", state="attached", timeout=TIMEOUT_MS
        )
        assert page.locator("#query-results .mesh-card").count() == 0
        assert "unsupported_format" in page.inner_text("#query-message")

        # a phone's width: nothing wider than the screen, the neighbour cards unclipped
        page.set_viewport_size({"width": 360, "height": 800})
        page.wait_for_timeout(300)
        assert _scroll_width(page) <= 360
        boxes = page.eval_on_selector_all(
            ".neighbor-list .mesh-card",
            "cs => cs.map(c => { const r = c.getBoundingClientRect();"
            " const p = c.parentElement.getBoundingClientRect();"
            " return [r.left - p.left, p.right - r.right]; })",
        )
        assert boxes and all(left >= -0.5 and right >= -0.5 for left, right in boxes), boxes
        page.goto(server.base_url + "/#/")
        page.wait_for_function("document.querySelectorAll('#mesh-grid .mesh-card').length > 0")
        assert _scroll_width(page) <= 360
        browser.close()
    assert not page.outside, page.outside
    assert not page.errors, page.errors


@pytest.mark.data
def _open_mesh(page, server, path) -> str:
    """Upload ``path`` through the page, open its view once the first picture is drawn (the
    page's first twist: a quarter turn on generator 0); the mesh id."""
    page.set_input_files("#file-input", str(path))
    item = page.wait_for_selector("#upload-log li[data-mesh-id]", timeout=TIMEOUT_MS)
    mesh_id = item.get_attribute("data-mesh-id")
    page.goto(f"{server.base_url}/#/mesh/{mesh_id}")
    page.wait_for_selector(
        "#eig-info[data-state='ready'][data-phases^='1.5708']", timeout=TIMEOUT_MS
    )
    return mesh_id


def test_the_five_component_kitten(tmp_path):
    """The shared kitten (the kitten plus four stray tetrahedra) is stored with its stray
    components dropped and said so, and opens on a mode that is not a zero mode, with its zeros
    and its cycles; a mesh of two real components (a torus and a sphere, made here) keeps both,
    and the picker marks the sphere's constant as a zero mode and opens past it."""
    kitten = DATA / "submesh" / "kitten.obj"
    if not kitten.is_file():
        pytest.skip(f"shared data absent ({kitten})")
    pair = tmp_path / "torus_sphere.obj"
    pair.write_bytes(
        obj_bytes(
            *shapes.two_components({"R": 1.0, "r": 0.4, "nu": 16, "nv": 8}, sphere_subdivisions=2)
        )
    )
    db = f"sqlite:///{tmp_path / 'kitten.db'}"
    with (
        running_server(db, tmp_path, workers=1, name="kitten") as server,
        sync_api.sync_playwright() as pw,
    ):
        import httpx

        browser, page = _guarded_page(pw)
        page.goto(server.base_url + "/")
        page.wait_for_selector("body[data-ready='1']")
        mesh_id = _open_mesh(page, server, kitten)
        topology = page.inner_text("#mesh-topology")
        assert "components\t1" in topology and "4 small components" in topology, topology
        assert page.get_attribute("#viewer", "data-state") == "ready"  # the 3D view is drawn
        assert page.locator("#viewer canvas").count() == 1
        info = page.eval_on_selector("#eig-info", "e => ({...e.dataset, text: e.textContent})")
        # a quarter turn on the kitten's shortest loop lifts its constant: no zero mode
        assert (info["index"], info["zeroModes"], info["zeroMode"]) == ("0", "0", "0"), info
        assert float(info["eigenvalue"]) > 0.1
        body = httpx.get(
            f"{server.base_url}/v1/meshes/{mesh_id}/eigenfunctions/0",
            params={"phases": ["1.5708", "0.0000"]},
            timeout=300,
        ).json()
        assert body["zero_modes"] == 0 and body["n_components"] == 1
        assert float(info["eigenvalue"]) == pytest.approx(body["eigenvalue"], rel=1e-6)
        assert info["zeros"] == str(body["zeros"]["n_zeros"])
        # a mode with isolated zeros: their count and the index sum 0 of a closed surface
        page.select_option("#eig-index", "6")
        page.wait_for_selector("#eig-info[data-state='ready'][data-index='6']", timeout=TIMEOUT_MS)
        zeros = int(page.get_attribute("#eig-info", "data-zeros"))
        assert zeros > 0 and "index sum 0" in page.inner_text("#eig-info")
        six = httpx.get(
            f"{server.base_url}/v1/meshes/{mesh_id}/eigenfunctions/6",
            params={"phases": ["1.5708", "0.0000"]},
            timeout=300,
        ).json()
        assert six["zeros"]["n_zeros"] == zeros
        # characteristic cycles of the genus-1 kitten: two
        page.click("#nodal-button")
        page.wait_for_selector("#nodal-list[data-cycles]", timeout=TIMEOUT_MS)
        assert page.get_attribute("#nodal-list", "data-cycles") == "2"
        assert page.locator("#nodal-list li.cycle[data-component='0']").count() == 2
        assert "error" not in (page.get_attribute("#nodal-list li >> nth=0", "class") or "")
        # two real components: the sphere's constant stays a zero mode under the torus's twist
        page.goto(server.base_url + "/")
        page.wait_for_selector("body[data-ready='1']")
        pair_id = _open_mesh(page, server, pair)
        assert "components\t2" in page.inner_text("#mesh-topology")
        info = page.eval_on_selector("#eig-info", "e => ({...e.dataset})")
        assert (info["index"], info["zeroModes"], info["zeroMode"]) == ("1", "1", "0"), info
        marks = page.eval_on_selector_all(
            "#eig-index option", "os => os.map(o => o.dataset.zeroMode)"
        )
        assert marks[:2] == ["1", "0"]
        body = httpx.get(
            f"{server.base_url}/v1/meshes/{pair_id}/eigenfunctions/1",
            params={"phases": ["1.5708", "0.0000"]},
            timeout=300,
        ).json()
        assert body["zero_modes"] == 1 and body["n_components"] == 2
        # the phase back to 0: the torus's constant vanishes too, the menu marks two
        page.eval_on_selector(
            ".phase-slider[data-generator='0']",
            "s => { s.value = '0'; s.dispatchEvent(new Event('input')); }",
        )
        page.wait_for_selector(
            "#eig-info[data-state='ready'][data-phases^='0.0000']", timeout=TIMEOUT_MS
        )
        assert page.get_attribute("#eig-info", "data-zero-modes") == "2"
        assert page.locator("#eig-index option[data-zero-mode='1']").count() == 2
        # cycles of the one component with generators, the other said to have none
        page.click("#nodal-button")
        page.wait_for_selector("#nodal-list[data-cycles]", timeout=TIMEOUT_MS)
        assert page.get_attribute("#nodal-list", "data-cycles") == "2"
        text = page.inner_text("#nodal-list")
        assert "2 components" in text and "one has none" in text, text
        browser.close()
    assert not page.outside, page.outside
    assert not page.errors, page.errors
