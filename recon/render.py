"""Ray-traced forward projection of a voxel density into an mrcal camera (thesis §5.4, Eq. 5.9).

The same function renders the simulator's flame and a reconstruction, so the physics of image
formation has one implementation (recon.imaging).
"""
from __future__ import annotations

import mrcal
import numpy as np
import scipy.ndimage

from .geometry import Volume, camera_center, clip_rays_to_box, pixel_rays
from .imaging import forward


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
    step = float(step or 0.5 * volume.voxel.min())
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    dirs = pixel_rays(model, np.stack([u.ravel(), v.ravel()], axis=1))
    origin = camera_center(model)
    lo, voxel = np.asarray(volume.lo), volume.voxel
    t0, t1 = clip_rays_to_box(origin, dirs, volume.lo, volume.hi)
    out = np.zeros(H * W)
    hit = np.nonzero(t1 > t0)[0]
    for a in range(0, len(hit), chunk):
        idx = hit[a:a + chunk]
        n = max(int(np.ceil((t1[idx] - t0[idx]).max() / step)), 1)
        frac = (np.arange(n) + 0.5) / n  # midpoints of n equal segments per ray
        length = t1[idx] - t0[idx]
        t = t0[idx, None] + frac[None, :] * length[:, None]
        pts = origin + t[..., None] * dirs[idx, None, :]  # (m, n, 3) world
        # fractional voxel indices (z, y, x): voxel centres sit at index + 0.5
        coords = ((pts - lo) / voxel - 0.5)[..., ::-1].reshape(-1, 3).T
        vals = scipy.ndimage.map_coordinates(rho, coords, order=1, mode="constant", cval=0.0)
        out[idx] = vals.reshape(len(idx), n).sum(axis=1) * (length / n)
    return out.reshape(H, W)


def render_image(density, volume: Volume, model: mrcal.cameramodel, sigma_t: float, I_inf: float,
                 background=0.0, step: float | None = None) -> np.ndarray:
    """Noise-free image (H, W) float64 in intensity units (Eq. 5.5) of `density` seen by `model`."""
    L = sigma_t * ray_line_integrals(density, volume, model, step)
    return forward(L, I_inf, background)
