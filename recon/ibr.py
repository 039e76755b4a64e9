"""Image-based rendering of a reconstruction (thesis §5.4): the input images warped through the density.

Ray tracing a reconstruction (recon.render, Eq. 5.9) forgets what the input images know. Here each input
view's pixels, transformed to line integrals L = sigma_t ∫rho ds by Eqs. 5.4 / 5.6 (recon.imaging, one
implementation of the physics, with its saturation and below-background rule), are redistributed along
their rays in proportion to the reconstructed density, and a novel ray sums the pieces it meets:

- MLVR (§5.4.1, after Mueller et al.): per input view, K planes perpendicular to its optical axis
  (camera-frame depth z = d_k, uniform over the box's depth range; default K = the box's depth in pixels at
  its centre, i.e. layers one pixel footprint apart: "as many layers as the image has pixels"). Layer k
  holds, on the input's pixel grid, D_k(p) = L(p) w_k(p) v_z(p) / Δd, w_k the share of rho at the ray's
  k-th plane crossing (w_k ∝ rho(X_k(p)), Σ_k w_k = 1) and v_z the ray's cosine to the axis: a density per
  unit depth, so a novel ray u crossing plane k gets D_k(p(Y_k)) Δd / |u_z| (its own path through the
  slab), with p(Y_k) the input pixel its crossing projects to and D_k interpolated there by cubic splines
  (scipy.ndimage, order 3, as the thesis). At the input view itself this is L(p) Σ w_k = L(p) exactly.
- Volumetric LDI (§5.4.2): per input pixel `layers` billboards. The ray's density samples (the MLVR
  planes) are cut into `layers` runs of equal density mass; each billboard sits at its run's mass-weighted
  mean depth (the depths that contribute most) and carries the run's share a_j of L(p). A billboard is a
  plate of the pixel's cross-section A = r^2 Ω_in(p) (r its distance, Ω_in the pixel's solid angle), i.e.
  a point mass a_j A; splatted into a novel pixel q it adds a_j A / (r_n^2 Ω_n(q)) (mass per unit
  cross-section of the novel pixel's ray tube), spread by a tent kernel as wide as its projected
  footprint (at least bilinear). Exact at the input view (the billboard lands on its own pixel).
- View blending (§5.4.1, last paragraph): the input views that neighbour the novel one, chosen by a
  Delaunay triangulation of the camera directions seen from the box's centre, parametrized by
  (azimuth about the world z axis, elevation), with azimuths unwrapped around the novel view's so that a
  ring of cameras needs no seam. The novel direction's triangle gives three views; outside the hull, the
  hull edge whose farther end is nearest (in angle) gives two; when the directions are (nearly) one ring --
  their elevations spread less than a quarter of the median azimuth gap, where Delaunay would make slivers
  -- or there are two inputs, the two views bracketing the novel azimuth (or, beyond the ends of an arc,
  the end view and its neighbour). Weights are inverse angular distances (normalized); a view at angle 0
  gets weight 1 alone, so an input view is reproduced exactly. The warped line integrals are blended and
  converted back to intensity by Eq. 5.5 over the novel view's background.

Rules: rays whose chord holds no reconstructed density but whose pixel shows fire spread it uniformly over
their in-box samples (over the whole depth range if the ray misses the box), so every input pixel is
reproduced; the blended L is clamped at 0 (cubic overshoot). Colour: one set of layer weights from the
channels' summed density, each channel's own L distributed by them (exact per channel at the inputs).
Saturated pixels enter at the transform's L_max, so an input view comes back clamped to [I_bg, I_max].
"""

from __future__ import annotations

import dataclasses

import mrcal
import numpy as np
import scipy.ndimage
import scipy.spatial

from . import imaging
from ._kernels.splats import _ldi_runs, _splat_billboards, _to_camera
from .cache import Cache
from .errors import OptionError
from .geometry import Volume, camera_center
from .render import render_image

