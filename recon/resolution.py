"""Image resolution matched to the reconstruction grid: integer binning of images and camera models.

A voxel of the box spans `voxel / footprint` pixels of a camera, footprint being the size of one pixel at
the box's centre (recon.api.pixel_footprint's figure, per camera). Rays finer than the grid add cost and
memory (the exact-ray operators grow with the pixel count) but little information the grid can hold: on
four real ScalarFlow views (frame 41, train02 held out) a 96x64x64 grid of 7.7 mm voxels gave held-out
relative RMSE 0.3129 from 270x480 images (3.9 pixels a voxel), 0.3159 from 135x240 (2.0) at a ninth of
the time, and 0.3309 from 68x120 (1.0) (`firerig bench scale --scene real --quick --set binning=F`).
So `recon.reconstruct(binning="auto")` bins each camera by the integer factor

    f = max(1, round(voxel / (PIXELS_PER_VOXEL * footprint)))

(f x f blocks averaged, the model's focal lengths and centre divided by f: `binned_model`), and with
n_slices unset it solves `slice_count` slices: one per voxel plane, or fewer where even the binned pixels
are coarser than the voxels (a preview from small images). Both are stored in the result's options.
"""

from __future__ import annotations

import math

import mrcal
import numpy as np

from .errors import InputError, OptionError
from .geometry import Volume, camera_center

PIXELS_PER_VOXEL = 2.0  # binned pixels across one voxel at the box centre (two samples a voxel: Nyquist)
MIN_BINNED_PIXELS = 16  # a binned image keeps at least this many pixels along its shorter side


def footprint(model: mrcal.cameramodel, volume: Volume) -> float:
    """Size (m) of one pixel of `model` at the box's centre: distance / focal length (x)."""
    centre = 0.5 * (np.asarray(volume.lo) + np.asarray(volume.hi))
    return float(np.linalg.norm(centre - camera_center(model)) / model.intrinsics()[1][0])


def bin_image(image, f: int = 2, keep_dtype: bool = True) -> np.ndarray:
    """f x f binning (block mean) of an (H, W) or (H, W, C) image; odd edges (H % f rows, W % f columns)
    are cropped. keep_dtype: integer images come back rounded to their dtype; else float64 means."""
    a = np.asarray(image)
    if f == 1:
        return a
    H, W = (a.shape[0] // f) * f, (a.shape[1] // f) * f
    m = a[:H, :W].astype(float).reshape(H // f, f, W // f, f, *a.shape[2:]).mean(axis=(1, 3))
    if keep_dtype and np.issubdtype(a.dtype, np.integer):
        return np.rint(m).astype(a.dtype)
    return m if not keep_dtype else m.astype(a.dtype)


def binned_model(model: mrcal.cameramodel, f: int = 2) -> mrcal.cameramodel:
    """The mrcal model of an f x f binned image (bin_image): focal lengths / f, centre to the binned pixel
    grid (pixel centres at integers: c' = (c + 0.5) / f - 0.5), same distortion (it acts on normalized
    coordinates) and pose."""
    if f == 1:
        return model
    lensmodel, intr = model.intrinsics()
    intr = np.array(intr, float)
    intr[:2] /= f
    intr[2:4] = (intr[2:4] + 0.5) / f - 0.5
    W, H = (int(v) for v in model.imagersize())
    return mrcal.cameramodel(
        intrinsics=(lensmodel, intr), imagersize=np.array([W // f, H // f]), rt_cam_ref=model.rt_cam_ref()
    )


def auto_factor(model: mrcal.cameramodel, volume: Volume, pixels_per_voxel: float = PIXELS_PER_VOXEL) -> int:
    """The binning factor that makes one binned pixel about voxel / pixels_per_voxel at the box centre
    (module docstring), at least 1 and leaving MIN_BINNED_PIXELS along the image's shorter side."""
    f = max(1, int(round(float(volume.voxel.min()) / (pixels_per_voxel * footprint(model, volume)))))
    return max(1, min(f, int(min(model.imagersize())) // MIN_BINNED_PIXELS))


def factors(binning, cameras: dict, volume: Volume) -> dict[str, int]:
    """Per-camera factors from reconstruct's `binning`: 'auto' (PIXELS_PER_VOXEL), 'auto:P' (P binned pixels
    a voxel, P > 0), one int for every camera, or name -> int."""
    if isinstance(binning, str):
        head, _, ppv_text = binning.partition(":")
        try:
            ppv = float(ppv_text) if ppv_text else PIXELS_PER_VOXEL
        except ValueError:
            ppv = -1.0
        if head != "auto" or not ppv > 0:
            raise OptionError(
                f"binning {binning!r}: expected 'auto', 'auto:P' (P > 0 pixels a voxel), an integer >= 1 "
                "or camera name -> integer"
            )
        return {n: auto_factor(m, volume, ppv) for n, m in cameras.items()}
    given = binning if isinstance(binning, dict) else {n: binning for n in cameras}
    out = {}
    for n, m in cameras.items():
        f = given.get(n, 1)
        if isinstance(f, bool) or not isinstance(f, (int, np.integer)) or f < 1:
            raise OptionError(f"binning {f!r} for camera {n}: expected an integer >= 1")
        if f > min(int(v) for v in m.imagersize()):
            raise OptionError(f"binning {f} for camera {n} is larger than its image {tuple(m.imagersize())}")
        out[n] = int(f)
    return out


def match(images: dict, cameras: dict, volume: Volume, binning="auto", background=0.0):
    """Bin images, models and per-camera background images by `factors(binning, ...)`.

    Returns (images, cameras, background, factors): images as float64 block means where binned (the
    mean of 8-bit pixels keeps their sub-DN information), unchanged where the factor is 1.
    """
    fs = factors(binning, cameras, volume)
    for n, m in cameras.items():
        W, H = (int(v) for v in m.imagersize())
        if np.shape(images[n])[:2] != (H, W):
            raise InputError(f"camera {n}: image shape {np.shape(images[n])} does not match its model ({W}x{H})")
    imgs = {n: bin_image(images[n], fs[n], keep_dtype=False) for n in images}
    cams = {n: binned_model(cameras[n], fs[n]) for n in cameras}
    if isinstance(background, dict):
        background = {
            n: (bin_image(b, fs[n], keep_dtype=False) if np.ndim(b) >= 2 else b) for n, b in background.items()
        }
    return imgs, cams, background, fs


def slice_count(cameras: dict, volume: Volume) -> int:
    """Slices for the (binned) cameras: one per voxel plane (volume.shape[0]), or fewer where the coarsest
    camera's pixel at the box centre is taller than a voxel (one slice per such pixel over the box's height,
    at least 4)."""
    Z = volume.shape[0]
    coarsest = max(footprint(m, volume) for m in cameras.values())
    height = volume.hi[2] - volume.lo[2]
    return int(min(Z, max(4, math.ceil(height / coarsest))))
