"""Space-time voxel reconstruction: density and velocity over a sequence of framesets (beyond the thesis).

The thesis's last sentence asks to "exploit the dynamics ... for disambiguation". This module fits a
voxel density per timestep directly to the images, coupled to its predecessor by transport:

  E(x) = 1/N sum_v |g_v F(P_v x) - I_v|^2                 images (DN^2 per pixel; F: thesis Eq. 5.5)
       + smoothness * sum |grad x|^2                      (x = sigma_t rho, 1/m; voxel differences)
       + transport * sum |x - A(x_prev, u)|^2              the previous density advected by the velocity

over x >= 0 inside the visual hull of the input views (projected L-BFGS, recon.lbfgsb; warm-started from the
prediction).
g_v are per-view photometric gains (geometric mean 1) estimated from the input views only. The velocity u
(m/s, on the grid) between consecutive densities is a coarse-to-fine Horn-Schunck flow. A sequence is
solved forwards in windows (reconstruct_sequence); each window starts from a per-timestep solution, so
windows are independent and can run in parallel.
"""

from __future__ import annotations

import dataclasses
import time

import mrcal
import numpy as np
import scipy.ndimage
import scipy.sparse

from . import resolution
from ._kernels.fit import image_term, ray_depths
from ._kernels.flow import jacobi_iterations
from ._kernels.grid import resample, warp
from .errors import InputError
from .geometry import Volume
from .hull import VisualHull, voxel_pixels
from .lbfgsb import projected_lbfgs
from .options import ReconOptions
from .render import RayOperator, ray_operator, render_image

HULL_DN = 3.0  # a pixel is smoke 3 DN above its background (8-bit data: a few quantization steps)
HULL_DILATE_PX = 2  # masks grown by 2 binned pixels before the hull is carved
MATRIX_ALWAYS = 1 << 40  # ray_operator keeps its matrix at any size (the binned images keep it small)
# L-BFGS memory: 5 corrections (2 x 5 x 8 bytes a hull voxel, 6 MB at 78,000 voxels; 10 took 12 MB): with scipy's
# L-BFGS-B a realistic window 5-9 % faster, a cold timestep's solves 1.02 -> 0.69 s, held-out equal to 1e-4 (issue 22)
LBFGS_MEMORY = 5
POSE_TOLERANCE_PX = 0.3  # refine_poses stops when no view moves by more (pixels of the given images)

__all__ = ["VoxelResult", "fit_frame", "estimate_velocity", "advect", "reconstruct_sequence", "estimate_gains"]


@dataclasses.dataclass
class VoxelResult:
    """One timestep: rho (Z, Y, X) float32 (1/(sigma_t m)), or (Z, Y, X, C) for colour, velocity (Z, Y, X, 3)
    m/s (x, y, z components; None for a one-frame sequence), gains name -> float, figures (input_rmse DN,
    seconds, hull_voxels, pose_shift_px)."""

    rho: np.ndarray
    velocity: np.ndarray | None
    gains: dict
    figures: dict
    volume: Volume | None = None
    sigma_t: float = 1.0
    I_inf: float | np.ndarray = 256.0
    background: float = 0.0
    seconds: float = 0.0
    options: dict = dataclasses.field(default_factory=dict)

    @property
    def n_blobs(self) -> int:
        """0: a voxel density has no blobs (the density files' blob tables stay empty)."""
        return 0

    def density(self, shape: tuple[int, int, int] | None = None) -> np.ndarray:
        """rho (Z, Y, X) float32 on the volume's grid, or trilinearly resampled onto `shape`."""
        if shape is None or tuple(shape) == self.rho.shape:
            return self.rho
        rho = np.asarray(self.rho, float)
        channels = np.moveaxis(rho, -1, 0) if rho.ndim == 4 else rho[None]  # colour: (Z, Y, X, C)
        out = np.stack([resample(np.ascontiguousarray(c), tuple(shape)) for c in channels], axis=-1)
        return np.clip(out if rho.ndim == 4 else out[..., 0], 0, None).astype(np.float32)

    def render(self, model: mrcal.cameramodel, background=None) -> np.ndarray:
        """(H, W) float64 image of the density in `model` (recon.render.render_image, Eq. 5.5)."""
        assert self.volume is not None
        bg = self.background if background is None else background
        return render_image(self.rho, self.volume, model, self.sigma_t, self.I_inf, bg)


