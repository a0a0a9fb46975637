"""The shared real-mesh folder: ``PHASEDNA_DATA`` or ``../shared/data`` beside the repository.
Every test here is marked ``data`` and skips cleanly when the folder is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

DATA = Path(os.environ.get("PHASEDNA_DATA")
            or Path(__file__).resolve().parents[3] / "shared" / "data")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if Path(str(item.fspath)).parent == Path(__file__).parent:
            item.add_marker(pytest.mark.data)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"shared data folder absent ({DATA})")
    return DATA
