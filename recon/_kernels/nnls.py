"""Lawson-Hanson NNLS kernels behind recon.solve's "nnls_ws" solver and solve_many's shared Gram matrix.

What they compute: exact min ||A x - b||_2 s.t. x >= 0 on a warm-started working set of columns
(`_nnls_ws`, from A in CSR form), the same on a full Gram matrix (`_gram_start`, `_gram_solve`), and the test
that one CSR matrix is a positive multiple of another, with ref^T b in the same pass (`_scale_and_rhs`).
The rest (`_chol_*`, `_to_feasible`, `_lawson_hanson`, `_transpose`, `_extend`, `_widen`, `_select`) are
their building blocks: an updated lower Cholesky factor of the passive set's Gram block, Lawson-Hanson's
inner and outer loops, the CSR -> CSC transpose and the working set's growth.

Arrays: A as CSR indptr (q + 1,) int32 or int64, indices (nnz,) int32, data (nnz,) float64; b (q,) float64;
x0, x (r,) float64; G (r, r) or (cap, cap) float64, symmetric; L the same shape, lower triangle; P (r,) int64
positions (the passive set P[:k], in factor order); inP, blocked (r,) bool; xw, z, cw (r,) float64 scratch.
recon.solve.nnls_ws and recon.solve._SharedGram are the callers that build them.

All are numba-compiled with `_jit`: cache=True (compiled once into recon/_kernels/__pycache__, or
NUMBA_CACHE_DIR, and loaded from there by every later process; pipeline.precompile fills it at set-up),
nogil, and fastmath={"reassoc", "contract", "nsz"}, which only reorders sums.
"""

from __future__ import annotations

import numba
import numpy as np

# Positions 0..nW-1 index the working set W (cols[pos] = column of A). G (cap, cap) is A_W^T A_W by
# position, AW (q, cap) the working-set columns of A, dense; L (cap, cap) the lower Cholesky factor of
# G[P, P] for the passive set P[:k] (positions, in factor order). fastmath only reorders sums.
_jit = numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract", "nsz"})
_PIVOT = 1e-13  # a column whose squared distance to span(A_P) is below _PIVOT * ||a_t||^2 is dependent


@_jit
def _chol_add(L, k, P, G, t):
    """Grow L (lower, k x k, L L^T = G[P, P]) by position t: row k from one triangular solve, O(k^2).
    False (L's first k rows untouched) if t is numerically dependent on P."""
    for i in range(k):
        s = G[t, P[i]]
        for j in range(i):
            s -= L[i, j] * L[k, j]
        L[k, i] = s / L[i, i]
    d2 = G[t, t]
    for j in range(k):
        d2 -= L[k, j] * L[k, j]
    if not d2 > _PIVOT * G[t, t]:
        return False
    L[k, k] = np.sqrt(d2)
    return True


@_jit
def _chol_drop(L, k, p):
    """Remove entry p from L (lower, k x k): shift the rows below p up, then Givens rotations on columns
    (i, i+1) restore the triangle, O(k^2)."""
    for i in range(p, k - 1):
        for j in range(i + 2):
            L[i, j] = L[i + 1, j]
    for i in range(p, k - 1):
        a, e = L[i, i], L[i, i + 1]
        h = np.hypot(a, e)
        c, s = a / h, e / h
        L[i, i], L[i, i + 1] = h, 0.0
        for row in range(i + 1, k - 1):
            u, v = L[row, i], L[row, i + 1]
            L[row, i] = c * u + s * v
            L[row, i + 1] = c * v - s * u


@_jit
def _chol_solve(L, k, P, cw, z):
    """z[:k] = G[P, P]^-1 cw[P] through L L^T."""
    for i in range(k):
        s = cw[P[i]]
        for j in range(i):
            s -= L[i, j] * z[j]
        z[i] = s / L[i, i]
    for i in range(k - 1, -1, -1):
        z[i] /= L[i, i]
        zi = z[i]
        for j in range(i):
            z[j] -= L[i, j] * zi


@_jit
def _to_feasible(L, k, P, inP, cw, xw, z, new):
    """Lawson-Hanson's inner loop: step from xw (> 0 on P) towards the passive-set optimum z, dropping the
    weights that reach 0, until z > 0 on P; then xw[P] = z. new: P's last entry was just added; it is dropped
    again (returns -1) if its weight comes out <= 0, which only rounding can cause. Returns k."""
    while True:
        _chol_solve(L, k, P, cw, z)
        if new:
            new = False
            if not z[k - 1] > 0:
                inP[P[k - 1]] = False
                return -1
        alpha, imin = 2.0, -1
        for i in range(k):
            if z[i] <= 0:
                xi = xw[P[i]]
                a = xi / (xi - z[i])
                if a < alpha:
                    alpha, imin = a, i
        if imin < 0:
            for i in range(k):
                xw[P[i]] = z[i]
            return k
        for i in range(k):
            xw[P[i]] += alpha * (z[i] - xw[P[i]])
        xw[P[imin]] = 0.0
        for i in range(k - 1, -1, -1):
            if xw[P[i]] <= 0:
                xw[P[i]] = 0.0
                inP[P[i]] = False
                _chol_drop(L, k, i)
                for j in range(i, k - 1):
                    P[j] = P[j + 1]
                k -= 1


