"""Reconstruction on simulated scenes without the inverse crime: finer truth, another renderer, held-out views.

`firerig bench independent [--quick] [--grid Z] [--seeds 1,2,3] [--timesteps 0,8] [--variant NAME:K=V,...] [--out DIR]`

Each scene is capture.simflame's plume simulated on a grid `--fine` (default 2) times finer in every axis
than the reconstruction's (Z x 2Z/3 x 2Z/3 voxels over the sim rig's box, rigs/sim-5cam.toml) and imaged by
`supersampled_render`: a ray march of the fine grid, written here independently of recon.render, with
`samples_per_voxel` trilinear samples per fine voxel along each ray and `subpixels` x `subpixels` rays per
pixel whose intensities (not optical depths) are averaged, as a sensor integrates light over a pixel; then
capture.sim's sensor noise. No reconstruction fits that operator: recon.refine and sirt3d fit
recon.render's one-ray-per-pixel line integrals of the coarse grid. Cameras: bench.scenes' five
input cameras on the 90-degree arc and its four held-out ones (in no fit).

Figures per method and scene (bench.scenes.score, renders of the reconstruction by recon.render):
held-out relative RMSE against the held-out images, MSE (input) and MSE (all) in DN^2, 3D NRMSE against
the fine truth's block mean on the reconstruction grid, and seconds; then per-scene and mean ratios of the
default to non-negative SART (ASTRA, bench.peers astra_sart) and to sirt3d, measured in the same run, and the
issue-10 targets (held-out <= 0.75 x SART and <= 0.85 x sirt3d, 3D NRMSE <= SART's).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time
import warnings
import zlib

import mrcal
import numpy as np
from scipy.ndimage import map_coordinates

from recon.errors import OptionError
from recon.options import ReconOptions

from . import harness, recon
from . import scenes as bench_scenes

COLUMNS = (
    "scene",
    "seed",
    "timestep",
    "label",
    "method",
    "options",
    "n_blobs",
    "seconds",
    "mse_input",
    "mse_heldout",
    "mse_all",
    "heldout_rel_rmse",
    "heldout_clean_rel_rmse",
    "nrmse_3d",
)
PRESET_ROWS = ("default", "fast", "balanced", "accurate", "spacetime")
PEERS = ("astra_sart", "sirt3d")
TARGETS = {"sart_heldout": 0.75, "sirt3d_heldout": 0.85, "sart_nrmse": 1.0}


# ------------------------------------------------------------------------------ the independent renderer
def _box_chords(origin, dirs, lo, hi):
    """Entry/exit distances (t0, t1) of rays origin + t dirs (N, 3) through the box [lo, hi] (slab method)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (lo - origin) / dirs
        b = (hi - origin) / dirs
    near = np.where(np.isnan(a), -np.inf, np.minimum(a, b)).max(axis=1)
    far = np.where(np.isnan(b), np.inf, np.maximum(a, b)).min(axis=1)
    return np.maximum(near, 0.0), far


