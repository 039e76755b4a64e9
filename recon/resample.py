"""Stochastic blob resampling and blob variances (thesis §5.3.3-5.3.5, Algorithm 2 step 6).

New blob positions are drawn from a probability map over the slice: the reconstructed density itself
('density') or its local variance ('variance', which puts blobs where detail is). With coherence the
map is the equal mixture of this slice's and its neighbours' maps (§5.3.4). Each blob's sigma is then
set so that the distance to a neighbour is k * sigma: the nearest ('nn'), the nearest with a floor so
the blob projects to at least half a pixel ('nn-min'), or the furthest Delaunay neighbour ('delaunay'),
which guarantees every point of the slice lies within k sigmas of some blob.
"""

from __future__ import annotations

import numpy as np
import scipy.ndimage
from scipy.spatial import Delaunay, cKDTree

from .errors import OptionError

RESAMPLE_METHODS = ("density", "variance")
VARIANCE_METHODS = ("nn", "nn-min", "delaunay")


def probability_map(grid, method: str, window: int = 3) -> np.ndarray:
    """Non-negative map (Ny, Nx) summing to 1 (or all zero) from a density grid (Ny, Nx)."""
    g = np.clip(np.asarray(grid, float), 0.0, None)
    if method == "density":
        p = g
    elif method == "variance":
        mean = scipy.ndimage.uniform_filter(g, window, mode="constant")
        p = np.clip(scipy.ndimage.uniform_filter(g * g, window, mode="constant") - mean**2, 0.0, None)
    else:
        raise OptionError(f"unknown resampling method {method!r}; choose from {', '.join(RESAMPLE_METHODS)}")
    total = p.sum()
    return p / total if total > 0 else np.zeros_like(p)


def draw_positions(rng, pmap, xs, ys, n: int) -> np.ndarray:
    """n blob centres (n, 2) drawn from the cell probabilities `pmap` (Ny, Nx) on the grid ys x xs,
    uniformly within each cell. An all-zero map gives an empty (0, 2) array."""
    flat = pmap.ravel()
    if n <= 0 or flat.sum() <= 0:
        return np.zeros((0, 2))
    cells = rng.choice(flat.size, size=n, p=flat / flat.sum())
    j, i = np.unravel_index(cells, pmap.shape)
    dx, dy = xs[1] - xs[0], ys[1] - ys[0]
    return np.column_stack([xs[i] + (rng.random(n) - 0.5) * dx, ys[j] + (rng.random(n) - 0.5) * dy])


def blob_sigmas(centres, k: float, method: str, min_sigma: float = 0.0, max_sigma: float = np.inf):
    """Sigmas (r,) m so that the chosen neighbour lies k sigmas away, clipped to [min_sigma, max_sigma]."""
    c = np.asarray(centres, float)
    if method not in VARIANCE_METHODS:
        raise OptionError(f"unknown variance method {method!r}; choose from {', '.join(VARIANCE_METHODS)}")
    if len(c) < 2:
        return np.full(len(c), max_sigma if np.isfinite(max_sigma) else max(min_sigma, 1e-3))
    if method == "delaunay" and len(c) >= 3 and np.linalg.matrix_rank(c - c.mean(0)) == 2:
        tri = Delaunay(c, qhull_options="QJ")
        edges = np.concatenate([tri.simplices[:, [0, 1]], tri.simplices[:, [1, 2]], tri.simplices[:, [0, 2]]])
        length = np.linalg.norm(c[edges[:, 0]] - c[edges[:, 1]], axis=1)
        dist = np.zeros(len(c))
        np.maximum.at(dist, edges[:, 0], length)
        np.maximum.at(dist, edges[:, 1], length)
    else:  # 'nn', 'nn-min', and Delaunay's degenerate (collinear) case
        d, _ = cKDTree(c).query(c, 2)
        dist = d[:, 1]
    floor = min_sigma if method != "nn" else 0.0
    sig = np.clip(dist / k, max(floor, 1e-9), max_sigma)
    return sig
