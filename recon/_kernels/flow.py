"""The optical-flow kernel of recon.spacetime's velocity estimate: Horn-Schunck's Jacobi iterations.

One iteration replaces each component of the displacement du (3, Z, Y, X) float64 by its 3 x 3 x 3 box
mean (edges repeated, as scipy.ndimage.uniform_filter(size=3, mode='nearest')) less the brightness-
constancy correction: du = avg - grad * (grad . avg + I_t) / denom. Compiled with numba (cache=True) in
one thread; the box mean is separable (three passes of 3-point means).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _mean3(src, dst, axis):
    """dst = the 3-point mean of src (Z, Y, X) along `axis` (0, 1 or 2), edges repeated."""
    Z, Y, X = src.shape
    n = (Z, Y, X)[axis]
    for z in range(Z):
        for y in range(Y):
            for x in range(X):
                i = (z, y, x)[axis]
                lo, hi = max(i - 1, 0), min(i + 1, n - 1)
                if axis == 0:
                    dst[z, y, x] = (src[lo, y, x] + src[z, y, x] + src[hi, y, x]) / 3.0
                elif axis == 1:
                    dst[z, y, x] = (src[z, lo, x] + src[z, y, x] + src[z, hi, x]) / 3.0
                else:
                    dst[z, y, x] = (src[z, y, lo] + src[z, y, x] + src[z, y, hi]) / 3.0


@numba.njit(cache=True, nogil=True)
def jacobi_iterations(du, grads, It, denom, iterations):
    """`iterations` Horn-Schunck updates of du (3, Z, Y, X) in place; grads (3, Z, Y, X), It and denom
    (Z, Y, X) float64 (the temporal difference and alpha^2 + |grad|^2)."""
    C, Z, Y, X = du.shape
    avg = np.empty_like(du)
    tmp = np.empty((Z, Y, X))
    for _ in range(iterations):
        for c in range(C):
            _mean3(du[c], avg[c], 0)
            _mean3(avg[c], tmp, 1)
            _mean3(tmp, avg[c], 2)
        for z in range(Z):
            for y in range(Y):
                for x in range(X):
                    g0, g1, g2 = grads[0, z, y, x], grads[1, z, y, x], grads[2, z, y, x]
                    a0, a1, a2 = avg[0, z, y, x], avg[1, z, y, x], avg[2, z, y, x]
                    k = (g0 * a0 + g1 * a1 + g2 * a2 + It[z, y, x]) / denom[z, y, x]
                    du[0, z, y, x] = a0 - g0 * k
                    du[1, z, y, x] = a1 - g1 * k
                    du[2, z, y, x] = a2 - g2 * k
    return du