METHODS = ("ray", "mlvr", "ldi")
LDI_LAYERS = (3, 5, 10, 25, 100)  # the thesis's Table 5.3
DEFAULT_LDI_LAYERS = 10
_CHUNK = 16  # MLVR planes projected at once
_PAD = 4  # zero pixels around each MLVR layer, beyond the cubic spline's reach from [-2, W + 1]


@dataclasses.dataclass
class InputViews:
    """What a reconstruction was made from: raw images (name -> (H, W) or (H, W, C)), their mrcal models,
    background (scalar, or name -> image, Eq. 5.6), I_inf (scalar or (C,)) and the saturation margin eps."""

    images: dict
    cameras: dict
    background: object = 0.0
    I_inf: object = None
    eps: float | None = None


def check_method(method: str, layers) -> None:
    """OptionError (a ValueError; one line) unless method is one of METHODS and layers is None or a positive integer."""
    if method not in METHODS:
        raise OptionError(f"unknown rendering method {method!r}; choose from {', '.join(METHODS)}")
    if layers is not None:
        if method == "ray":
            raise OptionError("layers applies to the mlvr and ldi methods, not to ray tracing")
        if isinstance(layers, bool) or not isinstance(layers, (int, np.integer)) or layers <= 0:
            raise OptionError(f"layers must be a positive integer, got {layers!r}")


def _check_model(model) -> None:
    if not isinstance(model, mrcal.cameramodel):
        raise OptionError(f"the camera must be an mrcal.cameramodel, got {type(model).__name__}")


# ------------------------------------------------------------------------------------------ geometry

_omega_cache = Cache(16)  # per intrinsics and image size


def pixel_solid_angles(model: mrcal.cameramodel) -> np.ndarray:
    """Solid angle (sr) of every pixel, (H, W): the spherical quad of its four corner rays (mrcal.unproject),
    as half the cross product of its diagonals. Depends on the intrinsics only; cached."""
    lensmodel, intr = model.intrinsics()
    W, H = (int(v) for v in model.imagersize())
    key = (lensmodel, np.asarray(intr, float).tobytes(), W, H)

    def make():
        u, v = np.meshgrid(np.arange(W + 1) - 0.5, np.arange(H + 1) - 0.5)
        r = mrcal.unproject(np.ascontiguousarray(np.stack([u, v], -1), dtype=float), lensmodel, intr, normalize=True)
        cross = np.cross(r[1:, 1:] - r[:-1, :-1], r[:-1, 1:] - r[1:, :-1])
        return 0.5 * np.linalg.norm(cross, axis=-1)

    return _omega_cache.get(key, make)


_ray_cache = Cache(16)  # per intrinsics and image size


def _camera_rays(model: mrcal.cameramodel) -> np.ndarray:
    """Unit camera-frame rays (H * W, 3) of every pixel centre (mrcal.unproject, as geometry.pixel_rays);
    cached per intrinsics."""
    lensmodel, intr = model.intrinsics()
    W, H = (int(v) for v in model.imagersize())
    key = (lensmodel, np.asarray(intr, float).tobytes(), W, H)

    def make():
        u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
        return mrcal.unproject(np.stack([u.ravel(), v.ravel()], axis=1), lensmodel, intr, normalize=True)

    return _ray_cache.get(key, make)


