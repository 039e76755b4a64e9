"""The optical-flow kernel of recon.spacetime's velocity estimate: Horn-Schunck's Jacobi iterations.

One iteration replaces each component of the displacement du (3, Z, Y, X) by its 3 x 3 x 3 box
mean (edges repeated, as scipy.ndimage.uniform_filter(size=3, mode='nearest')) less the brightness-
constancy correction: du = avg - grad * (grad . avg + I_t) / denom. Compiled with numba (cache=True) in
one thread; the box mean is separable (3-point means along z, y and x), taken plane by plane.

The iterations are fused SWEEP at a time into one wavefront over z: iterate k's plane z is made as soon
as iterate k-1's planes z-1..z+1 exist, and the iterates between the sweep's first and last live in rings
of three planes (about 1 MB at 64 x 64). So a sweep reads the grid (du, grads, I_t, denom: 17 MB in float32
at 96 x 64 x 64) once for SWEEP iterations instead of once each: two workers then no longer contend for the
L3 cache and memory bus they share (issue 22: 40 iterations took 145 ms each in a pair, 120 ms alone; fused,
107-114 ms either way). The arithmetic is the plain Jacobi sweep's, in the same order: the same bits.
"""

from __future__ import annotations

import numba
import numpy as np

SWEEP = 8  # iterations fused per sweep (16 overflows the 1 MB L2 cache with its rings and is slower)


@numba.njit(cache=True, nogil=True, inline="always")
def _box_mean(below, mid, above, zm, ym, out):
    """out (Y, X) = the 3 x 3 x 3 box mean at plane `mid` (below, above: its neighbour planes, the plane itself
    at an edge), in uniform_filter's order: 3-point means along z, then y, then x (zm, ym: (Y, X) scratch)."""
    Y, X = mid.shape
    for y in range(Y):
        for x in range(X):
            zm[y, x] = (below[y, x] + mid[y, x] + above[y, x]) / 3.0
    for y in range(Y):
        a, b = max(y - 1, 0), min(y + 1, Y - 1)
        for x in range(X):
            ym[y, x] = (zm[a, x] + zm[y, x] + zm[b, x]) / 3.0
    for y in range(Y):
        for x in range(X):
            a, b = max(x - 1, 0), min(x + 1, X - 1)
            out[y, x] = (ym[y, a] + ym[y, x] + ym[y, b]) / 3.0


@numba.njit(cache=True, nogil=True, inline="always")
def _update(avg, grads, It, denom, z, out):
    """out (3, Y, X) = plane z of the next iterate from the box means avg (3, Y, X)."""
    Y, X = avg.shape[1:]
    for y in range(Y):
        for x in range(X):
            g0, g1, g2 = grads[0, z, y, x], grads[1, z, y, x], grads[2, z, y, x]
            a0, a1, a2 = avg[0, y, x], avg[1, y, x], avg[2, y, x]
            k = (g0 * a0 + g1 * a1 + g2 * a2 + It[z, y, x]) / denom[z, y, x]
            out[0, y, x] = a0 - g0 * k
            out[1, y, x] = a1 - g1 * k
            out[2, y, x] = a2 - g2 * k


@numba.njit(cache=True, nogil=True)
def _sweep(src, dst, grads, It, denom, n, ring, zm, ym, avg):
    """n iterations from src (3, Z, Y, X) into dst in one wavefront over z. Iterate k (1..n) makes its plane z
    at step z + k - 1, after iterate k-1 made plane z + 1; iterates 1..n-1 keep planes in ring[k-1, z % 3]."""
    C, Z = src.shape[:2]
    for s in range(Z + n - 1):
        for k in range(1, n + 1):
            z = s - k + 1
            if z < 0 or z >= Z:
                continue
            lo, hi = max(z - 1, 0), min(z + 1, Z - 1)
            for c in range(C):
                if k == 1:
                    _box_mean(src[c, lo], src[c, z], src[c, hi], zm, ym, avg[c])
                else:
                    r = ring[k - 2]
                    _box_mean(r[lo % 3, c], r[z % 3, c], r[hi % 3, c], zm, ym, avg[c])
            _update(avg, grads, It, denom, z, dst[:, z] if k == n else ring[k - 1, z % 3])


@numba.njit(cache=True, nogil=True)
def jacobi_iterations(du, grads, It, denom, iterations):
    """`iterations` Horn-Schunck updates of du (3, Z, Y, X) in place; grads (3, Z, Y, X), It and denom
    (Z, Y, X) (the temporal difference and alpha^2 + |grad|^2), all of du's dtype (float32 from
    recon.spacetime: half the memory traffic of float64), SWEEP iterations per pass over the grid."""
    C, Z, Y, X = du.shape
    src, dst = du, np.empty_like(du)
    ring = np.empty((SWEEP - 1, 3, C, Y, X), du.dtype)
    zm, ym, avg = np.empty((Y, X), du.dtype), np.empty((Y, X), du.dtype), np.empty((C, Y, X), du.dtype)
    done, sweeps = 0, 0
    while done < iterations:
        n = min(SWEEP, iterations - done)
        _sweep(src, dst, grads, It, denom, n, ring, zm, ym, avg)
        src, dst = dst, src
        done, sweeps = done + n, sweeps + 1
    if sweeps % 2 == 1:  # the last iterate is in the second buffer
        du[:] = src
    return du
