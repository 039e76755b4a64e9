"""The one place that pins BLAS threads (import it before numpy; it imports nothing heavy).

One BLAS thread: the slice systems are a few hundred columns, where OpenBLAS's threads only contend
(measured: a 396 x 396 Cholesky 27x slower with 2 threads on a loaded 2-core machine).

    pin_env()            # before numpy loads (pipeline.cli does it at import): this process and its children
    with one_thread_env(): ...   # the variables forced to 1 around starting worker processes
    pin_loaded()         # libraries already loaded (a bench imported numpy first): through OpenBLAS's API
    pin_blas_threads()   # both
"""

from __future__ import annotations

import contextlib
import os
import pathlib

VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def env_values(n: int = 1) -> dict[str, str]:
    return {v: str(n) for v in VARIABLES}


def pin_env(n: int = 1) -> None:
    """Default every BLAS thread variable to n (a value the user set is kept)."""
    for var in VARIABLES:
        os.environ.setdefault(var, str(n))


@contextlib.contextmanager
def one_thread_env(n: int = 1, numba: bool = False, extra: dict[str, str] | None = None):
    """The BLAS variables set to n inside (inherited by every process started there), restored after; with
    numba, NUMBA_NUM_THREADS too (several workers: numba's parallel kernels one thread each); and `extra`."""
    values = {**env_values(n), **({"NUMBA_NUM_THREADS": str(n)} if numba else {}), **(extra or {})}
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                del os.environ[k]
            else:
                os.environ[k] = v


def pin_loaded(n: int = 1) -> list[str]:
    """Set every OpenBLAS already loaded in this process (numpy's, scipy's) to n threads; returns their names."""
    import ctypes

    import scipy.linalg  # noqa: F401  (load scipy's own OpenBLAS before looking for it)
    import scipy.optimize  # noqa: F401

    done: list[str] = []
    try:
        libs = {line.split()[-1] for line in open("/proc/self/maps") if "openblas" in line.lower() and ".so" in line}
    except OSError:
        return done
    for path in sorted(libs):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for sym in (
            "scipy_openblas_set_num_threads64_",
            "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_",
            "openblas_set_num_threads",
        ):
            fn = getattr(lib, sym, None)
            if fn is not None:
                fn(ctypes.c_int(n))
                done.append(pathlib.Path(path).name)
                break
    return done


def pin_blas_threads(n: int = 1) -> list[str]:
    """pin_env(n) and pin_loaded(n): this process now, and the processes it starts."""
    pin_env(n)
    return pin_loaded(n)
