"""The one cache facility: a bounded, per-process, least-recently-used map (camera rays, solid angles, ray
matrices and operators, a worker's open take). Every cache states its bound and what an entry weighs."""

from __future__ import annotations

import collections
from collections.abc import Callable, Hashable
from typing import Any


def _one(value) -> float:
    """The default weight of an entry: `limit` counts entries (a module function, so a Cache pickles)."""
    return 1


class Cache:
    """key -> value, the least recently used entries evicted once the entries' total `size` exceeds `limit`
    (the newest entry always stays). size(value): what an entry weighs (default 1: `limit` counts entries);
    on_evict(value): called for each entry evicted or cleared (e.g. to close a file)."""

    def __init__(self, limit: float, size: Callable[[Any], float] = _one, on_evict=None):
        self.limit, self.size, self.on_evict = limit, size, on_evict
        self._items: collections.OrderedDict = collections.OrderedDict()
        self._total = 0.0

    def get(self, key: Hashable, make: Callable[[], Any]):
        """The value of `key`, made by make() and stored when absent."""
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key][0]
        value = make()
        weight = float(self.size(value))
        self._items[key] = (value, weight)
        self._total += weight
        while len(self._items) > 1 and self._total > self.limit:
            _, (old, w) = self._items.popitem(last=False)
            self._total -= w
            if self.on_evict is not None:
                self.on_evict(old)
        return value

    def clear(self) -> None:
        for value, _ in self._items.values():
            if self.on_evict is not None:
                self.on_evict(value)
        self._items.clear()
        self._total = 0.0

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, key) -> bool:
        return key in self._items
