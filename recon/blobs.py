"""Normalized isotropic Gaussian blobs and their analytic line integrals (thesis §5.3.1-5.3.3).

A 2D blob G(p) = exp(-|p - mu|^2 / 2 sigma^2) / (2 pi sigma^2) integrates to 1 over the plane; its
integral along a line at perpendicular distance d from mu is (Eq. 5.8)
    Gamma(d) = exp(-d^2 / 2 sigma^2) / sqrt(2 pi sigma^2).
A 3D blob exp(-|p - mu|^2 / 2 sigma^2) / (2 pi sigma^2)^(3/2) integrates along a line to
    exp(-d^2 / 2 sigma^2) / (2 pi sigma^2).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

from .errors import OptionError

# Blobs are truncated where their line integral falls below exp(-TRUNCATE^2 / 2) of the peak.
TRUNCATE = 4.0


def line_integral_2d(d, sigma):
    """Eq. 5.8: integral of a normalized 2D Gaussian (std sigma, m) along a line at distance d (m)."""
    d, sigma = np.asarray(d, dtype=np.float64), np.asarray(sigma, dtype=np.float64)
    return np.exp(-0.5 * (d / sigma) ** 2) / np.sqrt(2.0 * np.pi * sigma**2)


def line_integral_3d(d, sigma):
    """Integral of a normalized 3D Gaussian (std sigma, m) along a line at distance d (m)."""
    d, sigma = np.asarray(d, dtype=np.float64), np.asarray(sigma, dtype=np.float64)
    return np.exp(-0.5 * (d / sigma) ** 2) / (2.0 * np.pi * sigma**2)


def triangular_tiling(lo, hi, spacing):
    """Blob centres (N, 2) on a triangular lattice with nearest-neighbour distance `spacing` (m),
    covering the rectangle lo = (x0, y0) .. hi = (x1, y1), centred in it (thesis Fig. 5.8)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    if not spacing > 0:
        raise OptionError(f"blob spacing must be > 0, got {spacing}")
    row_step = spacing * np.sqrt(3.0) / 2.0
    ny = max(int(np.floor((hi[1] - lo[1]) / row_step)) + 1, 1)
    shift = 0.5 * spacing if ny > 1 else 0.0  # odd rows sit half a spacing to the right
    nx = max(int(np.floor((hi[0] - lo[0] - shift) / spacing)) + 1, 1)
    x0 = lo[0] + 0.5 * ((hi[0] - lo[0]) - (nx - 1) * spacing - shift)
    y0 = lo[1] + 0.5 * ((hi[1] - lo[1]) - (ny - 1) * row_step)
    j, i = np.mgrid[0:ny, 0:nx]
    x = x0 + i * spacing + shift * (j % 2)
    y = y0 + j * row_step
    return np.stack([x.ravel(), y.ravel()], axis=1)


def line_matrix(origins, directions, centres, sigmas, scale=None):
    """Sparse (q, r) matrix A[l, i] = scale[l] * Gamma(d(l, i), sigma_i) (Eqs. 5.8-5.9).

    origins, directions: (q, 2) a point on each line and its direction (normalized here), m.
    centres: (r, 2) m; sigmas: (r,) m; scale: (q,) optional per-line factor (e.g. the 3D path-length
    factor of tilted rays). Entries beyond TRUNCATE sigmas are dropped.
    """
    o = np.asarray(origins, float)
    u = np.asarray(directions, float)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    c = np.asarray(centres, float)
    s = np.broadcast_to(np.asarray(sigmas, float), (len(c),))
    # Perpendicular distance |u x (c - o)| for every pair, chunked over lines to bound memory.
    rows, cols, vals = [], [], []
    chunk = max(1, 2_000_000 // max(len(c), 1))
    for a in range(0, len(o), chunk):
        oo, uu = o[a : a + chunk], u[a : a + chunk]
        d = np.abs(uu[:, :1] * (c[None, :, 1] - oo[:, 1:2]) - uu[:, 1:2] * (c[None, :, 0] - oo[:, :1]))
        li, bi = np.nonzero(d < TRUNCATE * s[None, :])
        rows.append(li + a)
        cols.append(bi)
        vals.append(line_integral_2d(d[li, bi], s[bi]))
    rows, cols, vals = (np.concatenate(v) for v in (rows, cols, vals))
    if scale is not None:
        vals = vals * np.asarray(scale, float)[rows]
    return scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(len(o), len(c)))


def evaluate_2d(centres, sigmas, weights, xs, ys):
    """Density sum_i w_i G_i on the grid ys x xs: (len(ys), len(xs)) float64.

    Uses the Gaussian's separability: G_i(x, y) = g_i(x) g_i(y), so the grid is gy^T diag(w) gx.
    """
    c = np.asarray(centres, float)
    s = np.broadcast_to(np.asarray(sigmas, float), (len(c),))
    w = np.asarray(weights, float)
    gx = np.exp(-0.5 * ((xs[None, :] - c[:, :1]) / s[:, None]) ** 2) / (np.sqrt(2 * np.pi) * s[:, None])
    gy = np.exp(-0.5 * ((ys[None, :] - c[:, 1:2]) / s[:, None]) ** 2) / (np.sqrt(2 * np.pi) * s[:, None])
    return (gy * w[:, None]).T @ gx
