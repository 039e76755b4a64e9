"""The visual hull: space that any camera sees as background holds no density (beyond the thesis).

A pixel is background when its optical depth (recon.imaging, Eqs. 5.4 / 5.6) is below `k` times the
image's noise level, a robust estimate from the image itself (`noise_sigma`). The foreground masks are
dilated by a margin in pixels (blob extent and calibration error), and a world point lies in the hull when
every camera in whose image it projects sees foreground there; a camera that does not see the point does
not constrain it. recon.api uses it to keep blob candidates (the uniform tiling and the resampled
positions) inside the hull, which removes haze outside the fire and shrinks the unknowns.
"""

from __future__ import annotations

import mrcal
import numpy as np
from scipy import ndimage

from .cache import Cache
from .geometry import Volume, model_key

VOXEL_PIXEL_CACHE_BYTES = 256 << 20  # per process: the voxel centres' pixels of the cameras a take uses
_voxel_pixel_cache = Cache(VOXEL_PIXEL_CACHE_BYTES, lambda idx: idx.nbytes, shared="voxel-pixels")

MAD_TO_SIGMA = 1.4826  # sigma of a Gaussian from its median absolute deviation


def noise_sigma(depth) -> float:
    """Noise level (optical-depth units) of an image (H, W) whose background dominates: the RMS deviation
    from the image's median over the background pixels, those whose 5 x 5 median is at most the image's
    median (a noise-free, spatially coherent flame is not among them). RMS rather than MAD because black
    backgrounds clip the noise at zero (half the pixels exactly 0); floored at 1e-6."""
    d = np.nan_to_num(np.asarray(depth, float), nan=0.0, posinf=0.0)
    med = float(np.median(d))
    bg = ndimage.median_filter(d, size=5, mode="nearest") <= med
    return max(float(np.sqrt(np.mean((d[bg] - med) ** 2))) if bg.any() else 0.0, 1e-6)


def foreground_mask(depth, k: float, dilate_px: int, floor: float = 0.0, min_pixels: int = 6) -> np.ndarray:
    """(H, W) bool: the pixels that see fire in any channel, dilated by dilate_px pixels (a disc).

    Noise-aware: the optical depth is averaged over 3 x 3 pixels (independent noise drops by 3) and compared
    with the image's median + max(k sigma / 3, floor / 3), sigma from `noise_sigma`; connected detections of
    fewer than min_pixels pixels are noise and dropped before the dilation spreads them.
    """
    d = np.asarray(depth, float)
    d = d[..., None] if d.ndim == 2 else d
    fg = np.zeros(d.shape[:2], bool)
    for c in range(d.shape[2]):
        dc = np.nan_to_num(d[..., c], nan=0.0, posinf=0.0)
        mean3 = ndimage.uniform_filter(dc, size=3, mode="nearest")
        fg |= mean3 > np.median(dc) + max(k * noise_sigma(dc), floor) / 3.0
    labels, n = ndimage.label(fg)
    if n:
        sizes = np.bincount(labels.ravel())
        fg = (sizes >= min_pixels)[labels] & fg
    if dilate_px > 0:
        r = int(dilate_px)
        yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
        fg = ndimage.binary_dilation(fg, structure=xx**2 + yy**2 <= r * r)
    return fg


