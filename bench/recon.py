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
fig511 (resample steps 0-3), fig512 (2, 3, 5, 10 cameras, the balanced preset), peers (bench.peers at 5
cameras), solvers (scipy nnls on dense matrices vs nnls_ws vs fista on the same slice systems), pareto (time
vs held-out error over blobs_per_ray, resample_steps, smooth_slices, n_slices, image resolution, solver).
Every timing ratio is of two figures measured in the same run.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
import warnings

import numpy as np
import scipy.sparse

from recon.errors import OptionError

from .harness import SIM_RIG, Log, limit_blas_threads, pareto_front, read_csv, write_csv
from .plots import recon_plots as plot
from .scenes import (
    CAMERA_SETS,
    HELDOUT_AZ,
    SCENES,
    Projector,
    Scene,
    all_azimuths,
    cam_name,
    camera_models,
    make_scene,
    reference_row,
    score,
)

PEER_ITERATIONS = 100  # bench.peers' default
COLUMNS = (
    "scene",
    "study",
    "label",
    "method",
    "cameras",
    "blobs_per_ray",
    "resample_steps",
    "variance",
    "smooth_slices",
    "resample_neighbours",
    "n_slices",
    "solver",
    "refine_iterations",
    "resolution",
    "n_blobs",
    "seconds",
    "mse_input",
    "mse_heldout",
    "mse_all",
    "heldout_rel_rmse",
    "heldout_clean_rel_rmse",
    "nrmse_3d",
    "pareto",
)
SOLVER_COLUMNS = (
    "scene",
    "blobs_per_ray",
    "slices",
    "rays",
    "blobs",
    "solver",
    "seconds",
    "ms_per_slice",
    "time_ratio_vs_nnls",
    "objective",
    "objective_gap_max",
    "objective_gap_total",
)
TWOVIEW_COLUMNS = ("scene", "label", "method", "cameras", "heldout", "seconds", "clean_rel_rmse", "nrmse_3d")
TWOVIEW_INPUTS, TWOVIEW_HELDOUT = (0.0, 45.0), 33.75  # azimuths (deg): two inputs 45 degrees apart, one held out
STUDIES = ("all", "twoview", "solvers")


# ------------------------------------------------------------------------------------------------ runs


class Runner:
    """Runs and scores configurations on one scene, each once (a configuration shared by several studies
    is reconstructed once and its row copied)."""

    def __init__(self, scene: Scene, projector: Projector, log=print):
        self.scene, self.projector, self.log = scene, projector, log
        self._memo: dict = {}

    def blobs(self, study: str, label: str, options: dict, cameras: int = 5, resolution: int = 1) -> dict:
        import recon

        key = ("blobs", cameras, resolution, tuple(sorted(recon.ReconOptions.build(**options).to_dict().items())))
        if key not in self._memo:
            images, models = self.scene.inputs(cameras, resolution)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = recon.reconstruct(
                    images,
                    models,
                    self.scene.volume,
                    I_inf=self.scene.I_inf,
                    sigma_t=self.scene.sigma_t,
                    background=self.scene.background,
                    **options,
                )
            assert isinstance(res, (recon.Reconstruction, recon.VoxelResult))  # blobs or voxels
            o = res.options
            row = dict(
                method=o["method"],
                cameras=cameras,
                blobs_per_ray=o["blobs_per_ray"],
                resample_steps=o["resample_steps"],
                variance=o["variance"],
                smooth_slices=o["smooth_slices"],
                resample_neighbours=o["resample_neighbours"],
                n_slices=o["n_slices"],
                solver=o["solver"],
                refine_iterations=o.get("refine_iterations", 0),
                resolution=resolution,
                n_blobs=res.n_blobs,
                seconds=res.seconds,
                **score(self.scene, self.projector, res.density(), list(self.scene.inputs(cameras)[0])),
            )
            self._memo[key] = row
            self._report(label, row)
        return {"scene": self.scene.name, "study": study, "label": label, **self._memo[key]}

    def peer(self, study: str, method: str, cameras: int = 5, iterations: int = PEER_ITERATIONS) -> dict:
        from . import peers

        key = ("peer", method, cameras, iterations)
        if key not in self._memo:
            images, models = self.scene.inputs(cameras)
            t = time.perf_counter()
            rho = peers.peer_reconstruct(
                images,
                models,
                self.scene.volume,
                method=method,
                I_inf=self.scene.I_inf,
                sigma_t=self.scene.sigma_t,
                background=self.scene.background,
                iterations=iterations,
            )
            seconds = time.perf_counter() - t
            row = dict(
                method=method,
                cameras=cameras,
                n_slices=self.scene.volume.shape[0],
                resolution=1,
                seconds=seconds,
                **score(self.scene, self.projector, rho, list(images)),
            )
            self._memo[key] = row
            self._report(method, row)
        return {"scene": self.scene.name, "study": study, "label": method, **self._memo[key]}

    def _report(self, label, row):
        self.log(
            f"  {self.scene.name:5s} {label:34s} {row['cameras']:2d} cams {row['seconds']:7.2f} s  "
            f"held-out {row['heldout_rel_rmse']:.4f}  MSE in {row['mse_input']:7.2f} all {row['mse_all']:7.2f}"
            f"  3D {row['nrmse_3d']:.4f}"
        )


