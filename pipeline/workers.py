"""A worker process's start-up, shared by local workers (pipeline.process) and Dask's (pipeline.dask_setup)."""

from __future__ import annotations

import contextlib
import os

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters
# Every thread of a worker allocates from glibc's main arena. A Dask worker runs its tasks in a thread, whose
# own arena (heaps of at most 64 MB, unmapped when empty) cost 55,000-124,000 minor page faults a space-time
# window against 13,000-16,000 in the main arena (measured on local-dask:1, issue 22). Set in the environment
# of the workers that firerig starts (pipeline.process.executor); docs/batch.md gives it to `dask worker`.
WORKER_MALLOC_ENV = {"MALLOC_ARENA_MAX": "1"}


def ready(first=None) -> int:
    """A worker's start-up: the reconstruction's imports (recon, numba, scipy, mrcal) and, given the run's
    first task (pipeline.reconstruct.Task), its take opened and its shared camera geometry loaded
    (load_window_geometry), paid before the first task so that they count as start-up, not as the first
    timestep; and glibc's malloc set to reuse freed memory. Dask's nanny starts workers with
    MALLOC_TRIM_THRESHOLD_=65536, which also pins glibc's mmap threshold at 128 kB: every large numpy
    temporary is then a fresh mmap, paid in page faults (measured on one space-time window: 2.3 million minor
    faults, +47 % time in the kernel; the main cause of Dask's poor scaling in issue 22). Blocks below 32 MB
    come from the heap and up to 64 MB of free heap is kept. numba's first kernel call in a process starts its
    runtime and code loader (0.24 s, the fit's kernel since it replaced scipy's products): one empty call here.
    Returns the worker's pid."""
    import ctypes

    import numpy as np

    from recon._kernels.fit import ray_depths

    from . import reconstruct

    ray_depths(np.zeros(1, np.int32), np.zeros(0, np.int32), np.zeros(0, np.float32), np.zeros(0))

    with contextlib.suppress(OSError, AttributeError):  # not glibc: nothing to undo
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(M_MMAP_THRESHOLD, 32 << 20)
        libc.mallopt(M_TRIM_THRESHOLD, 64 << 20)
    if first is not None:
        reconstruct.load_window_geometry(first)
    return os.getpid()
