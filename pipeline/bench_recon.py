"""Reconstruction quality and speed on simulated scenes: the thesis's comparisons, the peers, a Pareto sweep.

`firerig bench recon [--quick] [--scene plume|torch|both] [--out DIR]`

Scenes: capture.simflame's 'plume' (thick, turbulent) and 'torch' (thin sheet) densities on the sim rig's
volume (rigs/sim-5cam.toml: (96, 64, 64), sigma_t 12, I_inf 240), rendered through the true camera models
(recon.render.render_image) with capture.sim's sensor noise (add_noise). Cameras are copies of the rig's
cam0 at other azimuths on its 90-degree arc: input sets of 2, 3, 5 and 10 evenly spread cameras, and held-out
cameras at 11.25, 33.75, 56.25 and 78.75 degrees, in no input set. Figures per configuration (thesis §5.3.6):

  mse_input        per-pixel MSE (DN^2) of the reconstruction's renders against the input images ('MSE (input)')
  mse_all          the same over input and held-out images together ('MSE (all)': every ground-truth view)
  heldout_rel_rmse mean over the held-out cameras of RMS(render - image) / RMS(image) (recon.select's score)
  heldout_clean_rel_rmse  the same against the noise-free held-out renders of the truth (no noise floor)
  nrmse_3d         ||rho - truth|| / ||truth|| on the voxel grid
  seconds          wall time of the reconstruction alone (recon.reconstruct's .seconds, or the peer's call)
                   (the cameras' exact-ray matrices, built once per process, are built before timing)

Renders for scoring go through `Projector`, the same midpoint-rule trilinear line integrals as
recon.render.ray_line_integrals precomputed as one sparse matrix per camera (tests check it against
render_image), so that scoring a configuration costs milliseconds, not seconds.

Studies (CSV columns: see COLUMNS): table51 (variance methods, 1 resample), table52 (coherence methods),
fig511 (resample steps 0-3), fig512 (2, 3, 5, 10 cameras, the balanced preset), peers (recon.peers at 5
cameras), solvers (scipy nnls on dense matrices vs nnls_ws vs fista on the same slice systems), pareto (time
vs held-out error over blobs_per_ray, resample_steps, smooth_slices, n_slices, image resolution, solver).
Every timing ratio is of two figures measured in the same run.
"""
from __future__ import annotations

import csv
import dataclasses
import pathlib
import time
import warnings
import zlib

import numpy as np
import scipy.sparse

from recon.resolution import bin_image, binned_model  # noqa: F401  (the bench's binning, issue 12)


def limit_blas_threads(n: int = 1) -> list[str]:
    """Set every loaded OpenBLAS (numpy's and scipy's) to n threads; returns the libraries set.

    On shared cores a multi-threaded BLAS under contention makes recon's Cholesky/NNLS calls 10-20x
    slower and the timings meaningless, so the bench runs single-threaded BLAS, like recon's solver tests
    (OPENBLAS_NUM_THREADS=1). Equivalent to that variable set before the process starts.
    """
    import ctypes

    import scipy.linalg  # noqa: F401  (load scipy's own OpenBLAS before looking for it)
    import scipy.optimize  # noqa: F401

    done = []
    try:
        libs = {line.split()[-1] for line in open("/proc/self/maps") if "openblas" in line.lower() and ".so" in line}
    except OSError:
        return done
    for path in sorted(libs):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for sym in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads64_",
                    "openblas_set_num_threads"):
            fn = getattr(lib, sym, None)
            if fn is not None:
                fn(ctypes.c_int(n))
                done.append(pathlib.Path(path).name)
                break
    return done

ROOT = pathlib.Path(__file__).resolve().parents[1]
SIM_RIG = ROOT / "rigs" / "sim-5cam.toml"
SCENES = ("plume", "torch")
HELDOUT_AZ = (11.25, 33.75, 56.25, 78.75)
CAMERA_SETS = {2: (0.0, 90.0), 3: (0.0, 45.0, 90.0), 5: (0.0, 22.5, 45.0, 67.5, 90.0),
               10: tuple(float(a) for a in np.linspace(0.0, 90.0, 10))}
PEER_ITERATIONS = 100  # recon.peers' default
COLUMNS = ("scene", "study", "label", "method", "cameras", "blobs_per_ray", "resample_steps", "variance",
           "smooth_slices", "resample_neighbours", "n_slices", "solver", "refine_iterations", "resolution", "n_blobs",
           "seconds",
           "mse_input", "mse_heldout", "mse_all", "heldout_rel_rmse", "heldout_clean_rel_rmse", "nrmse_3d", "pareto")
SOLVER_COLUMNS = ("scene", "blobs_per_ray", "slices", "rays", "blobs", "solver", "seconds", "time_ratio_vs_nnls",
                  "objective", "objective_gap_max", "objective_gap_total")


def cam_name(az: float) -> str:
    return f"az{az:06.2f}"


# ----------------------------------------------------------------------------------------------- scenes

