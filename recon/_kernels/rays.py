"""Exact-ray kernels of recon.render: each camera ray's midpoint-rule trilinear samples of a voxel grid.

What they compute, for m rays with chords [t0, t1] through the box cut into n equal segments each (the
samples at the segments' midpoints, trilinear weights, 0 beyond the outer voxel centres, times the segment
length): `_ray_matrix_csr` the operator P's CSR rows (ray_matrix and RayOperator.matrix), `_project` P @ rho,
`_backproject` P^T r (summed in fixed blocks of rays, so independent of the thread count), `_support` which
rays have any sample inside (the non-empty rows). `_start` (inlined) is a ray's first sample and step.

Arrays: origin (3,) m, the camera centre; dirs (m, 3) float64 unit world directions; t0, t1 (m,) float64 m;
n (m,) int64 segments per ray; lo (3,) float64 the box's (x, y, z) corner, voxel (3,) float64 its voxel size
(x, y, z) m; Z, Y, X the grid's shape; rho (Z * Y * X,) and out (m,) float32 or float64 (one dtype);
r (m,) and blocks (B, Z * Y * X) likewise; CSR output indptr (m + 1,) int64, indices int32, data float32.
recon.render (_ray_chords, RayOperator) builds them.

All are numba-compiled with cache=True (compiled once into recon/_kernels/__pycache__, or NUMBA_CACHE_DIR,
and loaded from there by every later process; pipeline.precompile fills it at set-up); `_project`,
`_backproject` and `_support` run in parallel over rays (prange), the first two with fastmath={"contract"}.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _ray_matrix_csr(origin, dirs, t0, t1, n, lo, voxel, Z, Y, X):
    """CSR arrays of ray_matrix: ray l's n[l] midpoint samples on [t0[l], t1[l]], trilinear weights times
    the segment length, duplicates summed per row (a dense scratch row and its touched columns)."""
    m = len(n)
    scratch = np.zeros(Z * Y * X)
    touched = np.empty(int(8 * n.max()) if m else 1, np.int64)
    indptr = np.zeros(m + 1, np.int64)
    cap = max(int(8 * n.sum() // 4), 16)
    indices = np.empty(cap, np.int32)
    data = np.empty(cap, np.float32)
    nnz = 0
    for l in range(m):
        k = 0
        if n[l] > 0:
            seg = (t1[l] - t0[l]) / n[l]
            for j in range(n[l]):
                t = t0[l] + ((j + 0.5) / n[l]) * (t1[l] - t0[l])  # as _ray_samples, to the last bit at the edges
                c = np.empty(3)  # fractional voxel index (z, y, x), centres at integers
                for a in range(3):
                    c[2 - a] = (origin[a] + t * dirs[l, a] - lo[a]) / voxel[a] - 0.5
                if c[0] < 0 or c[1] < 0 or c[2] < 0 or c[0] > Z - 1 or c[1] > Y - 1 or c[2] > X - 1:
                    continue
                iz, iy, ix = min(int(c[0]), max(Z - 2, 0)), min(int(c[1]), max(Y - 2, 0)), min(int(c[2]), max(X - 2, 0))
                fz, fy, fx = c[0] - iz, c[1] - iy, c[2] - ix
                for dz in range(2):
                    wz = fz if dz else 1.0 - fz
                    for dy in range(2):
                        wy = fy if dy else 1.0 - fy
                        for dx in range(2):
                            w = wz * wy * (fx if dx else 1.0 - fx)
                            if w > 0:
                                col = ((iz + dz) * Y + iy + dy) * X + ix + dx
                                if scratch[col] == 0.0:
                                    touched[k] = col
                                    k += 1
                                scratch[col] += w * seg
        cols = np.sort(touched[:k])
        if nnz + k > cap:
            cap = max(2 * cap, nnz + k)
            indices = np.concatenate((indices, np.empty(cap - len(indices), np.int32)))
            data = np.concatenate((data, np.empty(cap - len(data), np.float32)))
        for i in range(k):
            indices[nnz + i] = cols[i]
            data[nnz + i] = scratch[cols[i]]
            scratch[cols[i]] = 0.0
        nnz += k
        indptr[l + 1] = nnz
    return indptr, indices[:nnz].copy(), data[:nnz].copy()


@numba.njit(cache=True, inline="always")
def _start(origin, dirs, t0, t1, n, lo, voxel, l):
    """Ray l's first midpoint sample as a fractional voxel index (z, y, x) (voxel centres at integers) and
    the step between samples, in voxels; its segment length (m)."""
    seg = (t1[l] - t0[l]) / n[l]
    t = t0[l] + 0.5 * seg
    cz = (origin[2] + t * dirs[l, 2] - lo[2]) / voxel[2] - 0.5
    cy = (origin[1] + t * dirs[l, 1] - lo[1]) / voxel[1] - 0.5
    cx = (origin[0] + t * dirs[l, 0] - lo[0]) / voxel[0] - 0.5
    return cz, cy, cx, seg * dirs[l, 2] / voxel[2], seg * dirs[l, 1] / voxel[1], seg * dirs[l, 0] / voxel[0], seg


@numba.njit(cache=True, parallel=True, fastmath={"contract"})
def _project(origin, dirs, t0, t1, n, lo, voxel, Z, Y, X, rho, out):
    """out[l] = sum over ray l's samples of trilinear rho (0 beyond the outer voxel centres) times the
    segment length; sums in float64."""
    ez, ey, ex = min(Z - 1, 1) * Y * X, min(Y - 1, 1) * X, min(X - 1, 1)  # a one-voxel axis has one plane
    mz, my, mx = max(Z - 2, 0), max(Y - 2, 0), max(X - 2, 0)
    for l in numba.prange(len(n)):
        cz, cy, cx, dz, dy, dx, seg = _start(origin, dirs, t0, t1, n, lo, voxel, l)
        acc = 0.0
        for j in range(n[l]):
            z, y, x = cz + j * dz, cy + j * dy, cx + j * dx
            if z < 0 or y < 0 or x < 0 or z > Z - 1 or y > Y - 1 or x > X - 1:
                continue
            iz, iy, ix = min(int(z), mz), min(int(y), my), min(int(x), mx)
            fz, fy, fx = z - iz, y - iy, x - ix
            b = (iz * Y + iy) * X + ix
            gy, gx = 1.0 - fy, 1.0 - fx
            lo_ = gy * (gx * rho[b] + fx * rho[b + ex]) + fy * (gx * rho[b + ey] + fx * rho[b + ey + ex])
            hi_ = gy * (gx * rho[b + ez] + fx * rho[b + ez + ex]) + fy * (
                gx * rho[b + ez + ey] + fx * rho[b + ez + ey + ex]
            )
            acc += lo_ + fz * (hi_ - lo_)
        out[l] = acc * seg


@numba.njit(cache=True, parallel=True, fastmath={"contract"})
def _backproject(origin, dirs, t0, t1, n, lo, voxel, Z, Y, X, r, blocks):
    """P^T r into blocks (B, Z * Y * X): block k sums rays k * m / B .. (k + 1) * m / B; then their sum,
    block by block in order, into blocks[0]. The partition depends on B only, never on the thread count."""
    ez, ey, ex = min(Z - 1, 1) * Y * X, min(Y - 1, 1) * X, min(X - 1, 1)
    mz, my, mx = max(Z - 2, 0), max(Y - 2, 0), max(X - 2, 0)
    B, m = blocks.shape[0], len(n)
    for k in numba.prange(B):
        acc = blocks[k]
        acc[:] = 0.0
        for l in range(k * m // B, (k + 1) * m // B):
            if r[l] == 0.0:
                continue
            cz, cy, cx, dz, dy, dx, seg = _start(origin, dirs, t0, t1, n, lo, voxel, l)
            w = r[l] * seg
            for j in range(n[l]):
                z, y, x = cz + j * dz, cy + j * dy, cx + j * dx
                if z < 0 or y < 0 or x < 0 or z > Z - 1 or y > Y - 1 or x > X - 1:
                    continue
                iz, iy, ix = min(int(z), mz), min(int(y), my), min(int(x), mx)
                fz, fy, fx = z - iz, y - iy, x - ix
                b = (iz * Y + iy) * X + ix
                wz1 = fz * w
                wz0 = w - wz1
                w00, w01, w10, w11 = wz0 * (1.0 - fy), wz0 * fy, wz1 * (1.0 - fy), wz1 * fy
                acc[b] += w00 - w00 * fx
                acc[b + ex] += w00 * fx
                acc[b + ey] += w01 - w01 * fx
                acc[b + ey + ex] += w01 * fx
                acc[b + ez] += w10 - w10 * fx
                acc[b + ez + ex] += w10 * fx
                acc[b + ez + ey] += w11 - w11 * fx
                acc[b + ez + ey + ex] += w11 * fx
    nv = blocks.shape[1]
    for v in numba.prange(nv):
        s = blocks[0, v]
        for k in range(1, B):
            s += blocks[k, v]
        blocks[0, v] = s


@numba.njit(cache=True, parallel=True)
def _support(origin, dirs, t0, t1, n, lo, voxel, Z, Y, X, out):
    """out[l] = True where ray l has a sample inside the outer voxel centres (a non-empty row of P)."""
    for l in numba.prange(len(n)):
        cz, cy, cx, dz, dy, dx, seg = _start(origin, dirs, t0, t1, n, lo, voxel, l)
        hit = False
        for j in range(n[l]):
            z, y, x = cz + j * dz, cy + j * dy, cx + j * dx
            if not (z < 0 or y < 0 or x < 0 or z > Z - 1 or y > Y - 1 or x > X - 1):
                hit = True
                break
        out[l] = hit
