"""Seconds per timestep and peak memory against image size: the simulated rig and real ScalarFlow frames.

`firerig bench scale [--quick] [--out DIR] [--preset NAME] [--set KEY=VALUE ...]`

Every (scene, image size) runs in a fresh subprocess (`python bench/scale.py --one JSON`), so its
peak RSS (getrusage's ru_maxrss, the whole process: interpreter, libraries, data, reconstruction) is its own.
Each run reconstructs two consecutive timesteps with the same options: the first includes the one-time
costs a recording pays once per process (numba's cache load, the cameras' exact-ray operators), the second
is the steady per-timestep time. Held-out relative RMSE (render of the held-out camera against its image)
is reported at the run's own image size and at the smallest size of its scene (the held-out image and
model binned), so that the sizes are scored on one yardstick.

Scenes:
  sim    rigs/sim-5cam.toml's plume (capture.simflame, 96x64x64, sigma_t 12, I_inf 240) through 5 cameras on
         its 90-degree arc, 4 held out (bench.scenes's sets), rendered and noised at 320x240 and at
         640x480 (the same lens, focal length doubled).
  real   ScalarFlow (../shared/data/scalarflow, when present: frames 40 and 41 of train00, 01, 03, 04 in,
         train02 held out), 96x64x64 on the data set's box, at 270x480, 540x960 and 1080x1920 (the videos'
         frames binned 4x, 2x, 1x). The loader here is the bench's own (NeRF camera-to-world
         `transform_matrix` with `camera_angle_x`, camera looking down -z with +y up, rotated into firerig's
         z-up world); the project's importer is separate work.

`--baseline-tree DIR` runs the same measurements against the recon package of another checkout (e.g.
`git archive <commit> | tar -x -C DIR`), for before/after figures in one run; options that tree's
reconstruct does not know are dropped.
"""

from __future__ import annotations

import json
import os
import pathlib
import resource
import subprocess
import sys
import time

import numpy as np

from bench import harness  # absolute: also run as a script (--one)
from bench.scalarflow import scalarflow_models, scalarflow_volume

ROOT = harness.ROOT
SCALARFLOW = harness.SCALARFLOW_DATA
REAL_INPUTS = ("train00", "train01", "train03", "train04")
REAL_HELDOUT = "train02"
REAL_FRAMES = (40, 41)
REAL_SHAPE = (96, 64, 64)
SIM_FRAMES_SEED = (1, 2)  # the plume's seed for the two timesteps (two different flames, same rig)
# firerig world (z up) from the NeRF world (+y up): x' = x, y' = -z, z' = y (a rotation, det +1)


# ------------------------------------------------------------------------------------- ScalarFlow loader


def scalarflow_frames(root: pathlib.Path, name: str, frames) -> list[np.ndarray]:
    """Frames (index list) of one video as uint8 (H, W) (the three channels are identical)."""
    import cv2

    cap = cv2.VideoCapture(str(root / f"{name}.mp4"))
    out: dict[int, np.ndarray] = {}
    want, i = set(frames), 0
    try:
        while len(out) < len(want):
            ok, img = cap.read()
            if not ok:
                raise ValueError(f"{root / name}.mp4: no frame {max(want)} (it has {i})")
            if i in want:
                out[i] = np.ascontiguousarray(img[..., 0])
            i += 1
    finally:
        cap.release()
    return [out[f] for f in frames]


# ------------------------------------------------------------------------------------------ one run