class VisualHull:
    """The intersection of the cameras' foreground cones. masks: name -> (H, W) bool; cameras: name -> model."""

    def __init__(self, masks: dict, cameras: dict):
        self.masks, self.cameras = masks, cameras

    @classmethod
    def from_depth(
        cls, depth: dict, cameras: dict, k: float = 3.0, dilate_px: int = 2, floor: float = 0.0
    ) -> VisualHull:
        return cls({n: foreground_mask(d, k, dilate_px, floor) for n, d in depth.items()}, cameras)

    def contains(self, points) -> np.ndarray:
        """(N,) bool for world points (N, 3) m."""
        p = np.asarray(points, float).reshape(-1, 3)
        return self._inside({n: pixel_index(self.cameras[n], p, mask.shape) for n, mask in self.masks.items()})

    def contains_voxels(self, volume: Volume) -> np.ndarray:
        """(Z, Y, X) bool: contains() of the volume's voxel centres, their pixels cached per camera and volume
        (a take's timesteps share them)."""
        pixels = {n: voxel_pixels(volume, self.cameras[n], mask.shape) for n, mask in self.masks.items()}
        return self._inside(pixels).reshape(volume.shape)

    def _inside(self, pixels: dict) -> np.ndarray:
        """(N,) bool from name -> (N,) flat pixel indices (pixel_index): foreground in every camera that sees."""
        inside = np.ones(len(next(iter(pixels.values()))) if pixels else 0, bool)
        for n, idx in pixels.items():
            seen = idx >= 0
            inside[seen] &= self.masks[n].ravel()[idx[seen]]
        return inside

    def slice_mask(self, z: float, xs, ys) -> np.ndarray:
        """(len(ys), len(xs)) bool: the hull on the grid ys x xs of the plane z."""
        X, Y = np.meshgrid(xs, ys)
        pts = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z)])
        return self.contains(pts).reshape(X.shape)

    def keep(self, centres, z: float) -> np.ndarray:
        """(r,) bool: which 2D blob centres (r, 2) of the slice z lie in the hull."""
        c = np.asarray(centres, float).reshape(-1, 2)
        return self.contains(np.column_stack([c, np.full(len(c), z)]))

    def fraction(self, volume: Volume) -> float:
        """The share of the volume's voxel centres inside the hull."""
        zs, ys, xs = (volume.axis(a) for a in "zyx")
        return float(np.mean([self.slice_mask(z, xs, ys).mean() for z in zs]))


def voxel_centres(volume: Volume) -> np.ndarray:
    """(Z * Y * X, 3) world points (x, y, z) m of the voxel centres, in the volume's row-major (Z, Y, X) order."""
    Zg, Yg, Xg = np.meshgrid(*(volume.axis(a) for a in "zyx"), indexing="ij")
    return np.column_stack([Xg.ravel(), Yg.ravel(), Zg.ravel()])


def pixel_index(model: mrcal.cameramodel, points: np.ndarray, shape: tuple) -> np.ndarray:
    """(N,) int32: the row-major index into an (H, W) = `shape` image of the pixel nearest to where each
    world point (N, 3) m projects, -1 where the point is behind the camera or outside the image."""
    p_cam = mrcal.transform_point_rt(model.rt_cam_ref(), points)
    uv = mrcal.project(p_cam, *model.intrinsics())
    H, W = shape
    u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
    seen = (p_cam[:, 2] > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    idx = np.full(len(points), -1, np.int32)
    idx[seen] = v[seen].astype(np.int32) * W + u[seen].astype(np.int32)
    return idx


def hull_for(
    depth: dict, cameras: dict, k: float, blob_sigma_m: float, volume: Volume, margin_px: int = 1, floor: float = 0.0
) -> VisualHull:
    """The hull recon.api uses: masks dilated by margin_px plus one blob sigma in pixels (at the volume's
    centre, the largest over the cameras), so that blobs reaching into the hull are kept; floor: the least
    optical depth counted as foreground (recon.api: one quantization step of the images)."""
    from .geometry import camera_center

    centre = 0.5 * (np.asarray(volume.lo) + np.asarray(volume.hi))
    sigma_px = max(
        blob_sigma_m * m.intrinsics()[1][0] / np.linalg.norm(centre - camera_center(m)) for m in cameras.values()
    )
    return VisualHull.from_depth(depth, cameras, k, margin_px + int(np.ceil(sigma_px)), floor)


def voxel_pixels(volume: Volume, model: mrcal.cameramodel, shape: tuple) -> np.ndarray:
    """pixel_index of the volume's voxel centres in an (H, W) = shape image of `model`, cached per camera
    and volume (a take's timesteps share them; recon.cache, shared)."""
    key = (volume.lo, volume.hi, volume.shape, *model_key(model), tuple(shape))
    return _voxel_pixel_cache.get(key, lambda: pixel_index(model, voxel_centres(volume), tuple(shape)))
