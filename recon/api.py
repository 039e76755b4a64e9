"""recon's Python API: images and camera models in, a blob density out (thesis Algorithm 2).

    result = recon.reconstruct(images, cameras, volume, I_inf=240.0)
    result.density()            # (Z, Y, X) on the volume's grid ((Z, Y, X, C) for colour)
    result.render(model)        # (H, W) image in the input's intensity units ((H, W, C) for colour)

Steps (Algorithm 2): 1. transform intensities (Eqs. 5.4 / 5.6), optionally smooth them over 2d+1 slices
(Eqs. 5.10-5.11); 2. tile blobs uniformly (spacing k sigma); 3. build the sparse system (Eq. 5.9);
4. solve it with x >= 0; 5.-6. resample blob positions from the result (by density or local variance,
optionally from adjacent slices too), set sigmas (nearest / nearest with a half-pixel floor / furthest
Delaunay neighbour) and solve again, `resample_steps` times.
"""
from __future__ import annotations

import dataclasses
import time
import warnings

import mrcal
import numpy as np
import scipy.sparse

from . import blobs, ibr, imaging, refine, render, resample, select, slices, solve, twoview
from .geometry import Volume, camera_center

COLOUR_MODES = ("shared", "per-channel")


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
    volume: Volume
    slices: list[SliceSolution]
    sigma_t: float
    I_inf: np.ndarray | float  # scalar, or (C,) per channel
    background: float
    seconds: float
    options: dict
    inputs: object = dataclasses.field(default=None, repr=False, compare=False)  # recon.ibr.InputViews

    @property
    def channels(self) -> int:
        w = self.slices[0].weights
        return 1 if w.ndim == 1 else w.shape[1]

    def density(self, shape=None) -> np.ndarray:
        """rho on the box's voxel-centre grid (Z, Y, X) [, C] float32; linear between slice planes."""
        vol = self.volume if shape is None else self.volume.with_shape(shape)
        xs, ys, zs = vol.axis("x"), vol.axis("y"), vol.axis("z")
        planes = np.stack([_slice_grid(s, xs, ys) for s in self.slices])  # (S, Y, X[, C])
        out = slices.interpolate_planes(planes, [s.z for s in self.slices], zs)
        return np.clip(out / self.sigma_t, 0, None).astype(np.float32)

    def render(self, model: mrcal.cameramodel, shape=None, background=None, method: str = "ray",
               layers: int | None = None) -> np.ndarray:
        """Image (H, W) [, C] of the reconstruction in `model`, in the input's intensity units: ray-traced, or
        method 'mlvr' / 'ldi' (with `layers`) warps the input images through the density (recon.ibr, §5.4)."""
        if method != "ray" or layers is not None:
            return ibr.render_reconstruction(self, model, method, layers, shape, background)
        bg = self.background if background is None else background
        vol = self.volume if shape is None else self.volume.with_shape(shape)
        rho = self.density(vol.shape)
        if rho.ndim == 3:
            return render.render_image(rho, vol, model, self.sigma_t, float(self.I_inf), bg)
        I_inf = np.broadcast_to(self.I_inf, (rho.shape[-1],))
        return np.stack([render.render_image(rho[..., c], vol, model, self.sigma_t, I_inf[c], bg)
                         for c in range(rho.shape[-1])], axis=-1)

    @property
    def n_blobs(self) -> int:
        return sum(len(s.sigmas) for s in self.slices)


def _slice_grid(s: SliceSolution, xs, ys) -> np.ndarray:
    if s.weights.ndim == 1:
        return blobs.evaluate_2d(s.centres, s.sigmas, s.weights, xs, ys)
    return np.stack([blobs.evaluate_2d(s.centres, s.sigmas, s.weights[:, c], xs, ys)
                     for c in range(s.weights.shape[1])], axis=-1)