def _scenes(spec: dict):
    """(volume, [(images, models) per timestep], heldout {name: (image, model)} per timestep, extra
    reconstruct keywords, coarsest factor): the data of one run."""
    bin_image, binned_model = _binning()
    if spec["scene"] == "real":
        root = pathlib.Path(spec["root"])
        info = json.loads((root / "info.json").read_text())
        full = scalarflow_models(info)
        volume = scalarflow_volume(info, REAL_SHAPE)
        f = 1080 // int(spec["width"])
        models = {n: binned_model(full[n], f) for n in full}
        frames = {
            n: [bin_image(im, f) for im in scalarflow_frames(root, n, REAL_FRAMES)]
            for n in REAL_INPUTS + (REAL_HELDOUT,)
        }
        steps = [
            ({n: frames[n][t] for n in REAL_INPUTS}, {n: models[n] for n in REAL_INPUTS})
            for t in range(len(REAL_FRAMES))
        ]
        held = [{REAL_HELDOUT: (frames[REAL_HELDOUT][t], models[REAL_HELDOUT])} for t in range(len(REAL_FRAMES))]
        return volume, steps, held, {}, int(spec["width"]) // 270
    from bench import harness as H
    from bench import scenes as B
    from capture.rig import CameraSpec, load_rig
    from capture.simrig import sim_camera_model

    rig = load_rig(H.SIM_RIG)
    base = rig.camera("cam0")
    f = int(spec["width"]) // 320
    opts = {**base.options, "size": [320 * f, 240 * f], "focal_px": float(base.options["focal_px"]) * f}
    az = sorted(set(B.CAMERA_SETS[5]) | set(B.HELDOUT_AZ))
    models = {
        B.cam_name(a): sim_camera_model(
            CameraSpec(B.cam_name(a), base.backend, "input", {**opts, "azimuth_deg": float(a)})
        )
        for a in az
    }
    steps, held = [], []
    for seed in SIM_FRAMES_SEED:
        sc = B.make_scene("plume", rig, az, seed=seed, models=models)
        ins = [B.cam_name(a) for a in B.CAMERA_SETS[5]]
        steps.append(({n: sc.images[n] for n in ins}, {n: models[n] for n in ins}))
        held.append({B.cam_name(a): (sc.images[B.cam_name(a)], models[B.cam_name(a)]) for a in B.HELDOUT_AZ})
    volume = sc.volume
    return volume, steps, held, dict(I_inf=sc.I_inf, sigma_t=sc.sigma_t, background=sc.background), f


def _binning():
    """(bin_image, binned_model): recon.resolution's, or where a baseline tree predates it, its bench's."""
    try:
        from recon.resolution import bin_image, binned_model
    except ImportError:  # a tree before recon.resolution
        from pipeline.bench_recon import bin_image, binned_model
    return bin_image, binned_model


def measure(spec: dict) -> dict:
    """One (scene, width) run in this process: two timesteps' reconstructions, their held-out errors,
    and this process's peak RSS."""
    import inspect
    import warnings

    import recon
    from recon import presets
    from recon.metrics import relative_rmse

    bin_image, binned_model = _binning()

    t0 = time.perf_counter()
    volume, steps, held, extra, coarse = _scenes(spec)
    t_data = time.perf_counter() - t0
    rss_data = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    known = (
        set(recon.ReconOptions.keys())
        if hasattr(recon, "ReconOptions")  # a baseline tree: its keywords
        else set(inspect.signature(recon.reconstruct).parameters)
    )
    opts = {**(presets.options(spec["preset"]) if spec.get("preset") else {}), **spec.get("options", {})}
    opts = {k: v for k, v in opts.items() if k in known}
    seconds, own, common, info = [], [], [], {}
    for (images, models), hv in zip(steps, held):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = recon.reconstruct(images, models, volume, **extra, **opts)
        seconds.append(res.seconds)
        own.append(float(np.mean([relative_rmse(res.render(m), im) for im, m in hv.values()])))
        common.append(
            float(
                np.mean(
                    [relative_rmse(res.render(binned_model(m, coarse)), bin_image(im, coarse)) for im, m in hv.values()]
                )
            )
        )
        info = {k: res.options.get(k) for k in ("binning", "n_slices", "blobs_per_slice", "image_sizes")}
    return dict(
        scene=spec["scene"],
        width=int(spec["width"]),
        height={"real": 1920, "sim": 480}[spec["scene"]]
        * int(spec["width"])
        // {"real": 1080, "sim": 640}[spec["scene"]],
        first_s=seconds[0],
        seconds=seconds[-1],
        heldout_rel_rmse=own[-1],
        heldout_common=common[-1],
        heldout_first=own[0],
        data_s=t_data,
        rss_data_mb=rss_data,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        options=opts,
        **info,
    )


# ---------------------------------------------------------------------------------------------- presets