@dataclasses.dataclass
class Scene:
    """A simulated flame and its noisy images from every camera the bench uses (name -> uint8 (H, W))."""

    name: str
    volume: object
    truth: np.ndarray
    sigma_t: float
    I_inf: float
    background: float
    models: dict
    images: dict
    clean: dict  # the noise-free renders of the truth, name -> float (H, W)

    def inputs(self, n_cameras: int, resolution: int = 1) -> tuple[dict, dict]:
        """(images, models) of the n_cameras input set, binned `resolution` x `resolution` if > 1."""
        names = [cam_name(a) for a in CAMERA_SETS[n_cameras]]
        images = {n: self.images[n] for n in names}
        models = {n: self.models[n] for n in names}
        if resolution > 1:
            images = {n: bin_image(im, resolution) for n, im in images.items()}
            models = {n: binned_model(m, resolution) for n, m in models.items()}
        return images, models


def camera_models(rig, azimuths) -> dict:
    """True models of copies of the rig's cam0 at the given azimuths (deg), by cam_name."""
    from capture.rig import CameraSpec
    from capture.simrig import sim_camera_model

    base = rig.camera("cam0")
    return {cam_name(a): sim_camera_model(CameraSpec(cam_name(a), base.backend, "input",
                                                     {**base.options, "azimuth_deg": float(a)}))
            for a in azimuths}


def all_azimuths(camera_counts) -> list[float]:
    return sorted({a for n in camera_counts for a in CAMERA_SETS[n]} | set(HELDOUT_AZ))


def make_scene(preset: str, rig, azimuths, seed: int | None = None, models: dict | None = None, shape=None) -> Scene:
    """The flame `preset` (capture.simflame, the rig's [scene] seed and shape unless given) seen by cameras at
    `azimuths` (models: their camera_models, if already made)."""
    from capture.sim import add_noise
    from capture.simflame import FlameSimulation
    from recon.geometry import Volume
    from recon.render import render_image

    sc = rig.scene
    seed = int(sc.get("seed", 0)) if seed is None else seed
    volume = Volume(tuple(rig.volume_min), tuple(rig.volume_max), tuple(shape or sc.get("shape", (96, 64, 64))))
    truth = FlameSimulation(preset, volume.shape, seed).density
    sigma_t, I_inf, bg = float(sc.get("sigma_t", 10.0)), float(sc.get("I_inf", 240.0)), float(sc.get("background", 0.0))
    models = models if models is not None else camera_models(rig, azimuths)
    o = rig.camera("cam0").options
    images, clean = {}, {}
    for n in (cam_name(a) for a in azimuths):
        clean[n] = render_image(truth, volume, models[n], sigma_t, I_inf, bg)
        rng = np.random.default_rng([seed, zlib.crc32(f"{preset}/{n}".encode())])
        images[n] = add_noise(clean[n], np.uint8, float(o.get("full_well_e", 6000.0)), float(o.get("read_noise_dn", 1.0)), rng)
    return Scene(preset, volume, truth, sigma_t, I_inf, bg, {n: models[n] for n in images}, images, clean)


# -------------------------------------------------------------------------------------------- scoring

class Projector:
    """Per-camera sparse line-integral matrices P (H*W, Z*Y*X) (recon.render.ray_matrix: P @ rho.ravel()
    equals recon.render.ray_line_integrals(rho, volume, model)), built once per camera and reused for every
    render."""

    def __init__(self, volume, models: dict):
        self.volume, self.models = volume, models
        self._P: dict = {}

    def matrix(self, name: str):
        from recon.render import ray_operator  # ray_matrix's rows, matrix-free for large cameras (issue 12)

        if name not in self._P:
            self._P[name] = ray_operator(self.volume, self.models[name])
        return self._P[name]

    def line_integrals(self, rho, name: str) -> np.ndarray:
        return self.matrix(name).image(np.asarray(rho, np.float32))

    def render(self, rho, name: str, sigma_t: float, I_inf: float, background: float = 0.0) -> np.ndarray:
        from recon.imaging import forward

        return forward(sigma_t * self.line_integrals(rho, name), I_inf, background)


def score(scene: Scene, projector: Projector, rho, input_names) -> dict:
    """The thesis's error figures of density `rho` (Z, Y, X): see the module docstring."""
    from recon.metrics import mse, nrmse, relative_rmse

    def render(n):
        return projector.render(rho, n, scene.sigma_t, scene.I_inf, scene.background)
    held = [cam_name(a) for a in HELDOUT_AZ]
    e_in = [mse(render(n), scene.images[n]) for n in input_names]
    r_held = {n: render(n) for n in held}
    e_held = [mse(r_held[n], scene.images[n]) for n in held]
    return dict(mse_input=float(np.mean(e_in)), mse_heldout=float(np.mean(e_held)),
                mse_all=float(np.mean(e_in + e_held)),
                heldout_rel_rmse=float(np.mean([relative_rmse(r_held[n], scene.images[n]) for n in held])),
                heldout_clean_rel_rmse=float(np.mean([relative_rmse(r_held[n], scene.clean[n]) for n in held])),
                nrmse_3d=nrmse(rho, scene.truth))


def reference_row(scene: Scene, projector: Projector) -> dict:
    """The 'reference' study's row: the truth itself scored (the floor of the image errors)."""
    return {"scene": scene.name, "study": "reference", "label": "truth", "method": "truth", "cameras": 5,
            "seconds": 0.0, **score(scene, projector, scene.truth, list(scene.inputs(5)[0]))}


def pareto_front(times, errors) -> np.ndarray:
    """(n,) bool: True where no other point is at least as fast and as accurate and better in one of them."""
    t, e = np.asarray(times, float), np.asarray(errors, float)
    front = np.ones(len(t), bool)
    for i in range(len(t)):
        dominated = (t <= t[i]) & (e <= e[i]) & ((t < t[i]) | (e < e[i]))
        front[i] = not dominated.any()
    return front


