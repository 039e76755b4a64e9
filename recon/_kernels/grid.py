"""Trilinear sampling of a voxel grid for recon.spacetime's velocity estimate and transport.

resample: the grid onto another grid's shape, corners on corners (scipy.ndimage.zoom(order=1)'s sample
positions); warp: the grid at each voxel's position less a displacement (scipy.ndimage.map_coordinates(
order=1) at np.indices - disp, edges repeated or zero outside). The same weights as scipy's, in one pass
and without the (3, Z, Y, X) coordinate array; issue 22: scipy's generic spline code took 31 ms to
resample one component to 96 x 64 x 64 and a fifth of a window's time went to these two.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, inline="always")
def _tap(c, n):
    """(lower index, weight of the upper) of coordinate c on an axis of n >= 1 samples, c in [0, n - 1]."""
    if n == 1:
        return 0, 0.0
    lo = min(int(math.floor(c)), n - 2)
    return lo, c - lo


@numba.njit(cache=True, nogil=True, inline="always")
def _sample(a, cz, cy, cx):
    """a (Z, Y, X) at the point (cz, cy, cx), each within [0, n - 1] of its axis."""
    Z, Y, X = a.shape
    z, wz = _tap(cz, Z)
    y, wy = _tap(cy, Y)
    x, wx = _tap(cx, X)
    z1, y1, x1 = min(z + 1, Z - 1), min(y + 1, Y - 1), min(x + 1, X - 1)
    c00 = a[z, y, x] * (1 - wx) + a[z, y, x1] * wx  # along x on the cell's four edges, then y, then z
    c01 = a[z, y1, x] * (1 - wx) + a[z, y1, x1] * wx
    c10 = a[z1, y, x] * (1 - wx) + a[z1, y, x1] * wx
    c11 = a[z1, y1, x] * (1 - wx) + a[z1, y1, x1] * wx
    return (c00 * (1 - wy) + c01 * wy) * (1 - wz) + (c10 * (1 - wy) + c11 * wy) * wz


@numba.njit(cache=True, nogil=True)
def resample(a, shape):
    """(Z', Y', X') float64: a (Z, Y, X) at sample i of n' at i (n - 1) / (n' - 1) along each axis."""
    Z, Y, X = shape
    out = np.empty((Z, Y, X))
    sz = (a.shape[0] - 1) / (Z - 1) if Z > 1 else 0.0
    sy = (a.shape[1] - 1) / (Y - 1) if Y > 1 else 0.0
    sx = (a.shape[2] - 1) / (X - 1) if X > 1 else 0.0
    for k in range(Z):
        for j in range(Y):
            for i in range(X):
                out[k, j, i] = _sample(a, k * sz, j * sy, i * sx)
    return out


@numba.njit(cache=True, nogil=True)
def warp(a, disp, clamp):
    """(Z, Y, X) float64: a (Z, Y, X) at p - disp[:, p] for each voxel p (disp (3, Z, Y, X), z y x, voxels).
    A point outside the grid takes the nearest edge's value (clamp) or 0 (not clamp); a non-finite
    displacement gives NaN (and never an index off the grid)."""
    Z, Y, X = a.shape
    out = np.empty((Z, Y, X))
    for k in range(Z):
        for j in range(Y):
            for i in range(X):
                cz, cy, cx = k - disp[0, k, j, i], j - disp[1, k, j, i], i - disp[2, k, j, i]
                if not (math.isfinite(cz) and math.isfinite(cy) and math.isfinite(cx)):
                    out[k, j, i] = np.nan
                    continue
                inside = 0 <= cz <= Z - 1 and 0 <= cy <= Y - 1 and 0 <= cx <= X - 1
                if inside or clamp:
                    cz, cy, cx = min(max(cz, 0.0), Z - 1.0), min(max(cy, 0.0), Y - 1.0), min(max(cx, 0.0), X - 1.0)
                    out[k, j, i] = _sample(a, cz, cy, cx)
                else:
                    out[k, j, i] = 0.0
    return out
