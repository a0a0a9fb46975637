"""Fixtures of the service tests: separate ``Storage`` objects on the test's database."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from service.settings import Settings
from service.store.storage import Storage


@pytest.fixture
def open_stores(db_url: str) -> Iterator[Callable[[int], list[Storage]]]:
    """``open_stores(n)``: ``n`` migrated ``Storage`` objects on ``db_url``, each with its own
    engine and connections (as separate API processes have); all are closed at teardown."""
    opened: list[Storage] = []

    def open_n(n: int) -> list[Storage]:
        stores = []
        for _ in range(n):
            stores.append(Storage(Settings(database_url=db_url, workers=0), migrate=True))
            opened.append(stores[-1])
        return stores

    yield open_n
    for st in opened:
        st.close()
