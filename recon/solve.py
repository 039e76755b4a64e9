"""Bound-constrained least squares min ||A x - b||_2 s.t. x >= 0 (thesis §5.3.2, Algorithm 2 step 4).

A is a slice's (q, r) system (rows = rays of all cameras, columns = blobs, entries Eq. 5.9, optical-depth
units per unit weight), b its (q,) optical depths (Eq. 5.4). Every solver has the signature

    solver(A, b, x0=None) -> x  (r,) float64, x >= 0

where x0 is an optional warm start (e.g. the adjacent slice's weights); exact solvers may ignore it.
`solve_many` solves a stack of slices in order, warm-starting each from its neighbour.

Solvers (SOLVERS registry):
  "nnls"  exact Lawson-Hanson active set (scipy.optimize.nnls) on the dense A. The reference.
  "nnls_ws" exact Lawson-Hanson compiled with numba, on the Gram matrix of a warm-started working set of
          columns (updated Cholesky factor), grown until the full problem's KKT conditions hold.
  "fista" accelerated projected gradient on the normal equations with gradient restart; approximate,
          stops on a certified relative duality gap (`duality_gap`) or the KKT conditions.

`solve_many` (what recon.api's coarse pass calls) adds the structure of a stack of slices: systems that
are multiples of one another (the coarse pass: one fan of rays, one blob set, a tilt factor per slice)
share one Gram matrix, and each slice starts from its neighbours' extrapolated solution.

Measured on the sim rig's 96 coarse-pass slice systems (q = 785 rays, cond(A^T A) ~ 3.5e10; 2 shared
cores, one BLAS thread) against scipy nnls on the dense A: solve_many with nnls_ws is 10.0-10.3x, 13-16x
and 24-27x faster at r = 120, 208, 396 blobs (blobs_per_ray 0.15, 0.25, 0.5), nnls_ws alone on each slice
4.5-4.8x, 7.1-7.6x and 13.8-14.5x, objective gaps ~1e-15; the report is in tests/test_solvers.py's
docstring. The numba kernels (recon/_kernels/nnls.py) compile once (~12 s) into recon/_kernels/__pycache__
and load from there in ~0.2 s per process. Block principal pivoting (Kim & Park 2011) was tried and cycles on
systems this ill-conditioned; first-order methods need thousands of iterations for 0.1 %.

The thesis solved this with Matlab's lsqlin (§5.3.5), which "does not converge on the global minimum";
all three solvers here stop on the KKT conditions of the convex problem:
    x >= 0,  g = A^T (A x - b) >= 0,  x_i g_i = 0.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse

from ._kernels.nnls import _gram_solve, _gram_start, _nnls_ws, _scale_and_rhs
from .errors import InputError


def _dense(A, b):
    A = A.toarray() if scipy.sparse.issparse(A) else np.asarray(A, float)
    b = np.asarray(b, float).ravel()
    if A.ndim != 2 or A.shape[0] != b.shape[0]:
        raise InputError(f"A must be (q, r) with q = len(b) = {b.shape[0]}, got {A.shape}")
    return np.ascontiguousarray(A, dtype=float), b


def objective(A, b, x) -> float:
    """The thesis's cost ||A x - b||_2^2 (squared image error in optical-depth units, §5.3.2)."""
    r = A @ np.asarray(x, float) - np.asarray(b, float)
    return float(r @ r)


def kkt_violation(A, b, x) -> float:
    """Scaled KKT residual of x for min ||Ax - b||^2, x >= 0: 0 at the optimum.

    max over i of |min(x_i * s_i, g_i / s_i)| / ||b||, with g = A^T(Ax - b) the half-gradient and s_i the
    column norms of A, so the figure is unit-free (it bounds the relative change of the residual that
    moving any one weight could buy). Negative weights count as violations through min(...).
    """
    A, b = _dense(A, b)
    x = np.asarray(x, float)
    s = np.linalg.norm(A, axis=0)
    nb = np.linalg.norm(b)
    if nb == 0 or not s.any():
        return float(np.abs(x).max(initial=0.0) * (s.max(initial=0.0) > 0))
    g = A.T @ (A @ x - b)
    live = s > 0
    v = np.minimum(x[live] * s[live], g[live] / s[live])
    return float(np.abs(v).max(initial=0.0) / nb)


