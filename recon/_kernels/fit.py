"""The image term of recon.spacetime's fit, read from its ray matrix once per evaluation.

P (m, n) is the hull's ray matrix as CSR arrays (indptr, indices: int32; data: float32, the ray operator's
own precision). For each row i the kernel takes the ray's optical depth s_i = P_i . x, its rendered intensity
F_i = A_i (1 - exp(-s_i)) and residual r_i = g_i F_i - b_i, and scatters the residual's gradient
w_i P_i^T (w_i = scale g_i r_i A_i exp(-s_i)) while the row is still in cache. So P is read once per value
and gradient, not twice (P x, then P^T w from a second, transposed copy): 8 bytes a non-zero instead of 24,
and no transposed copy to build (issue 22: two workers share one L3 cache and one memory bus). The sums run
in float64 in the order scipy's CSR products take them.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, inline="always")
def _row_depth(indices, data, x, lo, hi):
    """Row lo:hi of P times x, in float64 (int64 bounds and unsigned indices: no negative-index wrap, which
    made the gather 1.5x slower than scipy's)."""
    s = 0.0
    for k in range(lo, hi):
        s += np.float64(data[k]) * x[np.uint64(indices[k])]
    return s


@numba.njit(cache=True, nogil=True)
def ray_depths(indptr, indices, data, x):
    """(m,) float64 P @ x for x (n,) float64."""
    m = len(indptr) - 1
    out = np.empty(m)
    for i in range(m):
        out[i] = _row_depth(indices, data, x, np.int64(indptr[i]), np.int64(indptr[i + 1]))
    return out


@numba.njit(cache=True, nogil=True)
def image_term(indptr, indices, data, x, A, g, b, scale):
    """(sum_i r_i^2, grad (n,) float64 = scale * sum_i g_i r_i A_i exp(-s_i) P_i) for x (n,) and A, g, b (m,)
    float64 (I_inf less the background in DN, the rays' gains, their recorded DN less the background)."""
    m = len(indptr) - 1
    grad = np.zeros(len(x))
    total = 0.0
    for i in range(m):
        lo, hi = np.int64(indptr[i]), np.int64(indptr[i + 1])
        e = math.exp(-_row_depth(indices, data, x, lo, hi))
        r = g[i] * (A[i] * (1.0 - e)) - b[i]
        total += r * r
        w = scale * g[i] * r * (A[i] * e)
        for k in range(lo, hi):
            grad[np.uint64(indices[k])] += w * np.float64(data[k])
    return total, grad
