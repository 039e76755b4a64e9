"""recon's Python API: images and camera models in, a blob density out (thesis Algorithm 2, coarse step).

    result = recon.reconstruct(images, cameras, volume, I_inf=240.0)
    result.density()            # (Z, Y, X) on the volume's grid
    result.render(model)        # (H, W) image in the input's intensity units
"""
from __future__ import annotations

import dataclasses
import time
import warnings

import mrcal
import numpy as np
import scipy.sparse

from . import blobs, imaging, render, slices, solve
from .geometry import Volume


@dataclasses.dataclass
class SliceSolution:
    """One slice z (m): blob centres (r, 2) m, sigmas (r,) m, weights (r,) (of sigma_t * rho)."""

    z: float
    centres: np.ndarray
    sigmas: np.ndarray
    weights: np.ndarray
    residual_rms: float  # RMS of A x - b over the slice's rays, optical-depth units


@dataclasses.dataclass
class Reconstruction:
    volume: Volume
    slices: list[SliceSolution]
    sigma_t: float
    I_inf: float
    background: float
    seconds: float
    options: dict

    def density(self, shape=None) -> np.ndarray:
        """rho on the box's voxel-centre grid (Z, Y, X), float32; linear between slice planes."""
        vol = self.volume if shape is None else self.volume.with_shape(shape)
        xs, ys, zs = vol.axis("x"), vol.axis("y"), vol.axis("z")
        planes = np.stack([blobs.evaluate_2d(s.centres, s.sigmas, s.weights, xs, ys) for s in self.slices])
        zk = np.array([s.z for s in self.slices])
        if len(zk) == 1:
            out = np.repeat(planes, len(zs), axis=0)
        else:
            i = np.clip(np.searchsorted(zk, zs) - 1, 0, len(zk) - 2)
            f = np.clip((zs - zk[i]) / (zk[i + 1] - zk[i]), 0.0, 1.0)[:, None, None]
            out = (1 - f) * planes[i] + f * planes[i + 1]
        return (out / self.sigma_t).astype(np.float32)

    def render(self, model: mrcal.cameramodel, shape=None, background=None) -> np.ndarray:
        """Ray-traced image (H, W) of the reconstruction in `model`, in the input's intensity units."""
        bg = self.background if background is None else background
        vol = self.volume if shape is None else self.volume.with_shape(shape)
        return render.render_image(self.density(vol.shape), vol, model, self.sigma_t, self.I_inf, bg)

    @property
    def n_blobs(self) -> int:
        return sum(len(s.weights) for s in self.slices)


def default_I_inf(image) -> float:
    """Thesis §5.1: I_inf = I_max + eps with I_max the sensor's full scale (255 -> 256)."""
    a = np.asarray(image)
    if np.issubdtype(a.dtype, np.integer):
        return float(np.iinfo(a.dtype).max) + 1.0
    raise ValueError("float images need an explicit I_inf (intensity of an infinitely thick flame)")


def reconstruct(images: dict, cameras: dict, volume: Volume, *, I_inf: float | None = None,
                background=0.0, sigma_t: float = 1.0, eps: float = 1.0, k: float = 2.0,
                blob_spacing: float | None = None, blobs_per_ray: float = 0.5,
                n_slices: int | None = None, solver: str = "nnls") -> Reconstruction:
    """Reconstruct a density from synchronized images (one timestep) by Algorithm 2's coarse pass.

    images: name -> (H, W) array as captured (uint8, uint16 or float, intensity units).
    cameras: name -> mrcal.cameramodel in the world frame (metres, z up), same names.
    volume: the box; slices are its z voxel centres unless n_slices is given.
    I_inf: intensity of infinitely thick fire (default: full scale + 1 for integer images).
    background: scalar or name -> (H, W) background image (Eq. 5.6); 0 for black.
    sigma_t: extinction per unit density (1/m); the density is returned as rho = (sigma_t rho) / sigma_t.
    k: blob spacing is k * sigma (thesis: k = 2). blob_spacing: m; default from blobs_per_ray, the
    number of blobs per slice as a fraction of the slice's rays (the thesis keeps r <= q).
    """
    t_start = time.perf_counter()
    names = sorted(images)
    if not names:
        raise ValueError("no images to reconstruct from")
    missing = [n for n in names if n not in cameras]
    if missing:
        raise ValueError(f"no camera model for {', '.join(missing)}")
    if solver not in solve.SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose from {', '.join(solve.SOLVERS)}")
    if len(names) == 1:
        warnings.warn("one camera: the reconstruction is a smeared back-projection along its rays")
    I_inf = default_I_inf(images[names[0]]) if I_inf is None else float(I_inf)
    zs = volume.axis("z") if n_slices is None else np.linspace(volume.lo[2], volume.hi[2], n_slices + 2)[1:-1]

    # Step 1 (Eqs. 5.4 / 5.6): optical depth per pixel; saturated pixels are clamped (recon.imaging).
    depth, angles = {}, {}
    for n in names:
        img = np.asarray(images[n])
        W, H = (int(v) for v in cameras[n].imagersize())
        if img.shape[:2] != (H, W):
            raise ValueError(f"camera {n}: image is {img.shape[1]}x{img.shape[0]}, its model {W}x{H}")
        bg = background[n] if isinstance(background, dict) else background
        depth[n], _ = imaging.to_line_integral(img, I_inf, bg, eps)
        angles[n] = slices.fan_angles(cameras[n], volume)
    q_mean = sum(len(a) for a in angles.values())
    lo, hi = np.asarray(volume.lo[:2]), np.asarray(volume.hi[:2])
    if blob_spacing is None:
        r_target = max(blobs_per_ray * q_mean, 1.0)
        blob_spacing = float(np.sqrt(np.prod(hi - lo) / (r_target * np.sqrt(3) / 2)))
    centres = blobs.triangular_tiling(lo, hi, blob_spacing)  # step 2
    sigmas = np.full(len(centres), blob_spacing / k)
    solve_fn = solve.SOLVERS[solver]

    solutions = []
    for z in zs:
        rows, rhs = [], []
        for n in names:
            rays = slices.slice_rays(cameras[n], volume, z, angles[n])
            v = rays.valid
            if not v.any():
                continue
            rows.append(blobs.line_matrix(np.broadcast_to(rays.origin, (v.sum(), 2)), rays.directions[v],
                                          centres, sigmas, rays.path_scale[v]))  # step 3
            rhs.append(slices.sample_image(depth[n], rays.pixels[v]))
        if not rows:
            solutions.append(SliceSolution(float(z), centres, sigmas, np.zeros(len(centres)), 0.0))
            continue
        A, b = scipy.sparse.vstack(rows).tocsr(), np.concatenate(rhs)
        w = solve_fn(A, b)  # step 4
        solutions.append(SliceSolution(float(z), centres, sigmas, w, float(np.sqrt(np.mean((A @ w - b) ** 2)))))
    options = dict(k=k, blob_spacing=blob_spacing, blobs_per_slice=len(centres), n_slices=len(zs),
                   solver=solver, eps=eps, cameras=names)
    bg_scalar = 0.0 if isinstance(background, dict) else float(background)
    return Reconstruction(volume, solutions, float(sigma_t), I_inf, bg_scalar, time.perf_counter() - t_start,
                          options)
