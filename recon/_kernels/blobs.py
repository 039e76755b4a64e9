"""Blob-to-voxel kernels of recon.refine: each slice's 2D Gaussian blobs evaluated on its voxel plane.

What they compute: `_plane_entries` the COO entries of one slice plane of the matrix E (blob_voxel_matrix);
`_blob_factors` each blob's truncated box and separable 1D factors (x and y), which BlobVoxelOperator keeps
instead of the matrix; `_blob_planes` the planes E @ w before the interpolation between slices, and
`_blob_gather` its transpose, blob by blob (each slice's plane summed by one thread, so independent of the
thread count).

Arrays: centres (r, 2) float64 m, sigmas (r,) float64 m, xs (X,), ys (Y,) float64 the voxel centres' x and y
m, truncate the blobs' cut-off in sigmas (recon.blobs.TRUNCATE); offsets (S + 1,) int64 the slices' first
blob; box (r, 4) int64 lo_x, hi_x, lo_y, hi_y; gx, gy float64 the concatenated factors, px, py (r + 1,) int64
their start offsets; w (r,), planes (S, Y, X) and out (r,) in the operator's dtype (float32 or float64).

All are numba-compiled with cache=True (compiled once into recon/_kernels/__pycache__, or NUMBA_CACHE_DIR,
and loaded from there by every later process; pipeline.precompile fills it at set-up); `_blob_planes` and
`_blob_gather` run in parallel over slices (prange), `_blob_gather` with fastmath={"reassoc"}.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _plane_entries(centres, sigmas, xs, ys, truncate):
    """COO entries of one slice plane: flat pixel j * len(xs) + i (int64), blob (int64), value (float32)
    of each blob's normalized 2D Gaussian at the voxel centres within `truncate` sigmas in x and y."""
    nx, ny = len(xs), len(ys)
    dx, dy = xs[1] - xs[0] if nx > 1 else 1.0, ys[1] - ys[0] if ny > 1 else 1.0
    lo_x, lo_y, hi_x, hi_y = (
        np.empty(len(sigmas), np.int64),
        np.empty(len(sigmas), np.int64),
        np.empty(len(sigmas), np.int64),
        np.empty(len(sigmas), np.int64),
    )
    total = 0
    for b in range(len(sigmas)):
        r = truncate * sigmas[b]
        lo_x[b] = max(int(np.ceil((centres[b, 0] - r - xs[0]) / dx)), 0)
        hi_x[b] = min(int(np.floor((centres[b, 0] + r - xs[0]) / dx)), nx - 1)
        lo_y[b] = max(int(np.ceil((centres[b, 1] - r - ys[0]) / dy)), 0)
        hi_y[b] = min(int(np.floor((centres[b, 1] + r - ys[0]) / dy)), ny - 1)
        total += max(hi_x[b] - lo_x[b] + 1, 0) * max(hi_y[b] - lo_y[b] + 1, 0)
    pix, blob, val = np.empty(total, np.int64), np.empty(total, np.int64), np.empty(total, np.float32)
    k = 0
    for b in range(len(sigmas)):
        norm = 1.0 / (2.0 * np.pi * sigmas[b] ** 2)
        for j in range(lo_y[b], hi_y[b] + 1):
            gy = np.exp(-0.5 * ((ys[j] - centres[b, 1]) / sigmas[b]) ** 2)
            for i in range(lo_x[b], hi_x[b] + 1):
                pix[k] = j * nx + i
                blob[k] = b
                val[k] = norm * gy * np.exp(-0.5 * ((xs[i] - centres[b, 0]) / sigmas[b]) ** 2)
                k += 1
    return pix, blob, val


@numba.njit(cache=True)
def _blob_factors(centres, sigmas, xs, ys, truncate):
    """Per blob: box (r, 4) = lo_x, hi_x, lo_y, hi_y voxel indices within `truncate` sigmas (as
    _plane_entries), its factors gx = norm * exp(-(x - cx)^2 / 2 sigma^2) over lo_x..hi_x and gy over
    lo_y..hi_y (float64, concatenated), and their start offsets px, py (r + 1,)."""
    nx, ny, r = len(xs), len(ys), len(sigmas)
    dx, dy = xs[1] - xs[0] if nx > 1 else 1.0, ys[1] - ys[0] if ny > 1 else 1.0
    box = np.empty((r, 4), np.int64)
    px, py = np.zeros(r + 1, np.int64), np.zeros(r + 1, np.int64)
    for b in range(r):
        rr = truncate * sigmas[b]
        box[b, 0] = max(int(np.ceil((centres[b, 0] - rr - xs[0]) / dx)), 0)
        box[b, 1] = min(int(np.floor((centres[b, 0] + rr - xs[0]) / dx)), nx - 1)
        box[b, 2] = max(int(np.ceil((centres[b, 1] - rr - ys[0]) / dy)), 0)
        box[b, 3] = min(int(np.floor((centres[b, 1] + rr - ys[0]) / dy)), ny - 1)
        empty = box[b, 1] < box[b, 0] or box[b, 3] < box[b, 2]
        px[b + 1] = px[b] + (0 if empty else box[b, 1] - box[b, 0] + 1)
        py[b + 1] = py[b] + (0 if empty else box[b, 3] - box[b, 2] + 1)
    gx, gy = np.empty(px[r]), np.empty(py[r])
    for b in range(r):
        norm = 1.0 / (2.0 * np.pi * sigmas[b] ** 2)
        for k in range(px[b + 1] - px[b]):
            gx[px[b] + k] = norm * np.exp(-0.5 * ((xs[box[b, 0] + k] - centres[b, 0]) / sigmas[b]) ** 2)
        for k in range(py[b + 1] - py[b]):
            gy[py[b] + k] = np.exp(-0.5 * ((ys[box[b, 2] + k] - centres[b, 1]) / sigmas[b]) ** 2)
    return box, gx, gy, px, py


@numba.njit(cache=True, parallel=True)
def _blob_planes(offsets, box, gx, gy, px, py, w, planes):
    """planes[s] += w[b] * gy (outer) gx for the blobs b of slice s (offsets[s] .. offsets[s + 1])."""
    for s in numba.prange(len(offsets) - 1):
        P = planes[s]
        for b in range(offsets[s], offsets[s + 1]):
            if w[b] == 0 or px[b + 1] == px[b]:
                continue
            x0, y0 = box[b, 0], box[b, 2]
            for j in range(py[b + 1] - py[b]):
                a = w[b] * gy[py[b] + j]
                row = P[y0 + j]
                for k in range(px[b + 1] - px[b]):
                    row[x0 + k] += a * gx[px[b] + k]


@numba.njit(cache=True, parallel=True, fastmath={"reassoc"})
def _blob_gather(offsets, box, gx, gy, px, py, planes, out):
    """out[b] = sum over blob b's box of gy (outer) gx times its slice's plane (the transpose)."""
    for s in numba.prange(len(offsets) - 1):
        P = planes[s]
        for b in range(offsets[s], offsets[s + 1]):
            x0, y0 = box[b, 0], box[b, 2]
            acc = 0.0
            for j in range(py[b + 1] - py[b]):
                row = P[y0 + j]
                t = 0.0
                for k in range(px[b + 1] - px[b]):
                    t += gx[px[b] + k] * row[x0 + k]
                acc += gy[py[b] + j] * t
            out[b] = acc