def default_I_inf(image) -> float:
    """Thesis §5.1: I_inf = I_max + eps with I_max the sensor's full scale (255 -> 256)."""
    a = np.asarray(image)
    if np.issubdtype(a.dtype, np.integer):
        return float(np.iinfo(a.dtype).max) + 1.0
    raise ValueError("float images need an explicit I_inf (intensity of an infinitely thick flame)")


def default_eps(image, I_inf: float) -> float:
    """The saturation margin I_inf - I_max: 1 DN for integer images (thesis §5.1), I_inf / 256 for float
    images (the thesis's 8-bit ratio)."""
    return 1.0 if np.issubdtype(np.asarray(image).dtype, np.integer) else float(I_inf) / 256.0


def pixel_footprint(cameras: dict, volume: Volume) -> float:
    """The largest size (m) of one pixel at the volume's centre over the cameras (for the half-pixel floor)."""
    centre = 0.5 * (np.asarray(volume.lo) + np.asarray(volume.hi))
    return max(np.linalg.norm(centre - camera_center(m)) / m.intrinsics()[1][0] for m in cameras.values())


def _check_views(cameras: dict, volume: Volume) -> None:
    """Warn about degenerate view sets: one camera, or viewing directions within 2 degrees."""
    if len(cameras) == 1:
        warnings.warn("one camera: the reconstruction is a smeared back-projection along its rays")
        return
    centre = 0.5 * (np.asarray(volume.lo) + np.asarray(volume.hi))
    d = np.array([(centre - camera_center(m))[:2] for m in cameras.values()])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cos = np.abs(d @ d.T)[np.triu_indices(len(d), 1)]
    if np.all(cos > np.cos(np.radians(2.0))):
        warnings.warn("the cameras' views are nearly collinear: depth along them is unconstrained")


@dataclasses.dataclass
class _SliceSystem:
    """The rays of one slice from every camera: lines, right-hand side (q, C), each row's camera and pixel."""

    origins: np.ndarray
    directions: np.ndarray
    scale: np.ndarray
    b: np.ndarray
    camera: np.ndarray
    pixels: np.ndarray

    def matrix(self, centres, sigmas):
        return blobs.line_matrix(self.origins, self.directions, centres, sigmas, self.scale)


def _gather(depth: dict, saturated: dict, cameras: dict, volume: Volume, zs, smooth: int,
            saturated_rule: str) -> list[_SliceSystem]:
    """Per-slice systems; b smoothed over 2*smooth+1 slices with weights [0.5, 1, 0.5] (Eqs. 5.10-5.11)."""
    names = sorted(depth)
    per_cam = {}
    for ci, n in enumerate(names):
        angles = slices.fan_angles(cameras[n], volume)
        rays = [slices.slice_rays(cameras[n], volume, z, angles) for z in zs]
        C = depth[n].shape[2]
        b = np.full((len(zs), len(angles), C), np.nan)
        for s, r in enumerate(rays):
            v = r.valid
            b[s, v] = np.stack([slices.sample_image(depth[n][..., c], r.pixels[v]) for c in range(C)], axis=1)
            if saturated_rule == "drop":
                sat = slices.sample_image(saturated[n].astype(float), r.pixels[v]) > 0
                rows = np.nonzero(v)[0][sat]
                b[s, rows] = np.nan
        if smooth:
            kernel = np.where(np.arange(-smooth, smooth + 1) == 0, 1.0, 0.5)  # [0.5, 1, 0.5], normalized below
            num = np.zeros_like(b)
            den = np.zeros(b.shape[:2] + (1,))
            for off, kw in zip(range(-smooth, smooth + 1), kernel):
                src = np.roll(b, -off, axis=0)
                ok = np.isfinite(src) & (np.arange(len(zs))[:, None, None] + off >= 0) \
                    & (np.arange(len(zs))[:, None, None] + off < len(zs))
                num += np.where(ok, kw * src, 0.0)
                den += (kw * ok[..., :1])
            b = np.where(np.isfinite(b), num / np.maximum(den, 1e-300), np.nan)
        per_cam[n] = (rays, b)
    systems = []
    for s in range(len(zs)):
        parts = []
        for ci, n in enumerate(names):
            rays, b = per_cam[n]
            r = rays[s]
            keep = np.isfinite(b[s, :, 0])
            parts.append((np.broadcast_to(r.origin, (keep.sum(), 2)), r.directions[keep], r.path_scale[keep],
                          b[s, keep], np.full(keep.sum(), ci), r.pixels[keep]))
        systems.append(_SliceSystem(*(np.concatenate(p) for p in zip(*parts))))
    return systems


