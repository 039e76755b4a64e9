"""Ray-traced forward projection of a voxel density into an mrcal camera (thesis §5.4, Eq. 5.9).

The same function renders the simulator's flame and a reconstruction, so the physics of image
formation has one implementation (recon.imaging). `ray_line_integrals` samples the density on the fly;
`ray_matrix` is the same midpoint-rule trilinear operator as one sparse matrix per camera, cached per
camera and box. `ray_operator` is that operator in bounded memory (recon.refine's exact-ray solve,
render_image, the bench's scoring): it keeps each ray's chord (about 40 bytes a ray, against ~4 kB a ray
for ray_matrix's row on a 96x64x64 box), plus the rows as a matrix where they fit
RAY_OPERATOR_MATRIX_BYTES (cameras binned to the grid: recon.resolution); beyond that it recomputes the
samples in numba kernels (recon/_kernels/rays.py), parallel over rays, for P @ rho and P^T r. Its results
do not depend on the number of threads (P^T r sums fixed blocks of rays in a fixed order), so a process's
output is the same on one core or many.
"""

from __future__ import annotations

import dataclasses

import mrcal
import numpy as np
import scipy.ndimage
import scipy.sparse

from ._kernels.rays import _backproject, _project, _ray_matrix_csr, _support
from .cache import Cache
from .errors import InputError
from .geometry import Volume, camera_center, clip_rays_to_box, model_key, pixel_rays
from .imaging import forward

RAY_MATRIX_CACHE_BYTES = 2 << 30  # matrices kept per process (~60 MB for a 320x240 camera, 96x64x64 box)
_ray_matrix_cache = Cache(RAY_MATRIX_CACHE_BYTES, lambda m: m.data.nbytes + m.indices.nbytes + m.indptr.nbytes)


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
        idx = hit[a : a + chunk]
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
        idx = hit[a : a + chunk]
        k = int(n[idx[0]])  # one segment count per chunk
        frac = (np.arange(k) + 0.5) / k  # midpoints of k equal segments per ray
        length = t1[idx] - t0[idx]
        t = t0[idx, None] + frac[None, :] * length[:, None]
        pts = origin + t[..., None] * dirs[idx, None, :]  # (m, k, 3) world
        yield idx, ((pts - lo) / voxel - 0.5)[..., ::-1].reshape(-1, 3), length / k


def ray_line_integrals(
    density, volume: Volume, model: mrcal.cameramodel, step: float | None = None, chunk: int = 8192
) -> np.ndarray:
    """∫ rho ds along every pixel's ray: (H, W) float64, in density units x metres.

    density: (Z, Y, X) on the voxel centres of `volume` (trilinear in between, 0 outside).
    step: sample spacing along the ray, m (default half the smallest voxel). Midpoint rule.
    """
    rho = np.asarray(density, dtype=np.float32)
    if rho.shape != volume.shape:
        raise InputError(f"density shape {rho.shape} does not match the volume's {volume.shape}")
    W, H = (int(v) for v in model.imagersize())
    out = np.zeros(H * W)
    for idx, coords, seg in _ray_samples(volume, model, step, chunk):
        vals = scipy.ndimage.map_coordinates(rho, coords.T, order=1, mode="constant", cval=0.0)
        out[idx] = vals.reshape(len(idx), -1).sum(axis=1) * seg
    return out.reshape(H, W)


def _model_key(volume: Volume, model: mrcal.cameramodel, step) -> tuple:
    return (volume.lo, volume.hi, volume.shape, *model_key(model), step)


def ray_matrix(
    volume: Volume, model: mrcal.cameramodel, step: float | None = None, chunk: int = 8192
) -> scipy.sparse.csr_matrix:
    """Sparse (H * W, Z * Y * X) float32 P with (P @ rho.ravel()).reshape(H, W) = ray_line_integrals(rho, ...).

    The same rays, midpoint samples and trilinear weights (0 beyond the outer voxel centres). Built in
    about 0.5 s per 320x240 camera (plus a one-time numba compile, cached on disk) and kept in a
    per-process LRU cache of at most RAY_MATRIX_CACHE_BYTES, keyed by the model's intrinsics, pose,
    image size and the box, so a recording's timesteps share it.
    """
    return _ray_matrix_cache.get(_model_key(volume, model, step), lambda: _build_ray_matrix(volume, model, step, chunk))


