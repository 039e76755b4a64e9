"""The optical-flow kernel of recon.spacetime's velocity estimate: Horn-Schunck's Jacobi iterations.

One iteration replaces each component of the displacement du (3, Z, Y, X) by its 3 x 3 x 3 box
mean (edges repeated, as scipy.ndimage.uniform_filter(size=3, mode='nearest')) less the brightness-
constancy correction: du = avg - grad * (grad . avg + I_t) / denom. Compiled with numba (cache=True) in
one thread; the box mean is separable (3-point means along z, y and x), taken plane by plane.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _box_mean_plane(src, z, zm, ym, out):
    """out (Y, X) = plane z of src (Z, Y, X)'s 3 x 3 x 3 box mean, edges repeated, in uniform_filter's order:
    3-point means along z, then y, then x (zm, ym: (Y, X) scratch)."""
    Z, Y, X = src.shape
    lo, hi = max(z - 1, 0), min(z + 1, Z - 1)
    for y in range(Y):
        for x in range(X):
            zm[y, x] = (src[lo, y, x] + src[z, y, x] + src[hi, y, x]) / 3.0
    for y in range(Y):
        a, b = max(y - 1, 0), min(y + 1, Y - 1)
        for x in range(X):
            ym[y, x] = (zm[a, x] + zm[y, x] + zm[b, x]) / 3.0
    for y in range(Y):
        for x in range(X):
            a, b = max(x - 1, 0), min(x + 1, X - 1)
            out[y, x] = (ym[y, a] + ym[y, x] + ym[y, b]) / 3.0


@numba.njit(cache=True, nogil=True)
def jacobi_iterations(du, grads, It, denom, iterations):
    """`iterations` Horn-Schunck updates of du (3, Z, Y, X) in place; grads (3, Z, Y, X), It and denom
    (Z, Y, X) (the temporal difference and alpha^2 + |grad|^2), all of du's dtype (float32 from
    recon.spacetime: half the memory traffic of float64). Each iteration is one sweep over the
    planes z from the previous iterate into a second buffer: the box means of a plane come from three planes
    of the previous iterate, so the grid is read and written once an iteration (not once per pass)."""
    C, Z, Y, X = du.shape
    src, dst = du, np.empty_like(du)
    zm, ym, avg = np.empty((Y, X), du.dtype), np.empty((Y, X), du.dtype), np.empty((C, Y, X), du.dtype)
    for _ in range(iterations):
        for z in range(Z):
            for c in range(C):
                _box_mean_plane(src[c], z, zm, ym, avg[c])
            for y in range(Y):
                for x in range(X):
                    g0, g1, g2 = grads[0, z, y, x], grads[1, z, y, x], grads[2, z, y, x]
                    a0, a1, a2 = avg[0, y, x], avg[1, y, x], avg[2, y, x]
                    k = (g0 * a0 + g1 * a1 + g2 * a2 + It[z, y, x]) / denom[z, y, x]
                    dst[0, z, y, x] = a0 - g0 * k
                    dst[1, z, y, x] = a1 - g1 * k
                    dst[2, z, y, x] = a2 - g2 * k
        src, dst = dst, src
    if iterations % 2 == 1:  # the last iterate is in the second buffer
        du[:] = src
    return du
