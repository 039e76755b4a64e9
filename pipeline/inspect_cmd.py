"""`firerig inspect FILE [--plot PNG] [--slices PNG]`: structure and figures of a take or a density file; the
summary plot; slices and projections of the volume (pipeline.pictures)."""

from __future__ import annotations

import json
import os

import h5py
import numpy as np

from .density import QUALITY, is_density, open_h5, read_figures, volume_of
from .report import summary_lines
from .take import InputError, Take


def _filters(ds: h5py.Dataset) -> str:
    plist = ds.id.get_create_plist()
    return "+".join(plist.get_filter(i)[3].decode() for i in range(plist.get_nfilters()))


def structure(f: h5py.File) -> list[str]:
    """One line per group and dataset: shape, type, chunks, filters."""
    lines = []

    def visit(name, obj):
        pad = "  " * (name.count("/") + 1)
        if isinstance(obj, h5py.Dataset):
            filters = _filters(obj) if obj.chunks else ""
            extra = (f" chunks {obj.chunks}" if obj.chunks else "") + (f" [{filters}]" if filters else "")
            lines.append(f"{pad}{name.rsplit('/', 1)[-1]:18s} {str(obj.shape):20s} {obj.dtype}{extra}")
        else:
            lines.append(f"{pad}{name.rsplit('/', 1)[-1]}/")

    f.visititems(visit)
    return lines


def density_lines(path, f: h5py.File) -> list[str]:
    prov = json.loads(f.attrs["provenance"])
    done = f["done"][()]
    lines = [
        f"{path}: firerig density sequence, {int(done.sum())}/{len(done)} timesteps stored, "
        f"{'complete' if f.attrs.get('complete', False) else 'INCOMPLETE'}, software {f.attrs.get('software_version')}",
        f"  take {prov['take']} (sha256 {prov['take_sha256'][:12]}), framesets {prov['timesteps'][0]}.."
        f"{prov['timesteps'][1] - 1}",
        f"  cameras {', '.join(prov['cameras'])} from {prov['cameras_dir']}; background images: "
        f"{', '.join(prov.get('background_images', [])) or 'none'}",
        f"  preset {prov.get('preset')}, parameters {json.dumps(prov['parameters'], sort_keys=True)}",
    ]
    return lines + calibration_lines(f, prov) + summary_lines(read_figures(f))


def calibration_lines(f: h5py.File, prov: dict) -> list[str]:
    """What the space-time reconstruction estimated from the take: each input camera's refined pose (its
    image shift, px) and photometric gain (median over the stored timesteps), and the velocity's size."""
    lines = []
    poses = prov.get("poses") or {}
    gains = {}
    if "gains" in f:
        g = f["gains"][()][f["done"][()]]
        gains = {n: float(np.nanmedian(g[:, c])) for c, n in enumerate(f["gains"].attrs["cameras"]) if len(g)}
    for n in prov.get("cameras", []):
        if n in poses or n in gains:
            dx, dy = poses.get(n, {}).get("shift_px", [0.0, 0.0])
            gain = f"gain {gains[n]:.3f}" if n in gains else "gain -"
            lines.append(f"  camera {n:10s} {gain}  pose turned by ({dx:+.2f}, {dy:+.2f}) px (x, y)")
    sel = prov.get("model_selection")
    if sel:
        table = ", ".join(f"{r['smoothness']:g}: {r['cv_rel_rmse']:.4f}" for r in sel["table"])
        lines.append(f"  model: {sel['option']} {sel['chosen']:g} chosen ({sel['rule']}); CV error per choice {table}")
    if "velocity" in f and f["done"][()].any():
        t = int(np.flatnonzero(f["done"][()])[-1])
        rho = f["density"][t]
        speed = np.linalg.norm(f["velocity"][t], axis=-1)[rho > 0.1 * max(float(rho.max()), 1e-30)]
        if np.isfinite(speed).any():
            lines.append(
                f"  velocity (m/s) at timestep {t} where the density is above 10 % of its peak: median "
                f"{np.nanmedian(speed):.3f}, 99th percentile {np.nanpercentile(speed, 99):.3f}"
            )
    return lines


def take_lines(path, swmr: bool = False) -> list[str]:
    with Take(path, swmr=swmr) as take:
        f = take.f
        ts = take.frameset_ts
        rate = 1e9 / np.median(np.diff(ts)) if len(ts) > 1 else float("nan")
        lines = [
            f"{path}: firerig recording of rig {take.rig.name}, {take.n_framesets} framesets "
            f"({rate:.1f}/s), {'complete' if take.complete else 'INCOMPLETE (not closed cleanly)'}"
        ]
        for c, n in enumerate(take.names):
            frames = f[f"cameras/{n}/frames"]
            status = f[f"cameras/{n}/status"][()] if f"cameras/{n}/status" in f else np.zeros(0)
            lines.append(
                f"  {n:8s} {take.role(n):8s} {frames.shape[0]} frames {frames.shape[2]}x{frames.shape[1]} "
                f"{frames.dtype}, missing in {int((take.index[:, c] < 0).sum())} framesets, "
                f"{int((status != 0).sum())} flagged, background {'yes' if take.background(n) is not None else 'no'}"
            )
        lines.append(f"  simulated truth: {'yes' if 'truth/density' in f else 'no'}")
    return lines