# ------------------------------------------------------------------------------------------------ runs

def _reconstruct_defaults() -> dict:
    import inspect

    import recon

    return {k: p.default for k, p in inspect.signature(recon.reconstruct).parameters.items()
            if p.default is not inspect.Parameter.empty}


class Runner:
    """Runs and scores configurations on one scene, each once (a configuration shared by several studies
    is reconstructed once and its row copied)."""

    def __init__(self, scene: Scene, projector: Projector, log=print):
        self.scene, self.projector, self.log = scene, projector, log
        self._memo: dict = {}

    def blobs(self, study: str, label: str, options: dict, cameras: int = 5, resolution: int = 1) -> dict:
        import recon

        key = ("blobs", cameras, resolution, tuple(sorted({**_reconstruct_defaults(), **options}.items())))
        if key not in self._memo:
            images, models = self.scene.inputs(cameras, resolution)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = recon.reconstruct(images, models, self.scene.volume, I_inf=self.scene.I_inf,
                                        sigma_t=self.scene.sigma_t, background=self.scene.background, **options)
            o = res.options
            row = dict(method="blobs", cameras=cameras, blobs_per_ray=options.get("blobs_per_ray", 0.5),
                       resample_steps=o["resample_steps"], variance=o["variance"], smooth_slices=o["smooth_slices"],
                       resample_neighbours=o["resample_neighbours"], n_slices=o["n_slices"], solver=o["solver"],
                       refine_iterations=o.get("refine_iterations", 0),
                       resolution=resolution, n_blobs=res.n_blobs, seconds=res.seconds,
                       **score(self.scene, self.projector, res.density(), list(self.scene.inputs(cameras)[0])))
            self._memo[key] = row
            self._report(label, row)
        return {"scene": self.scene.name, "study": study, "label": label, **self._memo[key]}

    def peer(self, study: str, method: str, cameras: int = 5, iterations: int = PEER_ITERATIONS) -> dict:
        from recon import peers

        key = ("peer", method, cameras, iterations)
        if key not in self._memo:
            images, models = self.scene.inputs(cameras)
            t = time.perf_counter()
            rho = peers.peer_reconstruct(images, models, self.scene.volume, method=method, I_inf=self.scene.I_inf,
                                         sigma_t=self.scene.sigma_t, background=self.scene.background,
                                         iterations=iterations)
            seconds = time.perf_counter() - t
            row = dict(method=method, cameras=cameras, n_slices=self.scene.volume.shape[0], resolution=1,
                       seconds=seconds, **score(self.scene, self.projector, rho, list(images)))
            self._memo[key] = row
            self._report(method, row)
        return {"scene": self.scene.name, "study": study, "label": method, **self._memo[key]}

    def _report(self, label, row):
        self.log(f"  {self.scene.name:5s} {label:34s} {row['cameras']:2d} cams {row['seconds']:7.2f} s  "
                 f"held-out {row['heldout_rel_rmse']:.4f}  MSE in {row['mse_input']:7.2f} all {row['mse_all']:7.2f}"
                 f"  3D {row['nrmse_3d']:.4f}")


def slice_systems(scene: Scene, cameras: int, blobs_per_ray: float, z_index, k: float = 2.0):
    """(A, b) of the slices z_index as recon.reconstruct builds them (no smoothing, uniform tiling, one
    blob set for every slice): A the scipy.sparse CSR (q, r) of Eq. 5.9 (blobs.line_matrix per camera,
    stacked), b the rays' optical depths (Eq. 5.4)."""
    from recon import blobs, imaging, slices

    images, models = scene.inputs(cameras)
    vol = scene.volume
    names = sorted(images)
    depth = {n: imaging.to_line_integral(images[n], scene.I_inf, scene.background, 1.0)[0] for n in names}
    angles = {n: slices.fan_angles(models[n], vol) for n in names}
    zs = vol.axis("z")
    rays = {n: [slices.slice_rays(models[n], vol, zs[i], angles[n]) for i in z_index] for n in names}
    q_mean = np.mean([sum(rays[n][j].valid.sum() for n in names) for j in range(len(z_index))])
    lo, hi = np.asarray(vol.lo[:2]), np.asarray(vol.hi[:2])
    spacing = float(np.sqrt(np.prod(hi - lo) / (max(blobs_per_ray * q_mean, 1.0) * np.sqrt(3) / 2)))
    centres = blobs.triangular_tiling(lo, hi, spacing)
    sigmas = np.full(len(centres), spacing / k)
    out = []
    for j in range(len(z_index)):
        As, bs = [], []
        for n in names:
            r = rays[n][j]
            v = r.valid
            As.append(blobs.line_matrix(np.broadcast_to(r.origin, (v.sum(), 2)), r.directions[v], centres, sigmas,
                                        r.path_scale[v]))
            bs.append(slices.sample_image(depth[n], r.pixels[v]))
        out.append((scipy.sparse.vstack(As, format="csr"), np.concatenate(bs)))
    return out