def nnls(A, b, x0=None) -> np.ndarray:
    """Exact active-set NNLS (Lawson-Hanson, scipy.optimize.nnls) on the dense form of A (q, r).

    x0 is accepted for a uniform signature and ignored (Lawson-Hanson always starts from x = 0).
    """
    A, b = _dense(A, b)
    if A.shape[1] == 0:
        return np.zeros(0)
    if not np.any(b > 0) and not np.any(b < 0):
        return np.zeros(A.shape[1])
    x, _ = scipy.optimize.nnls(A, b, maxiter=50 * A.shape[1])
    return x


def proportional_to(A, ref) -> float | None:
    """s > 0 with A = s * ref (the same CSR pattern, values proportional to rounding), else None.

    A slice's fan of rays is the same in every slice (recon.slices samples it at the same angles), only
    its tilt's path-length factor changes: so with one blob set (the coarse pass) A_z = s_z A_ref.
    """
    if not (scipy.sparse.isspmatrix_csr(A) and scipy.sparse.isspmatrix_csr(ref)) or A.shape != ref.shape:
        return None
    s, _ = _scale_and_rhs(A.indptr, A.indices, A.data, ref.indptr, ref.indices, ref.data, np.zeros(0), A.shape[1])
    return s if s > 0 else None


def nnls_ws(A, b, x0=None, *, tol: float = 1e-10) -> np.ndarray:
    """Exact NNLS (Lawson-Hanson) on a warm-started working set of columns, compiled with numba.

    A: (q, r) scipy.sparse (CSR as recon.api builds it) or dense; b: (q,); x0: (r,) optional warm start
    (the adjacent slice's weights). One pass turns A into columns (CSC) and c = A^T b. The working set W
    starts as supp(x0) (cold: the max(8, r/8) most negative gradients -c); G = A_W^T A_W is built from A's
    sparse columns against a dense copy of A_W, and Lawson-Hanson runs on (G, A_W^T b) from x0: the
    passive set P = supp(x0) first steps back to feasibility, then the most negative gradient joins P, the
    Cholesky factor of G[P, P] updated, not refactored (append: one triangular solve; removal: Givens
    rotations; both O(|P|^2)). Then g = A^T (A x - b) outside W, and the (at most max(8, |W|/2)) most
    negative g < -tol * max|A^T b| join W, until none is left: x satisfies the full problem's KKT
    conditions (exact up to rounding). Numerically dependent columns (duplicates, r > q) stay out of P; a
    run that does not converge falls back to scipy nnls. Returns x (r,) >= 0.
    """
    if scipy.sparse.issparse(A):
        A = A.tocsr()
    else:
        A = scipy.sparse.csr_matrix(np.asarray(A, float))
    b = np.ascontiguousarray(b, dtype=float).ravel()
    q, r = A.shape
    if len(b) != q:
        raise InputError(f"A must be (q, r) with q = len(b) = {len(b)}, got {A.shape}")
    if r == 0 or not b.any():
        return np.zeros(r)
    x0 = np.zeros(r) if x0 is None else np.maximum(np.asarray(x0, float).ravel(), 0.0)
    if len(x0) != r:
        raise InputError(f"x0 must have r = {r} weights, got {len(x0)}")
    x, ok = _nnls_ws(A.indptr, A.indices, np.ascontiguousarray(A.data, dtype=float), b, x0, tol)
    return x if ok else nnls(A, b)