def _binned(images: dict, cameras: dict, f: int) -> tuple[dict, dict]:
    if f <= 1:
        return {n: np.asarray(im, float) for n, im in images.items()}, dict(cameras)
    ims = {n: resolution.bin_image(np.asarray(im, float), f, keep_dtype=False) for n, im in images.items()}
    return ims, {n: resolution.binned_model(cameras[n], f) for n in images}


def hull_mask(
    images: dict, cameras: dict, volume: Volume, threshold_dn: float, dilate_px: int, background=None
) -> np.ndarray:
    """(Z, Y, X) bool: voxel centres that project onto smoke (> threshold_dn above the background) in every
    view (images name -> (H, W) DN; background name -> scalar or (H, W) DN)."""
    bg = background or {}
    masks = {
        n: scipy.ndimage.binary_dilation(np.asarray(im, float) - bg.get(n, 0.0) > threshold_dn, iterations=dilate_px)
        for n, im in images.items()
    }
    return VisualHull(masks, cameras).contains_voxels(volume)


def fit_operator(volume: Volume, model: mrcal.cameramodel) -> RayOperator:
    """fit_frame's ray operator of a (binned) camera: with its matrix at any size (only the hull's columns of
    it are kept per timestep)."""
    return ray_operator(volume, model, max_matrix_bytes=MATRIX_ALWAYS)


def fit_geometry(cameras: dict, volume: Volume, options: ReconOptions) -> None:
    """Build (or find) the camera geometry fit_frame uses on `volume` at options.binning: each binned camera's
    fit_operator and its voxel centres' pixels (hull_mask), through their caches (recon.cache.shared_folder
    saves them for other processes)."""
    fs = resolution.factors(options.binning, cameras, volume)
    for n, m in cameras.items():
        b = resolution.binned_model(m, fs[n])
        fit_operator(volume, b)
        W, H = (int(v) for v in b.imagersize())
        voxel_pixels(volume, b, (H, W))


class _Problem:
    """The image term on the hull's voxels, all views stacked: the ray matrix's columns of the hull for the
    rays that meet it (P, (m, n) float32 CSR, read by recon._kernels.fit), their recorded intensities less the
    background (b, (m,) DN), I_inf less the background (A, (m,) DN) and each view's rows (views, name -> slice)."""

    def __init__(self, images: dict, cameras: dict, volume: Volume, inside: np.ndarray, I_inf: float, background):
        self.cols = np.flatnonzero(inside.ravel())
        blocks, b, A, self.views, m = [], [], [], {}, 0
        for n in images:
            op = fit_operator(volume, cameras[n])
            M = op.matrix
            assert M is not None  # MATRIX_ALWAYS
            Ph = M[:, self.cols].tocsr()
            rows = np.flatnonzero(np.diff(Ph.indptr))
            blocks.append(Ph[rows])
            pix = op.rays[rows]
            bg = np.broadcast_to(np.asarray(background.get(n, 0.0), float), images[n].shape).ravel()[pix]
            b.append(images[n].ravel()[pix].astype(float) - bg)  # Eq. 5.5 less the background
            A.append(float(I_inf) - bg)
            self.views[n], m = slice(m, m + len(rows)), m + len(rows)
        self.P = scipy.sparse.vstack(blocks, format="csr", dtype=np.float32)
        self.b, self.A = np.concatenate(b), np.concatenate(A)
        self.npix = max(m, 1)

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(F - I_bg (m,) DN, dF/dL (m,)) of every ray for hull densities x (sigma_t rho, 1/m) (Eq. 5.5)."""
        e = np.exp(-ray_depths(self.P.indptr, self.P.indices, self.P.data, x))
        return self.A * (1.0 - e), self.A * e

    def ray_gains(self, gains: dict) -> np.ndarray:
        """(m,) each ray's view gain."""
        return np.repeat([float(gains[n]) for n in self.views], [sl.stop - sl.start for sl in self.views.values()])


