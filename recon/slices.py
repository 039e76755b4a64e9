"""Slice geometry: which image samples see which lines of a slice plane z = const (thesis §5.3, 'hybrid').

For a perspective camera with optical centre C, the rays that meet slice z0 inside the box form a fan
about C's foot point c = (Cx, Cy). We sample that fan at fixed angles (the same for every slice of one
camera, so that adjacent slices' samples correspond, as the coherence smoothing of Eq. 5.10 needs),
place the sample point P on the slice plane, and read the image at mrcal.project(P). The ray C->P is
modelled by its 2D line c->P in the slice; its tilt out of the plane lengthens the path through density
by |P - C| / |P_xy - c|, which scales its row of the system matrix. Exact for rays in the plane (camera
at the slice's height); an approximation for tilted rays (density varying in z along the ray).
"""

from __future__ import annotations

import dataclasses

import mrcal
import numpy as np
import scipy.ndimage

from . import reuse
from .errors import InputError
from .geometry import Volume, camera_center, project


@dataclasses.dataclass
class SliceRays:
    """The rays of one camera in one slice: q lines, each with its image sample.

    origin: (2,) the fan's apex in the slice plane (camera centre's x, y), m.
    directions: (q, 2) unit directions in the plane; pixels: (q, 2) image coordinates (u, v);
    path_scale: (q,) 3D path length per unit length in the plane (>= 1); valid: (q,) inside the image.
    """

    origin: np.ndarray
    directions: np.ndarray
    pixels: np.ndarray
    path_scale: np.ndarray
    valid: np.ndarray


def fan_angles(model: mrcal.cameramodel, volume: Volume, pixel_step: float = 1.0) -> np.ndarray:
    """Ray angles (q,) about the camera's foot point covering the box's cross-section, spaced so
    neighbouring samples land about `pixel_step` pixels apart in the image at mid-height."""
    C = camera_center(model)
    lo, hi = np.asarray(volume.lo), np.asarray(volume.hi)
    if lo[0] <= C[0] <= hi[0] and lo[1] <= C[1] <= hi[1]:
        raise InputError(
            "slice mode needs every camera outside the volume's footprint in x, y "
            "(this one looks down or up through the slices)"
        )
    centre = 0.5 * (lo + hi)
    corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    ref = np.arctan2(*(centre[1::-1] - C[1::-1]))
    rel = np.angle(np.exp(1j * (np.arctan2(corners[:, 1] - C[1], corners[:, 0] - C[0]) - ref)))
    a0, a1 = ref + rel.min(), ref + rel.max()
    # Pixel length of the fan's arc through the box centre at mid-height.
    dist = np.hypot(*(centre[:2] - C[:2]))
    probe = np.linspace(a0, a1, 65)
    pts = np.stack([C[0] + dist * np.cos(probe), C[1] + dist * np.sin(probe), np.full(65, centre[2])], 1)
    px = project(model, pts)
    length = np.sum(np.linalg.norm(np.diff(px, axis=0), axis=1))
    n = max(int(np.ceil(length / pixel_step)) + 1, 2)
    return np.linspace(a0, a1, n)


def slice_rays(model: mrcal.cameramodel, volume: Volume, z: float, angles: np.ndarray) -> SliceRays:
    """The camera's rays in slice z (m) at the given fan angles (rad), sampled where they cross the box."""
    C = camera_center(model)
    lo, hi = np.asarray(volume.lo), np.asarray(volume.hi)
    centre = 0.5 * (lo + hi)
    dist = np.hypot(*(centre[:2] - C[:2]))
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    P = np.column_stack([C[:2] + dist * dirs, np.full(len(angles), z)])
    pixels = project(model, P)
    W, H = (int(v) for v in model.imagersize())
    valid = (pixels[:, 0] >= 0) & (pixels[:, 0] <= W - 1) & (pixels[:, 1] >= 0) & (pixels[:, 1] <= H - 1)
    valid &= np.all(np.isfinite(pixels), axis=1)
    path_scale = np.linalg.norm(P - C, axis=1) / np.linalg.norm(P[:, :2] - C[:2], axis=1)
    return SliceRays(C[:2].copy(), dirs, pixels, path_scale, valid)


def sample_image(image, pixels) -> np.ndarray:
    """Bilinear samples (q,) of a 2D image at pixel coordinates (q, 2) = (u, v)."""
    coords = np.asarray(pixels, float)[:, ::-1].T
    return scipy.ndimage.map_coordinates(np.asarray(image, float), coords, order=1, mode="nearest")


def interpolate_planes(planes, plane_z, z) -> np.ndarray:
    """Stack of slice planes (S, ...) at heights plane_z (S,) resampled linearly to heights z (Z,),
    held constant beyond the first and last plane: (Z, ...)."""
    planes, zk = np.asarray(planes), np.asarray(plane_z, float)
    if len(zk) == 1:
        return np.repeat(planes, len(z), axis=0)
    i = np.clip(np.searchsorted(zk, z) - 1, 0, len(zk) - 2)
    f = np.clip((z - zk[i]) / (zk[i + 1] - zk[i]), 0.0, 1.0).reshape(-1, *[1] * (planes.ndim - 1))
    return (1 - f) * planes[i] + f * planes[i + 1]


