"""Ray-traced forward projection of a voxel density into an mrcal camera (thesis §5.4, Eq. 5.9).

The same function renders the simulator's flame and a reconstruction, so the physics of image
formation has one implementation (recon.imaging). `ray_line_integrals` samples the density on the fly;
`ray_matrix` is the same midpoint-rule trilinear operator as one sparse matrix per camera (for
repeated projections: recon.refine's exact-ray solve, the bench's scoring), cached per camera and box.
"""
from __future__ import annotations

import collections

import mrcal
import numba
import numpy as np
import scipy.ndimage
import scipy.sparse

from .geometry import Volume, camera_center, clip_rays_to_box, pixel_rays
from .imaging import forward

RAY_MATRIX_CACHE_BYTES = 2 << 30  # matrices kept per process (~60 MB for a 320x240 camera, 96x64x64 box)
_ray_matrix_cache: collections.OrderedDict = collections.OrderedDict()


def _ray_chords(volume: Volume, model: mrcal.cameramodel, step: float | None, chunk: int):
    """Every pixel ray's chord through the box and its number of midpoint segments.

    Returns origin (3,) m, dirs (H * W, 3) unit, t0, t1 (H * W,) entry and exit distances (m), n (H * W,)
    segments per ray: for the rays that hit the box, taken chunk by chunk in pixel order, each chunk's
    longest chord / step (default step half the smallest voxel); 0 for rays that miss.
    """
    W, H = (int(v) for v in model.imagersize())
    step = float(step or 0.5 * volume.voxel.min())
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    dirs = pixel_rays(model, np.stack([u.ravel(), v.ravel()], axis=1))
    origin = camera_center(model)
    t0, t1 = clip_rays_to_box(origin, dirs, volume.lo, volume.hi)
    hit = np.nonzero(t1 > t0)[0]
    n = np.zeros(H * W, np.int64)
    for a in range(0, len(hit), chunk):
        idx = hit[a:a + chunk]
        n[idx] = max(int(np.ceil((t1[idx] - t0[idx]).max() / step)), 1)
    return origin, dirs, np.where(n > 0, t0, 0.0), t1, n


def _ray_samples(volume: Volume, model: mrcal.cameramodel, step: float | None, chunk: int):
    """Midpoint samples of every pixel ray through the box, chunk by chunk (_ray_chords' chunks).

    Yields (rays (m,) flat pixel indices, coords (m * n, 3) fractional voxel indices (z, y, x) with voxel
    centres at integers, seg (m,) segment length of each ray's n equal segments, m).
    """
    origin, dirs, t0, t1, n = _ray_chords(volume, model, step, chunk)
    lo, voxel = np.asarray(volume.lo), volume.voxel
    hit = np.flatnonzero(n)
    for a in range(0, len(hit), chunk):
        idx = hit[a:a + chunk]
        k = int(n[idx[0]])  # one segment count per chunk
        frac = (np.arange(k) + 0.5) / k  # midpoints of k equal segments per ray
        length = t1[idx] - t0[idx]
        t = t0[idx, None] + frac[None, :] * length[:, None]
        pts = origin + t[..., None] * dirs[idx, None, :]  # (m, k, 3) world
        yield idx, ((pts - lo) / voxel - 0.5)[..., ::-1].reshape(-1, 3), length / k


def ray_line_integrals(density, volume: Volume, model: mrcal.cameramodel, step: float | None = None,
                       chunk: int = 8192) -> np.ndarray:
    """∫ rho ds along every pixel's ray: (H, W) float64, in density units x metres.

    density: (Z, Y, X) on the voxel centres of `volume` (trilinear in between, 0 outside).
    step: sample spacing along the ray, m (default half the smallest voxel). Midpoint rule.
    """
    rho = np.asarray(density, dtype=np.float32)
    if rho.shape != volume.shape:
        raise ValueError(f"density shape {rho.shape} does not match the volume's {volume.shape}")
    W, H = (int(v) for v in model.imagersize())
    out = np.zeros(H * W)
    for idx, coords, seg in _ray_samples(volume, model, step, chunk):
        vals = scipy.ndimage.map_coordinates(rho, coords.T, order=1, mode="constant", cval=0.0)
        out[idx] = vals.reshape(len(idx), -1).sum(axis=1) * seg
    return out.reshape(H, W)


def _model_key(volume: Volume, model: mrcal.cameramodel, step) -> tuple:
    lensmodel, intrinsics = model.intrinsics()
    return (volume.lo, volume.hi, volume.shape, lensmodel, np.asarray(intrinsics, float).tobytes(),
            np.asarray(model.rt_cam_ref(), float).tobytes(), tuple(int(v) for v in model.imagersize()), step)


def ray_matrix(volume: Volume, model: mrcal.cameramodel, step: float | None = None,
               chunk: int = 8192) -> scipy.sparse.csr_matrix:
    """Sparse (H * W, Z * Y * X) float32 P with (P @ rho.ravel()).reshape(H, W) = ray_line_integrals(rho, ...).

    The same rays, midpoint samples and trilinear weights (0 beyond the outer voxel centres). Built in
    about 0.5 s per 320x240 camera (plus a one-time numba compile, cached on disk) and kept in a
    per-process LRU cache of at most RAY_MATRIX_CACHE_BYTES, keyed by the model's intrinsics, pose,
    image size and the box, so a recording's timesteps share it.
    """
    key = _model_key(volume, model, step)
    if key in _ray_matrix_cache:
        _ray_matrix_cache.move_to_end(key)
        return _ray_matrix_cache[key]
    Z, Y, X = volume.shape
    W, H = (int(v) for v in model.imagersize())
    origin, dirs, t0, t1, n = _ray_chords(volume, model, step, chunk)
    indptr, indices, data = _ray_matrix_csr(origin, dirs, t0, t1, n, np.asarray(volume.lo, float), volume.voxel,
                                            Z, Y, X)
    P = scipy.sparse.csr_matrix((data, indices, indptr), shape=(H * W, Z * Y * X))
    _ray_matrix_cache[key] = P
    while len(_ray_matrix_cache) > 1 and sum(
            m.data.nbytes + m.indices.nbytes + m.indptr.nbytes for m in _ray_matrix_cache.values()) > RAY_MATRIX_CACHE_BYTES:
        _ray_matrix_cache.popitem(last=False)
    return P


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


def render_image(density, volume: Volume, model: mrcal.cameramodel, sigma_t: float, I_inf: float,
                 background=0.0, step: float | None = None) -> np.ndarray:
    """Noise-free image (H, W) float64 in intensity units (Eq. 5.5) of `density` seen by `model`."""
    L = sigma_t * ray_line_integrals(density, volume, model, step)
    return forward(L, I_inf, background)