def _laplacian(inside: np.ndarray) -> scipy.sparse.csr_matrix:
    """(n, n) CSR L over the hull's voxel list (inside (Z, Y, X) bool, in C order) with x.L x = the sum over
    face neighbours both in the hull of their squared difference: one product gives the smoothness term's
    value and gradient. Built directly as CSR from the 7-point stencil, whose columns are in ascending order."""
    n = int(inside.sum())
    numbered = np.cumsum(inside, dtype=np.int32).reshape(inside.shape) - 1  # C order: the hull list's order
    index = np.pad(np.where(inside, numbered, -1), 1, constant_values=-1)
    Z, Y, X = inside.shape

    def shifted(dz, dy, dx):
        return index[1 + dz : 1 + dz + Z, 1 + dy : 1 + dy + Y, 1 + dx : 1 + dx + X][inside]

    steps = [(-1, 0, 0), (0, -1, 0), (0, 0, -1), (0, 0, 0), (0, 0, 1), (0, 1, 0), (1, 0, 0)]  # ascending columns
    cols = np.stack([shifted(*d) for d in steps], axis=1).astype(np.int32)  # (n, 7), -1 outside the hull
    valid = cols >= 0
    counts = np.count_nonzero(valid, axis=1)
    data = np.full(cols.shape, -1.0)
    data[:, 3] = counts - 1  # the diagonal: each voxel's number of neighbours in the hull
    indptr = np.zeros(n + 1, np.int32)
    np.cumsum(counts, out=indptr[1:])
    return scipy.sparse.csr_matrix((data[valid], cols[valid], indptr), shape=(n, n))


def _objective(problem: _Problem, gains: dict, laplacian, smoothness: float, prior, transport: float):
    g, P = problem.ray_gains(gains), problem.P

    def f(x):
        rr, grad = image_term(P.indptr, P.indices, P.data, x, problem.A, g, problem.b, 2.0 / problem.npix)
        val = rr / problem.npix
        Lx = laplacian @ x
        val += smoothness * float(x @ Lx)
        grad += 2.0 * smoothness * Lx
        if prior is not None and transport > 0:
            dp = x - prior
            val += transport * float(dp @ dp)
            grad += 2.0 * transport * dp
        return val, grad

    return f


def estimate_gains(problem: _Problem, x: np.ndarray) -> dict:
    """name -> least-squares gain of view n's render against its image, normalised to geometric mean 1."""
    F, _ = problem.predict(x)
    g = {}
    for n, sl in problem.views.items():
        Fn, bn = F[sl], problem.b[sl]
        g[n] = float(Fn @ bn / max(float(Fn @ Fn), 1e-12)) if Fn.any() else 1.0
    mean = float(np.exp(np.mean(np.log(np.clip(list(g.values()), 1e-3, None)))))
    return {n: v / mean for n, v in g.items()}


