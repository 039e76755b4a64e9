"""Image-based rendering (MLVR, volumetric LDI) against ray tracing: the thesis's Table 5.3, three scenes.

`firerig bench render [--quick] [--scenes plume,plume-2x,scalarflow] [--out DIR]`

One reconstruction per scene (recon.reconstruct, the balanced preset unless --preset), rendered into every
input and held-out camera by ray tracing (recon.render), LDI(3, 5, 10, 25, 100) and MLVR (recon.ibr).
Figures per method (thesis §5.3.6 / Table 5.3): MSE (input) and MSE (all) per pixel (DN^2) against the
recorded images of the inputs, and of the inputs and held-out cameras together; held-out relative RMSE
(mean over the held-out cameras, RMS(render - image) / RMS(image)), and against the noise-free held-out
render of the truth where one exists; seconds per rendered held-out frame after each method's first call
(which builds MLVR's layers / LDI's billboards and compiles the numba kernels, reported apart) and after one
untimed pass over the held-out cameras (so that every view's layers are built before the clock starts).

Scenes:
- plume: bench.scenes' simulated plume (make_scene; 5 cameras on the rig's 90-degree arc, 4
  held-out cameras between them), rendered by the operator the reconstruction fits (the inverse crime).
- plume-2x: the same plume simulated on a 2x finer grid and rendered on that grid (make_scene's own ray
  march, half the fine voxel: 2x finer steps than the coarse grid's), reconstructed on the usual grid, as
  bench.recon's finer-truth study does: the images hold detail the grid cannot represent.
- scalarflow: real smoke (ScalarFlow, ../shared/data/scalarflow, read by a small private loader below:
  issue 10 writes the project's importer): one frame of train00, 01, 03, 04 in, train02 held out, decoded
  with OpenCV, downscaled to 270 x 480, pinhole mrcal models from info.json's NeRF camera-to-world matrices
  (world y up turned to z up), the box from its voxel_matrix. No truth: held-out figures only. Also a
  turntable GIF of it by LDI(10).
--quick: plume only, a (48, 32, 32) grid, 160 x 120 images, the fast preset, fewer LDI sizes (for tests).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import pathlib
import time
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from recon.errors import OptionError

from . import harness
from .scalarflow import scalarflow_box, scalarflow_model

if TYPE_CHECKING:
    from recon.geometry import Volume

ROOT = harness.ROOT
SCALARFLOW_DIR = harness.SCALARFLOW_DATA
SCENES = ("plume", "plume-2x", "scalarflow")
METHODS = (("ray", None), ("ldi", 3), ("ldi", 5), ("ldi", 10), ("ldi", 25), ("ldi", 100), ("mlvr", None))
QUICK_METHODS = (("ray", None), ("ldi", 3), ("ldi", 10), ("ldi", 100), ("mlvr", None))
COLUMNS = (
    "scene",
    "label",
    "method",
    "layers",
    "preset",
    "width",
    "height",
    "mse_input",
    "mse_all",
    "heldout_rel_rmse",
    "heldout_clean_rel_rmse",
    "seconds_per_frame",
    "first_seconds",
    "reconstruct_seconds",
)
SCALARFLOW_INPUTS = ("train00", "train01", "train03", "train04")
SCALARFLOW_HELDOUT = ("train02",)


def label(method: str, layers) -> str:
    return {"ray": "ray tracing", "mlvr": "MLVR"}.get(method, f"LDI({layers})")


@dataclasses.dataclass
class RenderScene:
    """Inputs and held-out views of one scene: name -> uint8 image / mrcal model; clean: noise-free held-out
    renders of the truth (empty for real data)."""

    name: str
    volume: Volume
    sigma_t: float
    I_inf: float
    inputs: dict
    models: dict
    held: dict
    held_models: dict
    clean: dict


# ------------------------------------------------------------------------------------- simulated scenes


def sim_scene(kind: str, quick: bool, log=print) -> RenderScene:
    """'plume' or 'plume-2x' from bench.scenes' scenes (see the module docstring)."""
    from capture.rig import load_rig

    from . import harness
    from . import scenes as B

    rig = load_rig(harness.SIM_RIG)
    azimuths = sorted(set(B.CAMERA_SETS[5]) | set(B.HELDOUT_AZ))
    assert rig.scene is not None  # the simulated rig has a [scene] (make_scene reads it too)
    shape = (48, 32, 32) if quick else tuple(rig.scene.get("shape", (96, 64, 64)))
    t = time.perf_counter()
    fine = kind == "plume-2x"
    scene = B.make_scene("plume", rig, azimuths, shape=tuple(2 * n for n in shape) if fine else shape)
    volume = scene.volume.with_shape(shape)
    log(
        f"[{kind}] simulated {scene.truth.shape} and rendered {len(azimuths)} cameras "
        f"in {time.perf_counter() - t:.0f} s"
    )
    f = 2 if quick else 1
    models = {n: (B.binned_model(m, f) if f > 1 else m) for n, m in scene.models.items()}
    images = {n: (B.bin_image(im, f) if f > 1 else im) for n, im in scene.images.items()}
    clean = {
        n: (
            scene.clean[n][: (scene.clean[n].shape[0] // f) * f, : (scene.clean[n].shape[1] // f) * f]
            .reshape(scene.clean[n].shape[0] // f, f, scene.clean[n].shape[1] // f, f)
            .mean(axis=(1, 3))
        )
        for n in scene.clean
    }
    ins = [B.cam_name(a) for a in B.CAMERA_SETS[5]]
    held = [B.cam_name(a) for a in (B.HELDOUT_AZ[:2] if quick else B.HELDOUT_AZ)]
    return RenderScene(
        kind,
        volume,
        scene.sigma_t,
        scene.I_inf,
        {n: images[n] for n in ins},
        {n: models[n] for n in ins},
        {n: images[n] for n in held},
        {n: models[n] for n in held},
        {n: clean[n] for n in held},
    )


# ----------------------------------------------------------------------------------------- ScalarFlow


def read_frame(path, frame: int, size: tuple[int, int]) -> np.ndarray:
    """Frame `frame` of a video as uint8 (H, W) (channel 0: the channels are identical), area-resampled."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        cap.set(cv2.CAP_PROP_POS_FRAMES, frame)
        ok, img = cap.read()
    finally:
        cap.release()
    if not ok:
        raise OptionError(f"{path}: cannot decode frame {frame}")
    return cv2.resize(img[..., 0], size, interpolation=cv2.INTER_AREA)


def scalarflow_scene(folder, frame: int, quick: bool, log=print) -> RenderScene:
    from recon.geometry import Volume

    folder = pathlib.Path(folder)
    info = json.loads((folder / "info.json").read_text())
    cams = {c["file_name"].rsplit(".", 1)[0]: c for c in info["train_videos"] + info["test_videos"]}
    size = (135, 240) if quick else (270, 480)
    lo, hi = scalarflow_box(info)
    volume = Volume(tuple(lo), tuple(hi), (48, 32, 32) if quick else (96, 64, 64))
    models = {n: scalarflow_model(cams[n], size) for n in SCALARFLOW_INPUTS + SCALARFLOW_HELDOUT}
    images = {n: read_frame(folder / cams[n]["file_name"], frame, size) for n in models}
    log(
        f"[scalarflow] frame {frame} of {', '.join(models)} at {size[0]} x {size[1]}; "
        f"box {np.round(lo, 3)}..{np.round(hi, 3)} m"
    )
    return RenderScene(
        "scalarflow",
        volume,
        1.0,
        256.0,
        {n: images[n] for n in SCALARFLOW_INPUTS},
        {n: models[n] for n in SCALARFLOW_INPUTS},
        {n: images[n] for n in SCALARFLOW_HELDOUT},
        {n: models[n] for n in SCALARFLOW_HELDOUT},
        {},
    )


# -------------------------------------------------------------------------------------------- figures


def evaluate(scene: RenderScene, preset: str, methods, log=print):
    """Reconstruct the scene and score every method: (rows, renders {label: held-out image of the first
    held-out camera}, reconstruction)."""
    import recon
    from recon import presets
    from recon.metrics import mse, relative_rmse

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = recon.reconstruct(
            scene.inputs,
            scene.models,
            scene.volume,
            I_inf=scene.I_inf,
            sigma_t=scene.sigma_t,
            **presets.options(preset),
        )
    assert isinstance(rec, recon.Reconstruction)  # no preset picks a two-view method
    log(f"[{scene.name}] {preset} reconstruction in {rec.seconds:.1f} s ({rec.n_blobs} blobs)")
    rows, pictures = [], {}
    first_held = next(iter(scene.held))
    W, H = (int(v) for v in scene.held_models[first_held].imagersize())
    for method, layers in methods:
        name = label(method, layers)
        t = time.perf_counter()
        rec.render(scene.held_models[first_held], method=method, layers=layers)  # builds layers, compiles
        first = time.perf_counter() - t
        for m in scene.held_models.values():  # the other held-out cameras' neighbours' layers, untimed
            rec.render(m, method=method, layers=layers)
        held, times = {}, []
        for n, m in scene.held_models.items():
            t = time.perf_counter()
            held[n] = rec.render(m, method=method, layers=layers)
            times.append(time.perf_counter() - t)
        ins = {n: rec.render(m, method=method, layers=layers) for n, m in scene.models.items()}
        e_in = [mse(ins[n], scene.inputs[n]) for n in scene.inputs]
        e_held = [mse(held[n], scene.held[n]) for n in scene.held]
        row = dict(
            scene=scene.name,
            label=name,
            method=method,
            layers=layers,
            preset=preset,
            width=W,
            height=H,
            mse_input=float(np.mean(e_in)),
            mse_all=float(np.mean(e_in + e_held)),
            heldout_rel_rmse=float(np.mean([relative_rmse(held[n], scene.held[n]) for n in scene.held])),
            heldout_clean_rel_rmse=(
                float(np.mean([relative_rmse(held[n], scene.clean[n]) for n in scene.held])) if scene.clean else None
            ),
            seconds_per_frame=float(np.mean(times)),
            first_seconds=first,
            reconstruct_seconds=rec.seconds,
        )
        rows.append(row)
        pictures[name] = held[first_held]
        log(
            f"  {scene.name:10s} {name:12s} MSE in {row['mse_input']:8.3f} all {row['mse_all']:8.3f}  held-out "
            f"{row['heldout_rel_rmse']:.4f}"
            + (f" (clean {row['heldout_clean_rel_rmse']:.4f})" if scene.clean else "")
            + f"  {row['seconds_per_frame']:7.3f} s/frame (first {first:.2f} s)"
        )
    return rows, pictures, rec


def save_pictures(scene: RenderScene, pictures: dict, rows: list[dict], path) -> None:
    """The first held-out camera: recorded, then each method's render with its relative RMSE."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = next(iter(scene.held))
    rec_img = scene.held[n]
    panels = [("recorded", rec_img, None)] + [(r["label"], pictures[r["label"]], r["heldout_rel_rmse"]) for r in rows]
    aspect = rec_img.shape[0] / rec_img.shape[1]
    fig, axes = plt.subplots(1, len(panels), figsize=(2.2 * len(panels), 2.2 * aspect + 0.6), squeeze=False)
    vmax = max(float(rec_img.max()), 1.0)
    for ax, (title, img, err) in zip(axes[0], panels):
        ax.imshow(img, cmap="inferno", vmin=0, vmax=vmax)
        ax.set_title(title if err is None else f"{title}\nrel. RMSE {err:.3f}", fontsize=8)
        ax.axis("off")
    fig.suptitle(f"{scene.name}: held-out camera {n}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def turntable(scene: RenderScene, rec, path, frames: int, log=print) -> float:
    """A ring of cameras (pipeline.rendering.turntable_cameras) at the inputs' mean elevation seen from
    the box's centre, rendered by LDI(10) to a GIF; returns seconds per frame."""
    from pipeline.rendering import to_rgb, turntable_cameras, write_frames
    from recon.ibr import view_directions

    el = float(np.degrees(np.mean(np.arcsin(view_directions(list(scene.models.values()), scene.volume)[:, 2]))))
    W, H = (int(v) for v in next(iter(scene.models.values())).imagersize())
    ring = turntable_cameras(scene.volume, frames, (W, H), elevation_deg=el)
    t = time.perf_counter()
    imgs = [rec.render(m, method="ldi", layers=10) for m in ring]
    sec = (time.perf_counter() - t) / len(ring)
    vmax = max(float(np.percentile(np.concatenate([i.ravel() for i in imgs]), 99.9)), 1.0)
    write_frames([to_rgb(i, vmax) for i in imgs], path, fps=10.0)
    log(f"[{scene.name}] turntable: {frames} LDI(10) frames at elevation {el:.1f} deg, {sec:.3f} s per frame -> {path}")
    return sec


def summarize(rows: list[dict], log=print) -> list[str]:
    """Tables per scene and the issue's target verdicts."""
    verdicts = []
    for sc in dict.fromkeys(r["scene"] for r in rows):
        sel = [r for r in rows if r["scene"] == sc]
        log(f"[{sc}] ({sel[0]['preset']} reconstruction, {sel[0]['width']} x {sel[0]['height']} images)")
        log(
            f"    {'method':12s} {'MSE (input)':>11s} {'MSE (all)':>10s} {'held-out':>9s} {'clean':>7s} "
            f"{'s/frame':>8s} {'first s':>8s}"
        )
        for r in sel:
            clean = f"{r['heldout_clean_rel_rmse']:7.4f}" if r["heldout_clean_rel_rmse"] is not None else "      -"
            log(
                f"    {r['label']:12s} {r['mse_input']:11.3f} {r['mse_all']:10.3f} {r['heldout_rel_rmse']:9.4f} "
                f"{clean} {r['seconds_per_frame']:8.3f} {r['first_seconds']:8.2f}"
            )
        by = {r["label"]: r for r in sel}
        ray, ldi, mlvr = by.get("ray tracing"), by.get("LDI(10)"), by.get("MLVR")
        if ray and ldi:
            ratio = ldi["heldout_rel_rmse"] / ray["heldout_rel_rmse"]
            verdicts.append(
                f"target {'PASS' if ratio <= 0.8 else 'FAIL'}: {sc}: LDI(10) held-out relative RMSE "
                f"{ldi['heldout_rel_rmse']:.4f} = {ratio:.3f} x ray tracing's {ray['heldout_rel_rmse']:.4f} "
                f"(same reconstruction; target <= 0.8 x)"
            )
        if ldi and mlvr:
            speed = mlvr["seconds_per_frame"] / ldi["seconds_per_frame"]
            verdicts.append(
                f"target {'PASS' if speed >= 5 else 'FAIL'}: {sc}: LDI(10) {speed:.1f} x faster than MLVR "
                f"({ldi['seconds_per_frame']:.3f} vs {mlvr['seconds_per_frame']:.2f} s per held-out frame; "
                f"target >= 5 x)"
            )
        if ldi and (ldi["width"], ldi["height"]) == (320, 240):
            s = ldi["seconds_per_frame"]
            verdicts.append(
                f"target {'PASS' if s < 0.2 else 'FAIL'}: {sc}: a 320 x 240 frame by LDI(10) in {s:.3f} s "
                f"after the first call (one thread; target < 0.2 s)"
            )
    for v in verdicts:
        log(v)
    return verdicts


def write_csv(path, rows) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(
                {
                    c: (f"{r[c]:.6g}" if isinstance(r.get(c), float) else "" if r.get(c) is None else r[c])
                    for c in COLUMNS
                }
            )


# ------------------------------------------------------------------------------------------------- CLI


def add_arguments(p) -> None:
    p.add_argument(
        "--out",
        default="out/bench-render",
        help="folder for results.csv, summary.txt, heldout_*.png, turntable_scalarflow.gif",
    )
    p.add_argument(
        "--scenes", default=None, help=f"comma-separated, of {', '.join(SCENES)} (default: all; --quick: plume)"
    )
    p.add_argument(
        "--preset", default=None, help="recon.presets name of the reconstructions (default balanced; --quick: fast)"
    )
    p.add_argument("--scalarflow", default=str(SCALARFLOW_DIR), help="the ScalarFlow folder (info.json, train0*.mp4)")
    p.add_argument("--frame", type=int, default=59, help="ScalarFlow frame (default 59, the last)")
    p.add_argument(
        "--methods",
        default=None,
        help="comma-separated subset, e.g. ray,ldi10,mlvr (default: all; --quick: ray,ldi3,ldi10,ldi100,mlvr)",
    )
    p.add_argument("--quick", action="store_true", help="plume only, small grid and images, fewer methods (tests)")


def run(args) -> int:
    from recon.presets import PRESETS

    from .harness import limit_blas_threads

    scenes = args.scenes.split(",") if args.scenes else (["plume"] if args.quick else list(SCENES))
    bad = [s for s in scenes if s not in SCENES]
    if bad:
        raise OptionError(f"--scenes: unknown scene {bad[0]!r}; choose from {', '.join(SCENES)}")
    preset = args.preset or ("fast" if args.quick else "balanced")
    if preset not in PRESETS:
        raise OptionError(f"--preset: unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    if "scalarflow" in scenes and not (pathlib.Path(args.scalarflow) / "info.json").is_file():
        raise OptionError(f"{args.scalarflow}: no ScalarFlow data (info.json); leave scalarflow out of --scenes")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    limit_blas_threads(1)
    lines: list[str] = []

    def log(msg=""):
        print(msg, flush=True)
        lines.append(msg)

    t0 = time.perf_counter()
    methods: Sequence[tuple[str, int | None]] = QUICK_METHODS if args.quick else METHODS
    if args.methods:
        known = {f"{m}{'' if k is None else k}": (m, k) for m, k in METHODS}
        bad = [m for m in args.methods.split(",") if m not in known]
        if bad:
            raise OptionError(f"--methods: unknown method {bad[0]!r}; choose from {', '.join(known)}")
        methods = [known[m] for m in args.methods.split(",")]
    log(
        f"bench render: scenes {', '.join(scenes)}; {preset} reconstructions; methods "
        f"{', '.join(label(*m) for m in methods)}; one BLAS thread"
    )
    rows, written = [], []
    for name in scenes:
        scene = (
            scalarflow_scene(args.scalarflow, args.frame, args.quick, log)
            if name == "scalarflow"
            else sim_scene(name, args.quick, log)
        )
        r, pictures, rec = evaluate(scene, preset, methods, log)
        rows += r
        png = out / f"heldout_{name}.png"
        save_pictures(scene, pictures, r, png)
        written.append(png)
        if name == "scalarflow":
            gif = out / "turntable_scalarflow.gif"
            turntable(scene, rec, gif, 8 if args.quick else 36, log)
            written.append(gif)
    write_csv(out / "results.csv", rows)
    log()
    summarize(rows, log)
    log(
        f"wrote {out / 'results.csv'}, {', '.join(p.name for p in written)}, summary.txt "
        f"in {time.perf_counter() - t0:.0f} s"
    )
    (out / "summary.txt").write_text("\n".join(lines) + "\n")
    return 0
