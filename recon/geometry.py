"""The reconstruction volume and camera rays, in the world frame (metres, z up).

Cameras are mrcal cameramodels whose extrinsics map world points to camera coordinates
(rt_cam_ref); rays come from mrcal.unproject, points are projected with mrcal.project.
"""

from __future__ import annotations

import dataclasses

import mrcal
import numpy as np

from .errors import InputError


@dataclasses.dataclass(frozen=True)
class Volume:
    """Axis-aligned reconstruction box lo..hi in the world frame, sampled at voxel centres on a (Z, Y, X) grid.

    Parameters
    ----------
    lo, hi : tuple of float
        (x, y, z) corners of the box, metres, world frame (z up); hi > lo in every axis.
    shape : tuple of int
        (Z, Y, X) voxels; slices of the thesis's method are planes z = const (section 5.3).

    Raises
    ------
    InputError (a ValueError, recon.errors)
        lo not below hi in every axis, or a shape that is not three positive sizes.

    Examples
    --------
    >>> v = Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.48), (96, 64, 64))
    >>> v.voxel  # (dx, dy, dz) in metres
    array([0.005, 0.005, 0.005])
    """

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    shape: tuple[int, int, int] = (64, 64, 64)  # (Z, Y, X)

    def __post_init__(self):
        lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(hi > lo):
            raise InputError(f"volume needs lo < hi in x, y and z, got lo={self.lo} hi={self.hi}")
        if len(self.shape) != 3 or min(self.shape) < 1:
            raise InputError(f"volume shape must be 3 positive sizes (Z, Y, X), got {self.shape}")
        object.__setattr__(self, "lo", tuple(float(v) for v in lo))
        object.__setattr__(self, "hi", tuple(float(v) for v in hi))
        object.__setattr__(self, "shape", tuple(int(v) for v in self.shape))

    def with_shape(self, shape) -> Volume:
        return Volume(self.lo, self.hi, tuple(shape))

    @property
    def voxel(self) -> np.ndarray:
        """Voxel size (dx, dy, dz), m."""
        nz, ny, nx = self.shape
        return (np.asarray(self.hi) - np.asarray(self.lo)) / np.array([nx, ny, nz])

    def axis(self, name: str) -> np.ndarray:
        """Voxel-centre coordinates along 'x', 'y' or 'z', m."""
        k = "xyz".index(name)
        n = self.shape[2 - k]
        step = (self.hi[k] - self.lo[k]) / n
        return self.lo[k] + (np.arange(n) + 0.5) * step


def model_key(model: mrcal.cameramodel) -> tuple:
    """What a cache of per-camera geometry is keyed by: lens model, intrinsics, pose and image size."""
    lensmodel, intrinsics = model.intrinsics()
    return (
        lensmodel,
        np.asarray(intrinsics, float).tobytes(),
        np.asarray(model.rt_cam_ref(), float).tobytes(),
        tuple(int(v) for v in model.imagersize()),
    )


def camera_center(model: mrcal.cameramodel) -> np.ndarray:
    """The camera's optical centre in the world frame, (3,) m."""
    return mrcal.invert_Rt(mrcal.Rt_from_rt(model.rt_cam_ref()))[3]


def pixel_rays(model: mrcal.cameramodel, pixels) -> np.ndarray:
    """Unit world-frame ray directions (..., 3) through pixel coordinates (..., 2)."""
    v_cam = mrcal.unproject(np.ascontiguousarray(pixels, dtype=float), *model.intrinsics(), normalize=True)
    R_ref_cam = mrcal.invert_Rt(mrcal.Rt_from_rt(model.rt_cam_ref()))[:3]
    return v_cam @ R_ref_cam.T


def project(model: mrcal.cameramodel, points) -> np.ndarray:
    """Pixel coordinates (..., 2) of world points (..., 3)."""
    p_cam = mrcal.transform_point_rt(model.rt_cam_ref(), np.asarray(points, dtype=float))
    return mrcal.project(p_cam, *model.intrinsics())


def clip_rays_to_box(origin, directions, lo, hi):
    """Entry and exit distances (t0, t1) of rays origin + t * dir through the box (slab method).

    origin: (3,); directions: (N, 3). Rays that miss have t1 <= t0. Distances >= 0.
    """
    d = np.asarray(directions, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        ta = (np.asarray(lo) - origin) * inv
        tb = (np.asarray(hi) - origin) * inv
    tmin = np.nan_to_num(np.minimum(ta, tb), nan=-np.inf)
    tmax = np.nan_to_num(np.maximum(ta, tb), nan=np.inf)
    return np.maximum(tmin.max(axis=1), 0.0), tmax.min(axis=1)
