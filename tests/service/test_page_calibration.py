"""The calibration panel of the web page in headless Chromium against a real ``phasedna serve``:
the default metric of an empty collection, then the measured one after a calibration."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from service.settings import Settings
from service.store.storage import Storage
from tests.service.api_support import running_server

from .records import TOPO

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
if not os.path.exists(CHROMIUM):
    pytest.skip("chromium is not installed (apt-get install chromium)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api")


def test_the_panel_shows_the_default_then_the_measured_calibration(tmp_path):
    db = f"sqlite:///{tmp_path / 'cal.db'}"
    with Storage(Settings(database_url=db, workers=0), migrate=True) as st:
        n = st.config.lengths()
        rng = np.random.default_rng(0)
        for i in range(10):
            vectors = {k: rng.uniform(0.5, 1.5, size=d) for k, d in n.items()}
            st.store_computed(
                f"mesh {i}".encode(),
                "obj",
                name=f"m{i}",
                label=None,
                collection="parts",
                topology=TOPO,
                vectors=vectors,
                spectrum={"eigenvalues": [[0.0]]},
            )
    with (
        running_server(db, tmp_path, workers=0, name="calpage") as server,
        sync_api.sync_playwright() as pw,
    ):
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(server.base_url + "/")
        view = page.locator("#calibration-view")
        view.get_by_text("default (scale 1").wait_for(timeout=60_000)
        page.fill("#calibration-collection", "parts")
        page.click("#calibration-show")
        view.get_by_text("version").first.wait_for(timeout=60_000)
        text = view.inner_text()
        assert "measured on 10 meshes" in text and "twisted_spectra" in text
        assert view.locator("tr").count() == 1 + 5  # header + the five blocks of `blocks`
        assert errors == []
        browser.close()
