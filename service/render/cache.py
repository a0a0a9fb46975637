"""A bounded in-memory cache of rendered answers, keyed by (mesh bytes, config, request).

Keys name the mesh by its content hash, so a re-upload of the same bytes reuses its pictures and
a deleted mesh's entries simply age out. Least recently used entries go first once the total size
passes ``max_bytes``.

>>> c = RenderCache(max_bytes=10)
>>> c.put(("a",), b"12345"); c.put(("b",), b"123456")
>>> c.get(("a",)) is None, c.get(("b",))
(True, b'123456')
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable


class RenderCache:
    """Thread-safe LRU cache of bytes values, bounded by their total size."""

    def __init__(self, max_bytes: int = 256 * 1024 * 1024) -> None:
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict[Hashable, bytes] = OrderedDict()
        self._size = 0
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: Hashable) -> bytes | None:
        """The cached value, or None (counted as a miss)."""
        with self._lock:
            value = self._items.get(key)
            if value is None:
                self.misses += 1
                return None
            self._items.move_to_end(key)
            self.hits += 1
            return value

    def put(self, key: Hashable, value: bytes) -> None:
        """Store ``value``; a value larger than the whole cache is not kept."""
        if len(value) > self.max_bytes:
            return
        with self._lock:
            old = self._items.pop(key, None)
            if old is not None:
                self._size -= len(old)
            self._items[key] = value
            self._size += len(value)
            while self._size > self.max_bytes:
                _, dropped = self._items.popitem(last=False)
                self._size -= len(dropped)

    def __len__(self) -> int:
        return len(self._items)