class _View:
    """One camera's geometry: R (3, 3) world -> camera, t (3,), centre (3,) m, pixel solid angles (H, W);
    on demand its unit world rays (H * W, 3) and their cosines to the optical axis v_z (H * W,)."""

    def __init__(self, model: mrcal.cameramodel):
        Rt = mrcal.Rt_from_rt(np.asarray(model.rt_cam_ref(), float))
        self.model, self.R, self.t = model, Rt[:3], Rt[3]
        self.centre = camera_center(model)
        self.omega = pixel_solid_angles(model)
        self._rays: np.ndarray | None = None
        self._v_z: np.ndarray | None = None

    @classmethod
    def of(cls, model: mrcal.cameramodel) -> _View:
        return cls(model)

    def _rays_and_v_z(self) -> tuple[np.ndarray, np.ndarray]:
        if self._rays is None or self._v_z is None:
            v_cam = _camera_rays(self.model)
            self._rays, self._v_z = v_cam @ self.R, v_cam[:, 2].copy()
        return self._rays, self._v_z

    @property
    def rays(self) -> np.ndarray:
        return self._rays_and_v_z()[0]

    @property
    def v_z(self) -> np.ndarray:
        return self._rays_and_v_z()[1]

    @property
    def shape(self) -> tuple[int, int]:
        W, H = (int(v) for v in self.model.imagersize())
        return H, W

    def to_camera(self, points) -> np.ndarray:
        return points @ self.R.T + self.t

    def project_camera(self, p_cam) -> np.ndarray:
        return mrcal.project(np.ascontiguousarray(p_cam), *self.model.intrinsics())

    def depth_range(self, volume: Volume) -> tuple[float, float]:
        """Camera-frame depths (m) spanned by the box's corners, the near one at least 1 mm."""
        corners = np.array(np.meshgrid(*zip(volume.lo, volume.hi), indexing="ij")).reshape(3, -1).T
        z = self.to_camera(corners)[:, 2]
        return max(float(z.min()), 1e-3), max(float(z.max()), 2e-3)

    def default_layers(self, volume: Volume) -> int:
        """The box's depth along the optical axis in pixel footprints at the box's centre (at least 2)."""
        centre = 0.5 * (np.asarray(volume.lo) + np.asarray(volume.hi))
        p = self.to_camera(centre[None])
        H, W = self.shape
        q = self.project_camera(p)[0]
        i, j = int(np.clip(round(q[1]), 0, H - 1)), int(np.clip(round(q[0]), 0, W - 1))
        footprint = float(np.linalg.norm(p)) * np.sqrt(self.omega[i, j])
        d0, d1 = self.depth_range(volume)
        return max(int(np.ceil((d1 - d0) / footprint)), 2)


def _sample_weights(view: _View, pix: np.ndarray, rho: np.ndarray, volume: Volume, depths: np.ndarray) -> np.ndarray:
    """w (K, P) float64: rho (trilinear, 0 outside the box) where pixel pix[i]'s ray crosses plane d_k, each
    column normalized to sum 1; a column without density gets its in-box samples (else all) uniformly."""
    dirs = view.rays[pix] / view.v_z[pix, None]  # advancing depth by 1 along the ray
    lo, voxel = np.asarray(volume.lo), volume.voxel
    w = np.empty((len(depths), len(pix)))
    inside = np.zeros((len(depths), len(pix)), bool)
    for a in range(0, len(depths), _CHUNK):
        d = depths[a : a + _CHUNK]
        pts = view.centre + d[:, None, None] * dirs[None]  # (k, P, 3)
        idx = ((pts - lo) / voxel - 0.5)[..., ::-1]
        w[a : a + len(d)] = scipy.ndimage.map_coordinates(
            rho, idx.reshape(-1, 3).T, order=1, mode="constant", cval=0.0
        ).reshape(len(d), -1)
        inside[a : a + len(d)] = np.all((pts >= lo) & (pts <= np.asarray(volume.hi)), axis=-1)
    w = np.clip(w, 0.0, None)
    total = w.sum(axis=0)
    empty = total <= 0
    if empty.any():
        fallback = inside[:, empty].astype(float)
        fallback[:, fallback.sum(axis=0) == 0] = 1.0
        w[:, empty] = fallback
        total[empty] = fallback.sum(axis=0)
    return w / total


# ------------------------------------------------------------------------------------------- blending


