"""Non-negative L-BFGS-B: scipy's Fortran iteration (scipy.optimize._lbfgsb.setulb) with the bounds set up
as arrays.

scipy.optimize.minimize(..., method="L-BFGS-B", bounds=Bounds(0, inf)) turns the bounds into a Python list of
n pairs and back, and then classifies them in a Python loop over the n variables: on the space-time
solver's ~10^5 hull voxels that took about 0.6 s a call, half of a timestep's optimisation (profile of issue
22). This driver makes the same setulb calls with the same arguments and evaluates the objective at the same
points, so its iterates are bit-identical to minimize's (tests/test_solvers.py checks it).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import HAS_ILP64
from scipy.optimize import _lbfgsb

FTOL = 2.2204460492503131e-09  # scipy.optimize.minimize's L-BFGS-B defaults
GTOL = 1e-5
MAXFUN = 15000
MAXLS = 20
_FG, _NEW_X, _STOP = 3, 1, 5  # setulb task codes: wants f and g, finished an iteration, stop requested


def minimize_nonneg(fun, x0, maxiter: int, maxcor: int = 10) -> tuple[np.ndarray, dict]:
    """argmin fun(x) over x >= 0 from x0 (n,): fun(x) -> (f float, gradient (n,) float64).

    Returns (x (n,) float64, {'nit', 'nfev', 'status'}: status 0 converged, 1 maxiter or maxfun reached,
    2 stopped otherwise (scipy's warnflag))."""
    x = np.clip(np.asarray(x0, dtype=np.float64).ravel(), 0.0, np.inf)
    n = x.size
    int_dtype = np.int64 if HAS_ILP64 else np.int32
    low, high, nbd = np.zeros(n), np.zeros(n), np.ones(n, dtype=int_dtype)  # nbd 1: a lower bound only
    m = maxcor
    wa = np.zeros(2 * m * n + 5 * n + 11 * m * m + 8 * m, np.float64)
    iwa = np.zeros(3 * n, dtype=int_dtype)
    task, ln_task = np.zeros(2, dtype=int_dtype), np.zeros(2, dtype=int_dtype)
    lsave, isave, dsave = np.zeros(4, dtype=int_dtype), np.zeros(44, dtype=int_dtype), np.zeros(29, np.float64)
    seen_x, nfev, nit = x.copy(), 1, 0
    f, g = _evaluate(fun, x)  # scipy evaluates at x0 before its first iteration
    factr = FTOL / np.finfo(float).eps
    while True:
        g = g.astype(np.float64)
        _lbfgsb.setulb(m, x, low, high, nbd, f, g, factr, GTOL, wa, iwa, task, lsave, isave, dsave, MAXLS, ln_task)
        if task[0] == _FG:
            if not np.array_equal(x, seen_x):  # scipy's ScalarFunction re-evaluates only at a new x
                seen_x, nfev = x.copy(), nfev + 1
                f, g = _evaluate(fun, x)
        elif task[0] == _NEW_X:
            nit += 1
            if nit >= maxiter:
                task[0], task[1] = _STOP, 504
            elif nfev > MAXFUN:
                task[0], task[1] = _STOP, 502
        else:
            break
    status = 0 if task[0] == 4 else 1 if nfev > MAXFUN or nit >= maxiter else 2
    return x, {"nit": nit, "nfev": nfev, "status": status}


def _evaluate(fun, x: np.ndarray) -> tuple[float, np.ndarray]:
    f, g = fun(x.copy())
    return float(f), np.atleast_1d(np.asarray(g))