def slice_systems(scene: Scene, cameras: int, blobs_per_ray: float, z_index, k: float = 2.0):
    """(A, b) of the slices z_index as recon.reconstruct builds them (no smoothing, uniform tiling, one
    blob set for every slice): A the scipy.sparse CSR (q, r) of Eq. 5.9, b the rays' optical depths (Eq. 5.4).
    The same builder (recon.slices.build_slice_systems) and tiling (recon.api.tile) as reconstruct."""
    from recon import ReconOptions, api, imaging, slices

    images, models = scene.inputs(cameras)
    vol = scene.volume
    depth = {n: imaging.to_line_integral(images[n], scene.I_inf, scene.background, 1.0)[0] for n in images}
    systems = slices.build_slice_systems(depth, models, vol, vol.axis("z")[list(z_index)])
    tiling = api.tile(systems, vol, models, ReconOptions(blobs_per_ray=blobs_per_ray, k=k))
    return [(scipy.sparse.csr_matrix(s.matrix(tiling.centres, tiling.sigmas)), s.b[:, 0]) for s in systems]


def solver_study(scene: Scene, blobs_per_ray: float, z_all, z_fista, log=print) -> list[dict]:
    """scipy nnls (dense, per slice, cold) vs nnls_ws alone (per slice, cold) vs nnls_ws through solve_many
    (warm-started, shared Gram matrix: reconstruct's path) on slices z_all, and nnls against fista on the subset
    z_fista (cold, as it is slow): time ratios, ms per slice and objective gaps vs nnls.

    The reference times scipy.optimize.nnls on the dense matrices, converted before its clock starts; the
    other solvers are timed from the sparse CSR matrices as recon.api passes them, so their time includes
    whatever they build from A (nnls_ws: its CSC copy and working-set Gram matrix; fista: the dense A)."""
    from recon import solve

    rows = []
    solve.solve_many(
        [scipy.sparse.eye(2, format="csr")] * 2, [np.ones(2)] * 2
    )  # numba's compile or cache load: not timed
    for solvers, zi in ((("nnls", "nnls_ws_alone", "nnls_ws"), z_all), (("nnls", "fista"), z_fista)):
        if not zi:
            continue
        systems = slice_systems(scene, 5, blobs_per_ray, zi)
        As, bs = [A for A, _ in systems], [b for _, b in systems]
        dense = [A.toarray() for A in As]
        ref_t, ref_obj = None, None
        for name in solvers:
            t = time.perf_counter()
            if name == "nnls":
                xs = [solve.nnls(D, b) for D, b in zip(dense, bs, strict=True)]
            elif name == "nnls_ws_alone":  # one system at a time, cold, its own working-set Gram matrix
                xs = [solve.nnls_ws(A, b) for A, b in zip(As, bs, strict=True)]
            else:
                xs = solve.solve_many(As, bs, name, warm=(name == "nnls_ws"))
            sec = time.perf_counter() - t
            obj = np.array([solve.objective(A, b, x) for A, b, x in zip(As, bs, xs)])
            if ref_t is None or ref_obj is None:
                ref_t, ref_obj = sec, obj
            gaps = (obj - ref_obj) / np.maximum(ref_obj, np.finfo(float).tiny)
            rows.append(
                dict(
                    scene=scene.name,
                    blobs_per_ray=blobs_per_ray,
                    slices=len(zi),
                    rays=int(np.mean([A.shape[0] for A in As])),
                    blobs=As[0].shape[1],
                    solver=name,
                    seconds=sec,
                    ms_per_slice=1e3 * sec / len(zi),
                    time_ratio_vs_nnls=ref_t / sec,
                    objective=float(obj.sum()),
                    objective_gap_max=float(gaps.max()),
                    objective_gap_total=float(obj.sum() / ref_obj.sum() - 1),
                )
            )
            log(
                f"  {scene.name:5s} solver {name:13s} bpr {blobs_per_ray:.2f} {len(zi):3d} slices {sec:7.2f} s  "
                f"speed-up vs nnls {ref_t / sec:5.2f}x  objective gap max {gaps.max():+.2e}"
            )
    return rows