def _build_ray_matrix(volume: Volume, model: mrcal.cameramodel, step: float | None, chunk: int):
    Z, Y, X = volume.shape
    W, H = (int(v) for v in model.imagersize())
    origin, dirs, t0, t1, n = _ray_chords(volume, model, step, chunk)
    indptr, indices, data = _ray_matrix_csr(
        origin, dirs, t0, t1, n, np.asarray(volume.lo, float), volume.voxel, Z, Y, X
    )
    return scipy.sparse.csr_matrix((data, indices, indptr), shape=(H * W, Z * Y * X))


BACKPROJECT_BLOCK_BYTES = 64 << 20  # P^T r's scratch: at most 16 blocks of the volume, at most this in all
RAY_OPERATOR_MATRIX_BYTES = 128 << 20  # a camera's operator keeps its rows as a matrix up to this size
RAY_OPERATOR_CACHE_BYTES = 2 << 30  # operators (chords and matrices) kept per process
BYTES_PER_SAMPLE = 14.0  # CSR bytes per midpoint sample (float32 + int32, ~1.7 distinct voxels a sample)
_ray_operator_cache = Cache(RAY_OPERATOR_CACHE_BYTES, lambda op: op.nbytes, shared="ray-operator")


@dataclasses.dataclass(eq=False)
class RayOperator:
    """ray_matrix's P (H * W, Z * Y * X) restricted to its non-empty rows, with or without the matrix.

    rays (m,) flat pixel indices (row-major (H, W)) of the rays whose rows are non-empty; origin (3,) m;
    dirs (m, 3) unit; t0, t1 (m,) m; n (m,) midpoint segments per ray (_ray_chords). matrix: those rows
    of ray_matrix (m, Z * Y * X) float32 where they fit RAY_OPERATOR_MATRIX_BYTES (a sparse product is
    ~5x faster than recomputing the samples), else None and the numba kernels recompute the samples.
    `project` and `backproject` take and return float32 or float64 as given.
    """

    volume: Volume
    shape: tuple  # (H, W) of the camera
    rays: np.ndarray
    origin: np.ndarray
    dirs: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    n: np.ndarray
    matrix: scipy.sparse.csr_matrix | None = None

    def _args(
        self,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int, int]:
        Z, Y, X = self.volume.shape
        return (
            self.origin,
            self.dirs,
            self.t0,
            self.t1,
            self.n,
            np.asarray(self.volume.lo, float),
            np.asarray(self.volume.voxel, float),
            Z,
            Y,
            X,
        )

    @property
    def nbytes(self) -> int:
        m = self.matrix
        extra = 0 if m is None else m.data.nbytes + m.indices.nbytes + m.indptr.nbytes
        return extra + sum(a.nbytes for a in (self.rays, self.dirs, self.t0, self.t1, self.n))

    def project(self, rho, matrix_free: bool = False) -> np.ndarray:
        """(P @ rho.ravel())[rays]: (m,) line integrals of rho (Z, Y, X) (or flat) along the rays."""
        rho = np.asarray(rho)
        rho = np.ascontiguousarray(rho if rho.dtype in (np.float32, np.float64) else rho.astype(np.float64)).ravel()
        if rho.size != int(np.prod(self.volume.shape)):
            raise InputError(f"density of {rho.size} values does not match the volume {self.volume.shape}")
        if self.matrix is not None and not matrix_free:  # scipy's CSR product: single-threaded, deterministic
            return (self.matrix @ rho).astype(rho.dtype, copy=False)
        out = np.empty(len(self.n), rho.dtype)
        _project(*self._args(), rho, out)
        return out

    def image(self, rho) -> np.ndarray:
        """The (H, W) float64 image of line integrals, 0 on rays that miss (ray_line_integrals)."""
        out = np.zeros(self.shape[0] * self.shape[1])
        out[self.rays] = self.project(rho)
        return out.reshape(self.shape)

    def backproject(self, r, matrix_free: bool = False) -> np.ndarray:
        """P^T r: (Z * Y * X,) for r (m,) on the rays, in r's dtype (float32 or float64)."""
        r = np.ascontiguousarray(r)
        if r.dtype not in (np.float32, np.float64):
            r = r.astype(np.float64)
        if r.shape != self.n.shape:
            raise InputError(f"{r.shape} residuals for {len(self.n)} rays")
        if self.matrix is not None and not matrix_free:
            return (self.matrix.T @ r).astype(r.dtype, copy=False)
        nv = int(np.prod(self.volume.shape))
        B = int(np.clip(BACKPROJECT_BLOCK_BYTES // (nv * r.itemsize), 1, 16))
        blocks = np.empty((B, nv), r.dtype)
        _backproject(*self._args(), r, blocks)
        return blocks[0].copy() if B > 1 else blocks[0]


def ray_operator(
    volume: Volume,
    model: mrcal.cameramodel,
    step: float | None = None,
    chunk: int = 8192,
    max_matrix_bytes: int | None = None,
) -> RayOperator:
    """The RayOperator of `model` on `volume` (ray_matrix's rays and samples), kept in a per-process LRU
    cache of at most RAY_OPERATOR_CACHE_BYTES keyed as ray_matrix's, so a recording's timesteps share it.
    max_matrix_bytes: keep the matrix if its estimated size is at most this (default
    RAY_OPERATOR_MATRIX_BYTES; 0: always matrix-free)."""
    cap = RAY_OPERATOR_MATRIX_BYTES if max_matrix_bytes is None else int(max_matrix_bytes)
    key = _model_key(volume, model, step) + (cap,)
    return _ray_operator_cache.get(key, lambda: _build_ray_operator(volume, model, step, chunk, cap))


def render_operator(
    volume: Volume, model: mrcal.cameramodel, step: float | None = None, matrix: bool = False
) -> RayOperator:
    """render_image's operator: ray_operator's chords only (matrix-free, any image size), or with matrix its
    ray matrix too where that fits RAY_OPERATOR_MATRIX_BYTES."""
    return ray_operator(volume, model, step, max_matrix_bytes=None if matrix else 0)


def _build_ray_operator(volume: Volume, model: mrcal.cameramodel, step: float | None, chunk: int, cap: int):
    W, H = (int(v) for v in model.imagersize())
    origin, dirs, t0, t1, n = _ray_chords(volume, model, step, chunk)
    hit = np.flatnonzero(n)
    Z, Y, X = volume.shape
    lo, voxel = np.asarray(volume.lo, float), np.asarray(volume.voxel, float)
    args = (origin, np.ascontiguousarray(dirs[hit]), t0[hit], t1[hit], n[hit])
    live = np.zeros(len(hit), np.bool_)
    _support(*args, lo, voxel, Z, Y, X, live)
    args = (origin,) + tuple(np.ascontiguousarray(a[live]) for a in args[1:])
    del dirs, t0, t1, n
    matrix = None
    if BYTES_PER_SAMPLE * float(args[4].sum()) <= cap:
        indptr, indices, data = _ray_matrix_csr(*args, lo, volume.voxel, Z, Y, X)
        matrix = scipy.sparse.csr_matrix((data, indices, indptr), shape=(len(args[4]), Z * Y * X))
    return RayOperator(volume, (H, W), hit[live], *args, matrix=matrix)


def render_image(
    density,
    volume: Volume,
    model: mrcal.cameramodel,
    sigma_t: float,
    I_inf: float | np.ndarray,
    background=0.0,
    step: float | None = None,
    matrix: bool = False,
) -> np.ndarray:
    """Noise-free image (H, W) float64 in intensity units (Eq. 5.5) of `density` (Z, Y, X) seen by `model`;
    (H, W, C) for a colour density (Z, Y, X, C), channel by channel (thesis section 5.3.7), with I_inf
    scalar or (C,) and background scalar, (H, W) or (H, W, C).

    Any image size: the line integrals are ray_operator's matrix-free kernels (its chords cached per
    camera), equal to ray_line_integrals' to float rounding. matrix: a camera rendered again and again (a
    held-out view, every timestep) keeps its ray matrix where it fits, one single-threaded sparse product a
    render instead of the kernels' ray marching (render_operator)."""
    rho = np.asarray(density, dtype=np.float32)
    if rho.ndim == 4 and rho.shape[:3] == volume.shape:
        n = rho.shape[3]
        I_c = np.broadcast_to(np.asarray(I_inf, float), (n,))
        bg = np.asarray(background, float)
        return np.stack(
            [
                render_image(
                    rho[..., c], volume, model, sigma_t, float(I_c[c]), bg[..., c] if bg.ndim == 3 else bg, step, matrix
                )
                for c in range(n)
            ],
            axis=-1,
        )
    if rho.shape != volume.shape:
        raise InputError(f"density shape {rho.shape} does not match the volume's {volume.shape}")
    L = sigma_t * render_operator(volume, model, step, matrix).image(rho)
    return forward(L, float(np.mean(I_inf)), background)