PRESET_CANDIDATES = [  # (label, options, input binning by the bench) around the presets (the presets' own rows follow)
    (
        "balanced (before)",
        {
            "blobs_per_ray": 0.25,
            "resample_steps": 1,
            "resample_neighbours": True,
            "refine_iterations": 15,
            "binning": 1,
        },
        1,
    ),
    (
        "bpr .25 rs 1 ref 15 bin 2",
        {
            "blobs_per_ray": 0.25,
            "resample_steps": 1,
            "resample_neighbours": True,
            "refine_iterations": 15,
            "binning": 2,
        },
        1,
    ),
    (
        "bpr .5 rs 1 ref 5 bin 2",
        {"blobs_per_ray": 0.5, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": 5, "binning": 2},
        1,
    ),
    (
        "bpr .25 rs 1 ref 5 bin 2",
        {"blobs_per_ray": 0.25, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": 5, "binning": 2},
        1,
    ),
    ("fast (before)", {"blobs_per_ray": 0.15, "resample_steps": 1, "refine_iterations": 0, "binning": 1}, 1),
    ("bpr .15 rs 1 bin 2", {"blobs_per_ray": 0.15, "resample_steps": 1, "refine_iterations": 0, "binning": 2}, 1),
    ("bpr .35 rs 1 bin 2", {"blobs_per_ray": 0.35, "resample_steps": 1, "refine_iterations": 0, "binning": 2}, 1),
    ("bpr .5 rs 1 bin 2", {"blobs_per_ray": 0.5, "resample_steps": 1, "refine_iterations": 0, "binning": 2}, 1),
    (
        "bpr .5 rs 1 ref 10 bin 2",
        {"blobs_per_ray": 0.5, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": 10, "binning": 2},
        1,
    ),
    ("bpr .5 rs 0 bin 2", {"blobs_per_ray": 0.5, "resample_steps": 0, "refine_iterations": 0, "binning": 2}, 1),
    ("preview at 80x60", None, 4),
]


PRESET_TARGETS = {"balanced": 1.5, "fast": 0.25, "preview": 1 / 30}  # s per timestep (issue 22; preview: 30/s)


def preset_study(log, repeats: int = 5) -> list[dict]:
    """PRESET_CANDIDATES and the current presets on the sim rig's plume (5 cameras, 4 held out, 320x240): each
    reconstructed `repeats` times, the median of all but the first timed (the caches a recording warms once),
    scored by bench.scenes.score at the held-out cameras' full 320x240."""
    import warnings

    import recon
    from capture.rig import load_rig
    from recon import presets

    from . import harness as H
    from . import scenes as B

    rig = load_rig(H.SIM_RIG)
    az = B.all_azimuths((5,))
    scene = B.make_scene("plume", rig, az)
    proj = B.Projector(scene.volume, scene.models)
    for n in scene.models:
        proj.matrix(n)
    cands = [(lab, presets.options("preview") if o is None else o, f) for lab, o, f in PRESET_CANDIDATES]
    cands += [(f"preset {p}", presets.options(p), 4 if p == "preview" else 1) for p in presets.PRESETS]
    rows = []
    for label, opts, f in cands:
        images, models = scene.inputs(5, f)
        ts = []
        for _ in range(repeats):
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
            ts.append(res.seconds)
        sec = float(np.median(ts[1:])) if repeats > 1 else ts[0]
        row = dict(
            label=label,
            options=opts,
            input_binning=f,
            seconds=sec,
            first_s=ts[0],
            timesteps_per_s=1 / sec,
            **B.score(scene, proj, res.density(), list(images)),
        )
        rows.append(row)
        log(
            f"  {label:28s} {sec:7.3f} s/timestep ({1 / sec:6.1f}/s; first {ts[0]:6.2f} s)  held-out "
            f"{row['heldout_rel_rmse']:.4f}  3D {row['nrmse_3d']:.4f}  input 1/{f}"
        )
    return rows


# ------------------------------------------------------------------------------------------------ CLI


def add_arguments(p) -> None:
    p.add_argument("--out", default="out/bench-scale", help="folder for results.json and summary.txt")
    p.add_argument("--quick", action="store_true", help="the smallest size of each scene only")
    p.add_argument("--scene", choices=("sim", "real", "both"), default="both")
    p.add_argument("--preset", default=None, help="a recon.presets name (default: reconstruct's defaults)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a reconstruct option (VALUE as JSON, else text; checked as firerig process --set), repeatable",
    )
    p.add_argument(
        "--presets",
        action="store_true",
        help="only the preset study: candidate options on the sim rig (in this process, one core)",
    )
    p.add_argument(
        "--baseline-tree",
        default=None,
        metavar="DIR",
        help="also run every size against DIR's recon package (an older checkout)",
    )


SIZES = {"sim": (320, 640), "real": (270, 540, 1080)}


def _child(spec: dict, tree: pathlib.Path) -> dict:
    env = {**os.environ, "PYTHONPATH": f"{tree}{os.pathsep}{ROOT}", "OPENBLAS_NUM_THREADS": "1"}
    cmd = [sys.executable, str(ROOT / "bench" / "scale.py"), "--one", json.dumps(spec)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        raise RuntimeError(f"bench scale run {spec} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_presets(out: pathlib.Path, log, lines: list[str]) -> int:
    """`--presets`: the preset study at one thread, its targets' verdicts, presets.json, the summary and the
    front's plot in `out`."""
    import numba

    from .harness import limit_blas_threads
    from .plots import preset_front_plot

    limit_blas_threads(1)
    numba.set_num_threads(1)
    log("preset study (sim rig plume, 5 cameras at 320x240, 4 held out; one BLAS and numba thread)")
    rows = preset_study(log)
    for name, seconds in PRESET_TARGETS.items():
        got = next(r["seconds"] for r in rows if r["label"] == f"preset {name}")
        log(f"  target {name} <= {seconds:g} s/timestep: {got:.3f} s  {'PASS' if got <= seconds else 'FAIL'}")
    (out / "presets.json").write_text(json.dumps(rows, indent=1, default=str))
    (out / "summary-presets.txt").write_text("\n".join(lines) + "\n")
    preset_front_plot(rows, out / "presets.png", PRESET_TARGETS)
    log(f"bench scale: wrote {out / 'presets.json'}, {out / 'summary-presets.txt'} and {out / 'presets.png'}")
    return 0


def run(args) -> int:
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines: list[str] = []

    def log(msg=""):
        print(msg, flush=True)
        lines.append(msg)

    from pipeline.recon_options import parse_set  # here, not at the top: a --one child may run a baseline tree
    from recon.errors import OptionError
    from recon.options import SCENE_KEYS

    options = parse_set(args.set)  # the CLI's one --set parser: VALUE as JSON, else text; checked
    fixed = [k for k in options if k in SCENE_KEYS]
    if fixed:
        raise OptionError(f"--set {fixed[0]}: the bench's scenes set {', '.join(SCENE_KEYS)} themselves")
    if args.presets:
        return run_presets(out, log, lines)
    scenes = ("sim", "real") if args.scene == "both" else (args.scene,)
    trees = [("this", ROOT)] + (
        [("baseline", pathlib.Path(args.baseline_tree).resolve())] if args.baseline_tree else []
    )
    rows = []
    for scene in scenes:
        if scene == "real" and not (SCALARFLOW / "info.json").is_file():
            log(f"real: {SCALARFLOW} not present, skipped")
            continue
        for width in SIZES[scene][: 1 if args.quick else None]:
            for label, tree in trees:
                if label == "baseline" and scene == "real" and width > 540:
                    log(f"baseline real {width}: skipped (its full-resolution exact-ray matrices need ~20 GB)")
                    continue
                spec = dict(scene=scene, width=width, preset=args.preset, options=options, root=str(SCALARFLOW))
                r = {"tree": label, **_child(spec, tree)}
                rows.append(r)
                log(
                    f"{label:8s} {scene:4s} {r['width']:4d}x{r['height']:<4d} {r['seconds']:7.2f} s/timestep "
                    f"(first {r['first_s']:6.2f} s)  peak RSS {r['peak_rss_mb']:7.0f} MB (data loaded "
                    f"{r['rss_data_mb']:5.0f} MB)  held-out {r['heldout_rel_rmse']:.4f} (at the smallest size "
                    f"{r['heldout_common']:.4f})  binning {r.get('binning')} slices {r.get('n_slices')}"
                )
    for label, _ in trees:
        for scene in scenes:
            sel = [r for r in rows if r["tree"] == label and r["scene"] == scene]
            for r in sel[1:]:
                log(
                    f"ratio [{label}] {scene} {r['width']}x{r['height']} / {sel[0]['width']}x{sel[0]['height']}: time "
                    f"{r['seconds'] / sel[0]['seconds']:.2f}x, "
                    f"peak RSS {r['peak_rss_mb'] / sel[0]['peak_rss_mb']:.2f}x, "
                    f"held-out (smallest-size yardstick) {r['heldout_common'] / sel[0]['heldout_common']:.3f}x"
                )
    big = next((r for r in rows if r["tree"] == "this" and r["scene"] == "real" and r["width"] == 1080), None)
    small = next((r for r in rows if r["tree"] == "this" and r["scene"] == "real" and r["width"] == 270), None)
    if big and small and not args.preset and not options:
        ok = (
            big["peak_rss_mb"] <= 2048
            and big["seconds"] <= 1.5 * small["seconds"]
            and big["heldout_common"] <= small["heldout_common"]
        )
        log(
            f"target {'PASS' if ok else 'FAIL'}: real 1080x1920, default options: peak RSS {big['peak_rss_mb']:.0f} MB "
            f"(<= 2048), {big['seconds'] / small['seconds']:.2f} x the time at 270x480 (<= 1.5), held-out "
            f"{big['heldout_common']:.4f} vs {small['heldout_common']:.4f} at 270x480 (no worse)"
        )
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    (out / "summary.txt").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--one":
        del sys.path[0]  # bench/ itself (its recon.py would shadow the recon package); the trees come from PYTHONPATH
        print(json.dumps(measure(json.loads(sys.argv[2]))))
        sys.exit(0)
    sys.exit("usage: firerig bench scale ... (or bench/scale.py --one JSON, the bench's own subprocess)")