def twoview_study(scene: Scene, projector: Projector, log=print) -> list[dict]:
    """Two cameras (TWOVIEW_INPUTS, noise-free renders): recon.twoview's §5.2.2 solutions against the blob method
    (balanced, and without the exact-ray refinement), scored on the noise-free render of the camera at
    TWOVIEW_HELDOUT (relative RMSE) and on the 3D truth."""
    import recon
    from recon.metrics import nrmse, relative_rmse

    names = [cam_name(a) for a in TWOVIEW_INPUTS]
    held = cam_name(TWOVIEW_HELDOUT)
    images = {n: scene.clean[n] for n in names}  # float: I_inf explicit, eps = I_inf / 256
    models = {n: scene.models[n] for n in names}
    rows = []
    for label, opts in (
        ("sheet solution (a)", {"method": "sheet-a"}),
        ("sheet solution (b)", {"method": "sheet-b"}),
        ("multiplication", {"method": "multiplication"}),
        ("blobs, balanced", {}),
        ("blobs, no refinement", {"refine_iterations": 0}),
    ):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = recon.reconstruct(
                images,
                models,
                scene.volume,
                I_inf=scene.I_inf,
                sigma_t=scene.sigma_t,
                background=scene.background,
                **opts,
            )
        rho = res.density()
        err = relative_rmse(
            projector.render(rho, held, scene.sigma_t, scene.I_inf, scene.background), scene.clean[held]
        )
        rows.append(
            dict(
                scene=scene.name,
                label=label,
                method=opts.get("method", "blobs"),
                cameras=" ".join(names),
                heldout=held,
                seconds=res.seconds,
                clean_rel_rmse=err,
                nrmse_3d=nrmse(rho, scene.truth),
            )
        )
        log(
            f"  {scene.name:5s} two views {label:22s} {res.seconds:6.2f} s  held-out {held} vs noise-free {err:.4f}  "
            f"3D {rows[-1]['nrmse_3d']:.4f}"
        )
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
        return [
            ({"blobs_per_ray": 0.15}, 1),
            ({"blobs_per_ray": 0.25, "n_slices": half}, 1),
            ({"blobs_per_ray": 0.25}, 2),
        ]
    grid: list[tuple[dict, int]]
    if mode == "quick":
        grid = [({"blobs_per_ray": b, "resample_steps": r}, 1) for b in (0.15, 0.25, 0.5) for r in (0, 1)]
        grid += [({"blobs_per_ray": b, "resample_steps": 1, "resample_neighbours": True}, 1) for b in (0.15, 0.25, 0.5)]
        grid += [({"blobs_per_ray": b, "n_slices": half}, 1) for b in (0.25, 0.5)]
        grid += [({"blobs_per_ray": b}, 2) for b in (0.25, 0.5)]
        grid += [
            ({"blobs_per_ray": b, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": i}, 1)
            for b in (0.15, 0.25, 0.5)
            for i in (5, 15)
        ]
        return grid
    bprs = (0.15, 0.25, 0.5, 0.8)
    grid = [
        ({"blobs_per_ray": b, "resample_steps": r, "smooth_slices": s}, 1) for b in bprs for r in (0, 1) for s in (0, 1)
    ]
    grid += [({"blobs_per_ray": b, "resample_steps": r, "n_slices": half}, 1) for b in bprs for r in (0, 1)]
    grid += [({"blobs_per_ray": b, "resample_steps": r}, 2) for b in bprs for r in (0, 1)]
    grid += [({"blobs_per_ray": b, "n_slices": half}, 2) for b in bprs]
    grid += [({"blobs_per_ray": b, "resample_steps": 1, "resample_neighbours": True}, 1) for b in (0.15, 0.25, 0.5)]
    grid += [
        ({"blobs_per_ray": b, "resample_steps": 1, "smooth_slices": 1, "resample_neighbours": True}, 1)
        for b in (0.25, 0.5)
    ]
    grid += [({"blobs_per_ray": b, "solver": "nnls"}, 1) for b in (0.25, 0.5)]
    grid += [
        ({"blobs_per_ray": b, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": i}, 1)
        for b in (0.15, 0.25, 0.5)
        for i in (5, 15, 30)
    ]
    grid += [
        ({"blobs_per_ray": b, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": 15}, 2)
        for b in (0.25, 0.5)
    ]
    grid += [({"blobs_per_ray": b, "refine_iterations": 15}, 1) for b in (0.25, 0.5)]
    return grid


KNOB_DEFAULTS: dict[str, object] = {
    "blobs_per_ray": 0.5,
    "resample_steps": 0,
    "smooth_slices": 0,
    "resample_neighbours": False,
    "n_slices": None,
    "solver": "nnls_ws",
    "refine_iterations": 0,
}


def knob_label(options: dict, resolution: int, full_slices: int) -> str:
    o = options
    parts = [
        f"bpr {o.get('blobs_per_ray', 0.5):g}",
        f"rs {o.get('resample_steps', 0)}",
        f"sm {o.get('smooth_slices', 0)}" + ("+nb" if o.get("resample_neighbours") else ""),
        f"z {o.get('n_slices') or full_slices}",
        f"res 1/{resolution}",
    ]
    if o.get("refine_iterations"):
        parts.append(f"ref {o['refine_iterations']}")
    if o.get("solver", "nnls_ws") != "nnls_ws":
        parts.append(o["solver"])
    return " ".join(parts)


def run_scene(scene: Scene, projector: Projector, mode: str = "full", log=print) -> tuple[list[dict], list[dict]]:
    """Every study on one scene: (rows with COLUMNS, solver rows with SOLVER_COLUMNS)."""
    from recon.presets import BLOB_PRESETS as PRESETS
    from recon.presets import options as preset_options

    from . import peers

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
    for v, label in (
        ("nn", "nearest neighbour"),
        ("nn-min", "nearest neighbour with minimum"),
        ("delaunay", "Delaunay triangulation"),
    )[(2 if tiny else 0) :]:
        rows.append(R.blobs("table51", label, {**base, "resample_steps": 1, "variance": v}))

    log(f"[{scene.name}] Table 5.2: coherence methods (balanced, 1 resample, 5 cameras)")
    for label, extra in (
        ("none", {}),
        ("sampling", {"resample_neighbours": True}),
        ("image smoothing", {"smooth_slices": 1}),
        ("both", {"resample_neighbours": True, "smooth_slices": 1}),
    )[: (1 if tiny else 4)]:
        opts = {**base, "resample_steps": 1, "smooth_slices": 0, "resample_neighbours": False, **extra}
        rows.append(R.blobs("table52", label, opts))

    log(f"[{scene.name}] Figure 5.11: number of resamples (balanced, 5 cameras)")
    for steps in (0, 1) if tiny else (0, 1, 2) if quick else (0, 1, 2, 3):
        rows.append(R.blobs("fig511", f"{steps} resamples", {**base, "resample_steps": steps}))

    log(f"[{scene.name}] Figure 5.12: number of cameras (balanced, and astra_sart)")
    for n in camera_counts(mode):
        rows.append(R.blobs("fig512", f"balanced, {n} cameras", base, cameras=n))
        if peers.astra_available() and (not quick or n == 5):
            rows.append(R.peer("fig512", "astra_sart", cameras=n, iterations=10 if tiny else PEER_ITERATIONS))

    log(f"[{scene.name}] Pareto sweep (5 cameras)")
    pareto_rows = [
        R.blobs("pareto", knob_label(o, res, full), {**base, **KNOB_DEFAULTS, **o}, resolution=res)
        for o, res in pareto_grid(mode, full)
    ]
    front = pareto_front([r["seconds"] for r in pareto_rows], [r["heldout_rel_rmse"] for r in pareto_rows])
    for r, f in zip(pareto_rows, front):
        r["pareto"] = bool(f)
    rows += pareto_rows

    solver_rows = solver_studies(scene, mode, log)
    log(f"[{scene.name}] done in {time.perf_counter() - t_scene:.0f} s")
    return rows, solver_rows


def solver_studies(scene: Scene, mode: str, log=print) -> list[dict]:
    """solver_study at each preset's blobs_per_ray: every slice (full), 16 around the middle (quick) or one (tiny)."""
    from recon.presets import BLOB_PRESETS as PRESETS

    log(f"[{scene.name}] solvers on the same slice systems (5 cameras)")
    full = scene.volume.shape[0]
    mid = full // 2
    quick, tiny = mode != "full", mode == "tiny"
    z_all = [mid] if tiny else list(range(mid - 8, mid + 8)) if quick else list(range(full))
    z_fista = [mid] if quick else list(range(mid - 2, mid + 2))
    rows = []
    for bpr in (0.15,) if tiny else sorted({float(p.blobs_per_ray) for p in PRESETS.values()}):
        rows += solver_study(scene, bpr, z_all, z_fista if bpr <= 0.25 else [], log)
    return rows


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
    log(
        f"[plume-2x] the plume at {fine.truth.shape} rendered on its own grid ({time.perf_counter() - t:.0f} s); "
        f"reconstructed on {coarse.shape}"
    )
    from recon.presets import BLOB_PRESETS as PRESETS
    from recon.presets import options as preset_options

    from . import peers

    R = Runner(scene, projector, log)
    rows = [reference_row(scene, projector)]
    log(f"  plume-2x truth on the coarse grid: held-out {rows[0]['heldout_rel_rmse']:.4f} (the representation floor)")
    rows += [R.blobs("presets", name, preset_options(name)) for name in PRESETS]
    rows += [R.peer("peers", m) for m in ("astra_sart", "sirt3d") if m == "sirt3d" or peers.astra_available()]
    return rows


# ------------------------------------------------------------------------------------------- reporting


def _table(rows, log) -> None:
    log(
        f"    {'label':36s} {'cams':>4s} {'seconds':>8s} {'MSE in':>8s} {'MSE all':>8s} {'held-out':>8s} "
        f"{'clean':>7s} {'3D':>7s}"
    )
    for r in rows:
        log(
            f"    {r['label'][:36]:36s} {r['cameras']:4d} {r['seconds']:8.2f} {r['mse_input']:8.2f} "
            f"{r['mse_all']:8.2f} "
            f"{r['heldout_rel_rmse']:8.4f} {r['heldout_clean_rel_rmse']:7.4f} {r['nrmse_3d']:7.4f}"
            + ("  *front*" if r.get("pareto") is True else "")
        )


def summarize(rows, solver_rows, log=print) -> tuple[list[str], bool]:
    """Print the tables, the ratio lines and the target verdicts; returns (verdict lines, all passed)."""
    scenes = _tables(rows, solver_rows, log)
    verdicts, ok = _preset_verdicts(rows, scenes, log)
    solver_verdicts, solver_ok = _solver_verdicts(solver_rows, scenes)
    for v in verdicts + solver_verdicts:
        log(v)
    return verdicts + solver_verdicts, ok and solver_ok


def _tables(rows, solver_rows, log) -> list[str]:
    """Each study's table per scene and the solver lines; returns the scenes."""
    titles = {
        "reference": "reference (truth rendered: the noise floor)",
        "presets": "presets (5 cameras)",
        "peers": "peers (5 cameras, bench.peers, 100 iterations)",
        "table51": "Table 5.1 variance methods",
        "table52": "Table 5.2 coherence methods",
        "fig511": "Figure 5.11 number of resamples",
        "fig512": "Figure 5.12 number of cameras",
        "pareto": "Pareto sweep (5 cameras)",
    }
    scenes = list(dict.fromkeys([r["scene"] for r in rows] + [r["scene"] for r in solver_rows]))
    for sc in scenes:
        for study, title in titles.items():
            sel = [r for r in rows if r["scene"] == sc and r["study"] == study]
            if sel:
                log(f"[{sc}] {title}")
                _table(sel, log)
    if solver_rows:
        log("solvers on the same slice systems (5 cameras; speed-up = scipy nnls dense time / solver time)")
        for r in solver_rows:
            log(
                f"    {r['scene']:5s} bpr {r['blobs_per_ray']:.2f} {r['slices']:3d} slices q~{r['rays']} "
                f"r={r['blobs']} {r['solver']:13s} {r['seconds']:7.2f} s ({r['ms_per_slice']:.3f} ms/slice)  "
                f"speed-up {r['time_ratio_vs_nnls']:6.2f}x  "
                f"objective gap max {r['objective_gap_max']:+.1e} total {r['objective_gap_total']:+.1e}"
            )
    return scenes


def _preset_verdicts(rows, scenes, log) -> tuple[list[str], bool]:
    """The presets' ratios to the peers (logged) and the plume target's verdict."""
    verdicts, ok = [], True
    for sc in scenes:
        sart = next(
            (r for r in rows if r["scene"] == sc and r["study"] == "peers" and r["label"] == "astra_sart"), None
        )
        if sart is None:
            continue
        peers_ = [
            (lab, r)
            for lab, key in (("non-negative SART", "astra_sart"), ("exact-ray SIRT (sirt3d)", "sirt3d"))
            for r in rows
            if r["scene"] == sc and r["study"] == "peers" and r["label"] == key
        ]
        for name in ("fast", "balanced", "accurate"):
            p = next((r for r in rows if r["scene"] == sc and r["study"] == "presets" and r["label"] == name), None)
            if p is None:
                continue
            for lab, q in peers_:
                log(
                    f"ratio [{sc}] {name} / {lab} (5 cameras, same run): time {p['seconds'] / q['seconds']:.3f}x "
                    f"({p['seconds']:.2f} s vs {q['seconds']:.2f} s), "
                    f"held-out {p['heldout_rel_rmse'] / q['heldout_rel_rmse']:.3f}x "
                    f"({p['heldout_rel_rmse']:.4f} vs {q['heldout_rel_rmse']:.4f}), held-out vs clean "
                    f"{p['heldout_clean_rel_rmse'] / q['heldout_clean_rel_rmse']:.3f}x, 3D "
                    f"{p['nrmse_3d'] / q['nrmse_3d']:.3f}x"
                )
        if sc == "plume":
            b = next(r for r in rows if r["scene"] == sc and r["study"] == "presets" and r["label"] == "balanced")
            ratio = b["heldout_rel_rmse"] / sart["heldout_rel_rmse"]
            passed = ratio <= 0.8
            ok &= passed
            verdicts.append(
                f"target {'PASS' if passed else 'FAIL'}: plume, 5 cameras: balanced held-out relative RMSE "
                f"{b['heldout_rel_rmse']:.4f} = {ratio:.3f} x non-negative SART's {sart['heldout_rel_rmse']:.4f} "
                f"(target <= 0.8 x)"
            )
    return verdicts, ok


def _solver_verdicts(solver_rows, scenes) -> tuple[list[str], bool]:
    """Per blobs_per_ray and scene: the fastest solver within 0.1 % of scipy nnls's objective (target >= 10x)."""
    verdicts, ok = [], True
    for bpr in sorted({r["blobs_per_ray"] for r in solver_rows}):
        for sc in scenes:
            cand = [r for r in solver_rows if r["scene"] == sc and r["blobs_per_ray"] == bpr and r["solver"] != "nnls"]
            if not cand:
                continue
            good = [r for r in cand if r["objective_gap_max"] <= 1e-3]
            best = max(good or cand, key=lambda r: r["time_ratio_vs_nnls"])
            passed = bool(good) and best["time_ratio_vs_nnls"] >= 10
            ok &= passed
            verdicts.append(
                f"target {'PASS' if passed else 'FAIL'}: {sc}, blobs_per_ray {bpr:g}: fastest solver within 0.1 % "
                f"of scipy nnls's objective: {best['solver']} {best['time_ratio_vs_nnls']:.2f}x faster than per-slice "
                f"scipy.optimize.nnls on dense matrices over {best['slices']} slices (objective gap max "
                f"{best['objective_gap_max']:+.1e}; target >= 10x)"
            )
    return verdicts, ok


# ------------------------------------------------------------------------------------------------- CLI


def add_arguments(p) -> None:
    p.add_argument("--out", default="out/bench-recon", help="folder for results.csv, solvers.csv, *.png, summary.txt")
    p.add_argument(
        "--scene",
        choices=("plume", "torch", "both"),
        default=None,
        help="simulated scene(s) (default: both; --quick: plume)",
    )
    p.add_argument("--quick", action="store_true", help="fewer configurations and one scene (about 1-2 minutes)")
    p.add_argument("--blas-threads", type=int, default=1, help="OpenBLAS threads during the bench (default 1)")
    p.add_argument(
        "--only",
        choices=STUDIES[1:],
        default=None,
        help="run one study alone: twoview (the two-camera solutions) or solvers (the solver timing)",
    )
    p.add_argument(
        "--replot",
        action="store_true",
        help="only re-read --out's results.csv and solvers.csv: print the tables and verdicts, redraw the plots",
    )


def write_tables(out: pathlib.Path, rows, solver_rows, twoview_rows, only) -> list[str]:
    """results.csv, solvers.csv and twoview.csv (each when it has rows or the run was whole); their names."""
    written = []
    for name, table, columns in (
        ("results.csv", rows, COLUMNS),
        ("solvers.csv", solver_rows, SOLVER_COLUMNS),
        ("twoview.csv", twoview_rows, TWOVIEW_COLUMNS),
    ):
        if table or only is None:
            write_csv(out / name, table, columns)
            written.append(name)
    return written


def replot(out: pathlib.Path, log) -> int:
    """--replot: the tables, verdicts and plots again from an earlier run's CSV files."""
    missing = [p.name for p in (out / "results.csv", out / "solvers.csv") if not p.is_file()]
    if missing:
        raise OptionError(f"{out}: no {' or '.join(missing)} to replot (run `firerig bench recon --out {out}` first)")
    rows, solver_rows = read_csv(out / "results.csv"), read_csv(out / "solvers.csv")
    summarize(rows, solver_rows, log)
    log(f"redrew {', '.join(p.name for p in plot(rows, solver_rows, out))} in {out}")
    return 0


def run(args) -> int:
    from capture.rig import load_rig

    out = pathlib.Path(args.out)
    log = Log()
    t0 = time.perf_counter()
    if args.replot:
        return replot(out, log)
    out.mkdir(parents=True, exist_ok=True)
    set_libs = limit_blas_threads(args.blas_threads)
    scene_arg = args.scene or ("plume" if args.quick else "both")
    scenes = SCENES if scene_arg == "both" else (scene_arg,)
    rig = load_rig(SIM_RIG)
    mode = "quick" if args.quick else "full"
    counts = camera_counts(mode)
    azimuths = all_azimuths(counts)
    only = getattr(args, "only", None)
    if only is not None:  # just the cameras that study uses (each camera's noise is seeded by its name)
        used = TWOVIEW_INPUTS if only == "twoview" else CAMERA_SETS[5]
        azimuths = sorted(set(used) | set(HELDOUT_AZ))
    log(
        f"bench recon: scenes {', '.join(scenes)}; cameras {counts} on the 90-degree arc, held out at "
        f"{', '.join(f'{a:g}' for a in HELDOUT_AZ)} deg; {'quick' if args.quick else 'full'} run; "
        f"OpenBLAS threads {args.blas_threads} ({len(set_libs)} libraries)"
    )
    models = camera_models(rig, azimuths)
    projector = None
    rows, solver_rows, twoview_rows = [], [], []
    for name in scenes:
        t = time.perf_counter()
        scene = make_scene(name, rig, azimuths, models=models)
        t_scene = time.perf_counter() - t
        if projector is None:  # recon.render.ray_matrix: the scoring's and recon.refine's exact rays
            t = time.perf_counter()
            projector = Projector(scene.volume, models)
            for n in models:
                projector.matrix(n)
            log(
                f"exact-ray matrices of {len(models)} cameras (recon.render.ray_matrix, once per process and camera; "
                f"not in the reconstruction times): {(time.perf_counter() - t) / len(models):.2f} s per camera"
            )
        log(f"[{name}] scene and {len(models)} cameras' renders in {t_scene:.0f} s")
        if only in (None, "twoview"):
            log(
                f"[{name}] two views ({', '.join(f'{a:g}' for a in TWOVIEW_INPUTS)} deg, noise-free), held out at "
                f"{TWOVIEW_HELDOUT:g} deg"
            )
            twoview_rows += twoview_study(scene, projector, log)
        if only == "solvers":
            solver_rows += solver_studies(scene, mode, log)
        elif only is None:
            r, s = run_scene(scene, projector, mode, log)
            rows += r
            solver_rows += s
    if mode == "full" and "plume" in scenes and only is None:
        rows += finer_truth_study(rig, azimuths, models, projector, log)
    written = write_tables(out, rows, solver_rows, twoview_rows, only)
    if only == "twoview":
        log(f"wrote {out / 'twoview.csv'} and summary.txt in {time.perf_counter() - t0:.0f} s")
        log.write(out / "summary.txt")
        return 0
    log()
    _, ok = summarize(rows, solver_rows, log)
    pngs = plot(rows, solver_rows, out) if rows else []
    log(
        f"wrote {', '.join([str(out / n) for n in written] + [p.name for p in pngs])}, summary.txt "
        f"in {time.perf_counter() - t0:.0f} s"
    )
    log.write(out / "summary.txt")
    return 0