@_jit
def _lawson_hanson(G, cw, nW, L, k, P, inP, xw, z, blocked, tol_g, max_iter):
    """Lawson-Hanson on min 1/2 x^T G x - cw^T x, x >= 0 over positions 0..nW-1, from a feasible xw whose
    passive set P[:k] (factor L) it optimizes. Adds the largest cw - G xw > tol_g until none is left.
    Returns k, or -1 past max_iter additions."""
    blocked[:nW] = False
    g = np.empty(nW)
    for _ in range(max_iter):
        g[:] = cw[:nW]  # cw - G xw, xw being 0 outside P: rows of the symmetric G, O(k nW), vectorized
        for i in range(k):
            row, w = G[P[i]], xw[P[i]]
            for pt in range(nW):
                g[pt] -= row[pt] * w
        best, t = tol_g, -1
        for pt in range(nW):
            if g[pt] > best and not (inP[pt] or blocked[pt]):
                best, t = g[pt], pt
        if t < 0:
            return k
        blocked[t] = True  # skipped until P changes: numerically dependent on P, or rounding rejects it
        if _chol_add(L, k, P, G, t):
            P[k] = t
            inP[t] = True
            k2 = _to_feasible(L, k + 1, P, inP, cw, xw, z, True)
            if k2 >= 0:
                k = k2
                blocked[:nW] = False
    return -1


@_jit
def _transpose(indptr, indices, data, b, r):
    """CSC form (column pointers, rows, values) of the CSR matrix A (q, r), and c = A^T b."""
    q, nnz = len(b), indptr[len(b)]
    cp = np.zeros(r + 1, np.int64)
    for p in range(nnz):
        cp[indices[p] + 1] += 1
    for j in range(r):
        cp[j + 1] += cp[j]
    nxt = cp[:r].copy()
    ri, cv, c = np.empty(nnz, np.int32), np.empty(nnz), np.zeros(r)
    for l in range(q):
        bl = b[l]
        for p in range(indptr[l], indptr[l + 1]):
            j, v = indices[p], data[p]
            c[j] += v * bl
            n = nxt[j]
            ri[n] = l
            cv[n] = v
            nxt[j] = n + 1
    return cp, ri, cv, c


@_jit
def _extend(cp, ri, cv, c, cols, n_old, nW, AW, G, cw):
    """Bring positions n_old..nW-1 into AW, G = AW^T AW (each new row against the positions before it,
    then mirrored) and cw = A_W^T b."""
    for pj in range(n_old, nW):
        j = cols[pj]
        a, e = cp[j], cp[j + 1]
        for p in range(a, e):
            AW[ri[p], pj] += cv[p]
        Gj = G[pj]
        Gj[: pj + 1] = 0.0
        m = pj + 1
        p = a
        while p + 4 <= e:  # four rows of AW per pass over Gj
            v0, v1, v2, v3 = cv[p], cv[p + 1], cv[p + 2], cv[p + 3]
            A0, A1, A2, A3 = AW[ri[p]], AW[ri[p + 1]], AW[ri[p + 2]], AW[ri[p + 3]]
            for i in range(m):
                Gj[i] += (v0 * A0[i] + v1 * A1[i]) + (v2 * A2[i] + v3 * A3[i])
            p += 4
        for k in range(p, e):
            v0, A0 = cv[k], AW[ri[k]]
            for i in range(m):
                Gj[i] += v0 * A0[i]
        for i in range(pj):
            G[i, pj] = Gj[i]
        cw[pj] = c[j]


@_jit
def _widen(M, rows, cap):
    """M in the top-left corner of a zeroed (rows, cap) array."""
    out = np.zeros((rows, cap))
    n = min(rows, M.shape[0])
    out[:n, : M.shape[1]] = M[:n]
    return out


@_jit
def _select(g, pos, cols, nW, tol_g, m):
    """Append to the working set the (at most m) columns outside it with the most negative g < -tol_g."""
    cand = np.flatnonzero((pos < 0) & (g < -tol_g))
    if len(cand) > m:
        cand = cand[np.argsort(g[cand])[:m]]
    for j in cand:
        pos[j], cols[nW] = nW, j
        nW += 1
    return nW


