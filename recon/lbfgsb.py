"""Two minimisers of f(x) over x >= 0 (n,), both limited-memory quasi-Newton.

minimize_nonneg: scipy's L-BFGS-B (its Fortran iteration, scipy.optimize._lbfgsb.setulb) with the bounds set up
as arrays. scipy.optimize.minimize(..., method="L-BFGS-B", bounds=Bounds(0, inf)) turns the bounds into a
Python list of n pairs and back, and then classifies them in a Python loop over the n variables: on ~10^5
variables that took about 0.6 s a call (profile of issue 22). This driver makes the same setulb calls with the
same arguments and evaluates the objective at the same points, so its iterates are bit-identical to
minimize's (tests/test_solvers.py checks it). The exact-ray refinement (recon.refine) keeps it: its 3-15
iterations end elsewhere under projected_lbfgs (14 of `firerig bench reference`'s 413 figures move, by up to
6 %), and the blob presets' measured figures are L-BFGS-B's.

projected_lbfgs: projected L-BFGS, for the space-time fit's ~10^5 hull voxels (recon.spacetime). Each
iteration keeps the variables held at the bound (x = 0, the gradient pushing outwards) fixed, takes the
two-loop L-BFGS direction on the others and backtracks along the projected path max(x + t d, 0) to Armijo's
condition. Its stopping tests and first step are L-BFGS-B's (FTOL, GTOL, 1 / |d|), without the Cauchy point
and subspace minimisation. On realistic space-time windows it takes as many iterations to the same held-out
error (equal to 1e-4) in 0.74x the solve time: setulb's per-call work over its ~2m + 5 n-sized arrays was a
third of the solve (issue 22, docs/benchmarks.md).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import HAS_ILP64
from scipy.optimize import _lbfgsb

FTOL = 2.2204460492503131e-09  # scipy.optimize.minimize's L-BFGS-B defaults
GTOL = 1e-5
MAXFUN = 15000
MAXLS = 20  # line-search trials (setulb's maxls; projected_lbfgs: steps tried before giving up)
ARMIJO = 1e-4  # projected_lbfgs's sufficient decrease: f(x_t) <= f(x) + ARMIJO g.(x_t - x)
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


def projected_lbfgs(fun, x0, maxiter: int, maxcor: int = 5, memory: list | None = None) -> tuple[np.ndarray, dict]:
    """argmin fun(x) over x >= 0 from x0 (n,): fun(x) -> (f float, gradient (n,)); at most maxiter iterations.
    memory: the curvature pairs (s, y, 1 / s.y), oldest first, to start from and updated in place (a later
    call on a slightly changed fun can go on from them); None starts without.

    Returns (x (n,) float64, {'nit', 'nfev', 'status'}: status 0 converged, 1 maxiter reached, 2 no step
    decreased f (even along the projected gradient))."""
    x = np.clip(np.asarray(x0, dtype=np.float64).ravel(), 0.0, np.inf)
    f, g = _evaluate(fun, x)
    memory = [] if memory is None else memory
    nit, nfev, status = 0, 1, 1
    while nit < maxiter:
        if np.max(np.abs(x - np.maximum(x - g, 0.0)), initial=0.0) <= GTOL:
            status = 0
            break
        free = (x > 0) | (g < 0)  # the others stay at 0 this iteration
        pg = np.where(free, g, 0.0)
        d = _direction(pg, memory, free) if memory else None
        step, tries = (None, 0) if d is None else _line_search(fun, x, f, g, d, 1.0)
        nfev += tries
        if step is None:  # no memory yet, or its direction failed: along the projected gradient, setulb's first step
            memory.clear()
            step, tries = _line_search(fun, x, f, g, -pg, 1.0 / max(float(np.linalg.norm(pg)), 1e-300))
            nfev += tries
        if step is None:
            status = 2
            break
        x_new, f_new, g_new = step
        s, y = x_new - x, g_new - g
        sy = float(s @ y)
        if sy > np.finfo(float).eps * float(y @ y):  # curvature condition, as setulb's
            memory.append((s, y, 1.0 / sy))
            del memory[:-maxcor]
        nit += 1
        converged = f - f_new <= FTOL * max(abs(f), abs(f_new), 1.0)
        x, f, g = x_new, f_new, g_new
        if converged:
            status = 0
            break
    return x, {"nit": nit, "nfev": nfev, "status": status}


def _direction(pg: np.ndarray, memory: list, free: np.ndarray) -> np.ndarray | None:
    """-H pg by the two-loop recursion (H: the L-BFGS inverse Hessian from `memory`, scaled by s.y / y.y of
    its newest pair), zero on the fixed variables; None where that is not a descent direction."""
    q, alphas = pg.copy(), []
    for s, y, r in reversed(memory):
        a = r * float(s @ q)
        alphas.append(a)
        q -= a * y
    s, y, _ = memory[-1]  # the caller passes a non-empty memory
    q *= float(s @ y) / float(y @ y)
    for (s, y, r), a in zip(memory, reversed(alphas)):
        q += (a - r * float(y @ q)) * s
    q[~free] = 0.0
    return -q if float(pg @ q) > 0 else None


def _line_search(fun, x, f, g, d, t: float) -> tuple[tuple | None, int]:
    """((x_t, f_t, g_t), evaluations) for the first step t meeting Armijo's condition along x_t = max(x + t d, 0),
    each trial after a failed one at the minimum of the quadratic through f(x), the slope and f(x_t) (within
    [t/10, t/2]); (None, MAXLS) when MAXLS trials fail."""
    for k in range(1, MAXLS + 1):
        x_t = np.maximum(x + t * d, 0.0)
        f_t, g_t = _evaluate(fun, x_t)
        slope = float(g @ (x_t - x))  # f's change to first order along the (projected) step
        if f_t <= f + ARMIJO * slope:
            return (x_t, f_t, g_t), k
        curvature = f_t - f - slope
        t *= min(max(-slope / (2 * curvature), 0.1), 0.5) if curvature > 0 and slope < 0 else 0.5
    return None, MAXLS


def _evaluate(fun, x: np.ndarray) -> tuple[float, np.ndarray]:
    f, g = fun(x.copy())
    return float(f), np.atleast_1d(np.asarray(g, dtype=np.float64)).ravel()