def supersampled_line_integrals(
    density, lo, hi, model, samples_per_voxel: int = 4, subpixels: int = 2, chunk: int = 2048
) -> np.ndarray:
    """Optical paths (subpixels^2, H, W) in density x m of the grid `density` (Z, Y, X), voxel centres on the
    box lo..hi (m), along rays through subpixel centres (offsets (k + 0.5)/subpixels - 0.5 px) of `model`.

    Each ray's chord through the box is cut into n = ceil(length / (min voxel / samples_per_voxel)) equal
    steps, sampled at their midpoints by trilinear interpolation (scipy map_coordinates, order 1).
    """
    rho = np.asarray(density, np.float32)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    Z, Y, X = rho.shape
    voxel = (hi - lo) / np.array([X, Y, Z])
    ds = voxel.min() / samples_per_voxel
    W, H = (int(v) for v in model.imagersize())
    offs = (np.arange(subpixels) + 0.5) / subpixels - 0.5
    Rt_cam_ref = mrcal.Rt_from_rt(model.rt_cam_ref())
    Rt_ref_cam = mrcal.invert_Rt(Rt_cam_ref)
    origin = Rt_ref_cam[3]
    out = np.zeros((subpixels * subpixels, H * W))
    # only the pixels inside the box's projected outline (plus 2 px) can see it: unproject those
    corners = np.array(
        [[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    )
    pc = mrcal.project(mrcal.transform_point_Rt(Rt_cam_ref, corners), *model.intrinsics())
    u0, v0 = np.maximum(np.floor(pc.min(axis=0)) - 2, 0).astype(int)
    u1, v1 = np.minimum(np.ceil(pc.max(axis=0)) + 2, [W - 1, H - 1]).astype(int)
    if np.any(corners @ Rt_cam_ref[:3].T[:, 2] + Rt_cam_ref[3, 2] <= 0):  # box behind the camera: every pixel
        u0, v0, u1, v1 = 0, 0, W - 1, H - 1
    u, v = np.meshgrid(np.arange(u0, u1 + 1, dtype=float), np.arange(v0, v1 + 1, dtype=float))
    flat = (v.astype(int) * W + u.astype(int)).ravel()
    a_all = ((origin - lo) / voxel - 0.5)[::-1]  # index coordinates (z, y, x) of the ray origin
    for s, (oy, ox) in enumerate((a, b) for a in offs for b in offs):
        px = np.stack([u.ravel() + ox, v.ravel() + oy], axis=1)
        d_cam = mrcal.unproject(np.ascontiguousarray(px), *model.intrinsics(), normalize=True)
        dirs = d_cam @ Rt_ref_cam[:3].T
        t0, t1 = _box_chords(origin, dirs, lo, hi)
        hit = np.nonzero(t1 > t0)[0]
        length = t1[hit] - t0[hit]
        n = np.maximum(np.ceil(length / ds).astype(int), 1)
        order = np.argsort(n)  # chunks of similar sample counts waste few samples
        hit, length, n = hit[order], length[order], n[order]
        b_all = (dirs / voxel)[:, ::-1]  # index-coordinate change per metre along each ray
        for c in range(0, len(hit), chunk):
            sl = slice(c, c + chunk)
            idx, nn = hit[sl], n[sl]
            M = int(nn.max())
            step = (length[sl] / nn).astype(np.float32)
            k = np.arange(M, dtype=np.float32)[None, :]
            t = t0[idx].astype(np.float32)[:, None] + (k + 0.5) * step[:, None]  # (R, M) m
            coords = a_all.astype(np.float32)[:, None, None] + b_all[idx].T.astype(np.float32)[:, :, None] * t
            vals = map_coordinates(rho, coords.reshape(3, -1), order=1, mode="nearest").reshape(t.shape)
            vals[k >= nn[:, None]] = 0.0
            out[s, flat[idx]] = vals.sum(axis=1, dtype=np.float64) * step
    return out.reshape(subpixels * subpixels, H, W)


def supersampled_render(
    density,
    lo,
    hi,
    model,
    sigma_t: float,
    I_inf: float,
    background: float = 0.0,
    samples_per_voxel: int = 4,
    subpixels: int = 2,
) -> np.ndarray:
    """The image (H, W) in DN: per subpixel ray I = tau I_bg + (1 - tau) I_inf with tau = exp(-sigma_t L)
    (thesis Eqs. 5.1-5.5), averaged over the subpixels."""
    L = supersampled_line_integrals(density, lo, hi, model, samples_per_voxel, subpixels)
    tau = np.exp(-sigma_t * L)
    return (tau * background + (1 - tau) * I_inf).mean(axis=0)


# ------------------------------------------------------------------------------------------ the scenes
@dataclasses.dataclass
class Config:
    grid_z: int = 96  # reconstruction grid (Z, 2Z/3, 2Z/3)
    fine: int = 2
    seeds: tuple = (1, 2, 3)
    timesteps: tuple = (0, 8)
    samples_per_voxel: int = 4
    subpixels: int = 2
    presets: tuple = ("default", "fast", "accurate")
    peers: tuple = PEERS
    variants: tuple = ()  # (label, options)
    flame: str = "plume"
    image_bin: int = 1  # cameras binned image_bin x image_bin (recon.resolution.binned_model)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.grid_z, 2 * self.grid_z // 3, 2 * self.grid_z // 3)


def scenes(rig, models: dict, cfg: Config, log=print):
    """Yield (seed, timestep, bench.bench_scenes.Scene) of every seed and timestep, on the coarse grid."""
    from capture.sim import add_noise
    from capture.simflame import FlameSimulation
    from recon.geometry import Volume

    sc = rig.scene
    coarse = Volume(tuple(rig.volume_min), tuple(rig.volume_max), cfg.shape)
    fine_shape = tuple(cfg.fine * n for n in cfg.shape)
    sigma_t, I_inf, bg = float(sc["sigma_t"]), float(sc["I_inf"]), float(sc.get("background", 0.0))
    o = rig.camera("cam0").options
    for seed in cfg.seeds:
        t_sim = time.perf_counter()
        sim = FlameSimulation(cfg.flame, fine_shape, seed)
        for ts in sorted(cfg.timesteps):
            sim.step(ts - sim.time_index)
            fine = sim.density
            t_r = time.perf_counter()
            clean, images = {}, {}
            for n, m in models.items():
                clean[n] = supersampled_render(
                    fine, coarse.lo, coarse.hi, m, sigma_t, I_inf, bg, cfg.samples_per_voxel, cfg.subpixels
                )
                rng = np.random.default_rng([seed, ts, zlib.crc32(n.encode())])
                images[n] = add_noise(
                    clean[n], np.uint8, float(o.get("full_well_e", 6000.0)), float(o.get("read_noise_dn", 1.0)), rng
                )
            Z, Y, X = cfg.shape
            f = cfg.fine
            truth = fine.reshape(Z, f, Y, f, X, f).mean(axis=(1, 3, 5))
            name = f"{cfg.flame}-s{seed}-t{ts}"
            log(
                f"[{name}] truth {fine_shape} (simulated {time.perf_counter() - t_sim:.0f} s), "
                f"{len(models)} cameras rendered by the supersampled march in {time.perf_counter() - t_r:.0f} s; "
                f"reconstructed on {cfg.shape}"
            )
            t_sim = time.perf_counter()
            yield seed, ts, bench_scenes.Scene(name, coarse, truth, sigma_t, I_inf, bg, models, images, clean)


def run_scene(scene, projector, cfg: Config, seed: int, ts: int, log=print) -> list[dict]:
    """Rows of one scene: the truth's floor, the presets, the variants and the peers."""
    from recon.presets import options as preset_options

    from . import peers as recon_peers

    R = recon.Runner(scene, projector, log)
    meta = {"seed": seed, "timestep": ts}
    rows = [{**bench_scenes.reference_row(scene, projector), **meta}]
    for name in cfg.presets:
        opts = {} if name == "default" else preset_options(name)
        rows.append({**R.blobs("scenes", name, opts), **meta, "options": json.dumps(opts)})
    for label, opts in cfg.variants:
        rows.append({**R.blobs("scenes", label, opts), **meta, "options": json.dumps(opts)})
    for m in cfg.peers:
        if m == "astra_sart" and not recon_peers.astra_available():
            log("  astra_sart: ASTRA not importable, skipped")
            continue
        rows.append({**R.peer("scenes", m), **meta})
    return rows


# ----------------------------------------------------------------------------------------------- report
def summarize(rows: list[dict], log=print) -> dict:
    """Per-scene table, the means, and the default's ratios to the peers; returns the mean ratios."""
    labels = [r["label"] for r in rows if r["label"] != "truth"]
    labels = list(dict.fromkeys(labels))
    scene_names = list(dict.fromkeys(r["scene"] for r in rows))
    by = {(r["scene"], r["label"]): r for r in rows}
    keys = ("heldout_rel_rmse", "mse_input", "mse_all", "nrmse_3d", "seconds")
    log(f"{'scene':16s} {'method':16s} {'held-out':>9s} {'MSE in':>8s} {'MSE all':>8s} {'3D NRMSE':>9s} {'s':>7s}")
    for s in scene_names:
        for lab in ["truth"] + labels:
            r = by.get((s, lab))
            if r is not None:
                log(
                    f"{s:16s} {lab:16s} "
                    + " ".join(
                        f"{float(r[k]):{w}.4f}" if k != "mse_input" and k != "mse_all" else f"{float(r[k]):{w}.2f}"
                        for k, w in zip(keys, (9, 8, 8, 9, 7))
                    )
                )
    log("mean over scenes:")
    means = {}
    for lab in labels:
        rs = [by[(s, lab)] for s in scene_names if (s, lab) in by]
        means[lab] = {k: float(np.mean([float(r[k]) for r in rs])) for k in keys}
        log(f"{'':16s} {lab:16s} " + " ".join(f"{means[lab][k]:{w}.4f}" for k, w in zip(keys, (9, 8, 8, 9, 7))))
    out = {}
    for lab in [lab for lab in labels if lab not in PEERS]:
        for peer in PEERS:
            ratios = [
                float(by[(s, lab)]["heldout_rel_rmse"]) / float(by[(s, peer)]["heldout_rel_rmse"])
                for s in scene_names
                if (s, lab) in by and (s, peer) in by
            ]
            nr = [
                float(by[(s, lab)]["nrmse_3d"]) / float(by[(s, peer)]["nrmse_3d"])
                for s in scene_names
                if (s, lab) in by and (s, peer) in by
            ]
            if ratios:
                out[(lab, peer)] = (float(np.mean(ratios)), float(np.mean(nr)))
                log(
                    f"  {lab}/{peer}: held-out ratio mean {np.mean(ratios):.3f} (range {min(ratios):.3f}-"
                    f"{max(ratios):.3f}), 3D NRMSE ratio mean {np.mean(nr):.3f} (range {min(nr):.3f}-{max(nr):.3f})"
                )
    d_sart, d_sirt = out.get(("default", "astra_sart")), out.get(("default", "sirt3d"))
    if d_sart and d_sirt:
        checks = [
            ("held-out <= 0.75 x SART", d_sart[0], TARGETS["sart_heldout"]),
            ("held-out <= 0.85 x sirt3d", d_sirt[0], TARGETS["sirt3d_heldout"]),
            ("3D NRMSE <= SART's", d_sart[1], TARGETS["sart_nrmse"]),
        ]
        for what, ratio, target in checks:
            log(f"  target {what}: {ratio:.3f} -> {'met' if ratio <= target else 'NOT met'}")
    return out


def parse_variant(text: str) -> tuple[str, dict]:
    """'LABEL:KEY=VALUE,KEY=VALUE' (values as JSON, else text) -> (label, options)."""
    label, colon, rest = text.partition(":")
    if not colon or not label:
        raise OptionError(f"--variant {text!r}: expected LABEL:KEY=VALUE[,KEY=VALUE...]")
    opts = {}
    for pair in filter(None, rest.split(",")):
        k, eq, v = pair.partition("=")
        if not eq:
            raise OptionError(f"--variant {text!r}: {pair!r} is not KEY=VALUE")
        try:
            opts[k] = json.loads(v)
        except json.JSONDecodeError:
            opts[k] = v
    known = set(ReconOptions.keys())
    unknown = [k for k in opts if k not in known]
    if unknown:
        raise OptionError(f"--variant {text!r}: unknown recon.reconstruct option {', '.join(unknown)}")
    return label, opts


def _ints(text: str, what: str) -> tuple[int, ...]:
    try:
        v = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise OptionError(f"{what} must be comma-separated integers, not {text!r}") from None
    if any(x < 0 for x in v):
        raise OptionError(f"{what} must be >= 0")
    return v


def add_arguments(p) -> None:
    p.add_argument("--out", default="out/bench-scenes", help="folder for results.csv and summary.txt")
    p.add_argument(
        "--quick",
        action="store_true",
        help="one seed, one timestep, a 24 x 16 x 16 grid, 80 x 60 images, default and peers only (for tests)",
    )
    p.add_argument("--grid", type=int, default=None, help="reconstruction grid Z (Y = X = 2Z/3; default 96)")
    p.add_argument(
        "--image-bin", type=int, default=None, help="bin the rig's 320 x 240 cameras N x N (default 1; --quick 4)"
    )
    p.add_argument("--fine", type=int, default=2, help="truth grid = FINE x the reconstruction's per axis (>= 2)")
    p.add_argument("--seeds", default=None, help="flame seeds (default 1,2,3)")
    p.add_argument("--timesteps", default=None, help="frames after the warm-up (default 0,8)")
    p.add_argument("--presets", default=None, help="preset rows (default default,fast,accurate)")
    p.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="LABEL:K=V,...",
        help="an extra row: recon.reconstruct options (repeatable)",
    )
    p.add_argument("--blas-threads", type=int, default=1)


def config_from_args(args) -> Config:
    cfg = Config()
    if args.quick:
        cfg = dataclasses.replace(cfg, grid_z=24, seeds=(1,), timesteps=(0,), presets=("default",), image_bin=4)
    if args.grid is not None:
        if args.grid < 12 or args.grid % 3:
            raise OptionError(f"--grid must be a multiple of 3 and >= 12, got {args.grid}")
        cfg = dataclasses.replace(cfg, grid_z=args.grid)
    if args.image_bin is not None:
        if args.image_bin < 1:
            raise OptionError(f"--image-bin must be >= 1, got {args.image_bin}")
        cfg = dataclasses.replace(cfg, image_bin=args.image_bin)
    if args.fine < 2:
        raise OptionError(f"--fine must be >= 2 (a truth at least twice as fine), got {args.fine}")
    cfg = dataclasses.replace(cfg, fine=args.fine)
    if args.seeds:
        cfg = dataclasses.replace(cfg, seeds=_ints(args.seeds, "--seeds"))
    if args.timesteps:
        cfg = dataclasses.replace(cfg, timesteps=_ints(args.timesteps, "--timesteps"))
    if args.presets:
        names = tuple(args.presets.split(","))
        bad = [n for n in names if n not in PRESET_ROWS]
        if bad:
            raise OptionError(f"--presets: unknown {', '.join(bad)} (known: {', '.join(PRESET_ROWS)})")
        cfg = dataclasses.replace(cfg, presets=names)
    return dataclasses.replace(cfg, variants=tuple(parse_variant(v) for v in args.variant))


def run(args) -> int:
    from capture.rig import load_rig

    cfg = config_from_args(args)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines: list[str] = []

    def log(msg=""):
        print(msg, flush=True)
        lines.append(msg)

    t0 = time.perf_counter()
    harness.limit_blas_threads(args.blas_threads)
    rig = load_rig(harness.SIM_RIG)
    azimuths = sorted(set(bench_scenes.CAMERA_SETS[5]) | set(bench_scenes.HELDOUT_AZ))
    models = bench_scenes.camera_models(rig, azimuths)
    if cfg.image_bin > 1:
        models = {n: bench_scenes.binned_model(m, cfg.image_bin) for n, m in models.items()}
    W, H = (int(v) for v in next(iter(models.values())).imagersize())
    log(
        f"bench independent: {W}x{H} images; {cfg.flame} seeds {list(cfg.seeds)} timesteps {list(cfg.timesteps)}; "
        f"reconstruction grid {cfg.shape}, truth {cfg.fine}x finer, rendered by a "
        f"{cfg.samples_per_voxel}-samples-per-fine-voxel trilinear march with {cfg.subpixels}x{cfg.subpixels} rays "
        f"per pixel; 5 input cameras, held out at "
        f"{', '.join(f'{a:g}' for a in bench_scenes.HELDOUT_AZ)} deg"
    )
    projector = None
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for seed, ts, scene in scenes(rig, models, cfg, log):
            if projector is None:
                t = time.perf_counter()
                projector = bench_scenes.Projector(scene.volume, models)
                for n in models:
                    projector.matrix(n)
                log(
                    f"exact-ray matrices (recon.render, for scoring and the fits; not in the times): "
                    f"{time.perf_counter() - t:.0f} s"
                )
            rows += run_scene(scene, projector, cfg, seed, ts, log)
    harness.write_csv(out / "results.csv", rows, COLUMNS)
    log()
    summarize(rows, log)
    log(f"wrote {out / 'results.csv'} and summary.txt in {time.perf_counter() - t0:.0f} s")
    (out / "summary.txt").write_text("\n".join(lines) + "\n")
    return 0
