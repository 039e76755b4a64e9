"""Bound-constrained least squares min ||A x - b||_2 s.t. x >= 0 (thesis §5.3.2, Algorithm 2 step 4).

A is a slice's (q, r) system (rows = rays of all cameras, columns = blobs, entries Eq. 5.9, optical-depth
units per unit weight), b its (q,) optical depths (Eq. 5.4). Every solver has the signature

    solver(A, b, x0=None) -> x  (r,) float64, x >= 0

where x0 is an optional warm start (e.g. the adjacent slice's weights); exact solvers may ignore it.
`solve_many` solves a stack of slices in order, warm-starting each from its neighbour.

Solvers (SOLVERS registry):
  "nnls"  exact Lawson-Hanson active set (scipy.optimize.nnls) on the dense A. The reference.
  "nnls_ws" exact Lawson-Hanson on a warm-started working set of columns via the Cholesky factor of the
          Gram matrix G = A^T A (r x r), grown until the full problem's KKT conditions hold.
  "fista" accelerated projected gradient on the normal equations with gradient restart; approximate,
          stops on a certified relative duality gap (`duality_gap`) or the KKT conditions.

Measured on the sim rig's 96 slice systems (q = 785 rays, r = 396 blobs, cond(G) ~ 3.5e10): see the
report in tests/test_solvers.py's docstring. Block principal pivoting (Kim & Park 2011) was tried and
cycles on systems this ill-conditioned; first-order methods need thousands of iterations for 0.1 %.

The thesis solved this with Matlab's lsqlin (§5.3.5), which "does not converge on the global minimum";
all three solvers here stop on the KKT conditions of the convex problem:
    x >= 0,  g = A^T (A x - b) >= 0,  x_i g_i = 0.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse


def _dense(A, b):
    A = A.toarray() if scipy.sparse.issparse(A) else np.asarray(A, float)
    b = np.asarray(b, float).ravel()
    if A.ndim != 2 or A.shape[0] != b.shape[0]:
        raise ValueError(f"A must be (q, r) with q = len(b) = {b.shape[0]}, got {A.shape}")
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


def nnls_ws(A, b, x0=None, *, grow: float = 1.2, tol: float = 1e-10) -> np.ndarray:
    """Exact NNLS on a warm-started working set of columns, through the Gram matrix's Cholesky factor.

    A: (q, r) dense or sparse; b: (q,); x0: (r,) optional warm start (the adjacent slice's weights).
    ||A x - b||^2 = ||R x - d||^2 + const with G = A^T A = R^T R and d = R^-T A^T b, so Lawson-Hanson
    (scipy.optimize.nnls) runs on the |W| x |W| factor of the working set W instead of the q x r A:
    W starts as supp(x0) plus the most negative gradients g = A^T (A x0 - b) (grow * |supp(x0)| columns
    in all), and grows by the columns whose gradient is < -tol * max|A^T b| until none is left: then x
    satisfies the KKT conditions of the full problem (exact up to rounding). Returns x (r,) >= 0.
    """
    A, b = _dense(A, b)
    r = A.shape[1]
    if r == 0 or not b.any():
        return np.zeros(r)
    if r > A.shape[0]:  # more blobs than rays: the r x r Gram matrix is larger than A itself
        return nnls(A, b)
    G = scipy.linalg.blas.dsyrk(1.0, A, trans=1)  # upper triangle of A^T A
    G = np.triu(G) + np.triu(G, 1).T
    c = A.T @ b
    tol_g = tol * max(np.abs(c).max(), np.finfo(float).tiny)
    live = np.diag(G) > 0  # empty columns have zero gradient: they stay at 0
    W = live.copy()
    if x0 is not None and np.any(np.asarray(x0) > 0):
        x0 = np.maximum(np.asarray(x0, float).ravel(), 0.0)
        g0 = G @ x0 - c
        W = live & (x0 > 0)
        cand = np.flatnonzero(live & ~W & (g0 < -tol_g))
        W[cand[np.argsort(g0[cand])[:max(int(grow * W.sum()) - int(W.sum()), 0)]]] = True
    while True:
        idx = np.flatnonzero(W)
        x = np.zeros(r)
        if len(idx):
            Gw = G[np.ix_(idx, idx)]
            try:
                R = scipy.linalg.cholesky(Gw, check_finite=False)
                d = scipy.linalg.solve_triangular(R, c[idx], trans="T", check_finite=False)
                x[idx] = scipy.optimize.nnls(R, d, maxiter=50 * len(idx))[0]
            except np.linalg.LinAlgError:  # singular working set (duplicated columns): use A itself
                x[idx] = scipy.optimize.nnls(A[:, idx], b, maxiter=50 * len(idx))[0]
        grow_by = live & ~W & (G @ x - c < -tol_g)
        if not grow_by.any():
            return x
        W |= grow_by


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


def solve_many(As, bs, solver: str = "nnls_ws", x0=None, warm: bool = True) -> list[np.ndarray]:
    """Solve a stack of slice systems (e.g. every slice z of one timestep, in z order).

    As: sequence of (q_k, r_k) matrices; bs: matching (q_k,) vectors; solver: a SOLVERS name;
    x0: warm start (r_0,) for the first system. With warm=True each system starts from the previous
    system's solution when their column counts match (the coarse pass's blob set is the same in every
    slice, and adjacent slices' weights are similar, thesis §5.3.4). Returns a list of (r_k,) weights.
    """
    fn = SOLVERS[solver]
    out, prev = [], x0
    for A, b in zip(As, bs, strict=True):
        start = prev if prev is not None and len(prev) == A.shape[1] else None
        x = fn(A, b, x0=start)
        out.append(x)
        prev = x if warm else None
    return out
