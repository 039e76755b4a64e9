"""Bound-constrained least squares min ||A x - b||_2 s.t. x >= 0 (thesis §5.3.2, Algorithm 2 step 4).

A is a slice's (q, r) system (rows = rays of all cameras, columns = blobs, entries Eq. 5.9, optical-depth
units per unit weight), b its (q,) optical depths (Eq. 5.4). Every solver has the signature

    solver(A, b, x0=None) -> x  (r,) float64, x >= 0

where x0 is an optional warm start (e.g. the adjacent slice's weights); exact solvers may ignore it.
`solve_many` solves a stack of slices in order, warm-starting each from its neighbour.

Solvers (SOLVERS registry):
  "nnls"  exact Lawson-Hanson active set (scipy.optimize.nnls) on the dense A. The reference.
  "bpp"   exact block principal pivoting (Kim & Park 2011) on the passive columns' normal equations;
          warm-started from x0's support it needs a handful of small Cholesky solves. The fast default.
  "fista" accelerated projected gradient on the normal equations (Gram G = A^T A, r x r) with gradient
          restart and a support-polishing Newton step; approximate, stops on the KKT conditions.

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


def _passive_solve(A, b, F):
    """Unconstrained least squares on the columns F (bool (r,)): x (r,) with x[~F] = 0."""
    x = np.zeros(A.shape[1])
    if F.any():
        Af = A[:, F]
        try:
            x[F] = scipy.linalg.cho_solve(scipy.linalg.cho_factor(Af.T @ Af, check_finite=False),
                                          Af.T @ b, check_finite=False)
        except np.linalg.LinAlgError:  # rank-deficient passive set (duplicated or tiny columns)
            x[F] = np.linalg.lstsq(Af, b, rcond=None)[0]
    return x


def bpp(A, b, x0=None, *, tol: float = 1e-10, max_iter: int | None = None) -> np.ndarray:
    """Exact NNLS by block principal pivoting (Kim & Park, SIAM J. Sci. Comput. 33(6), 2011, Alg. 1).

    A: (q, r) dense or sparse; b: (q,); x0: (r,) optional warm start: its support x0 > 0 is the initial
    passive set (the adjacent slice's solution is a good one). Each pivot solves the normal equations
    of the passive columns only (|F| x |F| Cholesky, |F| ~ the number of non-zero weights, far below r)
    and updates the gradient g = A^T (A x - b) with two dense mat-vecs, so the r x r Gram matrix is
    never formed. Stops when x_F >= 0 and g_G >= -tol * max|A^T b| (the KKT conditions, up to tol);
    if that fails within max_iter (default 5 r) pivots it falls back to the exact Lawson-Hanson `nnls`.
    Returns x (r,) >= 0.
    """
    A, b = _dense(A, b)
    q, r = A.shape
    if r == 0 or not b.any():
        return np.zeros(r)
    live = np.any(A != 0, axis=0)  # empty columns stay at 0: their gradient is identically 0
    c = A.T @ b
    tol_g = tol * max(np.abs(c).max(), np.finfo(float).tiny)
    F = np.zeros(r, bool) if x0 is None else (np.asarray(x0, float).ravel() > 0) & live
    if x0 is None and not (c > tol_g).any():
        return np.zeros(r)  # b has no component any non-negative blob can explain: x = 0 is optimal
    alpha, beta = 3, r + 1  # Kim & Park's full-exchange budget and best infeasibility count so far
    for _ in range(max_iter or 5 * r):
        x = _passive_solve(A, b, F)
        g = A.T @ (A @ x) - c
        bad = (F & (x < 0)) | (~F & (g < -tol_g) & live)
        n_bad = int(bad.sum())
        if n_bad == 0:
            return np.maximum(x, 0.0)
        if n_bad < beta:
            alpha, beta = 3, n_bad
        elif alpha > 0:
            alpha -= 1
        else:  # backup rule: flip only the largest infeasible index (guarantees termination)
            last = np.flatnonzero(bad)[-1]
            bad = np.zeros(r, bool)
            bad[last] = True
        F ^= bad
    return nnls(A, b)


def _gram(A, b):
    """G = A^T A (r, r) dense and c = A^T b (r,) from a dense or sparse A (q, r)."""
    if scipy.sparse.issparse(A):
        A = A.tocsr()
        return (A.T @ A).toarray(), A.T @ np.asarray(b, float)
    A = np.asarray(A, float)
    return A.T @ A, A.T @ np.asarray(b, float)


def fista_gram(G, c, x0=None, *, rtol: float = 1e-7, max_iter: int = 20000, polish_every: int = 50):
    """FISTA on the normal equations: min 1/2 x^T G x - c^T x, x >= 0 (= 1/2 ||Ax - b||^2 + const).

    G: (r, r) symmetric PSD Gram matrix, c: (r,) = A^T b; x0: (r,) warm start (clipped at 0).
    Projected gradient with Nesterov momentum, step 1/L (L = largest eigenvalue of G), gradient-based
    adaptive restart (O'Donoghue & Candes 2015). Every `polish_every` iterations the current support F
    is polished by one Newton step, the unconstrained minimiser on F (G_FF x_F = c_F), accepted when it
    is non-negative and lowers the cost. Stops when the projected gradient
    |min(x, g)|_inf <= rtol * |c|_inf in the variables scaled by diag(G)^-1/2 (the KKT conditions).
    Returns (x (r,) >= 0, iterations).
    """
    G, c = np.asarray(G, float), np.asarray(c, float)
    r = len(c)
    d = np.sqrt(np.clip(np.diag(G), 0, None))
    live = d > 0
    if r == 0 or not (c[live] > 0).any():
        return np.zeros(r), 0
    s = np.where(live, 1.0 / np.where(live, d, 1.0), 0.0)  # Jacobi scaling x = s * z, dead columns pinned to 0
    Gs, cs = G * s[:, None] * s[None, :], c * s
    L = float(scipy.linalg.eigh(Gs, eigvals_only=True, subset_by_index=[r - 1, r - 1])[0])
    z = np.zeros(r) if x0 is None else np.maximum(np.asarray(x0, float).ravel(), 0) * np.where(live, d, 0)
    tol = rtol * np.abs(cs).max()
    f = lambda v: 0.5 * v @ (Gs @ v) - cs @ v  # noqa: E731
    y, t, z_prev = z.copy(), 1.0, z.copy()
    for it in range(1, max_iter + 1):
        g = Gs @ y - cs
        z_new = np.maximum(y - g / L, 0.0)
        if (z_new - y) @ (z_new - z) > 0:  # restart: the momentum points uphill
            t, y = 1.0, z.copy()
            z_new = np.maximum(z - (Gs @ z - cs) / L, 0.0)
        t_new = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
        y = z_new + ((t - 1) / t_new) * (z_new - z)
        z, t = z_new, t_new
        if it % polish_every == 0:
            F = z > 0
            if F.any():
                zp = np.zeros(r)
                try:
                    zp[F] = scipy.linalg.solve(Gs[np.ix_(F, F)], cs[F], assume_a="pos", check_finite=False)
                except (np.linalg.LinAlgError, ValueError):
                    zp = z
                if zp.min() >= 0 and f(zp) <= f(z):
                    z, y, t = zp, zp.copy(), 1.0
            gz = Gs @ z - cs
            if np.abs(np.minimum(z, gz)).max() <= tol:
                break
    return s * z, it


def fista(A, b, x0=None, *, rtol: float = 1e-7, max_iter: int = 20000) -> np.ndarray:
    """Approximate NNLS by `fista_gram` on G = A^T A, c = A^T b. A: (q, r) dense or sparse, b: (q,)."""
    G, c = _gram(A, b)
    return fista_gram(G, c, x0, rtol=rtol, max_iter=max_iter)[0]


SOLVERS = {"nnls": nnls, "bpp": bpp, "fista": fista}


def solve_many(As, bs, solver: str = "bpp", x0=None, warm: bool = True) -> list[np.ndarray]:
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