def fit_frame(
    images: dict,
    cameras: dict,
    volume: Volume,
    options: ReconOptions,
    *,
    I_inf: float,
    sigma_t: float,
    background=0.0,
    gains: dict | None = None,
    prior: np.ndarray | None = None,
    transport: float = 0.0,
) -> VoxelResult:
    """One timestep's voxel density from `images` (name -> (H, W) DN) and their mrcal models.

    options: ReconOptions (binning, smoothness, voxel_iterations, gains); background: scalar or name ->
    scalar or (H, W) DN (Eq. 5.5). gains: fixed per-view gains (else estimated when options.gains). prior:
    (Z, Y, X) rho predicted for this timestep (the previous one advected) or None; it is the warm start
    and, weighted by `transport`, a term of the fit. Returns rho (Z, Y, X) float32 in 1/(sigma_t m).
    """
    t0 = time.perf_counter()
    missing = [n for n in images if n not in cameras]
    if missing:
        raise InputError(f"no camera model for {', '.join(missing)}")
    cameras = {n: cameras[n] for n in images}
    bgs = (
        {n: b for n, b in background.items() if n in images}
        if isinstance(background, dict)
        else {n: background for n in images}
    )
    ims, mods, bgs, _ = resolution.match(images, cameras, volume, options.binning, dict(bgs))
    inside = hull_mask(ims, mods, volume, HULL_DN, HULL_DILATE_PX, bgs)
    rho = np.zeros(volume.shape, np.float32)
    estimate = gains is None and options.gains
    g = dict(gains) if gains is not None else {n: 1.0 for n in ims}
    if not inside.any():
        return VoxelResult(
            rho, None, g, {"input_rmse": 0.0, "hull_voxels": 0, "seconds": 0.0}, options=options.to_dict()
        )
    problem = _Problem(ims, mods, volume, inside, I_inf, bgs)
    laplacian = _laplacian(inside)
    p = None if prior is None else sigma_t * np.asarray(prior, float)[inside]
    x = np.zeros(len(problem.cols)) if p is None else p.copy()
    rounds = 3 if estimate else 1
    cap = max(options.voxel_iterations // rounds, 1)
    # A round stopped at its cap hands its L-BFGS pairs to the next (the gains move by a few per cent, the pairs
    # still describe the objective); one that converged hands none. A cold timestep is then one 45-iteration
    # descent, as good as the three fresh 20-iteration rounds of 60 were; carrying them after converged rounds
    # too stopped warm timesteps early (3D NRMSE 0.2703 against 0.2683 on the realistic take; issue 22).
    memory: list = []
    for _ in range(rounds):
        f = _objective(problem, g, laplacian, options.smoothness, p, transport)
        x, info = projected_lbfgs(f, x, cap, maxcor=LBFGS_MEMORY, memory=memory)
        if info["status"] != 1:
            memory.clear()
        if estimate:
            g = estimate_gains(problem, x)
    residual = problem.ray_gains(g) * problem.predict(x)[0] - problem.b
    rho.ravel()[problem.cols] = x / sigma_t
    figures = {
        "input_rmse": float(np.sqrt(np.mean(residual**2))),
        "hull_voxels": int(len(x)),
        "seconds": time.perf_counter() - t0,
    }
    return VoxelResult(rho, None, g, figures, seconds=figures["seconds"], options=options.to_dict())


# ------------------------------------------------------------------------------------------- velocity
def _horn_schunck(a, b, disp, alpha: float, iterations: int) -> np.ndarray:
    """Refine disp (3, Z, Y, X) voxels so that a moved by disp matches b (linearised, Jacobi updates). The
    iterations run in float32 (their arrays, 35 MB at 96 x 64 x 64 in float64, then fit a 32 MB L3 cache):
    measured 25 % faster, the velocity within 5e-8 (relative) of float64's."""
    aw = warp(a, disp, True)  # a moved by disp, edges repeated
    grads = np.stack(np.gradient(0.5 * (aw + b))).astype(np.float32)
    It = (b - aw).astype(np.float32)
    denom = alpha**2 + (grads**2).sum(axis=0, dtype=np.float32)
    du = jacobi_iterations(np.zeros(disp.shape, np.float32), grads, It, denom, iterations)
    return disp + du


def estimate_velocity(
    rho0: np.ndarray, rho1: np.ndarray, volume: Volume, dt: float, alpha: float = 0.05, levels: int = 3
) -> np.ndarray:
    """Velocity (Z, Y, X, 3) m/s, components (x, y, z), that moves rho0 (Z, Y, X) onto rho1 in dt seconds.

    Coarse-to-fine Horn-Schunck on a pyramid of `levels` (factor 2 each), densities scaled to peak 1;
    alpha: the smoothness weight in those units."""
    scale = max(float(np.max(rho0)), float(np.max(rho1)), 1e-12)
    a0, a1 = np.asarray(rho0, float) / scale, np.asarray(rho1, float) / scale
    pyramid = [(a0, a1)]
    for _ in range(levels - 1):
        half = tuple(int(round(n * 0.5)) for n in a0.shape)  # scipy.ndimage.zoom's size for a factor 0.5
        a0, a1 = resample(a0, half), resample(a1, half)
        pyramid.append((a0, a1))
    disp = np.zeros((3, *pyramid[-1][0].shape))
    for a, b in reversed(pyramid):
        if disp.shape[1:] != a.shape:
            factors = [s / d for s, d in zip(a.shape, disp.shape[1:])]
            disp = np.stack([resample(c, a.shape) * f for c, f in zip(disp, factors)])
        disp = _horn_schunck(a, b, disp, alpha, 40)
    voxel_zyx = np.asarray(volume.voxel, float)[::-1]
    v_zyx = disp * voxel_zyx[:, None, None, None] / dt
    return np.ascontiguousarray(np.moveaxis(v_zyx[::-1], 0, -1)).astype(np.float32)


def advect(rho: np.ndarray, velocity: np.ndarray, volume: Volume, dt: float) -> np.ndarray:
    """Semi-Lagrangian transport of rho (Z, Y, X) by velocity (Z, Y, X, 3) m/s (x, y, z) over dt s."""
    voxel_zyx = np.asarray(volume.voxel, float)[::-1]
    disp = np.moveaxis(np.asarray(velocity, float)[..., ::-1], -1, 0) * dt / voxel_zyx[:, None, None, None]
    return warp(np.asarray(rho, float), np.ascontiguousarray(disp), False).astype(np.float32)


# ----------------------------------------------------------------------------------- pose refinement
def rotated(model: mrcal.cameramodel, shift_px) -> mrcal.cameramodel:
    """A copy of the mrcal model turned about its own centre so that what it saw at pixel p it sees at
    p + shift_px (dx, dy): small rotations about the camera's y and x axes (theta = shift / f)."""
    fx, fy = model.intrinsics()[1][:2]
    dx, dy = (float(v) for v in shift_px)
    r_delta = np.array([-dy / fy, dx / fx, 0.0])
    rt = mrcal.compose_rt(np.concatenate([r_delta, np.zeros(3)]), model.rt_cam_ref())
    out = mrcal.cameramodel(model)
    out.rt_cam_ref(rt)
    return out


def image_shift(render: np.ndarray, image: np.ndarray, reach: float = 4.0, step: float = 0.25) -> np.ndarray:
    """(dx, dy) px, |d| <= reach, that best moves `render` (H, W) onto `image` (least squares, grid of
    `step` px, coarse to fine)."""
    best, centre = None, np.zeros(2)
    for s in (1.0, step):
        span = reach if s == 1.0 else 1.0
        for dy in np.arange(-span, span + 1e-9, s) + centre[1]:
            for dx in np.arange(-span, span + 1e-9, s) + centre[0]:
                e = float(np.mean((scipy.ndimage.shift(render, (dy, dx), order=1) - image) ** 2))
                if best is None or e < best[0]:
                    best = (e, dx, dy)
        assert best is not None
        centre = np.array(best[1:])
    return centre


def refine_poses(
    frames: list[dict], cameras: dict, volume: Volume, options: ReconOptions, **scene
) -> tuple[dict, dict]:
    """Cameras turned so that the input views agree (options.pose_rounds rounds): fit each frameset of
    `frames` (name -> (H, W) DN), find each view's shift of its render onto its image (binned pixels), take
    away the mean shift (the density's position is the gauge) and turn the models by the rest.

    scene: fit_frame's I_inf, sigma_t, background. Returns (cameras, name -> total shift (dx, dy) in
    pixels of the given images)."""
    frames, scene = [luminance(f) for f in frames], luminance_scene(scene)
    seen = {n for images in frames for n in images}
    cams = {n: m for n, m in cameras.items() if n in seen}  # the cameras with images: never a held-out one
    total = {n: np.zeros(2) for n in cams}
    bg = scene.get("background", 0.0)
    for _ in range(options.pose_rounds):
        shifts = {n: np.zeros(2) for n in cams}
        counts = dict.fromkeys(cams, 0)
        for images in frames:
            res = fit_frame(images, cams, volume, options, **scene)
            bgs = bg if isinstance(bg, dict) else {n: bg for n in images}
            ims, mods, bgs, fs = resolution.match(images, cams, volume, options.binning, dict(bgs))
            for n in ims:
                L = scene["sigma_t"] * res.rho
                counts[n] += 1
                R = render_image(L, volume, mods[n], 1.0, scene["I_inf"], bgs[n]) - bgs[n]
                shifts[n] += image_shift(res.gains[n] * R, ims[n] - bgs[n]) * fs[n]
        shifts = {n: d / max(counts[n], 1) for n, d in shifts.items()}
        mean = np.mean(list(shifts.values()), axis=0)
        for n in cams:
            cams[n] = rotated(cams[n], shifts[n] - mean)
            total[n] += shifts[n] - mean
        if max(float(np.abs(shifts[n] - mean).max()) for n in cams) < POSE_TOLERANCE_PX:
            break  # the views agree to a fraction of a pixel: further rounds would not turn them
    return cams, {n: [float(v) for v in d] for n, d in total.items()}


# ---------------------------------------------------------------------------------------- sequences
def reconstruct_sequence(
    frames: list[dict],
    cameras: dict,
    volume: Volume,
    options: ReconOptions | dict | None = None,
    times_s=None,
    *,
    I_inf: float,
    sigma_t: float,
    background=0.0,
    poses: bool = True,
) -> list[VoxelResult]:
    """Density and velocity for each frameset of `frames` (name -> (H, W) DN each) at times_s (s;
    default 1/30 s apart): the documented entry of the space-time reconstruction.

    With poses (and options.pose_rounds > 0) the cameras are first turned so that the views agree
    (refine_poses, on up to three framesets spread over `frames`); with options.select the smoothness is
    then chosen by select_model on the middle frameset (its table in each result's options). The first
    frameset is solved alone; each later one starts from the previous density advected by the last
    velocity and keeps it as the transport term (options.transport; 0 solves every timestep alone). The
    velocity of step t is the flow from t-1 to t; the first timestep takes the second's. Each result's
    figures hold pose_shift_px."""
    opts = ReconOptions.build(options)
    if not frames:
        raise InputError("reconstruct_sequence: no framesets")
    times = np.arange(len(frames)) / 30.0 if times_s is None else np.asarray(times_s, float)
    if len(times) != len(frames):
        raise InputError(f"reconstruct_sequence: {len(frames)} framesets but {len(times)} times")
    scene = {"I_inf": float(I_inf), "sigma_t": float(sigma_t), "background": background}
    shifts: dict = {}
    if poses and opts.pose_rounds > 0 and len(cameras) > 1:
        picks = sorted({int(round(v)) for v in np.linspace(0, len(frames) - 1, min(3, len(frames)))})
        cameras, shifts = refine_poses([frames[k] for k in picks], cameras, volume, opts, **scene)
    table = None
    if opts.select and len(frames[len(frames) // 2]) >= 3:
        opts, table = select_model([frames[len(frames) // 2]], cameras, volume, opts, **scene)
    out = solve_window(frames, cameras, volume, opts, times, scene, shifts)
    for res in out:
        res.options["model_selection"] = table
    return out


def solve_window(frames, cameras, volume, opts: ReconOptions, times, scene: dict, shifts=None) -> list[VoxelResult]:
    """reconstruct_sequence's forward pass over `frames` with the cameras as given (poses already refined).
    Colour frames ((H, W, C) images) are solved channel by channel (thesis section 5.3.7, separate
    channels) and merged by merge_channels: one velocity, from the channels' summed density."""
    n_channels = max(np.ndim(im) for im in frames[0].values()) if frames and frames[0] else 2
    if n_channels == 3:
        C = next(im.shape[2] for im in frames[0].values())
        parts = [
            solve_window(
                [{n: im[..., c] for n, im in fr.items()} for fr in frames],
                cameras,
                volume,
                opts,
                times,
                channel_scene(scene, c, C),
                shifts,
            )
            for c in range(C)
        ]
        return merge_channels(parts, volume, times)
    out: list[VoxelResult] = []
    velocity = None
    for t, images in enumerate(frames):
        prior, dt = None, float(times[t] - times[t - 1]) if t > 0 else 0.0
        if t > 0 and opts.transport > 0:
            prior = out[-1].rho if velocity is None else advect(out[-1].rho, velocity, volume, dt)
        res = fit_frame(
            images,
            {n: cameras[n] for n in images},
            volume,
            opts,
            prior=prior,
            transport=opts.transport * (t > 0),
            **scene,
        )
        if t > 0 and dt > 0:
            velocity = estimate_velocity(out[-1].rho, res.rho, volume, dt)
            res.velocity = velocity
        res.figures["pose_shift_px"] = dict(shifts or {})
        res.volume, res.sigma_t, res.I_inf = volume, scene["sigma_t"], scene["I_inf"]
        res.background = scene["background"] if np.ndim(scene["background"]) == 0 else 0.0
        out.append(res)
    if len(out) > 1 and out[0].velocity is None:
        out[0].velocity = out[1].velocity
    return out


# ------------------------------------------------------------------------------------------- colour
def luminance(images: dict) -> dict:
    """name -> (H, W) image: colour images' channel mean, grey ones as they are (for poses and selection)."""
    return {n: np.asarray(im, float).mean(axis=2) if np.ndim(im) == 3 else im for n, im in images.items()}


def luminance_scene(scene: dict) -> dict:
    """scene with I_inf and the backgrounds averaged over channels (luminance's scene)."""
    bg = scene.get("background", 0.0)

    def mean(b):
        return np.asarray(b, float).mean(axis=2) if np.ndim(b) == 3 else b

    return {
        **scene,
        "I_inf": float(np.mean(scene["I_inf"])),
        "background": {n: mean(b) for n, b in bg.items()} if isinstance(bg, dict) else float(np.mean(bg)),
    }


def channel_scene(scene: dict, c: int, n: int) -> dict:
    """scene of colour channel c of n: its I_inf (scalar or (n,)) and background (scalar, (H, W) or (H, W, n))."""

    def pick(b):
        return np.asarray(b, float)[..., c] if np.ndim(b) == 3 else b

    bg = scene.get("background", 0.0)
    return {
        **scene,
        "I_inf": float(np.broadcast_to(np.asarray(scene["I_inf"], float), (n,))[c]),
        "background": {k: pick(b) for k, b in bg.items()} if isinstance(bg, dict) else pick(bg),
    }


def merge_channels(parts: list[list[VoxelResult]], volume: Volume, times) -> list[VoxelResult]:
    """Per-channel sequences (C lists of T results) as one: rho (Z, Y, X, C), velocity of the summed density
    (estimate_velocity), gains the channels' geometric mean per view, input_rmse their RMS."""
    out: list[VoxelResult] = []
    for t, per in enumerate(zip(*parts)):
        rho = np.stack([r.rho for r in per], axis=-1)
        gains = {n: float(np.exp(np.mean([np.log(max(r.gains[n], 1e-12)) for r in per]))) for n in per[0].gains}
        figures = {**per[0].figures, "input_rmse": float(np.sqrt(np.mean([r.figures["input_rmse"] ** 2 for r in per])))}
        res = dataclasses.replace(per[0], rho=rho, gains=gains, figures=figures, velocity=None)
        res.I_inf = np.array([r.I_inf for r in per])
        res.seconds = float(sum(r.seconds for r in per))
        if t > 0 and times[t] > times[t - 1]:
            res.velocity = estimate_velocity(out[-1].rho.sum(-1), rho.sum(-1), volume, float(times[t] - times[t - 1]))
        out.append(res)
    if len(out) > 1:
        out[0].velocity = out[1].velocity
    return out


# ------------------------------------------------------------------------------------- model economy
SMOOTHNESS_CHOICES = (1e-5, 1e-4, 1e-3)
SELECTION_TOLERANCE = 0.005  # ties: the strongest smoothing within 0.5 % of the best CV error
SELECTION_FOLDS = 3  # inputs left out in turn (evenly spread over the sorted names)


def select_model(frames: list[dict], cameras: dict, volume: Volume, options: ReconOptions, **scene):
    """Leave-one-input-out cross-validation of the smoothness weight on `frames` (name -> (H, W) DN; at
    least three views each): every choice of SMOOTHNESS_CHOICES is fitted without each input in turn and
    scored by the relative RMSE of the left-out view's render (its own least-squares gain) against its
    image, at the fit's binning (at most SELECTION_FOLDS inputs left out, half the iterations). Picks the
    best mean error; within SELECTION_TOLERANCE of it (a tie) the strongest smoothing.

    Returns (options with the chosen smoothness, table: list of {'smoothness', 'cv_rel_rmse'})."""
    table = []
    frames, scene = [luminance(f) for f in frames], luminance_scene(scene)
    bg = scene.get("background", 0.0)
    for s in SMOOTHNESS_CHOICES:
        opts = options.replace(smoothness=s, voxel_iterations=max(options.voxel_iterations // 2, 3))
        errors = []
        for images in frames:
            names = list(images)
            if len(names) < 3:
                continue
            bgs = bg if isinstance(bg, dict) else {n: bg for n in names}
            ims, mods, bgs, _ = resolution.match(
                images, {n: cameras[n] for n in names}, volume, opts.binning, dict(bgs)
            )
            folds = sorted(names)
            folds = [folds[int(round(k))] for k in np.linspace(0, len(folds) - 1, min(SELECTION_FOLDS, len(folds)))]
            for n in folds:
                rest = {m: images[m] for m in names if m != n}
                res = fit_frame(rest, cameras, volume, opts, **scene)
                R = render_image(scene["sigma_t"] * res.rho, volume, mods[n], 1.0, scene["I_inf"], bgs[n]) - bgs[n]
                b = np.asarray(ims[n], float) - bgs[n]
                g = float((R * b).sum() / max(float((R * R).sum()), 1e-12))
                errors.append(float(np.linalg.norm(g * R - b) / max(np.linalg.norm(b), 1e-12)))
        table.append({"smoothness": s, "cv_rel_rmse": float(np.mean(errors)) if errors else float("nan")})
    scored = [r for r in table if np.isfinite(r["cv_rel_rmse"])]
    if not scored:
        return options, table
    best = min(r["cv_rel_rmse"] for r in scored)
    chosen = max(
        (r for r in scored if r["cv_rel_rmse"] <= (1 + SELECTION_TOLERANCE) * best), key=lambda r: r["smoothness"]
    )
    return options.replace(smoothness=chosen["smoothness"]), table