def duality_gap(A, b, x) -> float:
    """Certified relative objective gap (P(x) - P*) / P(x) <= (P(x) - D(theta)) / P(x) for x >= 0.

    P(x) = 1/2 ||A x - b||^2; D(theta) = b^T theta - 1/2 ||theta||^2 is the Lagrange dual over
    {A^T theta <= 0} (weak duality: P(x) >= D(theta) for every x >= 0). theta is the residual b - A x made
    dual-feasible by subtracting t * 1 (A >= 0 here: blobs' line integrals) and rescaled optimally.
    A: (q, r) dense, b: (q,), x: (r,). Returns 0 when P(x) = 0.
    """
    res = b - A @ x
    P = 0.5 * res @ res
    if P <= 0:
        return 0.0
    colsum = A.sum(axis=0)
    Ar = A.T @ res
    live = colsum > 0
    t = max(0.0, float(np.max(Ar[live] / colsum[live], initial=0.0)))
    if np.any(Ar[~live] > 0) or np.any(A < 0):
        return np.inf  # no certificate with this construction
    theta = res - t
    s = max(0.0, float(b @ theta) / max(float(theta @ theta), np.finfo(float).tiny))
    D = s * float(b @ theta) - 0.5 * s * s * float(theta @ theta)
    return float((P - D) / P)


def fista(A, b, x0=None, *, gap: float = 2e-4, max_iter: int = 20000, check_every: int = 25) -> np.ndarray:
    """Approximate NNLS by FISTA on the normal equations: min 1/2 x^T G x - c^T x, x >= 0.

    A: (q, r) dense or sparse; b: (q,); x0: (r,) optional warm start. G = A^T A (r x r), c = A^T b.
    Projected gradient with Nesterov momentum, step 1/L (L = largest eigenvalue of G), gradient-based
    adaptive restart (O'Donoghue & Candes 2015). Stops when the certified relative gap `duality_gap`
    <= gap (so ||Ax - b||^2 is within a factor 1/(1 - gap) of the optimum) or the projected gradient
    vanishes (KKT), checked every `check_every` iterations. Returns x (r,) >= 0.
    """
    A, b = _dense(A, b)
    r = A.shape[1]
    if r == 0 or not b.any():
        return np.zeros(r)
    G, c = A.T @ A, A.T @ b
    L = float(scipy.linalg.eigh(G, eigvals_only=True, subset_by_index=[r - 1, r - 1])[0])
    if L <= 0 or not (c > 0).any():
        return np.zeros(r)
    x = np.zeros(r) if x0 is None else np.maximum(np.asarray(x0, float).ravel(), 0.0)
    x[np.diag(G) == 0] = 0.0  # empty columns: zero gradient, so they keep their start; pin them at 0
    y, t, tol = x.copy(), 1.0, 1e-12 * np.abs(c).max()
    for it in range(1, max_iter + 1):
        x_new = np.maximum(y - (G @ y - c) / L, 0.0)
        if (x_new - y) @ (x_new - x) > 0:  # restart: the momentum points uphill
            t, x_new = 1.0, np.maximum(x - (G @ x - c) / L, 0.0)
        t_new = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
        y = x_new + ((t - 1) / t_new) * (x_new - x)
        x, t = x_new, t_new
        if it % check_every == 0:
            gx = G @ x - c
            if np.abs(np.minimum(x, gx)).max() <= tol or duality_gap(A, b, x) <= gap:
                break
    return x


SOLVERS = {"nnls": nnls, "nnls_ws": nnls_ws, "fista": fista}


EXTRAPOLATE = 1.0  # solve_many's shared-Gram warm start: x_k + (x_k - x_(k-1)); its support starts P.
# On the sim rig's 96 coarse-pass slices at r = 120 blobs, ms per slice in solve_many: the previous passive
# set and factor kept 0.165, extrapolation by 1.0 0.137-0.140, by 0.7 0.145-0.147 (scipy nnls: 1.4-1.5).