@dataclasses.dataclass
class SliceSystem:
    """The rays of one slice from every camera, stacked: thesis Eq. 5.9's rows for that slice.

    origins, directions: (q, 2) each ray's line in the slice plane (m, unit vectors); scale: (q,) path-length
    factor (>= 1); b: (q, C) optical depths (Eq. 5.4); camera: (q,) index into the sorted camera names;
    pixels: (q, 2) image coordinates (u, v) of each ray's sample.
    """

    origins: np.ndarray
    directions: np.ndarray
    scale: np.ndarray
    b: np.ndarray
    camera: np.ndarray
    pixels: np.ndarray

    def matrix(self, centres: np.ndarray, sigmas: np.ndarray):
        """The slice's system matrix (q, r) for blobs at centres (r, 2) m with sigmas (r,) m (Eq. 5.9); cached
        per process (recon.reuse), so the coarse pass's shared tiling is built once per recording."""
        return reuse.line_matrix(self, centres, sigmas)

    def camera_rays(self, index: int) -> tuple[SliceRays, np.ndarray]:
        """Camera `index`'s rows as (SliceRays with every ray valid, b (q_j, C)) for per-camera methods."""
        rows = self.camera == index
        n = int(rows.sum())
        origin = self.origins[rows][0] if n else np.zeros(2)
        return SliceRays(origin, self.directions[rows], self.pixels[rows], self.scale[rows], np.ones(n, bool)), self.b[
            rows
        ]


def _camera_slice_rays(model: mrcal.cameramodel, volume: Volume, zs) -> list[SliceRays]:
    """slice_rays of every height, the same fan (fan_angles) in each; cached per camera, box and heights."""

    def make() -> list[SliceRays]:
        angles = fan_angles(model, volume)
        return [slice_rays(model, volume, z, angles) for z in zs]

    return reuse.slice_rays(model, volume, zs, make)


def build_slice_systems(
    depth: dict, cameras: dict, volume: Volume, zs, smooth: int = 0, dropped: dict | None = None
) -> list[SliceSystem]:
    """Per-slice systems at heights zs (m) from optical-depth images: the one builder of Eq. 5.9's rows.

    Parameters
    ----------
    depth : dict
        name -> (H, W) or (H, W, C) optical depth (recon.imaging.to_line_integral).
    cameras : dict
        name -> mrcal.cameramodel; rows are stacked in sorted-name order.
    volume : Volume
        The box; each camera's fan covers its cross-section (fan_angles).
    zs : array_like
        (S,) slice heights, m.
    smooth : int
        d of the smoothing of b over 2d+1 slices with weights [0.5, 1, 0.5], normalized over the slices
        that exist (thesis Eqs. 5.10-5.11); 0 for none.
    dropped : dict or None
        name -> (H, W) bool of samples to leave out (saturated pixels under saturated='drop').

    Returns
    -------
    list of SliceSystem
        One per height; rays outside an image or dropped are not rows.
    """
    names = sorted(depth)
    per_cam = {}
    for n in names:
        d = depth[n] if np.ndim(depth[n]) == 3 else np.asarray(depth[n])[..., None]
        rays = _camera_slice_rays(cameras[n], volume, zs)
        angles = rays[0].directions if rays else np.zeros((0, 2))
        C = d.shape[2]
        b = np.full((len(zs), len(angles), C), np.nan)
        for s, r in enumerate(rays):
            v = r.valid
            b[s, v] = np.stack([sample_image(d[..., c], r.pixels[v]) for c in range(C)], axis=1)
            if dropped is not None:
                sat = sample_image(dropped[n].astype(float), r.pixels[v]) > 0
                b[s, np.nonzero(v)[0][sat]] = np.nan
        per_cam[n] = (rays, _smooth_slices(b, smooth) if smooth else b)
    systems = []
    for s in range(len(zs)):
        parts = []
        for ci, n in enumerate(names):
            rays, b = per_cam[n]
            r = rays[s]
            keep = np.isfinite(b[s, :, 0])
            parts.append(
                (
                    np.broadcast_to(r.origin, (keep.sum(), 2)),
                    r.directions[keep],
                    r.path_scale[keep],
                    b[s, keep],
                    np.full(keep.sum(), ci),
                    r.pixels[keep],
                )
            )
        systems.append(SliceSystem(*(np.concatenate(p) for p in zip(*parts))))
    return systems


def _smooth_slices(b: np.ndarray, smooth: int) -> np.ndarray:
    """b (S, q, C) averaged over 2*smooth+1 slices, weights [0.5, 1, 0.5] over the finite samples (Eq. 5.10)."""
    n = len(b)
    kernel = np.where(np.arange(-smooth, smooth + 1) == 0, 1.0, 0.5)
    num = np.zeros_like(b)
    den = np.zeros(b.shape[:2] + (1,))
    index = np.arange(n)[:, None, None]
    for off, kw in zip(range(-smooth, smooth + 1), kernel, strict=True):
        src = np.roll(b, -off, axis=0)
        ok = np.isfinite(src) & (index + off >= 0) & (index + off < n)
        num += np.where(ok, kw * src, 0.0)
        den += kw * ok[..., :1]
    return np.where(np.isfinite(b), num / np.maximum(den, 1e-300), np.nan)