def view_directions(cameras: list[mrcal.cameramodel], volume: Volume) -> np.ndarray:
    """Unit directions (n, 3) from the box's centre to each camera's centre."""
    centre = 0.5 * (np.asarray(volume.lo) + np.asarray(volume.hi))
    d = np.array([camera_center(m) - centre for m in cameras], float)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def blend_weights(directions, novel) -> tuple[np.ndarray, np.ndarray]:
    """(indices, weights) of the input views to blend for a novel direction (see the module docstring).

    directions: (n, 3) unit camera directions from the box's centre; novel: (3,) unit. Weights sum to 1.
    """
    d = np.asarray(directions, float)
    u = np.asarray(novel, float)
    u = u / np.linalg.norm(u)
    ang = 2.0 * np.arcsin(np.clip(0.5 * np.linalg.norm(d - u, axis=1), 0.0, 1.0))  # exact near 0
    n = len(d)
    if n == 0:
        raise OptionError("no input views to blend")
    nearest = int(np.argmin(ang))
    if n == 1 or ang[nearest] < 1e-9:
        return np.array([nearest]), np.array([1.0])
    az_n = np.arctan2(u[1], u[0])
    az = np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - az_n)))  # unwrapped around the novel azimuth
    el = np.arcsin(np.clip(d[:, 2], -1, 1))
    pts = np.stack([az, el], axis=1)
    x = np.array([0.0, np.arcsin(np.clip(u[2], -1, 1))])
    chosen = None
    gaps = np.diff(np.sort(az))
    ring = np.ptp(el) <= 0.25 * float(np.median(gaps)) if n >= 3 else True  # slivers: treat as one ring
    if not ring:
        try:
            tri = scipy.spatial.Delaunay(pts)
        except scipy.spatial.QhullError:  # collinear in (azimuth, elevation)
            tri = None
        if tri is not None:
            s = int(tri.find_simplex(x))
            if s >= 0:
                chosen = tri.simplices[s]
            else:  # the nearest edge of the hull: the one whose farther end is nearest
                edges = tri.convex_hull
                chosen = edges[int(np.argmin(np.maximum(ang[edges[:, 0]], ang[edges[:, 1]])))]
    if chosen is None:  # two views, or one ring: the two bracketing the novel azimuth
        left, right = np.flatnonzero(az <= 0), np.flatnonzero(az > 0)
        if len(left) and len(right):
            chosen = np.array([left[np.argmax(az[left])], right[np.argmin(az[right])]])
        else:
            order = np.argsort(np.abs(az))
            chosen = order[:2]
    chosen = np.asarray(chosen)
    w = 1.0 / ang[chosen]
    return chosen, w / w.sum()


# -------------------------------------------------------------------------------------------- renderer

MAX_SPLAT_HALF_WIDTH = 16.0  # pixels: a billboard right in front of a novel camera is not spread wider