def solve_many(As, bs, solver: str = "nnls_ws", x0=None, warm: bool = True) -> list[np.ndarray]:
    """Solve a stack of slice systems (e.g. every slice z of one timestep, in z order).

    As: sequence of (q_k, r_k) matrices; bs: matching (q_k,) vectors; solver: a SOLVERS name;
    x0: warm start (r_0,) for the first system. With warm=True each system starts from the previous
    system's solution when their column counts match (the coarse pass's blob set is the same in every
    slice, and adjacent slices' weights are similar, thesis §5.3.4). Returns a list of (r_k,) weights.

    nnls_ws shares the Gram matrix across the stack (the Gram matrix shared by every slice of the coarse
    pass): a system that is s times the last factored one (`proportional_to`, checked entry by entry) is
    solved exactly as y = argmin ||A_ref y - b||, y >= 0 on G_ref = A_ref^T A_ref (`_gram_solve`: only
    c = A_ref^T b is new), x = y / s, warm-started from the linear extrapolation of the two slices before
    (EXTRAPOLATE); any other system gets nnls_ws and becomes the reference.
    """
    fn = SOLVERS[solver]
    As, bs = list(As), list(bs)
    if len(As) != len(bs):
        raise InputError(f"{len(As)} matrices but {len(bs)} right-hand sides")
    out, prev = [], x0
    ref, gram = None, None  # the last system solved on its own, and the Lawson-Hanson state on its Gram matrix
    before = None  # the solution two slices back, while the stack stays proportional to ref
    for A, b in zip(As, bs):
        start = prev if prev is not None and len(prev) == A.shape[1] else None
        s, c = -1.0, None
        if ref is not None and scipy.sparse.isspmatrix_csr(A) and A.shape == ref.shape:
            b = np.ascontiguousarray(b, dtype=float).ravel()
            s, c = _scale_and_rhs(A.indptr, A.indices, A.data, ref.indptr, ref.indices, ref.data, b, A.shape[1])
        x: np.ndarray | None
        if s <= 0:
            x = fn(A, b, x0=start)
            ref, gram = (A if solver == "nnls_ws" and scipy.sparse.isspmatrix_csr(A) else None), None
        else:  # A = s ref: solve for y = s x on ref's Gram matrix
            if gram is None or start is None:  # (re)start the passive set from the warm start
                gram = gram or _SharedGram(ref)
                gram.start(np.zeros(A.shape[1]) if start is None else s * np.asarray(start, float))
            elif before is not None:  # from the extrapolation of the last two solutions
                gram.start(np.maximum(s * ((1.0 + EXTRAPOLATE) * np.asarray(start, float) - EXTRAPOLATE * before), 0.0))
            else:  # keep the previous slice's passive set and factor, its weights rescaled
                gram.xw *= s / gram.s
            x = gram.solve(c, s)
            if x is None:  # past Lawson-Hanson's iteration limit
                x, gram = fn(A, b, x0=start), None
        before = start if (warm and s > 0 and gram is not None and start is not None) else None
        out.append(x)
        prev = x if warm else None
    return out


class _SharedGram:
    """solve_many's Lawson-Hanson state on one Gram matrix G = A_ref^T A_ref (r, r), from slice to slice:
    the passive set P[:k], its Cholesky factor L, the weights xw (of y = s x), scratch z and blocked."""

    def __init__(self, ref):
        r = ref.shape[1]
        self.G = np.ascontiguousarray((ref.T @ ref).toarray())
        self.L, self.P, self.inP = np.empty((r, r)), np.empty(r, np.int64), np.zeros(r, np.bool_)
        self.xw, self.z, self.blocked = np.zeros(r), np.empty(r), np.zeros(r, np.bool_)
        self.k, self.s = 0, 1.0

    def start(self, y0) -> None:
        """Passive set and factor anew from supp(y0), y0 (r,) >= 0."""
        self.k = _gram_start(self.G, np.asarray(y0, float), self.L, self.P, self.inP, self.xw)

    def solve(self, c, s: float) -> np.ndarray | None:
        """x = y / s with y the exact NNLS optimum for c = A_ref^T b (r,), or None past the iteration limit."""
        self.k = _gram_solve(self.G, c, self.L, self.k, self.P, self.inP, self.xw, self.z, self.blocked, 1e-10)
        self.s = s
        return None if self.k < 0 else self.xw / s
