"""The one cache facility: a bounded, per-process, least-recently-used map (camera rays, solid angles, ray
matrices and operators, a worker's open take). Every cache states its bound and what an entry weighs.

A cache made with `shared=NAME` can also be filled across processes through a folder (`shared_folder`): a
parent saves the entries it has built, and the workers' misses load them instead of building them again
(pipeline.process: a take's ray operators and hull pixels, once rather than once per worker). Entries are
pickles named by NAME and a hash of the key's repr, written whole or not at all; the key is stored beside
the value and compared on load. A folder's files are trusted like the code (pickle): it is one the
parent made beside its own output.
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import os
import pathlib
import pickle
from collections.abc import Callable, Hashable, Iterator
from typing import Any

_folder: pathlib.Path | None = None  # shared_folder's, in this process
_saving = False


@contextlib.contextmanager
def shared_folder(folder, save: bool = False) -> Iterator[None]:
    """Within: a miss of a Cache(shared=...) first loads the entry saved in `folder` (None: no folder);
    save=True: every entry such a cache returns is also saved there (once)."""
    global _folder, _saving
    old = _folder, _saving
    _folder, _saving = (None if folder is None else pathlib.Path(folder)), save
    try:
        yield
    finally:
        _folder, _saving = old


def _entry_path(name: str, key: Hashable) -> pathlib.Path:
    assert _folder is not None
    return _folder / f"{name}-{hashlib.sha1(repr(key).encode()).hexdigest()}.pickle"


def _load(name: str, key: Hashable):
    """The value saved for key in the shared folder, or None (absent, unreadable or another key's)."""
    try:
        with open(_entry_path(name, key), "rb") as f:
            saved_key, value = pickle.load(f)
    except (OSError, EOFError, pickle.UnpicklingError, ValueError):
        return None
    return value if saved_key == repr(key) else None


def _save(name: str, key: Hashable, value) -> None:
    path = _entry_path(name, key)
    if path.exists():
        return
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        pickle.dump((repr(key), value), f, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)


def _one(value) -> float:
    """The default weight of an entry: `limit` counts entries (a module function, so a Cache pickles)."""
    return 1


class Cache:
    """key -> value, the least recently used entries evicted once the entries' total `size` exceeds `limit`
    (the newest entry always stays). size(value): what an entry weighs (default 1: `limit` counts entries);
    on_evict(value): called for each entry evicted or cleared (e.g. to close a file); shared: a name under
    which entries go through shared_folder (values must pickle)."""

    def __init__(self, limit: float, size: Callable[[Any], float] = _one, on_evict=None, shared: str | None = None):
        self.limit, self.size, self.on_evict, self.shared = limit, size, on_evict, shared
        self._items: collections.OrderedDict = collections.OrderedDict()
        self._total = 0.0

    def get(self, key: Hashable, make: Callable[[], Any]):
        """The value of `key`, made by make() and stored when absent (loaded when shared_folder holds it)."""
        if key in self._items:
            self._items.move_to_end(key)
            value = self._items[key][0]
        else:
            value = _load(self.shared, key) if self.shared and _folder is not None else None
            if value is None:
                value = make()
            self._insert(key, value)
        if self.shared and _saving:
            _save(self.shared, key, value)
        return value

    def _insert(self, key: Hashable, value) -> None:
        weight = float(self.size(value))
        self._items[key] = (value, weight)
        self._total += weight
        while len(self._items) > 1 and self._total > self.limit:
            _, (old, w) = self._items.popitem(last=False)
            self._total -= w
            if self.on_evict is not None:
                self.on_evict(old)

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