def inspect_file(path) -> list[str]:
    """The description of a take or a density file; InputError for anything else."""
    with open_h5(path) as f:
        if is_density(f):
            return density_lines(path, f) + ["  structure:"] + structure(f)
        if "framesets" not in f:
            raise InputError(f"{path}: neither a firerig recording nor a density file")
        tree, swmr = structure(f), f.swmr_mode
    return take_lines(path, swmr) + ["  structure:"] + tree


def plot_summary(density_path, png) -> str:
    """PNG of quality and time per timestep of a density file; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open_h5(density_path) as f:
        if not is_density(f):
            raise InputError(f"{density_path}: not a firerig density file")
        done = f["done"][()]
        q = {k: np.where(done, f["quality"][k][()], np.nan) for k in QUALITY if k in f["quality"]}
    t = np.arange(len(done))
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for key, label in (("heldout_rel_rmse", "held-out relative RMSE"), ("density_nrmse", "3D density NRMSE")):
        if key in q and np.isfinite(q[key]).any():
            a.plot(t, q[key], "o-", label=label)
    a.set_ylabel("error")
    a.set_ylim(bottom=0)
    a.legend()
    a.set_title(f"{density_path}: {int(done.sum())}/{len(done)} timesteps")
    for key, label in (("seconds", "reconstruction"), ("task_seconds", "whole task (read, solve, evaluate)")):
        if key in q:
            b.plot(t, q[key], "o-", label=label)
    b.set_ylabel("seconds per timestep")
    b.set_xlabel("timestep")
    b.set_ylim(bottom=0)
    b.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return str(png)


def truth_of(prov: dict, t: int, take_path=None):
    """The simulator's density (Z, Y, X) at timestep t of a density file (frameset prov.timesteps[0] + t) from
    `take_path` or the take named in its provenance, or None (a real take, or the take is gone)."""
    path = take_path or prov.get("take")
    if not path or not os.path.exists(path):
        return None
    with Take(path) as take:
        return take.truth_density(prov["timesteps"][0] + t)


def plot_slices(density_path, png, t: int = 0, take_path=None) -> tuple[str, bool]:
    """PNG (path or binary file) of slices and maximum projections of timestep t of a density file, beside
    the simulator's truth when the take has it; returns (png, whether the truth is shown)."""
    from .pictures import save, slices_figure

    with open_h5(density_path) as f:
        if not is_density(f):
            raise InputError(f"{density_path}: not a firerig density file")
        done = f["done"][()]
        if not (0 <= t < len(done) and done[t]):
            raise InputError(f"{density_path}: timestep {t} is not stored ({int(done.sum())} of {len(done)} are)")
        prov = json.loads(f.attrs["provenance"])
        rho, volume, time = f["density"][t], volume_of(f), float(f["time"][t])
        velocity = f["velocity"][t] if "velocity" in f else None
    truth = truth_of(prov, t, take_path)
    title = (
        f"{os.path.basename(density_path)}: timestep {t} (frameset {prov['timesteps'][0] + t}, t = {time:.3f} s)"
        + ("; truth from the simulated take" if truth is not None else "")
    )
    if velocity is not None:
        title += "; arrows: velocity in the slice's plane"
    save(slices_figure(rho, volume, truth, title, velocity), png)
    return str(png), truth is not None


def cmd_inspect(args) -> int:
    for line in inspect_file(args.file):
        print(line)
    if args.plot:
        from capture.safeio import check_output, replacing

        check_output(args.plot, [args.file], "PNG image", args.force, option="--plot")
        with replacing(args.plot) as tmp:
            plot_summary(args.file, tmp)
        print(f"  summary plot: {args.plot}")
    if args.slices:
        from capture.safeio import check_output, replacing

        check_output(args.slices, [args.file, args.take], "PNG image", args.force, option="--slices")
        with replacing(args.slices) as tmp:
            _, truth = plot_slices(args.file, tmp, args.timestep, args.take)
        print(f"  slices and projections{' beside the truth' if truth else ''}: {args.slices}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("inspect", help="print the structure and figures of a take or density file")
    p.add_argument("file")
    p.add_argument("--plot", metavar="PNG", help="also write the quality/time summary plot of a density file")
    p.add_argument(
        "--slices",
        metavar="PNG",
        help="density file: orthogonal slices and maximum projections "
        "(metre axes), beside the simulator's truth on simulated takes",
    )
    p.add_argument("--timestep", type=int, default=0, help="--slices: the timestep (default 0)")
    p.add_argument("--take", help="--slices: the take holding the truth (default: the one in the provenance)")
    p.set_defaults(func=cmd_inspect)
