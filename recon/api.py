"""recon's Python API: images and camera models in, a blob density out (thesis Algorithm 2).

    result = recon.reconstruct(images, cameras, volume, I_inf=240.0)
    result.density()            # (Z, Y, X) on the volume's grid ((Z, Y, X, C) for colour)
    result.render(model)        # (H, W) image in the input's intensity units ((H, W, C) for colour)

`reconstruct` checks its options once (recon.options.ReconOptions), resolves 'auto' (recon.select) and
dispatches two-view methods (recon.twoview); the blob method then runs as named stages, each a function
of its inputs and outputs:

  check_images   the images as (H, W, C) arrays, checked against their models
  transform      step 1: optical depth per pixel (Eqs. 5.4 / 5.6) and the saturation mask; then
                 recon.slices.build_slice_systems: each slice's rays and right-hand side, optionally
                 smoothed over 2d+1 slices (Eqs. 5.10-5.11)
  tile           step 2: the uniform triangular tiling, spacing k sigma
  solve_slices   steps 3-4: each slice's system (Eq. 5.9) solved with x >= 0
  resample       steps 5-6: new blob positions from the result (by density or local variance, optionally
                 from adjacent slices too) and their sigmas; then solve_slices again, `resample_steps` times
  refine_stage   beyond the thesis: every weight re-fitted against the exact, tilted rays (recon.refine)
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from typing import Any, cast

import mrcal
import numpy as np

from . import (
    blobs,
    ibr,
    imaging,
    refine,
    render,
    resample,
    resolution,
    select,
    slices,
    solve,
    spacetime,
    twoview,
)
from . import (
    hull as visual_hull,
)
from .cache import Cache
from .errors import InputError
from .geometry import Volume, camera_center
from .imaging import default_eps, default_I_inf
from .options import COLOUR_MODES, ReconOptions
from .slices import SliceSystem

__all__ = [
    "reconstruct",
    "Reconstruction",
    "SliceSolution",
    "ReconOptions",
    "COLOUR_MODES",
    "default_I_inf",
    "default_eps",
    "pixel_footprint",
    "check_images",
    "transform",
    "tile",
    "Tiling",
    "solve_slices",
    "resample_blobs",
    "refine_stage",
]


@dataclasses.dataclass
class SliceSolution:
    """One slice z (m): blob centres (r, 2) m, sigmas (r,) m, weights (r,) or (r, C) of sigma_t * rho."""

    z: float
    centres: np.ndarray
    sigmas: np.ndarray
    weights: np.ndarray
    residual_rms: float  # RMS of A x - b over the slice's rays, optical-depth units


@dataclasses.dataclass
class Reconstruction:
    """A blob reconstruction: per-slice 2D Gaussian blobs (thesis §5.3) and what made them.

    Attributes
    ----------
    volume : Volume
        The box; density() samples its voxel centres.
    slices : list of SliceSolution
        In z order.
    sigma_t : float
        Extinction per unit density (1/m); weights are sigma_t * rho.
    I_inf : float or ndarray
        Intensity of an infinitely thick flame: scalar, or (C,) per channel (thesis §5.1).
    background : float
        The scalar background used for render() (0 when per-camera images were given).
    seconds : float
        Wall time of the reconstruction.
    options : dict
        The resolved options (ReconOptions.to_dict()) and what they led to: n_slices, blob_spacing,
        blobs_per_slice, eps, cameras, saturated_pixels, the refinement's exact_rms_before/after and,
        after 'auto', the candidates' held-out errors.
    resolved : ReconOptions or None
        The options as concrete values ('auto' and derived blob_spacing written back).
    inputs : recon.ibr.InputViews or None
        The images the reconstruction was made from, for render(method='mlvr' or 'ldi').
    renderers : recon.cache.Cache
        Not an argument: recon.ibr's ImageBasedRenderer of the last density shape rendered image-based
        (Cache(1) keyed by shape, None for the volume's own), so a turntable builds its layers once; a
        render at another shape replaces it.
    """

    volume: Volume
    slices: list[SliceSolution]
    sigma_t: float
    I_inf: np.ndarray | float
    background: float
    seconds: float
    options: dict
    resolved: ReconOptions | None = None
    inputs: ibr.InputViews | None = dataclasses.field(default=None, repr=False, compare=False)
    renderers: Cache = dataclasses.field(default_factory=lambda: Cache(1), init=False, repr=False, compare=False)

    @property
    def channels(self) -> int:
        """Number of colour channels C (1 for grey)."""
        w = self.slices[0].weights
        return 1 if w.ndim == 1 else w.shape[1]

    def density(self, shape: tuple[int, int, int] | None = None) -> np.ndarray:
        """The density rho on the box's voxel-centre grid, linear in z between slice planes.

        Parameters
        ----------
        shape : tuple of int, optional
            (Z, Y, X) of the grid; default the volume's.

        Returns
        -------
        ndarray
            (Z, Y, X) float32, or (Z, Y, X, C) for colour; rho >= 0 in 1/(sigma_t m) units (thesis Eq. 5.7:
            the blobs' sum divided by sigma_t).
        """
        vol = self.volume if shape is None else self.volume.with_shape(shape)
        xs, ys, zs = vol.axis("x"), vol.axis("y"), vol.axis("z")
        planes = np.stack([_slice_grid(s, xs, ys) for s in self.slices])  # (S, Y, X[, C])
        out = slices.interpolate_planes(planes, [s.z for s in self.slices], zs)
        return np.clip(out / self.sigma_t, 0, None).astype(np.float32)

    def render(
        self,
        model: mrcal.cameramodel,
        shape: tuple[int, int, int] | None = None,
        background: float | np.ndarray | None = None,
        method: str = "ray",
        layers: int | None = None,
    ) -> np.ndarray:
        """Image of the reconstruction in a camera: ray-traced (recon.render.render_image per channel), or
        the input images warped through the density (recon.ibr: 'mlvr' or 'ldi', thesis section 5.4).

        Parameters
        ----------
        model : mrcal.cameramodel
            The camera, world frame (m).
        shape : tuple of int, optional
            (Z, Y, X) of the density grid traced; default the volume's.
        background : float or ndarray, optional
            I_bg (scalar or (H, W)); default the reconstruction's scalar background.
        method : str, optional
            'ray' (default), 'mlvr' (multi-layer volume rendering, §5.4.1) or 'ldi' (volumetric layered
            depth images, §5.4.2); the image-based methods warp self.inputs and reproduce an input view.
        layers : int, optional
            Layers per input view: 'ldi' billboards per pixel (default 10), 'mlvr' planes (default: as many
            as the box is deep in the view's pixels).

        Returns
        -------
        ndarray
            (H, W) or (H, W, C) float64 intensities in the input's units (thesis Eq. 5.5).
        """
        if method != "ray" or layers is not None:
            return ibr.render_reconstruction(self, model, method, layers, shape, background)
        bg = self.background if background is None else background
        vol = self.volume if shape is None else self.volume.with_shape(shape)
        rho = self.density(vol.shape)
        if rho.ndim == 3:
            return render.render_image(rho, vol, model, self.sigma_t, float(self.I_inf), bg)
        I_inf = np.broadcast_to(self.I_inf, (rho.shape[-1],))
        return np.stack(
            [render.render_image(rho[..., c], vol, model, self.sigma_t, I_inf[c], bg) for c in range(rho.shape[-1])],
            axis=-1,
        )

    @property
    def n_blobs(self) -> int:
        """Total number of blobs over the slices."""
        return sum(len(s.sigmas) for s in self.slices)


def _slice_grid(s: SliceSolution, xs, ys) -> np.ndarray:
    if s.weights.ndim == 1:
        return blobs.evaluate_2d(s.centres, s.sigmas, s.weights, xs, ys)
    return np.stack(
        [blobs.evaluate_2d(s.centres, s.sigmas, s.weights[:, c], xs, ys) for c in range(s.weights.shape[1])], axis=-1
    )


def pixel_footprint(cameras: dict, volume: Volume) -> float:
    """The largest size (m) of one pixel at the volume's centre over the cameras (for the half-pixel floor)."""
    centre = 0.5 * (np.asarray(volume.lo) + np.asarray(volume.hi))
    return max(np.linalg.norm(centre - camera_center(m)) / m.intrinsics()[1][0] for m in cameras.values())


def _check_views(cameras: dict, volume: Volume) -> None:
    """Warn about degenerate view sets: one camera, or viewing directions within 2 degrees."""
    if len(cameras) == 1:
        warnings.warn("one camera: the reconstruction is a smeared back-projection along its rays", stacklevel=3)
        return
    centre = 0.5 * (np.asarray(volume.lo) + np.asarray(volume.hi))
    d = np.array([(centre - camera_center(m))[:2] for m in cameras.values()])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cos = np.abs(d @ d.T)[np.triu_indices(len(d), 1)]
    if np.all(cos > np.cos(np.radians(2.0))):
        warnings.warn("the cameras' views are nearly collinear: depth along them is unconstrained", stacklevel=3)


# ----------------------------------------------------------------------------------------- the entry


def reconstruct(
    images: dict,
    cameras: dict,
    volume: Volume,
    options: ReconOptions | dict | None = None,
    *,
    I_inf: float | np.ndarray | None = None,
    background: Any = 0.0,
    sigma_t: float = 1.0,
    eps: float | None = None,
    validation: dict | None = None,
    **overrides: Any,
) -> Reconstruction | twoview.TwoViewReconstruction | spacetime.VoxelResult:
    """Reconstruct a density from synchronized images (one timestep) by thesis Algorithm 2.

    Parameters
    ----------
    images : dict
        name -> (H, W) or (H, W, 3) array as captured (uint8, uint16 or float, intensity units).
    cameras : dict
        name -> mrcal.cameramodel in the world frame (metres, z up), at least the names of `images`.
    volume : Volume
        The box; slices are its z voxel centres unless n_slices is given.
    options : ReconOptions or dict, optional
        How to reconstruct (recon.options.ReconOptions; default recon.presets.BALANCED).
    I_inf : float or array_like, optional
        Intensity of infinitely thick fire, scalar or per channel (default: full scale + 1, thesis §5.1).
    background : float or dict, optional
        Scalar or name -> background image I_bg (Eq. 5.6); 0 (black) adds no background term.
    sigma_t : float, optional
        Extinction per unit density (1/m, Eq. 5.2); the density is returned as rho, not sigma_t * rho.
    eps : float, optional
        Saturation margin, I_max = I_inf - eps (thesis: 1 DN); default 1 DN for integer images and
        I_inf / 256 for float images (the thesis's 8-bit ratio).
    validation : dict, optional
        name -> (image, model) of held-out cameras that score 'auto' candidates (recon.select); without
        them 'auto' holds out each input camera in turn.
    **overrides
        ReconOptions fields (k, blobs_per_ray, resample_steps, solver, refine_iterations, ...) over `options`.

    Returns
    -------
    Reconstruction or recon.twoview.TwoViewReconstruction
        The latter for the two-view methods (thesis §5.2.2).

    Raises
    ------
    OptionError, InputError (ValueErrors, recon.errors)
        A bad option (one line naming it), float images without I_inf or 'auto' with neither validation
        cameras nor three input cameras (OptionError); no images, a camera without a model or an image
        whose shape does not match its model (InputError).

    References
    ----------
    Hasinoff (2002), ch. 5: Eqs. 5.4/5.6 (transform), 5.9 (slice system), 5.10-5.11 (smoothing),
    Algorithm 2 (steps 1-6), §5.3.7 (colour), §5.2.2 (two views).
    """
    t_start = time.perf_counter()
    opts = ReconOptions.build(options, **overrides)
    scene = dict(I_inf=I_inf, background=background, sigma_t=sigma_t, eps=eps)
    if opts.auto_keys:
        return _reconstruct_auto(images, cameras, volume, opts, scene, validation, t_start)
    if opts.method in twoview.METHODS:
        return twoview.reconstruct_two_view(images, cameras, volume, opts.method, **scene)
    if opts.method == "voxels":
        return _reconstruct_voxels(images, cameras, volume, opts, I_inf, background, sigma_t)
    names, cams = _cameras_of(images, cameras, volume)
    first = np.asarray(images[names[0]])
    n_channels = 1 if first.ndim == 2 else first.shape[2]
    if opts.colour == "per-channel" and n_channels > 1:
        result = _reconstruct_per_channel(images, cams, volume, opts, scene, n_channels, t_start)
    else:
        I_c = np.broadcast_to(np.asarray(default_I_inf(first) if I_inf is None else I_inf, float), (n_channels,))
        eps = default_eps(first, float(I_c.min())) if eps is None else eps
        result = _reconstruct_blobs(
            check_images(images, cams), cams, volume, opts, I_c, background, float(sigma_t), eps, t_start
        )
    # what recon.ibr warps: the images as given (before any binning), at their own models
    result.inputs = ibr.InputViews({n: images[n] for n in names}, cams, background, result.I_inf, eps)
    return result


def _cameras_of(images: dict, cameras: dict, volume: Volume) -> tuple[list[str], dict]:
    """The images' names (sorted) and their models, checked: some images, a model each, views of the box."""
    names = sorted(images)
    if not names:
        raise InputError("no images to reconstruct from")
    missing = [n for n in names if n not in cameras]
    if missing:
        raise InputError(f"no camera model for {', '.join(missing)}")
    cams = {n: cameras[n] for n in names}
    _check_views(cams, volume)
    return names, cams


def _reconstruct_voxels(images, cameras, volume, opts, I_inf, background, sigma_t) -> spacetime.VoxelResult:
    """One timestep by recon.spacetime (poses refined on it alone when opts.pose_rounds > 0)."""
    names = sorted(images)
    if not names or any(np.ndim(images[n]) != 2 for n in names):
        raise InputError("method voxels needs grey (H, W) images of at least one camera")
    first = np.asarray(images[names[0]])
    I = float(default_I_inf(first) if I_inf is None else I_inf)
    frames = [{n: images[n] for n in names}]
    t0 = time.perf_counter()
    res = spacetime.reconstruct_sequence(
        frames, {n: cameras[n] for n in names}, volume, opts, I_inf=I, sigma_t=float(sigma_t), background=background
    )[0]
    res.seconds = time.perf_counter() - t0  # pose refinement and model selection included
    return res


def _reconstruct_auto(
    images, cameras, volume, opts, scene, validation, t_start
) -> Reconstruction | twoview.TwoViewReconstruction | spacetime.VoxelResult:
    """'auto' options: score recon.select's candidates on held-out cameras (coarse: at most 16 slices),
    reconstruct with the best one written back, and record the table in options['auto']."""
    candidates = select.candidate_grid(opts.to_dict(), n_cameras=len(images))
    quick = opts.replace(n_slices=min(opts.n_slices or volume.shape[0], 16))

    def fit(imgs, cams, **cand):
        return reconstruct(imgs, cams, volume, quick.replace(**cand), **scene)

    table = select.cross_validate(fit, images, cameras, volume, candidates, validation)
    best = min(table, key=lambda row: row[1])[0]
    result = reconstruct(images, cameras, volume, opts.replace(**best), **scene)
    result.options["auto"] = [{**cand, "heldout_rel_rmse": err} for cand, err in table]
    result.seconds = time.perf_counter() - t_start
    return result


def _reconstruct_per_channel(images, cams, volume, opts, scene, n_channels, t_start) -> Reconstruction:
    """colour='per-channel': each channel reconstructed alone (its own blobs), then merged."""
    names = sorted(cams)
    first = np.asarray(images[names[0]])
    I_inf = scene["I_inf"]
    I_c = np.broadcast_to(default_I_inf(first) if I_inf is None else np.asarray(I_inf, float), (n_channels,))
    one = opts.replace(colour="shared")
    parts = [
        cast(  # colour 'shared' with method 'blobs': always a blob Reconstruction
            Reconstruction,
            reconstruct(
                {n: np.asarray(images[n])[..., c] for n in names},
                cams,
                volume,
                one,
                **{**scene, "I_inf": float(I_c[c]), "background": _channel(scene["background"], c)},
            ),
        )
        for c in range(n_channels)
    ]
    return _merge_channels(parts, time.perf_counter() - t_start)


def _reconstruct_blobs(
    images: dict,
    cams: dict,
    volume: Volume,
    opts: ReconOptions,
    I_c: np.ndarray,
    background,
    sigma_t: float,
    eps: float,
    t_start: float,
) -> Reconstruction:
    """Algorithm 2 on checked (H, W, C) images with concrete I_inf (C,) and eps: the stages in order."""
    images, cams, background, binned = resolution.match(images, cams, volume, opts.binning, background)
    zs = slice_heights(volume, opts.n_slices, cams)
    depth, sat = transform(images, I_c, background, eps)
    systems = slices.build_slice_systems(
        depth, cams, volume, zs, opts.smooth_slices, dropped=sat if opts.saturated == "drop" else None
    )
    tiling = tile(systems, volume, cams, opts)
    n_channels = len(I_c)
    config = [(tiling.centres, tiling.sigmas)] * len(zs)
    vhull = hull_stage(depth, cams, volume, opts, tiling, eps, I_c)
    if vhull is not None:  # recon.hull: only the candidates inside the visual hull
        config = [(tiling.centres[m], tiling.sigmas[m]) for m in (vhull.keep(tiling.centres, z) for z in zs)]
    n_candidates = sum(len(c) for c, _ in config)
    solution, mats = solve_slices(systems, config, zs, opts.solver, n_channels)
    rng = np.random.default_rng(opts.seed)
    for _ in range(int(opts.resample_steps)):  # steps 5-6
        config = resample_blobs(solution, volume, opts, rng, len(tiling.centres), tiling.min_sigma, vhull)
        solution, mats = solve_slices(systems, config, zs, opts.solver, n_channels)
    refined = refine_stage(solution, mats, systems, depth, sat, cams, volume, opts)
    if n_channels == 1:
        for s in solution:
            s.weights = s.weights[:, 0]
    resolved = opts.replace(blob_spacing=tiling.spacing)
    report = dict(
        resolved.to_dict(),
        method="blobs",
        blobs_per_slice=len(tiling.centres),
        n_slices=len(zs),
        eps=eps,
        cameras=sorted(cams),
        saturated_pixels=sum(int(s.sum()) for s in sat.values()),
        coarse_blobs=n_candidates,
        binning=binned,
        image_sizes={n: [int(v) for v in cams[n].imagersize()] for n in sorted(cams)},
        **refined,
    )
    bg_scalar = 0.0 if isinstance(background, dict) or np.ndim(background) else float(background)
    I_out = float(I_c[0]) if n_channels == 1 else I_c.copy()
    return Reconstruction(volume, solution, sigma_t, I_out, bg_scalar, time.perf_counter() - t_start, report, resolved)


# ---------------------------------------------------------------------------------------------- stages


def slice_heights(volume: Volume, n_slices: int | None, cameras: dict | None = None) -> np.ndarray:
    """(S,) slice heights z (m): n_slices evenly inside the box, else the volume's z voxel centres, or fewer
    (recon.resolution.slice_count) where the (binned) cameras' pixels are taller than a voxel."""
    if n_slices is None and cameras is not None and resolution.slice_count(cameras, volume) < volume.shape[0]:
        n_slices = resolution.slice_count(cameras, volume)
    return volume.axis("z") if n_slices is None else np.linspace(volume.lo[2], volume.hi[2], n_slices + 2)[1:-1]


def check_images(images: dict, cameras: dict) -> dict[str, np.ndarray]:
    """name -> (H, W, C) view of each image, in sorted-name order.

    Raises
    ------
    InputError (a ValueError)
        An image whose (H, W) differs from its model's image size or whose channels differ from the others'.
    """
    names = sorted(cameras)
    first = np.asarray(images[names[0]])
    out = {}
    for n in names:
        img = np.asarray(images[n])
        W, H = (int(v) for v in cameras[n].imagersize())
        if img.shape[:2] != (H, W) or img.ndim != first.ndim or img.shape[2:] != first.shape[2:]:
            raise InputError(
                f"camera {n}: image shape {img.shape} does not match its model ({W}x{H}) "
                f"or the other images {first.shape}"
            )
        out[n] = img.reshape(H, W, -1)
    return out


def transform(images: dict, I_inf: np.ndarray, background, eps: float) -> tuple[dict, dict]:
    """Step 1 (Eqs. 5.4 / 5.6): optical depth per pixel and channel, and where pixels saturate.

    Parameters
    ----------
    images : dict
        name -> (H, W, C) intensities (check_images).
    I_inf : ndarray
        (C,) intensity of infinitely thick fire per channel.
    background : float or dict
        Scalar or name -> (H, W) or (H, W, C) background image.
    eps : float
        Saturation margin (recon.imaging).

    Returns
    -------
    depth : dict
        name -> (H, W, C) float64 optical depth sigma_t * integral of rho ds.
    saturated : dict
        name -> (H, W) bool, True where any channel is at or above I_inf - eps.
    """
    depth, sat = {}, {}
    for n, img in images.items():
        bg = np.asarray(background[n] if isinstance(background, dict) else background, float)
        chans = [
            imaging.to_line_integral(img[..., c], I_inf[c], bg[..., c] if bg.ndim == 3 else bg, eps)
            for c in range(img.shape[2])
        ]
        depth[n] = np.stack([d for d, _ in chans], axis=-1)
        sat[n] = np.any([s for _, s in chans], axis=0)
    if all(np.all(s) for s in sat.values()):
        warnings.warn("every pixel is saturated: the optical depth is only a lower bound everywhere", stacklevel=4)
    elif all(not np.any(d > 0) for d in depth.values()):
        warnings.warn("no image shows any fire above the background: the density is zero", stacklevel=4)
    return depth, sat


@dataclasses.dataclass(frozen=True)
class Tiling:
    """Step 2's blob set shared by every slice: centres (r, 2) m, sigmas (r,) m, the spacing (m) and the
    half-pixel sigma floor (m) used after resampling."""

    centres: np.ndarray
    sigmas: np.ndarray
    spacing: float
    min_sigma: float


def tile(systems: list[SliceSystem], volume: Volume, cameras: dict, opts: ReconOptions) -> Tiling:
    """Step 2: the uniform triangular tiling of the box's x-y cross-section, sigma = spacing / k.

    The spacing is opts.blob_spacing, else chosen so a slice holds blobs_per_ray times the slices' mean
    ray count (the thesis keeps r <= q). Warns when the blobs project below half a pixel.
    """
    lo, hi = np.asarray(volume.lo[:2]), np.asarray(volume.hi[:2])
    spacing = opts.blob_spacing
    if spacing is None:
        q_mean = np.mean([len(s.b) for s in systems]) if systems else 1.0
        r_target = max(float(opts.blobs_per_ray) * q_mean, 1.0)
        spacing = float(np.sqrt(np.prod(hi - lo) / (r_target * np.sqrt(3) / 2)))
    centres = blobs.triangular_tiling(lo, hi, spacing)
    min_sigma = 0.5 * pixel_footprint(cameras, volume)
    if opts.variance != "nn" and spacing / opts.k < min_sigma:
        warnings.warn(
            f"blobs of sigma {spacing / opts.k:.2e} m project below half a pixel "
            f"({min_sigma:.2e} m): they will overfit single rays",
            stacklevel=3,
        )
    return Tiling(centres, np.full(len(centres), spacing / opts.k), spacing, min_sigma)


def hull_stage(
    depth: dict, cameras: dict, volume: Volume, opts: ReconOptions, tiling: Tiling, eps: float, I_inf: np.ndarray
) -> visual_hull.VisualHull | None:
    """Beyond the thesis: the visual hull (recon.hull) of pixels above opts.hull times each image's noise
    level, its masks dilated by a blob sigma; None when opts.hull is 0 (off). The detection floor is one
    quantization step of the transform (Eq. 5.4 at I = eps)."""
    if not opts.hull:
        return None
    floor = -np.log1p(-eps / float(np.min(I_inf)))
    return visual_hull.hull_for(depth, cameras, opts.hull, tiling.spacing / opts.k, volume, floor=floor)


def solve_slices(
    systems: list[SliceSystem], config: list[tuple[np.ndarray, np.ndarray]], zs, solver: str, n_channels: int
) -> tuple[list[SliceSolution], dict]:
    """Steps 3-4 for every slice: build slice i's matrix (Eq. 5.9) for config[i] = (centres, sigmas), solve x >= 0.

    The coarse pass shares one blob set, so solve.solve_many warm-starts each slice from the one below and
    shares the Gram matrix; resampled slices (each its own blobs) are solved cold.

    Returns
    -------
    solution : list of SliceSolution
        Weights (r, C) per slice (zeros for a slice without rays or blobs).
    mats : dict
        slice index -> its (q, r) matrix, for the residuals after refinement.
    """
    live = [i for i, (sys_, (c, _)) in enumerate(zip(systems, config, strict=True)) if len(sys_.b) and len(c)]
    mats = {i: systems[i].matrix(*config[i]) for i in live}
    X = {i: np.zeros((len(config[i][0]), n_channels)) for i in live}
    if len({id(config[i][0]) for i in live}) <= 1:  # one stack per channel
        for ch in range(n_channels):
            xs = solve.solve_many([mats[i] for i in live], [systems[i].b[:, ch] for i in live], solver)
            for i, x in zip(live, xs, strict=True):
                X[i][:, ch] = x
    else:
        fn = solve.SOLVERS[solver]
        for i in live:
            X[i] = np.stack([fn(mats[i], systems[i].b[:, c]) for c in range(n_channels)], axis=1)
    return [
        SliceSolution(float(z), c, s, X[i], _rms(mats[i] @ X[i] - systems[i].b))
        if i in X
        else SliceSolution(float(z), c, s, np.zeros((len(c), n_channels)), 0.0)
        for i, (z, (c, s)) in enumerate(zip(zs, config, strict=True))
    ], mats


def resample_blobs(
    solution: list[SliceSolution],
    volume: Volume,
    opts: ReconOptions,
    rng: np.random.Generator,
    n_blobs: int,
    min_sigma: float,
    hull: visual_hull.VisualHull | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Steps 5-6: per slice, n_blobs new centres drawn from the solution's probability map (§5.3.3-5.3.4)
    and their sigmas (Table 5.1); a slice whose map is empty keeps its blobs. Returns [(centres, sigmas)].
    With a visual hull, the map is zero outside it."""
    lo, hi = np.asarray(volume.lo[:2]), np.asarray(volume.hi[:2])
    xs, ys = np.linspace(lo[0], hi[0], 96), np.linspace(lo[1], hi[1], 96)
    maps = [
        resample.probability_map(
            _slice_grid(s, xs, ys).sum(axis=-1) if s.weights.ndim > 1 else _slice_grid(s, xs, ys), opts.resample_by
        )
        for s in solution
    ]
    config = []
    for i, s in enumerate(solution):
        pm = maps[i]
        if opts.resample_neighbours:
            pm = np.mean(
                [maps[j] for j in (i - 1, i, i + 1) if 0 <= j < len(maps) and maps[j].sum() > 0] or [pm], axis=0
            )
        if hull is not None:
            pm = pm * hull.slice_mask(s.z, xs, ys)
        c = resample.draw_positions(rng, pm, xs, ys, n_blobs)
        if len(c) == 0:
            config.append((s.centres, s.sigmas))
            continue
        config.append((c, resample.blob_sigmas(c, opts.k, opts.variance, min_sigma, max_sigma=float(hi[0] - lo[0]))))
    return config


def refine_stage(
    solution: list[SliceSolution],
    mats: dict,
    systems: list[SliceSystem],
    depth: dict,
    sat: dict,
    cameras: dict,
    volume: Volume,
    opts: ReconOptions,
) -> dict:
    """Beyond the thesis: all weights re-fitted in place against the exact, tilted rays (recon.refine), then
    each slice's residual recomputed on its slice system. Returns refine's report ({} when
    refine_iterations is 0)."""
    if not opts.refine_iterations:
        return {}
    refined = refine.refine_weights(
        solution, depth, cameras, volume, opts.refine_iterations, dropped=sat if opts.saturated == "drop" else None
    )
    for i, A in mats.items():
        solution[i].residual_rms = _rms(A @ solution[i].weights - systems[i].b)
    return refined


def _rms(r: np.ndarray) -> float:
    return float(np.sqrt(np.mean(r**2)))


def _channel(background, c):
    if isinstance(background, dict):
        return {n: (np.asarray(b)[..., c] if np.ndim(b) == 3 else b) for n, b in background.items()}
    return np.asarray(background)[..., c] if np.ndim(background) == 3 else background


def _merge_channels(parts: list[Reconstruction], seconds: float) -> Reconstruction:
    """Per-channel reconstructions as one: each slice's blob sets concatenated, weights zero-padded."""
    merged = []
    C = len(parts)
    for layer in zip(*(p.slices for p in parts), strict=True):
        sizes = [len(s.sigmas) for s in layer]
        w = np.zeros((sum(sizes), C))
        offs = np.concatenate([[0], np.cumsum(sizes)])
        for c, s in enumerate(layer):
            w[offs[c] : offs[c + 1], c] = s.weights
        merged.append(
            SliceSolution(
                layer[0].z,
                np.concatenate([s.centres for s in layer]),
                np.concatenate([s.sigmas for s in layer]),
                w,
                float(np.sqrt(np.mean([s.residual_rms**2 for s in layer]))),
            )
        )
    p0 = parts[0]
    resolved = p0.resolved.replace(colour="per-channel") if p0.resolved is not None else None
    return Reconstruction(
        p0.volume,
        merged,
        p0.sigma_t,
        np.array([float(p.I_inf) for p in parts]),
        p0.background,
        seconds,
        {**p0.options, "colour": "per-channel"},
        resolved,
    )
