"""The shared real-mesh folders: ``PHASEDNA_DATA`` or ``../shared/data`` beside the repository,
and the labelled CAD parts ``PHASEDNA_PARTS`` or ``../shared/data-parts`` (retrieval set (f)).
Every test here is marked ``data`` and skips cleanly when its folder is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

DATA = Path(
    os.environ.get("PHASEDNA_DATA") or Path(__file__).resolve().parents[3] / "shared" / "data"
)

PARTS = Path(
    os.environ.get("PHASEDNA_PARTS")
    or Path(__file__).resolve().parents[3] / "shared" / "data-parts"
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if Path(str(item.fspath)).parent == Path(__file__).parent:
            item.add_marker(pytest.mark.data)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"shared data folder absent ({DATA})")
    return DATA


@pytest.fixture(scope="session")
def parts_dir() -> Path:
    if not (PARTS / "MANIFEST.tsv").is_file():
        pytest.skip(f"shared parts folder absent ({PARTS})")
    return PARTS