@_jit
def _nnls_ws(indptr, indices, data, b, x0, tol):
    """Exact NNLS of the CSR matrix (q, r) and b (q,) from x0 (r,) >= 0: (x (r,), converged)."""
    q, r = len(b), len(x0)
    cp, ri, cv, c = _transpose(indptr, indices, data, b, r)
    x = np.zeros(r)
    cmax = np.abs(c).max() if r else 0.0
    if not cmax > 0:
        return x, True
    tol_g = tol * cmax
    pos, cols = np.full(r, -1, np.int64), np.empty(r, np.int64)
    nW = 0
    for j in range(r):  # W starts as supp(x0) (empty columns excepted) ...
        if x0[j] > 0 and cp[j + 1] > cp[j]:
            pos[j], cols[nW] = nW, j
            nW += 1
    n0 = nW
    g = -c  # the gradient at x = 0
    if n0 == 0:  # ... or, cold, as the most negative gradients there
        nW = _select(g, pos, cols, 0, tol_g, max(8, r // 8))
    cap = min(r, nW + max(16, nW // 2))
    AW, G, L = np.zeros((q, cap)), np.empty((cap, cap)), np.empty((cap, cap))
    cw, xw, z = np.zeros(r), np.zeros(r), np.empty(r)
    inP, blocked, P = np.zeros(r, np.bool_), np.zeros(r, np.bool_), np.empty(r, np.int64)
    y = np.empty(q)
    _extend(cp, ri, cv, c, cols, 0, nW, AW, G, cw)
    k = _gram_start(G, x0[cols[:n0]], L, P, inP, xw)  # the warm start, over the working set's positions
    k = _to_feasible(L, k, P, inP, cw, xw, z, False)
    while True:
        k = _lawson_hanson(G, cw, nW, L, k, P, inP, xw, z, blocked, tol_g, 3 * r + 50)
        if k < 0:
            return x, False
        for l in range(q):  # y = A x - b, g = A^T y outside W: the full problem's KKT conditions
            s, Al = -b[l], AW[l]
            for i in range(nW):
                s += Al[i] * xw[i]
            y[l] = s
        for j in range(r):
            if pos[j] < 0:
                s = 0.0
                for p in range(cp[j], cp[j + 1]):
                    s += cv[p] * y[ri[p]]
                g[j] = s
        n_old = nW
        nW = _select(g, pos, cols, nW, tol_g, max(8, nW // 2))
        if nW == n_old:
            break
        if nW > cap:
            cap = min(r, max(cap + cap // 2, nW + 16))
            AW, G, L = _widen(AW, q, cap), _widen(G, cap, cap), _widen(L, cap, cap)
        _extend(cp, ri, cv, c, cols, n_old, nW, AW, G, cw)
    for i in range(nW):
        x[cols[i]] = xw[i]
    return x, True


@_jit
def _gram_start(G, x0, L, P, inP, xw):
    """Passive set P[:k] = supp(x0) (as far as its columns are independent), L its Cholesky factor of
    G[P, P], xw = x0 there and 0 elsewhere. Returns k."""
    k = 0
    inP[:] = False
    xw[:] = 0.0
    for i in range(len(x0)):
        if x0[i] > 0 and _chol_add(L, k, P, G, i):
            P[k], inP[i], xw[i] = i, True, x0[i]
            k += 1
    return k


@_jit
def _gram_solve(G, c, L, k, P, inP, xw, z, blocked, tol):
    """Exact NNLS min 1/2 x^T G x - c^T x, x >= 0 for a full Gram matrix G (r, r), c (r,), continuing from
    the passive set P[:k] with factor L and weights xw > 0 on it (0 elsewhere): Lawson-Hanson as in
    _nnls_ws. Leaves the optimum in xw and its passive set in (L, P, inP); returns k, or -1 past its
    iteration limit."""
    r = len(c)
    cmax = np.abs(c).max() if r else 0.0
    if not cmax > 0:
        xw[:] = 0.0
        inP[:] = False
        return 0
    k = _to_feasible(L, k, P, inP, c, xw, z, False)
    return _lawson_hanson(G, c, r, L, k, P, inP, xw, z, blocked, tol * cmax, 3 * r + 50)


@_jit
def _scale_and_rhs(indptr, indices, data, ref_indptr, ref_indices, ref_data, b, r):
    """(s, c): s > 0 with A = s * ref for CSR arrays (q, r) of the same pattern (values proportional to
    1e-12), else -1; then also c = ref^T b (r,) if b has q entries (one pass over both matrices)."""
    fail = (-1.0, np.zeros(0))
    if len(indptr) != len(ref_indptr) or len(data) != len(ref_data) or len(data) == 0 or not ref_data[0] != 0:
        return fail
    s = data[0] / ref_data[0]
    if not s > 0:
        return fail
    with_rhs = len(b) == len(indptr) - 1
    c = np.zeros(r if with_rhs else 0)
    differ, excess = 0, 0.0
    for l in range(len(indptr) - 1):
        if indptr[l + 1] != ref_indptr[l + 1]:
            return fail
        bl = b[l] if with_rhs else 0.0
        for p in range(indptr[l], indptr[l + 1]):
            j, v = ref_indices[p], ref_data[p]
            differ += indices[p] != j
            excess = max(excess, abs(data[p] - s * v) - 1e-12 * s * abs(v))
            if with_rhs:
                c[j] += v * bl
    if differ or excess > 0:
        return fail
    return s, c