class ImageBasedRenderer:
    """Warps input views through a density (thesis §5.4). Built once per reconstruction; per-view MLVR
    layers and LDI billboards are made on first use and kept, so a turntable pays for them once.

    density: (Z, Y, X) or (Z, Y, X, C) rho on `volume`'s voxel centres; sigma_t (1/m); views: InputViews
    (I_inf and eps default to recon.api's rules for the images' dtype).
    """

    def __init__(self, density, volume: Volume, sigma_t: float, views: InputViews):
        rho = np.asarray(density, np.float32)
        names = sorted(views.images)
        if not names:
            raise OptionError("image-based rendering needs the reconstruction's input images; it keeps none")
        missing = [n for n in names if n not in views.cameras]
        if missing:
            raise OptionError(f"no camera model for input view {', '.join(missing)}")
        first = np.asarray(views.images[names[0]])
        self.channels = 1 if first.ndim == 2 else first.shape[2]
        if (
            rho.shape[:3] != volume.shape
            or rho.ndim not in (3, 4)
            or (rho.ndim == 4) != (self.channels > 1)
            or (rho.ndim == 4 and rho.shape[3] != self.channels)
        ):
            raise OptionError(
                f"density shape {rho.shape} does not match the volume {volume.shape} with "
                f"{self.channels} channel(s) of input images"
            )
        self.density, self.volume, self.sigma_t = rho, volume, float(sigma_t)
        I_inf = imaging.default_I_inf(first) if views.I_inf is None else views.I_inf
        self.I_inf = np.broadcast_to(np.asarray(I_inf, float), (self.channels,)).copy()
        self.eps = imaging.default_eps(first, float(self.I_inf.min())) if views.eps is None else float(views.eps)
        self.weight_density = rho if rho.ndim == 3 else rho.sum(axis=-1)
        self.names = names
        self.views = {n: _View.of(views.cameras[n]) for n in names}
        self.L = {}  # name -> (H * W, C) line integrals (Eqs. 5.4 / 5.6)
        for n in names:
            img = np.asarray(views.images[n])
            H, W = self.views[n].shape
            if img.shape[:2] != (H, W) or (img.ndim == 3) != (self.channels > 1):
                raise OptionError(f"input view {n}: image shape {img.shape} does not match its model ({W}x{H})")
            img = img.reshape(H, W, self.channels)
            bg = views.background[n] if isinstance(views.background, dict) else views.background
            bg = np.asarray(0.0 if bg is None else bg, float)
            self.L[n] = np.stack(
                [
                    imaging.to_line_integral(img[..., c], self.I_inf[c], bg[..., c] if bg.ndim == 3 else bg, self.eps)[
                        0
                    ].ravel()
                    for c in range(self.channels)
                ],
                axis=-1,
            )
        self.directions = view_directions([views.cameras[n] for n in names], volume)
        self._mlvr: dict = {}
        self._ldi: dict = {}
        self._depths: dict = {}
        self._novel: dict = {}

    # ------------------------------------------------------------------ per input view, built once
    def layer_depths(self, name: str, n: int | None = None) -> np.ndarray:
        """Depths (K,) m of view `name`'s planes: uniform midpoints over the box's depth range."""
        v = self.views[name]
        k = v.default_layers(self.volume) if n is None else int(n)
        d0, d1 = v.depth_range(self.volume)
        return d0 + (np.arange(k) + 0.5) * (d1 - d0) / k

    def _weights(self, name: str, n: int | None):
        key = (name, n)
        if key not in self._depths:
            depths = self.layer_depths(name, n)
            pix = np.flatnonzero(np.any(self.L[name] > 0, axis=1))
            w = _sample_weights(self.views[name], pix, self.weight_density, self.volume, depths)
            self._depths = {k: v for k, v in self._depths.items() if k[0] != name}  # one sampling per view kept
            self._depths[key] = (depths, pix, w)
        return self._depths[key]

    def mlvr_layers(self, name: str, layers: int | None = None):
        """(depths (K,), plane spacing (m), cubic-spline coefficients (K, C, H + 8, W + 8) float32 of D_k on the
        input's pixel grid padded by _PAD zeros) of view `name` (module docstring)."""
        key = (name, layers)
        if key not in self._mlvr:
            v = self.views[name]
            H, W = v.shape
            depths, pix, w = self._weights(name, layers)
            dd = (
                (depths[-1] - depths[0]) / max(len(depths) - 1, 1)
                if len(depths) > 1
                else float(np.subtract(*v.depth_range(self.volume)[::-1]))
            )
            coef = np.zeros((len(depths), self.channels, H * W), np.float32)
            scale = v.v_z[pix] / dd
            for c in range(self.channels):
                coef[:, c, pix] = w * (self.L[name][pix, c] * scale)[None]
            coef = np.pad(coef.reshape(len(depths), self.channels, H, W), ((0, 0), (0, 0), (_PAD, _PAD), (_PAD, _PAD)))
            for k in range(len(depths)):  # zeros beyond the image (it saw nothing there); interpolating splines
                for c in range(self.channels):
                    if coef[k, c].any():
                        coef[k, c] = scipy.ndimage.spline_filter(coef[k, c], order=3, mode="mirror", output=np.float64)
            self._mlvr[key] = (depths, dd, coef)
        return self._mlvr[key]

    def ldi_billboards(self, name: str, layers: int = DEFAULT_LDI_LAYERS):
        """Billboards of view `name`: world positions (M, 3) m, plate areas (M,) m^2, line-integral shares
        (M, C) (module docstring). Depth sampling: the MLVR planes at their default count."""
        key = (name, layers)
        if key not in self._ldi:
            v = self.views[name]
            depths, pix, w = self._weights(name, None)
            dep, share = _ldi_runs(w, depths, int(layers))
            keep = share > 0
            p_idx = np.broadcast_to(pix[:, None], share.shape)[keep]
            d = dep[keep]
            r = d / v.v_z[p_idx]  # distance from the camera centre
            pos = v.centre + r[:, None] * v.rays[p_idx]
            area = r**2 * v.omega.ravel()[p_idx]
            a = share[keep][:, None] * self.L[name][p_idx]
            self._ldi[key] = (pos, area, a)
        return self._ldi[key]

    # ------------------------------------------------------------------ per novel view
    def _novel_view(self, model: mrcal.cameramodel) -> _View:
        key = (
            model.intrinsics()[0],
            np.asarray(model.intrinsics()[1], float).tobytes(),
            np.asarray(model.rt_cam_ref(), float).tobytes(),
            tuple(int(v) for v in model.imagersize()),
        )
        if key not in self._novel:
            if len(self._novel) > 4:
                self._novel.clear()
            self._novel[key] = _View.of(model)
        return self._novel[key]

    def warp_mlvr(self, name: str, novel: _View, layers: int | None = None) -> np.ndarray:
        """View `name` warped into `novel` by MLVR: line integrals (H * W, C)."""
        depths, dd, coef = self.mlvr_layers(name, layers)
        v = self.views[name]
        o = v.to_camera(novel.centre[None])[0]
        u = novel.rays @ v.R.T  # novel rays in the input camera's frame
        uz = u[:, 2]
        ok = uz > 1e-12
        u, uz = u[ok], uz[ok]
        out = np.zeros((len(novel.rays), self.channels))
        acc = np.zeros((len(uz), self.channels))
        H, W = v.shape
        for a in range(0, len(depths), _CHUNK):
            d = depths[a : a + _CHUNK]
            live = [k for k in range(a, a + len(d)) if coef[k].any()]
            if not live:
                continue
            s = (depths[live][:, None] - o[2]) / uz[None]  # (k, P) distance along each ray to plane k
            front = s > 0
            pts = o + s[..., None] * u[None]
            q = v.project_camera(pts.reshape(-1, 3)).reshape(len(live), -1, 2)
            for j, k in enumerate(live):
                qq = q[j]
                good = (
                    front[j]
                    & np.all(np.isfinite(qq), axis=1)
                    & (qq[:, 0] > -2)
                    & (qq[:, 0] < W + 1)
                    & (qq[:, 1] > -2)
                    & (qq[:, 1] < H + 1)
                )
                if not good.any():
                    continue
                for c in range(self.channels):
                    acc[good, c] += scipy.ndimage.map_coordinates(
                        coef[k, c], [qq[good, 1] + _PAD, qq[good, 0] + _PAD], order=3, prefilter=False, mode="mirror"
                    )
        out[ok] = acc * (dd / uz)[:, None]
        return out

    def warp_ldi(self, name: str, novel: _View, layers: int = DEFAULT_LDI_LAYERS) -> np.ndarray:
        """View `name` warped into `novel` by splatting its billboards: line integrals (H * W, C)."""
        pos, area, a = self.ldi_billboards(name, layers)
        H, W = novel.shape
        out = np.zeros((H, W, self.channels))
        p = _to_camera(pos, novel.R, novel.t)
        q = novel.project_camera(p)  # points behind the camera are skipped in the splat
        _splat_billboards(p, q, area, a, novel.omega, MAX_SPLAT_HALF_WIDTH, out)
        return out.reshape(H * W, self.channels)

    def line_integrals(self, model: mrcal.cameramodel, method: str = "ldi", layers: int | None = None) -> np.ndarray:
        """Blended warped line integrals (H, W, C) of the novel camera `model` (method 'mlvr' or 'ldi')."""
        _check_model(model)
        check_method(method, layers)
        if method == "ray":
            raise OptionError("line_integrals blends warped views: use method 'mlvr' or 'ldi'")
        novel = self._novel_view(model)
        centre = 0.5 * (np.asarray(self.volume.lo) + np.asarray(self.volume.hi))
        idx, wts = blend_weights(self.directions, novel.centre - centre)
        H, W = novel.shape
        L = np.zeros((H * W, self.channels))
        for i, wt in zip(idx, wts):
            n = self.names[i]
            L += wt * (
                self.warp_mlvr(n, novel, layers)
                if method == "mlvr"
                else self.warp_ldi(n, novel, DEFAULT_LDI_LAYERS if layers is None else layers)
            )
        return np.clip(L, 0.0, None).reshape(H, W, self.channels)

    def render(
        self, model: mrcal.cameramodel, method: str = "ldi", layers: int | None = None, background=0.0
    ) -> np.ndarray:
        """Image (H, W) or (H, W, C) float64 in the input's intensity units (Eq. 5.5 over `background`,
        scalar or (H, W)[, C]). method 'ray' ray-traces the density (recon.render) instead."""
        _check_model(model)
        check_method(method, layers)
        bg = np.asarray(0.0 if background is None else background, float)
        if method == "ray":
            rho = self.density if self.density.ndim == 4 else self.density[..., None]
            img = np.stack(
                [
                    render_image(
                        rho[..., c],
                        self.volume,
                        model,
                        self.sigma_t,
                        float(self.I_inf[c]),
                        bg[..., c] if bg.ndim == 3 else bg,
                    )
                    for c in range(self.channels)
                ],
                -1,
            )
        else:
            L = self.line_integrals(model, method, layers)
            img = np.stack(
                [
                    imaging.forward(L[..., c], float(self.I_inf[c]), bg[..., c] if bg.ndim == 3 else bg)
                    for c in range(self.channels)
                ],
                -1,
            )
        return img[..., 0] if self.channels == 1 else img


def render_reconstruction(
    rec, model: mrcal.cameramodel, method: str = "ldi", layers: int | None = None, shape=None, background=None
) -> np.ndarray:
    """recon.api.Reconstruction.render's image-based path: warps `rec.inputs` (the images it was made from)
    through rec.density(shape); the renderer is kept in `rec.renderers` (a recon.cache.Cache(1) keyed by shape),
    so a turntable builds its layers once and another shape replaces it."""
    _check_model(model)
    check_method(method, layers)
    bg = rec.background if background is None else background
    if method == "ray":
        return rec.render(model, shape, bg)
    if getattr(rec, "inputs", None) is None:
        raise OptionError("this reconstruction keeps no input images: image-based rendering needs them")
    key = None if shape is None else tuple(shape)

    def make() -> ImageBasedRenderer:
        vol = rec.volume if shape is None else rec.volume.with_shape(shape)
        return ImageBasedRenderer(rec.density(vol.shape), vol, rec.sigma_t, rec.inputs)

    if key not in rec.renderers:
        rec.renderers.clear()  # the old shape's layers go before the new ones are built, not after
    return rec.renderers.get(key, make).render(model, method, layers, bg)