def solver_study(scene: Scene, blobs_per_ray: float, z_all, z_fista, log=print) -> list[dict]:
    """scipy nnls (dense, per slice, cold) vs nnls_ws (solve_many, warm-started) on slices z_all, and both
    against fista on the subset z_fista (cold, as it is slow): time ratios and objective gaps vs nnls.

    The reference times scipy.optimize.nnls on the dense matrices, converted before its clock starts; the
    other solvers are timed from the sparse CSR matrices as recon.api passes them, so their time includes
    whatever they build from A (nnls_ws: its CSC copy and working-set Gram matrix; fista: the dense A)."""
    from recon import solve

    rows = []
    solve.solve_many([scipy.sparse.eye(2, format="csr")] * 2, [np.ones(2)] * 2)  # numba's compile or cache load: not timed
    for solvers, zi in ((("nnls", "nnls_ws"), z_all), (("nnls", "fista"), z_fista)):
        if not zi:
            continue
        systems = slice_systems(scene, 5, blobs_per_ray, zi)
        As, bs = [A for A, _ in systems], [b for _, b in systems]
        dense = [A.toarray() for A in As]
        ref_t, ref_obj = None, None
        for name in solvers:
            t = time.perf_counter()
            if name == "nnls":
                xs = [solve.nnls(D, b) for D, b in zip(dense, bs)]
            else:
                xs = solve.solve_many(As, bs, name, warm=(name == "nnls_ws"))
            sec = time.perf_counter() - t
            obj = np.array([solve.objective(A, b, x) for A, b, x in zip(As, bs, xs)])
            if ref_obj is None:
                ref_t, ref_obj = sec, obj
            gaps = (obj - ref_obj) / np.maximum(ref_obj, np.finfo(float).tiny)
            rows.append(dict(scene=scene.name, blobs_per_ray=blobs_per_ray, slices=len(zi),
                             rays=int(np.mean([A.shape[0] for A in As])), blobs=As[0].shape[1], solver=name,
                             seconds=sec, time_ratio_vs_nnls=ref_t / sec, objective=float(obj.sum()),
                             objective_gap_max=float(gaps.max()),
                             objective_gap_total=float(obj.sum() / ref_obj.sum() - 1)))
            log(f"  {scene.name:5s} solver {name:8s} bpr {blobs_per_ray:.2f} {len(zi):3d} slices {sec:7.2f} s  "
                f"speed-up vs nnls {ref_t / sec:5.2f}x  objective gap max {gaps.max():+.2e}")
    return rows


# ----------------------------------------------------------------------------------------------- plan

MODES = ("tiny", "quick", "full")  # tiny: the tests' smallest path through every study


def camera_counts(mode: str) -> tuple[int, ...]:
    return {"tiny": (2, 5), "quick": (2, 3, 5)}.get(mode, (2, 3, 5, 10))


