"""Results from worker processes to the parent through a file in shared memory, not the pool's pipe or Dask's
connection (local workers, and Dask workers on the parent's machine; one elsewhere cannot see the folder).

A space-time window's results (8 timesteps of density (Z, Y, X) and velocity (Z, Y, X, 3) float32: 50 MB
at 96 x 64 x 64) pickled through ProcessPoolExecutor's pipe held the worker about 0.2 s after each window
and cost the parent 0.12 CPU-s, on 2 cores with the other one busy (issue 22). Written to one file in a
tmpfs folder and mapped by the parent: 0.06 s and 0.04 CPU-s. Only arrays of at least MIN_BYTES go there;
the rest of a result is pickled as before.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import os
import re
import shutil
import tempfile

import numpy as np

from capture.safeio import replacing

MIN_BYTES = 1 << 16
PREFIX = "firerig-results-"
_serial = itertools.count()  # this process's spill files: pid-serial.bin


@dataclasses.dataclass(frozen=True)
class Spilled:
    """Where spill() put an array: `path`, byte `offset`, numpy dtype string and shape."""

    path: str
    offset: int
    dtype: str
    shape: tuple


@contextlib.contextmanager
def results_folder():
    """A folder for one run's spilled results, in /dev/shm where it can be written; removed at the end.
    Folders left by a run whose process no longer exists (killed outright) are removed first."""
    base = base_folder()
    for name in os.listdir(base):
        if (m := re.fullmatch(PREFIX + r"(\d+)-\w+", name)) and not _alive(int(m.group(1))):
            shutil.rmtree(os.path.join(base, name), ignore_errors=True)
    with tempfile.TemporaryDirectory(prefix=f"{PREFIX}{os.getpid()}-", dir=base) as folder:
        yield folder


def base_folder() -> str:
    """Where results_folder() makes its folders: /dev/shm (tmpfs) where writable, else the temp folder."""
    return "/dev/shm" if os.access("/dev/shm", os.W_OK) else tempfile.gettempdir()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)  # signal 0: only whether the process exists (PermissionError: it does, another user's)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def spill(results: list[dict], folder: str) -> list[dict]:
    """Worker side: results (dicts) with each ndarray value of >= MIN_BYTES written to one new file in
    `folder` and replaced by its Spilled place. The file appears complete or not at all
    (capture.safeio.replacing); where it cannot be written the results are returned as they are (pickled
    as before)."""
    if not _are_results(results):
        return results
    big = [(i, k) for i, r in enumerate(results) for k, v in r.items() if _big(v)]
    if not big:
        return results
    out = [dict(r) for r in results]
    path, offset = os.path.join(folder, f"{os.getpid()}-{next(_serial)}.bin"), 0
    try:
        with replacing(path) as tmp, open(tmp, "wb") as f:
            for i, k in big:
                a = np.ascontiguousarray(results[i][k])
                f.write(a.data)
                out[i][k] = Spilled(path, offset, a.dtype.str, a.shape)
                offset += a.nbytes
    except OSError:  # e.g. a full /dev/shm (64 MB in a default Docker container): through the pipe instead
        return results
    return out


def load(results: list[dict]) -> list[dict]:
    """Parent side: spill()'s results with their arrays mapped (copy-on-write) from their file, which is
    removed at once (the mappings stay valid)."""
    if not _are_results(results):
        return results
    paths = set()
    out = []
    for r in results:
        r = dict(r)
        for k, v in r.items():
            if isinstance(v, Spilled):
                r[k] = np.memmap(v.path, dtype=np.dtype(v.dtype), mode="c", offset=v.offset, shape=v.shape)
                paths.add(v.path)
        out.append(r)
    for p in paths:
        os.unlink(p)
    return out


def _are_results(x) -> bool:
    """A task's results (a list of dicts); anything else passes spill() and load() as it is."""
    return isinstance(x, list) and all(isinstance(r, dict) for r in x)


def _big(v) -> bool:
    return isinstance(v, np.ndarray) and v.nbytes >= MIN_BYTES
