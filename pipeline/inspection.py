"""`firerig inspect FILE [--plot PNG] [--slices PNG]`: structure and figures of a take or a density file; the
summary plot; slices and projections of the volume (pipeline.pictures)."""

from __future__ import annotations

import json
import os

import h5py
import numpy as np

from capture.recording import Take
from recon.errors import InputError

from .density import DensityFile, is_density, open_h5
from .report import summary_lines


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


def density_lines(d: DensityFile) -> list[str]:
    prov = d.provenance
    lines = [
        f"{d.path}: firerig density sequence, {len(d.stored)}/{d.n_timesteps} timesteps stored, "
        f"{'complete' if d.complete else 'INCOMPLETE'}, software {d.f.attrs.get('software_version')}, "
        f"layout {d.version}",
        f"  take {prov['take']} (sha256 {prov['take_sha256'][:12]}"
        + (f", id {prov['take_id']}" if prov.get("take_id") else "")
        + f"), framesets {prov['timesteps'][0]}..{prov['timesteps'][1] - 1}",
        f"  cameras {', '.join(prov['cameras'])} from {prov['cameras_dir']}; background images: "
        f"{', '.join(prov.get('background_images', [])) or 'none'}",
        f"  channels {', '.join(d.channels)}; preset {prov.get('preset')}, parameters "
        f"{json.dumps(prov['parameters'], sort_keys=True)}",
    ]
    return lines + calibration_lines(d) + summary_lines(d.figures())


def calibration_lines(d: DensityFile) -> list[str]:
    """What the space-time reconstruction estimated from the take: each input camera's refined pose (its
    image shift, px) and photometric gain (median over the stored timesteps), and the velocity's size."""
    lines = []
    prov = d.provenance
    poses = prov.get("poses") or {}
    stored = d.gains()
    gains = {}
    if stored is not None and len(d.stored):
        names, g = stored
        gains = {n: float(np.nanmedian(g[d.stored, c])) for c, n in enumerate(names)}
    for n in prov.get("cameras", []):
        if n in poses or n in gains:
            dx, dy = poses.get(n, {}).get("shift_px", [0.0, 0.0])
            gain = f"gain {gains[n]:.3f}" if n in gains else "gain -"
            lines.append(f"  camera {n:10s} {gain}  pose turned by ({dx:+.2f}, {dy:+.2f}) px (x, y)")
    sel = prov.get("model_selection")
    if sel:
        table = ", ".join(f"{r['smoothness']:g}: {r['cv_rel_rmse']:.4f}" for r in sel["table"])
        lines.append(f"  model: {sel['option']} {sel['chosen']:g} chosen ({sel['rule']}); CV error per choice {table}")
    if d.has_velocity and len(d.stored):
        t = int(d.stored[-1])
        rho = d.density(t)
        rho = rho.sum(axis=-1) if rho.ndim == 4 else rho
        v = d.velocity(t)
        assert v is not None  # has_velocity
        speed = np.linalg.norm(v, axis=-1)[rho > 0.1 * max(float(rho.max()), 1e-30)]
        if np.isfinite(speed).any():
            lines.append(
                f"  velocity (m/s) at timestep {t} where the density is above 10 % of its peak: median "
                f"{np.nanmedian(speed):.3f}, 99th percentile {np.nanpercentile(speed, 99):.3f}"
            )
    return lines


def frameset_rate(ts_ns) -> str:
    """'30.0/s' from frameset timestamps (ns): the median interval's rate; says so when there is no interval
    or the timestamps do not increase (a damaged take)."""
    if len(ts_ns) < 2:
        return "one frameset, no rate"
    step = float(np.median(np.diff(np.asarray(ts_ns, np.float64))))
    return f"{1e9 / step:.1f}/s" if step > 0 else "timestamps not increasing, no rate"


def take_lines(path) -> list[str]:
    with Take(path) as take:
        state = "complete" if take.complete else "INCOMPLETE (not closed cleanly)"
        ident = f", id {take.take_id}" if take.take_id else ""
        lines = [
            f"{path}: firerig recording of rig {take.rig.name}, {take.n_framesets} framesets "
            f"({frameset_rate(take.frameset_ts)}), {state}, layout {take.version}{ident}"
        ]
        for c, n in enumerate(take.names):
            frames, status = take.frames(n), take.column(n, "status")
            colour = " RGB" if frames.ndim == 4 else ""
            lines.append(
                f"  {n:8s} {take.role(n):8s} {frames.shape[0]} frames {frames.shape[2]}x{frames.shape[1]}{colour} "
                f"{frames.dtype}, missing in {int((take.index[:, c] < 0).sum())} framesets, "
                f"{int((status != 0).sum())} flagged, background {'yes' if take.background(n) is not None else 'no'}"
            )
        lines.append(f"  simulated truth: {'yes' if take.simulated else 'no'}")
    return lines


def inspect_file(path) -> list[str]:
    """The description of a take or a density file; InputError for anything else."""
    with open_h5(path) as f:
        density = is_density(f)
        if not density and "framesets" not in f:
            raise InputError(f"{path}: neither a firerig recording nor a density file")
        tree = structure(f)
    if density:
        with DensityFile(path) as d:
            return density_lines(d) + ["  structure:"] + tree
    return take_lines(path) + ["  structure:"] + tree


def plot_summary(density_path, png) -> str:
    """PNG of quality and time per timestep of a density file; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with DensityFile(density_path) as d:
        q, n_stored, T = d.quality(), len(d.stored), d.n_timesteps
    t = np.arange(T)
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for key, label in (("heldout_rel_rmse", "held-out relative RMSE"), ("density_nrmse", "3D density NRMSE")):
        if key in q and np.isfinite(q[key]).any():
            a.plot(t, q[key], "o-", label=label)
    a.set_ylabel("error")
    a.set_ylim(bottom=0)
    a.legend()
    a.set_title(f"{density_path}: {n_stored}/{T} timesteps")
    for key, label in (
        ("seconds", "reconstruction"),
        ("task_seconds", "whole task (read, solve, evaluate; a window's shared out)"),
    ):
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


def plot_slices(density_path, png, t: int = 0, take_path=None, channel: str | None = None) -> tuple[str, bool]:
    """PNG (path or binary file) of slices and maximum projections of timestep t of a density file, beside
    the simulator's truth when the take has it; returns (png, whether the truth is shown)."""
    from .pictures import save, slices_figure

    with DensityFile(density_path) as d:
        if t not in d.stored:
            raise InputError(f"{density_path}: timestep {t} is not stored ({len(d.stored)} of {d.n_timesteps} are)")
        c = d.channel_index(channel)
        prov, volume, time = d.provenance, d.volume, float(d.times[t])
        rho, velocity, channels = d.density(t, channel), d.velocity(t), d.channels
    truth = truth_of(prov, t, take_path)
    if rho.ndim == 4:  # colour, no channel named: the channels' sum
        rho, truth = rho.sum(axis=-1), None if truth is None else truth.sum(axis=-1)
        what = f"sum of channels {', '.join(channels)}"
    else:
        truth = truth[..., c] if truth is not None and truth.ndim == 4 and c is not None else truth
        what = f"channel {channel}" if channel else ""
    title = (
        f"{os.path.basename(density_path)}: timestep {t} (frameset {prov['timesteps'][0] + t}, t = {time:.3f} s)"
        + (f"; {what}" if what else "")
        + ("; truth from the simulated take" if truth is not None else "")
    )
    if velocity is not None:
        title += "; arrows: velocity in the slice's plane"
    save(slices_figure(rho, volume, truth, title, velocity), png)
    return str(png), truth is not None