def _solve(solver, A, B) -> np.ndarray:
    """x >= 0 minimizing ||A x - b|| for each column of B (q, C): (r, C)."""
    return np.stack([solver(A, B[:, c]) for c in range(B.shape[1])], axis=1)


def reconstruct(images: dict, cameras: dict, volume: Volume, *, I_inf=None, background=0.0,
                sigma_t: float = 1.0, eps: float | None = None, k: float = 2.0, blob_spacing: float | None = None,
                blobs_per_ray: float = 0.25, n_slices: int | None = None, solver: str = "nnls_ws",
                resample_steps: int = 1, resample_by: str = "variance", variance: str = "delaunay",
                smooth_slices: int = 0, resample_neighbours: bool = True, colour: str = "shared",
                saturated: str = "clamp", seed: int = 0, validation: dict | None = None,
                method: str = "blobs", refine_iterations: int = 15) -> Reconstruction:
    """Reconstruct a density from synchronized images (one timestep) by Algorithm 2.

    images: name -> (H, W) or (H, W, 3) array as captured (uint8, uint16 or float, intensity units).
    cameras: name -> mrcal.cameramodel in the world frame (metres, z up), same names.
    volume: the box; slices are its z voxel centres unless n_slices is given.
    I_inf: intensity of infinitely thick fire, scalar or per channel (default: full scale + 1).
    background: scalar or name -> background image (Eq. 5.6); 0 (black) adds no background term.
    sigma_t: extinction per unit density (1/m); the density is returned as rho, not sigma_t * rho.
    eps: saturation margin, I_max = I_inf - eps (thesis: 1 DN); default 1 DN for integer images and
      I_inf / 256 for float images (the thesis's 8-bit ratio).
    The defaults are recon.presets' "balanced" (chosen by `firerig bench recon`); see that module.
    k: neighbouring blobs k sigma apart (thesis: 2). blob_spacing (m) or blobs_per_ray: blobs per slice
      as a fraction of the slice's rays (the thesis keeps r <= q).
    resample_steps: resample-then-solve repetitions (thesis: 1), by 'variance' or 'density', sigmas by
      'delaunay' (furthest neighbour), 'nn' or 'nn-min' (nearest, floored at half a pixel).
    smooth_slices: d of the image smoothing over 2d+1 slices (thesis: 1, weights [0.5, 1, 0.5]).
    resample_neighbours: draw new blobs from this slice and its two neighbours with equal probability.
    colour: 'shared' (one blob set, weights per channel, §5.3.7) or 'per-channel' (independent).
    saturated: 'clamp' (recon.imaging's rule) or 'drop' (leave saturated samples out of the system).
    method: 'blobs' (Algorithm 2) or, for exactly two cameras, a §5.2.2 solution of recon.twoview
      ('multiplication', 'sheet-a', 'sheet-b'); 'auto' picks among those that apply by validation.
    refine_iterations: L-BFGS-B iterations of the exact-ray refinement (beyond the thesis, recon.refine):
      every blob's weight re-fitted jointly against every pixel's exact ray, which tilts through
      neighbouring slices; 0 keeps the thesis's slice solution.
    blobs_per_ray and resample_steps may be 'auto': chosen by held-out-camera cross-validation
      (recon.select) on the `validation` cameras (name -> (image, model)) or leave-one-camera-out.
    """
    t_start = time.perf_counter()
    args = dict(I_inf=I_inf, background=background, sigma_t=sigma_t, eps=eps, k=k, blob_spacing=blob_spacing,
                blobs_per_ray=blobs_per_ray, n_slices=n_slices, solver=solver, resample_steps=resample_steps,
                resample_by=resample_by, variance=variance, smooth_slices=smooth_slices,
                resample_neighbours=resample_neighbours, colour=colour, saturated=saturated, seed=seed,
                method=method, refine_iterations=refine_iterations)
    candidates = select.candidate_grid(args, n_cameras=len(images))
    if candidates:
        quick = {**args, "n_slices": min(n_slices or volume.shape[0], 16)}

        def fit(imgs, cams, **cand):
            return reconstruct(imgs, cams, volume, **{**quick, **cand})
        table = select.cross_validate(fit, images, cameras, volume, candidates, validation)
        best = min(table, key=lambda row: row[1])[0]
        result = reconstruct(images, cameras, volume, **{**args, **best})
        result.options["auto"] = [{**cand, "heldout_rel_rmse": err} for cand, err in table]
        result.seconds = time.perf_counter() - t_start
        return result
    if method in twoview.METHODS:
        return twoview.reconstruct_two_view(images, cameras, volume, method, I_inf=I_inf, background=background,
                                            sigma_t=sigma_t, eps=eps)
    if method != "blobs":
        raise ValueError(f"unknown method {method!r}; choose from blobs, {', '.join(twoview.METHODS)}, auto")
    names = sorted(images)
    if not names:
        raise ValueError("no images to reconstruct from")
    missing = [n for n in names if n not in cameras]
    if missing:
        raise ValueError(f"no camera model for {', '.join(missing)}")
    for key, value, allowed in (("solver", solver, tuple(solve.SOLVERS)), ("colour", colour, COLOUR_MODES),
                                ("resample_by", resample_by, resample.RESAMPLE_METHODS),
                                ("variance", variance, resample.VARIANCE_METHODS),
                                ("saturated", saturated, ("clamp", "drop"))):
        if value not in allowed:
            raise ValueError(f"unknown {key} {value!r}; choose from {', '.join(allowed)}")
    if not (k > 0 and float(blobs_per_ray) > 0 and sigma_t > 0 and resample_steps >= 0 and smooth_slices >= 0
            and refine_iterations >= 0):
        raise ValueError("k, blobs_per_ray and sigma_t must be > 0; resample_steps, smooth_slices and "
                         "refine_iterations >= 0")
    cams = {n: cameras[n] for n in names}
    _check_views(cams, volume)

    first = np.asarray(images[names[0]])
    n_channels = 1 if first.ndim == 2 else first.shape[2]
    if colour == "per-channel" and n_channels > 1:
        I_c = np.broadcast_to(default_I_inf(first) if I_inf is None else np.asarray(I_inf, float), (n_channels,))
        parts = [reconstruct({n: np.asarray(images[n])[..., c] for n in names}, cams, volume, I_inf=float(I_c[c]),
                             background=_channel(background, c), sigma_t=sigma_t, eps=eps, k=k,
                             blob_spacing=blob_spacing, blobs_per_ray=blobs_per_ray, n_slices=n_slices,
                             solver=solver, resample_steps=resample_steps, resample_by=resample_by,
                             variance=variance, smooth_slices=smooth_slices,
                             resample_neighbours=resample_neighbours, saturated=saturated, seed=seed,
                             refine_iterations=refine_iterations)
                 for c in range(n_channels)]
        merged = _merge_channels(parts, time.perf_counter() - t_start)
        merged.inputs = ibr.InputViews({n: images[n] for n in names}, cams, background, merged.I_inf, eps)
        return merged
    I_inf = default_I_inf(first) if I_inf is None else I_inf
    I_c = np.broadcast_to(np.asarray(I_inf, float), (n_channels,))
    eps = default_eps(first, float(I_c.min())) if eps is None else eps
    zs = volume.axis("z") if n_slices is None else np.linspace(volume.lo[2], volume.hi[2], n_slices + 2)[1:-1]

    # Step 1 (Eqs. 5.4 / 5.6): optical depth per pixel; saturated pixels per `saturated`.
    depth, sat = {}, {}
    for n in names:
        img = np.asarray(images[n])
        W, H = (int(v) for v in cams[n].imagersize())
        if img.shape[:2] != (H, W) or img.ndim != first.ndim or img.shape[2:] != first.shape[2:]:
            raise ValueError(f"camera {n}: image shape {img.shape} does not match its model ({W}x{H}) "
                             f"or the other images {first.shape}")
        img = img.reshape(H, W, n_channels)
        bg = background[n] if isinstance(background, dict) else background
        bg = np.asarray(bg, float)
        chans = [imaging.to_line_integral(img[..., c], I_c[c], bg[..., c] if bg.ndim == 3 else bg, eps)
                 for c in range(n_channels)]
        depth[n] = np.stack([d for d, _ in chans], axis=-1)
        sat[n] = np.any([s for _, s in chans], axis=0)
    n_sat = sum(int(s.sum()) for s in sat.values())
    n_px = sum(s.size for s in sat.values())
    if n_sat == n_px:
        warnings.warn("every pixel is saturated: the optical depth is only a lower bound everywhere")
    elif all(not np.any(d > 0) for d in depth.values()):
        warnings.warn("no image shows any fire above the background: the density is zero")
    systems = _gather(depth, sat, cams, volume, zs, smooth_slices, saturated)

    # Step 2: the uniform triangular tiling, sigma = spacing / k.
    lo, hi = np.asarray(volume.lo[:2]), np.asarray(volume.hi[:2])
    if blob_spacing is None:
        q_mean = np.mean([len(s.b) for s in systems]) if systems else 1.0
        r_target = max(blobs_per_ray * q_mean, 1.0)
        blob_spacing = float(np.sqrt(np.prod(hi - lo) / (r_target * np.sqrt(3) / 2)))
    centres = blobs.triangular_tiling(lo, hi, blob_spacing)
    sigmas = np.full(len(centres), blob_spacing / k)
    min_sigma = 0.5 * pixel_footprint(cams, volume)
    if variance != "nn" and blob_spacing / k < min_sigma:
        warnings.warn(f"blobs of sigma {blob_spacing / k:.2e} m project below half a pixel "
                      f"({min_sigma:.2e} m): they will overfit single rays")
    solver_fn = solve.SOLVERS[solver]

    def solve_all(config):
        """Steps 3-4 for every slice: config[i] = (centres, sigmas) of slice i. The coarse pass shares one blob
        set, so solve.solve_many warm-starts each slice from the one below and shares the Gram matrix.
        Returns the slices' solutions and their matrices (slice index -> A)."""
        live = [i for i, (sys_, (c, _)) in enumerate(zip(systems, config)) if len(sys_.b) and len(c)]
        mats = {i: systems[i].matrix(*config[i]) for i in live}  # step 3
        X = {i: np.zeros((len(config[i][0]), n_channels)) for i in live}
        if len({id(config[i][0]) for i in live}) <= 1:  # step 4, one stack per channel
            for ch in range(n_channels):
                for i, x in zip(live, solve.solve_many([mats[i] for i in live],
                                                       [systems[i].b[:, ch] for i in live], solver)):
                    X[i][:, ch] = x
        else:  # resampled slices: each its own blobs, solved cold
            for i in live:
                X[i] = _solve(solver_fn, mats[i], systems[i].b)
        return [SliceSolution(float(z), c, s, X[i], float(np.sqrt(np.mean((mats[i] @ X[i] - systems[i].b) ** 2))))
                if i in X else SliceSolution(float(z), c, s, np.zeros((len(c), n_channels)), 0.0)
                for i, (z, (c, s)) in enumerate(zip(zs, config))], mats

    solution, mats = solve_all([(centres, sigmas)] * len(zs))
    rng = np.random.default_rng(seed)
    xs, ys = np.linspace(lo[0], hi[0], 96), np.linspace(lo[1], hi[1], 96)
    for _ in range(resample_steps):  # steps 5-6
        maps = [resample.probability_map(_slice_grid(s, xs, ys).sum(axis=-1) if s.weights.ndim > 1
                                         else _slice_grid(s, xs, ys), resample_by) for s in solution]
        config = []
        for i, s in enumerate(solution):
            pm = maps[i]
            if resample_neighbours:
                pm = np.mean([maps[j] for j in (i - 1, i, i + 1) if 0 <= j < len(maps) and maps[j].sum() > 0]
                             or [pm], axis=0)
            c = resample.draw_positions(rng, pm, xs, ys, len(centres))
            if len(c) == 0:  # an empty slice keeps its uniform tiling
                config.append((s.centres, s.sigmas))
                continue
            config.append((c, resample.blob_sigmas(c, k, variance, min_sigma, max_sigma=float(hi[0] - lo[0]))))
        solution, mats = solve_all(config)
    refined = {}
    if refine_iterations:  # beyond the thesis: all weights against the exact, tilted rays
        refined = refine.refine_weights(solution, depth, cams, volume, refine_iterations,
                                        dropped=sat if saturated == "drop" else None)
        for i, A in mats.items():  # the slice model's residual of the refined weights
            solution[i].residual_rms = float(np.sqrt(np.mean((A @ solution[i].weights - systems[i].b) ** 2)))
    if n_channels == 1:
        for s in solution:
            s.weights = s.weights[:, 0]
    options = dict(method="blobs", k=k, blob_spacing=blob_spacing, blobs_per_slice=len(centres), n_slices=len(zs), solver=solver,
                   eps=eps, resample_steps=resample_steps, resample_by=resample_by, variance=variance,
                   smooth_slices=smooth_slices, resample_neighbours=resample_neighbours, colour=colour,
                   saturated=saturated, refine_iterations=refine_iterations, cameras=names, saturated_pixels=n_sat,
                   **refined)
    bg_scalar = 0.0 if isinstance(background, dict) or np.ndim(background) else float(background)
    I_out = float(I_c[0]) if n_channels == 1 else I_c.copy()
    return Reconstruction(volume, solution, float(sigma_t), I_out, bg_scalar, time.perf_counter() - t_start, options,
                          ibr.InputViews({n: images[n] for n in names}, cams, background, I_out, eps))


def _channel(background, c):
    if isinstance(background, dict):
        return {n: (np.asarray(b)[..., c] if np.ndim(b) == 3 else b) for n, b in background.items()}
    return np.asarray(background)[..., c] if np.ndim(background) == 3 else background


def _merge_channels(parts: list[Reconstruction], seconds: float) -> Reconstruction:
    """Per-channel reconstructions as one: each slice's blob sets concatenated, weights zero-padded."""
    merged = []
    C = len(parts)
    for layer in zip(*(p.slices for p in parts)):
        sizes = [len(s.sigmas) for s in layer]
        w = np.zeros((sum(sizes), C))
        offs = np.concatenate([[0], np.cumsum(sizes)])
        for c, s in enumerate(layer):
            w[offs[c]:offs[c + 1], c] = s.weights
        merged.append(SliceSolution(layer[0].z, np.concatenate([s.centres for s in layer]),
                                    np.concatenate([s.sigmas for s in layer]), w,
                                    float(np.sqrt(np.mean([s.residual_rms ** 2 for s in layer])))))
    p0 = parts[0]
    return Reconstruction(p0.volume, merged, p0.sigma_t, np.array([float(p.I_inf) for p in parts]), p0.background,
                          seconds, {**p0.options, "colour": "per-channel"})