def pareto_grid(mode: str, full_slices: int) -> list[tuple[dict, int]]:
    """(options, resolution) of the Pareto sweep: blob count, resampling, coherence, slices, resolution, solver,
    exact-ray refinement iterations."""
    half = max(full_slices // 2, 1)
    if mode == "tiny":
        return [({"blobs_per_ray": 0.15}, 1), ({"blobs_per_ray": 0.25, "n_slices": half}, 1), ({"blobs_per_ray": 0.25}, 2)]
    if mode == "quick":
        grid = [({"blobs_per_ray": b, "resample_steps": r}, 1) for b in (0.15, 0.25, 0.5) for r in (0, 1)]
        grid += [({"blobs_per_ray": b, "resample_steps": 1, "resample_neighbours": True}, 1) for b in (0.15, 0.25, 0.5)]
        grid += [({"blobs_per_ray": b, "n_slices": half}, 1) for b in (0.25, 0.5)]
        grid += [({"blobs_per_ray": b}, 2) for b in (0.25, 0.5)]
        grid += [({"blobs_per_ray": b, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": i}, 1)
                 for b in (0.15, 0.25, 0.5) for i in (5, 15)]
        return grid
    bprs = (0.15, 0.25, 0.5, 0.8)
    grid = [({"blobs_per_ray": b, "resample_steps": r, "smooth_slices": s}, 1) for b in bprs for r in (0, 1) for s in (0, 1)]
    grid += [({"blobs_per_ray": b, "resample_steps": r, "n_slices": half}, 1) for b in bprs for r in (0, 1)]
    grid += [({"blobs_per_ray": b, "resample_steps": r}, 2) for b in bprs for r in (0, 1)]
    grid += [({"blobs_per_ray": b, "n_slices": half}, 2) for b in bprs]
    grid += [({"blobs_per_ray": b, "resample_steps": 1, "resample_neighbours": True}, 1) for b in (0.15, 0.25, 0.5)]
    grid += [({"blobs_per_ray": b, "resample_steps": 1, "smooth_slices": 1, "resample_neighbours": True}, 1)
             for b in (0.25, 0.5)]
    grid += [({"blobs_per_ray": b, "solver": "nnls"}, 1) for b in (0.25, 0.5)]
    grid += [({"blobs_per_ray": b, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": i}, 1)
             for b in (0.15, 0.25, 0.5) for i in (5, 15, 30)]
    grid += [({"blobs_per_ray": b, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": 15}, 2)
             for b in (0.25, 0.5)]
    grid += [({"blobs_per_ray": b, "refine_iterations": 15}, 1) for b in (0.25, 0.5)]
    return grid


KNOB_DEFAULTS = {"blobs_per_ray": 0.5, "resample_steps": 0, "smooth_slices": 0, "resample_neighbours": False,
                 "n_slices": None, "solver": "nnls_ws", "refine_iterations": 0}


def knob_label(options: dict, resolution: int, full_slices: int) -> str:
    o = options
    parts = [f"bpr {o.get('blobs_per_ray', 0.5):g}", f"rs {o.get('resample_steps', 0)}",
             f"sm {o.get('smooth_slices', 0)}" + ("+nb" if o.get("resample_neighbours") else ""),
             f"z {o.get('n_slices') or full_slices}", f"res 1/{resolution}"]
    if o.get("refine_iterations"):
        parts.append(f"ref {o['refine_iterations']}")
    if o.get("solver", "nnls_ws") != "nnls_ws":
        parts.append(o["solver"])
    return " ".join(parts)


def run_scene(scene: Scene, projector: Projector, mode: str = "full", log=print) -> tuple[list[dict], list[dict]]:
    """Every study on one scene: (rows with COLUMNS, solver rows with SOLVER_COLUMNS)."""
    from recon import peers
    from recon.presets import PRESETS, options as preset_options

    quick, tiny = mode != "full", mode == "tiny"
    R = Runner(scene, projector, log)
    rows = []
    base = preset_options("balanced")
    full = scene.volume.shape[0]
    t_scene = time.perf_counter()

    log(f"[{scene.name}] reference: the truth itself (the noise floor of the image errors)")
    rows.append(reference_row(scene, projector))

    log(f"[{scene.name}] presets (5 cameras) and the peers")
    for name in PRESETS:
        rows.append(R.blobs("presets", name, preset_options(name)))
    peer_methods = ("astra_sart", "sirt3d", "fbp") if quick else peers.PEER_METHODS
    for m in peer_methods:
        if m.startswith("astra") and not peers.astra_available():
            log(f"  {m}: astra-toolbox not installed, skipped")
            continue
        rows.append(R.peer("peers", m, iterations=10 if tiny else PEER_ITERATIONS))

    log(f"[{scene.name}] Table 5.1: variance methods (balanced, 1 resample, 5 cameras)")
    for v, label in (("nn", "nearest neighbour"), ("nn-min", "nearest neighbour with minimum"),
                     ("delaunay", "Delaunay triangulation"))[(2 if tiny else 0):]:
        rows.append(R.blobs("table51", label, {**base, "resample_steps": 1, "variance": v}))

    log(f"[{scene.name}] Table 5.2: coherence methods (balanced, 1 resample, 5 cameras)")
    for label, extra in (("none", {}), ("sampling", {"resample_neighbours": True}),
                         ("image smoothing", {"smooth_slices": 1}),
                         ("both", {"resample_neighbours": True, "smooth_slices": 1}))[:(1 if tiny else 4)]:
        opts = {**base, "resample_steps": 1, "smooth_slices": 0, "resample_neighbours": False, **extra}
        rows.append(R.blobs("table52", label, opts))

    log(f"[{scene.name}] Figure 5.11: number of resamples (balanced, 5 cameras)")
    for steps in ((0, 1) if tiny else (0, 1, 2) if quick else (0, 1, 2, 3)):
        rows.append(R.blobs("fig511", f"{steps} resamples", {**base, "resample_steps": steps}))

    log(f"[{scene.name}] Figure 5.12: number of cameras (balanced, and astra_sart)")
    for n in camera_counts(mode):
        rows.append(R.blobs("fig512", f"balanced, {n} cameras", base, cameras=n))
        if peers.astra_available() and (not quick or n == 5):
            rows.append(R.peer("fig512", "astra_sart", cameras=n, iterations=10 if tiny else PEER_ITERATIONS))

    log(f"[{scene.name}] Pareto sweep (5 cameras)")
    pareto_rows = [R.blobs("pareto", knob_label(o, res, full), {**base, **KNOB_DEFAULTS, **o}, resolution=res)
                   for o, res in pareto_grid(mode, full)]
    front = pareto_front([r["seconds"] for r in pareto_rows], [r["heldout_rel_rmse"] for r in pareto_rows])
    for r, f in zip(pareto_rows, front):
        r["pareto"] = bool(f)
    rows += pareto_rows

    log(f"[{scene.name}] solvers on the same slice systems (5 cameras)")
    mid = full // 2
    z_all = [mid] if tiny else list(range(mid - 8, mid + 8)) if quick else list(range(full))
    z_fista = [mid] if quick else list(range(mid - 2, mid + 2))
    solver_rows = []
    bprs = (0.15,) if tiny else sorted({PRESETS[p].get("blobs_per_ray", KNOB_DEFAULTS["blobs_per_ray"]) for p in PRESETS})
    for bpr in bprs:
        solver_rows += solver_study(scene, bpr, z_all, z_fista if bpr <= 0.25 else [], log)
    log(f"[{scene.name}] done in {time.perf_counter() - t_scene:.0f} s")
    return rows, solver_rows


def finer_truth_study(rig, azimuths, models, projector, log=print) -> list[dict]:
    """Presets and the 5-camera peers on the plume simulated and rendered at twice the grid resolution in
    each axis, reconstructed on the usual grid: scene 'plume-2x', its truth the 2x2x2 block mean.

    The main scenes render the truth with the very operator (recon.render on the same voxel grid) that
    sirt3d and recon.refine fit, an inverse crime; here the images carry detail no reconstruction on the
    grid can represent, as a real flame's do.
    """
    t = time.perf_counter()
    coarse = projector.volume
    azimuths = sorted(set(CAMERA_SETS[5]) | set(HELDOUT_AZ))  # the 5 inputs and the held-out cameras
    fine = make_scene("plume", rig, azimuths, models=models, shape=tuple(2 * n for n in coarse.shape))
    Z, Y, X = coarse.shape
    truth = fine.truth.reshape(Z, 2, Y, 2, X, 2).mean(axis=(1, 3, 5))
    scene = dataclasses.replace(fine, name="plume-2x", volume=coarse, truth=truth)
    log(f"[plume-2x] the plume at {fine.truth.shape} rendered on its own grid ({time.perf_counter() - t:.0f} s); "
        f"reconstructed on {coarse.shape}")
    from recon import peers
    from recon.presets import PRESETS, options as preset_options

    R = Runner(scene, projector, log)
    rows = [reference_row(scene, projector)]
    log(f"  plume-2x truth on the coarse grid: held-out {rows[0]['heldout_rel_rmse']:.4f} (the representation floor)")
    rows += [R.blobs("presets", name, preset_options(name)) for name in PRESETS]
    rows += [R.peer("peers", m) for m in ("astra_sart", "sirt3d") if m == "sirt3d" or peers.astra_available()]
    return rows


# ------------------------------------------------------------------------------------------- reporting

def write_csv(path, rows, columns) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({c: _fmt(r.get(c, "")) for c in columns})


def read_csv(path) -> list[dict]:
    """Rows written by write_csv, with numbers, booleans and empty cells (None) parsed back."""
    def parse(v):
        if v == "":
            return None
        if v in ("True", "False"):
            return v == "True"
        for kind in (int, float):
            try:
                return kind(v)
            except ValueError:
                pass
        return v
    with open(path, newline="") as f:
        return [{k: parse(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    return "" if v is None else v


def _table(rows, log) -> None:
    log(f"    {'label':36s} {'cams':>4s} {'seconds':>8s} {'MSE in':>8s} {'MSE all':>8s} {'held-out':>8s} "
        f"{'clean':>7s} {'3D':>7s}")
    for r in rows:
        log(f"    {r['label'][:36]:36s} {r['cameras']:4d} {r['seconds']:8.2f} {r['mse_input']:8.2f} {r['mse_all']:8.2f} "
            f"{r['heldout_rel_rmse']:8.4f} {r['heldout_clean_rel_rmse']:7.4f} {r['nrmse_3d']:7.4f}"
            + ("  *front*" if r.get("pareto") is True else ""))


def summarize(rows, solver_rows, log=print) -> tuple[list[str], bool]:
    """Print the tables, the ratio lines and the target verdicts; returns (verdict lines, all passed)."""
    titles = {"reference": "reference (truth rendered: the noise floor)", "presets": "presets (5 cameras)",
              "peers": "peers (5 cameras, recon.peers, 100 iterations)", "table51": "Table 5.1 variance methods",
              "table52": "Table 5.2 coherence methods", "fig511": "Figure 5.11 number of resamples",
              "fig512": "Figure 5.12 number of cameras", "pareto": "Pareto sweep (5 cameras)"}
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    for sc in scenes:
        for study, title in titles.items():
            sel = [r for r in rows if r["scene"] == sc and r["study"] == study]
            if sel:
                log(f"[{sc}] {title}")
                _table(sel, log)
    if solver_rows:
        log("solvers on the same slice systems (5 cameras; speed-up = scipy nnls dense time / solver time)")
        for r in solver_rows:
            log(f"    {r['scene']:5s} bpr {r['blobs_per_ray']:.2f} {r['slices']:3d} slices q~{r['rays']} r={r['blobs']} "
                f"{r['solver']:8s} {r['seconds']:7.2f} s  speed-up {r['time_ratio_vs_nnls']:6.2f}x  "
                f"objective gap max {r['objective_gap_max']:+.1e} total {r['objective_gap_total']:+.1e}")
    verdicts, ok = [], True
    for sc in scenes:
        sart = next((r for r in rows if r["scene"] == sc and r["study"] == "peers" and r["label"] == "astra_sart"), None)
        if sart is None:
            continue
        peers_ = [(lab, r) for lab, key in (("non-negative SART", "astra_sart"), ("exact-ray SIRT (sirt3d)", "sirt3d"))
                  for r in rows if r["scene"] == sc and r["study"] == "peers" and r["label"] == key]
        for name in ("fast", "balanced", "accurate"):
            p = next((r for r in rows if r["scene"] == sc and r["study"] == "presets" and r["label"] == name), None)
            for lab, q in peers_ if p else ():
                log(f"ratio [{sc}] {name} / {lab} (5 cameras, same run): time {p['seconds'] / q['seconds']:.3f}x "
                    f"({p['seconds']:.2f} s vs {q['seconds']:.2f} s), held-out {p['heldout_rel_rmse'] / q['heldout_rel_rmse']:.3f}x "
                    f"({p['heldout_rel_rmse']:.4f} vs {q['heldout_rel_rmse']:.4f}), held-out vs clean "
                    f"{p['heldout_clean_rel_rmse'] / q['heldout_clean_rel_rmse']:.3f}x, 3D "
                    f"{p['nrmse_3d'] / q['nrmse_3d']:.3f}x")
        if sc == "plume":
            b = next(r for r in rows if r["scene"] == sc and r["study"] == "presets" and r["label"] == "balanced")
            ratio = b["heldout_rel_rmse"] / sart["heldout_rel_rmse"]
            passed = ratio <= 0.8
            ok &= passed
            verdicts.append(f"target {'PASS' if passed else 'FAIL'}: plume, 5 cameras: balanced held-out relative RMSE "
                            f"{b['heldout_rel_rmse']:.4f} = {ratio:.3f} x non-negative SART's {sart['heldout_rel_rmse']:.4f} "
                            f"(target <= 0.8 x)")
    for bpr in sorted({r["blobs_per_ray"] for r in solver_rows}):
        for sc in scenes:
            cand = [r for r in solver_rows if r["scene"] == sc and r["blobs_per_ray"] == bpr and r["solver"] != "nnls"]
            if not cand:
                continue
            good = [r for r in cand if r["objective_gap_max"] <= 1e-3]
            best = max(good or cand, key=lambda r: r["time_ratio_vs_nnls"])
            passed = bool(good) and best["time_ratio_vs_nnls"] >= 10
            ok &= passed
            verdicts.append(f"target {'PASS' if passed else 'FAIL'}: {sc}, blobs_per_ray {bpr:g}: fastest solver within 0.1 % "
                            f"of scipy nnls's objective: {best['solver']} {best['time_ratio_vs_nnls']:.2f}x faster than per-slice "
                            f"scipy.optimize.nnls on dense matrices over {best['slices']} slices (objective gap max "
                            f"{best['objective_gap_max']:+.1e}; target >= 10x)")
    for v in verdicts:
        log(v)
    return verdicts, ok


def plot(rows, solver_rows, out: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    written = []

    def sel(sc, study):
        return [r for r in rows if r["scene"] == sc and r["study"] == study]

    def panels(study, width=5.5, height=4.0):
        """A figure with one panel per scene that has rows of `study`: (fig, [(axis, scene), ...])."""
        have = [sc for sc in scenes if sel(sc, study)] or scenes[:1]
        fig, axes = plt.subplots(1, len(have), figsize=(width * len(have), height), squeeze=False)
        return fig, list(zip(axes[0], have))

    def mse_axes(ax, xlabel, title, legend=8):
        ax.set_xlabel(xlabel)
        ax.set_ylabel("per-pixel MSE (DN$^2$)")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=legend)

    def save(fig, name):
        path = out / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    for study, title in (("table51", "Table 5.1: variance methods (1 resample)"),
                         ("table52", "Table 5.2: coherence methods (1 resample)")):
        fig, pairs = panels(study)
        for ax, sc in pairs:
            r = sel(sc, study)
            x = np.arange(len(r))
            ax.bar(x - 0.2, [v["mse_input"] for v in r], 0.4, label="MSE (input)")
            ax.bar(x + 0.2, [v["mse_all"] for v in r], 0.4, label="MSE (all)")
            ax.set_xticks(x, [v["label"] for v in r], rotation=15, fontsize=8)
            mse_axes(ax, "", f"{sc}: {title}")
        save(fig, f"{study}.png")

    fig, pairs = panels("fig511")
    for ax, sc in pairs:
        r = sel(sc, "fig511")
        steps = [v["resample_steps"] for v in r]
        ax.plot(steps, [v["mse_input"] for v in r], "o-", label="MSE (input)")
        ax.plot(steps, [v["mse_all"] for v in r], "s-", label="MSE (all)")
        mse_axes(ax, "number of resamples", f"{sc}: Figure 5.11, 5 cameras")
    save(fig, "fig511.png")

    fig, pairs = panels("fig512")
    for ax, sc in pairs:
        for method, style in (("blobs", "o-"), ("astra_sart", "s--")):
            r = [v for v in sel(sc, "fig512") if v["method"] == method]
            if r:
                ax.plot([v["cameras"] for v in r], [v["mse_all"] for v in r], style, label=f"{method}: MSE (all)")
                ax.plot([v["cameras"] for v in r], [v["mse_input"] for v in r], style, alpha=0.5,
                        label=f"{method}: MSE (input)")
        ax.set_yscale("log")
        mse_axes(ax, "number of input cameras", f"{sc}: Figure 5.12", legend=7)
    save(fig, "fig512.png")

    fig, pairs = panels("presets")
    for ax, sc in pairs:
        r = sel(sc, "presets") + sel(sc, "peers")
        x = np.arange(len(r))
        ax.bar(x, [v["heldout_rel_rmse"] for v in r], color=["C0"] * len(sel(sc, "presets")) + ["C1"] * len(sel(sc, "peers")))
        floor = sel(sc, "reference")
        if floor:
            ax.axhline(floor[0]["heldout_rel_rmse"], color="k", lw=0.8, ls=":",
                       label="truth on this grid" if sc.endswith("-2x") else "truth (noise floor)")
            ax.legend(fontsize=8)
        ax.set_xticks(x, [f"{v['label']}\n{v['seconds']:.1f} s" for v in r], fontsize=7, rotation=30)
        ax.set_ylabel("held-out relative RMSE")
        ax.set_title(f"{sc}: presets vs peers, 5 cameras", fontsize=9)
    save(fig, "peers.png")

    fig, pairs = panels("pareto", 6.5, 5.0)
    for ax, sc in pairs:
        r = sel(sc, "pareto")
        t, e = np.array([v["seconds"] for v in r]), np.array([v["heldout_rel_rmse"] for v in r])
        front = np.array([v["pareto"] for v in r], bool)
        ax.scatter(t[~front], e[~front], c="0.6", s=18, label="configuration")
        o = np.argsort(t[front])
        ax.plot(t[front][o], e[front][o], "o-", c="C3", label="non-dominated front")
        last = None
        for v in np.array(r, dtype=object)[front][o]:  # label the front, skipping points crowding the last label
            here = np.log10([v["seconds"], v["heldout_rel_rmse"]])
            if last is None or np.abs((here - last) / [0.25, 0.03]).max() > 1:
                ax.annotate(v["label"], (v["seconds"], v["heldout_rel_rmse"]), fontsize=6, xytext=(3, 3),
                            textcoords="offset points")
                last = here
        for v in sel(sc, "peers"):
            ax.scatter([v["seconds"]], [v["heldout_rel_rmse"]], marker="x", c="C1")
            ax.annotate(v["label"], (v["seconds"], v["heldout_rel_rmse"]), fontsize=6, color="C1")
        for v in sel(sc, "presets"):
            ax.scatter([v["seconds"]], [v["heldout_rel_rmse"]], marker="*", s=90, c="C2")
            ax.annotate(v["label"], (v["seconds"], v["heldout_rel_rmse"]), fontsize=7, color="C2", xytext=(3, -9),
                        textcoords="offset points")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("reconstruction time (s, this run)")
        ax.set_ylabel("held-out relative RMSE")
        ax.set_title(f"{sc}: time vs held-out error, 5 cameras", fontsize=9)
        ax.legend(fontsize=7)
    save(fig, "pareto.png")
    return written


# ------------------------------------------------------------------------------------------------- CLI

def add_arguments(p) -> None:
    p.add_argument("--out", default="out/bench-recon", help="folder for results.csv, solvers.csv, *.png, summary.txt")
    p.add_argument("--scene", choices=("plume", "torch", "both"), default=None,
                   help="simulated scene(s) (default: both; --quick: plume)")
    p.add_argument("--quick", action="store_true", help="fewer configurations and one scene (about 1-2 minutes)")
    p.add_argument("--blas-threads", type=int, default=1, help="OpenBLAS threads during the bench (default 1)")
    p.add_argument("--replot", action="store_true",
                   help="only re-read --out's results.csv and solvers.csv: print the tables and verdicts, redraw the plots")


def run(args) -> int:
    from capture.rig import load_rig

    out = pathlib.Path(args.out)
    lines: list[str] = []

    def log(msg=""):
        print(msg, flush=True)
        lines.append(msg)
    t0 = time.perf_counter()
    if args.replot:
        missing = [p.name for p in (out / "results.csv", out / "solvers.csv") if not p.is_file()]
        if missing:
            raise ValueError(f"{out}: no {' or '.join(missing)} to replot (run `firerig bench recon --out {out}` first)")
        rows, solver_rows = read_csv(out / "results.csv"), read_csv(out / "solvers.csv")
        summarize(rows, solver_rows, log)
        log(f"redrew {', '.join(p.name for p in plot(rows, solver_rows, out))} in {out}")
        return 0
    out.mkdir(parents=True, exist_ok=True)
    set_libs = limit_blas_threads(args.blas_threads)
    scene_arg = args.scene or ("plume" if args.quick else "both")
    scenes = SCENES if scene_arg == "both" else (scene_arg,)
    rig = load_rig(SIM_RIG)
    mode = "quick" if args.quick else "full"
    counts = camera_counts(mode)
    azimuths = all_azimuths(counts)
    log(f"bench recon: scenes {', '.join(scenes)}; cameras {counts} on the 90-degree arc, held out at "
        f"{', '.join(f'{a:g}' for a in HELDOUT_AZ)} deg; {'quick' if args.quick else 'full'} run; "
        f"OpenBLAS threads {args.blas_threads} ({len(set_libs)} libraries)")
    models = camera_models(rig, azimuths)
    projector = None
    rows, solver_rows = [], []
    for name in scenes:
        t = time.perf_counter()
        scene = make_scene(name, rig, azimuths, models=models)
        t_scene = time.perf_counter() - t
        if projector is None:  # recon.render.ray_matrix: the scoring's and recon.refine's exact rays
            t = time.perf_counter()
            projector = Projector(scene.volume, models)
            for n in models:
                projector.matrix(n)
            log(f"exact-ray matrices of {len(models)} cameras (recon.render.ray_matrix, once per process and camera; "
                f"not in the reconstruction times): {(time.perf_counter() - t) / len(models):.2f} s per camera")
        log(f"[{name}] scene and {len(models)} cameras' renders in {t_scene:.0f} s")
        r, s = run_scene(scene, projector, mode, log)
        rows += r
        solver_rows += s
    if mode == "full" and "plume" in scenes:
        rows += finer_truth_study(rig, azimuths, models, projector, log)
    write_csv(out / "results.csv", rows, COLUMNS)
    write_csv(out / "solvers.csv", solver_rows, SOLVER_COLUMNS)
    log()
    _, ok = summarize(rows, solver_rows, log)
    pngs = plot(rows, solver_rows, out)
    log(f"wrote {out / 'results.csv'}, {out / 'solvers.csv'}, {', '.join(p.name for p in pngs)}, summary.txt "
        f"in {time.perf_counter() - t0:.0f} s")
    (out / "summary.txt").write_text("\n".join(lines) + "\n")
    return 0
