"""What two processes can gain on this machine at all, measured in the same run as bench pipeline's speedups.

Two cores need not give twice one core's work: on a VM the two vCPUs may share the host's L3 cache and memory
bus, with each other and with other tenants. Each kernel below runs in 1 process, then in 2 at once (spawned,
one BLAS thread each, timed from a shared barrier); its speedup is 2 x (seconds alone / the two's mean
seconds). No pipeline code runs, so no software of ours limits these figures:

  dgemm 96x96   matrix products in L1/L2: compute-bound, the best case for two cores
  sweep 12 MB   sums over a 12 MB array: fits the 32 MB L3 cache alone
  sweep 48 MB   sums over 48 MB: memory-bound (a realistic window's hull matrices are about 44 MB)
"""

from __future__ import annotations

import multiprocessing
import time

KERNELS = {"dgemm 96x96": 0, "sweep 12 MB": 12, "sweep 48 MB": 48}  # name -> array MB (0: the dgemm)
GEMM_PRODUCTS = 20000  # about 1 s alone here
SWEEP_MB = 16000  # MB summed per sweep run (about 0.5-1 s alone)


def _kernel(mb: int, scale: float, barrier, queue) -> None:
    """One process's run: mb 0 the dgemm, else sweeps of an mb-MB array; puts (start, end) perf_counter s."""
    from pipeline.blas import pin_blas_threads

    pin_blas_threads(1)
    import numpy as np

    rng = np.random.default_rng(0)
    if mb == 0:
        a, b = rng.random((96, 96)), rng.random((96, 96))
        reps, step = max(int(GEMM_PRODUCTS * scale), 1), lambda: a @ b
    else:
        v = rng.random(mb * 131072)
        reps, step = max(int(SWEEP_MB * scale) // mb, 1), v.sum
    step()
    barrier.wait()
    t0 = time.perf_counter()
    for _ in range(reps):
        step()
    queue.put((t0, time.perf_counter()))


def timed(mb: int, n: int, scale: float = 1.0) -> list[tuple[float, float]]:
    """(start, end) s of each of n processes running kernel `mb` at once (scale: a fraction of the work)."""
    ctx = multiprocessing.get_context("spawn")
    barrier, queue = ctx.Barrier(n), ctx.Queue()
    procs = [ctx.Process(target=_kernel, args=(mb, scale, barrier, queue)) for _ in range(n)]
    for p in procs:
        p.start()
    spans = [queue.get(timeout=600) for _ in procs]
    for p in procs:
        p.join()
    return spans


def measure(scale: float = 1.0) -> dict[str, float]:
    """Kernel name -> speedup of 2 processes at once over 1 (2.0: the two cores do not slow each other)."""
    out = {}
    for name, mb in KERNELS.items():
        ((s, e),) = timed(mb, 1, scale)
        pair = [e2 - s2 for s2, e2 in timed(mb, 2, scale)]
        out[name] = 2 * (e - s) / (sum(pair) / len(pair))
    return out
