"""`firerig report take.h5 [density.h5] -o report.html`: one self-contained HTML page about a take.

The page holds, with every image inlined (base64 PNG/GIF, no outside reference): the rig and its cameras
(positions and view directions over the box, from the camera models), frames, drops and timing offsets
per camera, the calibration report's figures (where the camera folder has them), and with a density file
the held-out comparison, slices and projections beside the truth, a turntable, the quality per timestep and
the provenance.
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
import pathlib
import tempfile

import numpy as np

from calib.formats import load_camera_models
from capture.recording import Take
from capture.safeio import check_output, write_text
from recon.errors import InputError

from .density import DensityFile, check_identity
from .progress import progress

STYLE = """body{font-family:sans-serif;max-width:1100px;margin:1em auto;color:#222}
h1{font-size:1.4em}h2{font-size:1.15em;border-bottom:1px solid #ccc;margin-top:1.6em}
table{border-collapse:collapse;font-size:.9em}td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}
th{background:#f0f0f0}td:first-child{text-align:left}img{max-width:100%;display:block;margin:.5em 0}
pre{background:#f6f6f6;padding:.6em;overflow-x:auto;font-size:.85em}.note{color:#666;font-size:.9em}"""


def _img(data: bytes, mime: str, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:{mime};base64,{base64.b64encode(data).decode()}">'


def _png(fig) -> bytes:
    from .pictures import png_bytes

    return png_bytes(fig)


def _table(header: list[str], rows: list[list]) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _models(take: Take, cameras_dir) -> tuple[dict, str]:
    """Camera models to draw the rig with, and where they came from."""
    if cameras_dir and pathlib.Path(cameras_dir).is_dir():
        return load_camera_models(cameras_dir), f"models in {cameras_dir}"
    models = take.truth_models()
    if models:
        return models, "the simulator's true models stored in the take"
    return {}, "no camera models (pass --cameras)"


def rig_figure(take: Take, models: dict):
    """Top view (x-y) and side view (x-z) of the box and each camera's centre and optical axis."""
    import mrcal

    from .pictures import _plt

    plt = _plt()
    lo, hi = np.asarray(take.rig.volume_min, float), np.asarray(take.rig.volume_max, float)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4), layout="constrained")
    for ax, (i, j), name in zip(axes, ((0, 1), (0, 2)), ("top view", "side view")):
        ax.add_patch(
            plt.Rectangle(
                (lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], fill=False, color="tab:red", label="reconstruction box"
            )
        )
        for n, m in models.items():
            pose = mrcal.invert_rt(m.rt_cam_ref())
            c = pose[3:]
            axis = mrcal.rotate_point_r(pose[:3], np.array([0.0, 0.0, 1.0]))
            colour = "tab:green" if take.rig.camera(n).role == "holdout" else "tab:blue"
            ax.plot(c[i], c[j], "o", color=colour)
            ax.annotate(
                "",
                xy=(c[i] + 0.25 * axis[i], c[j] + 0.25 * axis[j]),
                xytext=(c[i], c[j]),
                arrowprops={"arrowstyle": "->", "color": colour},
            )
            ax.text(c[i], c[j], f" {n}", fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("xyz"[i] + " (m)")
        ax.set_ylabel("xyz"[j] + " (m)")
        ax.set_title(f"{take.rig.name}: {name} (blue input, green held out)", fontsize=9)
        ax.autoscale_view()
    return fig


def camera_rows(take: Take) -> list[list]:
    """Per camera: role, size, frames, framesets missing it (drops), flagged frames, frame-id gaps, and the
    offset of its timestamps from the frameset's (median and max |offset|, ms, on the take's clock)."""
    rows = []
    key = "host_timestamp_ns" if take.clock == "host" else "timestamp_ns"
    for c, n in enumerate(take.names):
        frames = take.frames(n)
        idx = take.index[:, c]
        ok = idx >= 0
        status, fid, stamps = take.column(n, "status"), take.column(n, "frame_id"), take.column(n, key)
        gaps = int(np.sum((np.diff(fid) % 65536) > 1)) if len(fid) > 1 else 0
        if len(stamps) and ok.any():
            off = np.abs(stamps[idx[ok]] - take.frameset_ts[ok]) / 1e6
            skew = f"{np.median(off):.3f} / {off.max():.3f}"
        else:
            skew = "n/a"
        rows.append(
            [
                n,
                take.role(n),
                f"{frames.shape[2]}x{frames.shape[1]} {frames.dtype}",
                frames.shape[0],
                int((~ok).sum()),
                int((status != 0).sum()),
                gaps,
                skew,
                "yes" if take.background(n) is not None else "no",
            ]
        )
    return rows


def take_estimate_lines(density_path) -> list[str]:
    """inspect's gains / poses / model / velocity lines of a density file (empty for the blob method)."""
    from .inspection import calibration_lines

    with DensityFile(density_path) as d:
        return calibration_lines(d)


def build_report(
    take_path, density_path=None, cameras_dir=None, turntable_frames: int = 12, force: bool = False
) -> str:
    """The HTML page (text). A density file must have been made from this take (and cameras_dir's models,
    when given): pipeline.density.check_identity; force: a warning instead."""
    if density_path is not None:
        with DensityFile(density_path) as d:
            check_identity(d, take_path, cameras_dir, force)
            cameras_dir = cameras_dir or d.provenance.get("cameras_dir")
    title = f"firerig take report: {pathlib.Path(take_path).name}"
    parts = [lambda: _take_section(take_path, cameras_dir, title), lambda: _calibration_section(cameras_dir)]
    if density_path is not None:
        parts.append(lambda: _density_section(density_path, take_path, cameras_dir, turntable_frames, force))
    with progress(desc="report", unit="section", total=len(parts)) as bar:
        sections = []
        for part in parts:
            sections.append(part())
            bar.update()
    return (
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{STYLE}</style></head><body>{''.join(sections)}</body></html>\n"
    )


CAMERA_COLUMNS = [
    "camera",
    "role",
    "image",
    "frames",
    "framesets missing it (drops)",
    "flagged frames",
    "frame-id gaps",
    "|time offset| median / max (ms)",
    "background",
]


def _take_section(take_path, cameras_dir, title: str) -> str:
    """The take's summary, the rig drawing and the per-camera table."""
    from .inspection import take_lines

    with Take(take_path) as take:
        models, source = _models(take, cameras_dir)
        out = [f"<h1>{html.escape(title)}</h1><pre>{html.escape(chr(10).join(take_lines(take_path)))}</pre>"]
        out.append(f"<h2>Rig and cameras</h2><p class='note'>Drawn from {html.escape(source)}.</p>")
        if models:
            out.append(_img(_png(rig_figure(take, models)), "image/png", "rig"))
        out.append(_table(CAMERA_COLUMNS, camera_rows(take)))
        skew = take.frameset_skew_ns()
        skew = skew[skew >= 0]
        if len(skew):
            out.append(
                f"<p>Frameset skew (spread of a frameset's timestamps): median {np.median(skew) / 1e6:.3f} ms, "
                f"max {skew.max() / 1e6:.3f} ms over {len(skew)} framesets.</p>"
            )
    return "".join(out)


def _calibration_section(cameras_dir) -> str:
    """The calibration report of the camera-model folder (report.txt, report_*.png), when there is one."""
    if not cameras_dir or not pathlib.Path(cameras_dir).is_dir():
        return ""
    calib = ["<h2>Calibration</h2>"]
    d = pathlib.Path(cameras_dir)
    if (d / "report.txt").exists():
        calib.append(f"<pre>{html.escape((d / 'report.txt').read_text())}</pre>")
    for p in sorted(d.glob("report_*.png")):
        calib.append(f"<p>{html.escape(p.name)}</p>" + _img(p.read_bytes(), "image/png", p.stem))
    if len(calib) == 1:
        calib.append(
            f"<p class='note'>{html.escape(str(d))} holds no calibration report "
            "(firerig calibrate --report DIR writes one).</p>"
        )
    return "".join(calib)


def _density_section(density_path, take_path, cameras_dir, turntable_frames: int, force: bool) -> str:
    """Figures, estimates, held-out comparison, slices, turntable, quality plot and provenance."""
    from .inspection import plot_slices, plot_summary
    from .rendering import render
    from .report import compare_heldout, summary_lines

    with DensityFile(density_path) as d:
        prov, figures, stored, channels = d.provenance, d.figures(), d.stored, d.channels
        units = d.density_attrs().get("units", "")
    dens = [
        f"<h2>Reconstruction: {html.escape(str(density_path))}</h2>",
        (
            f"<p>{len(stored)} timesteps stored; channels {html.escape(', '.join(channels))}; density units: "
            f"{html.escape(str(units))} (rho, dimensionless; sigma_t * rho is the extinction coefficient in 1/m).</p>"
        ),
        f"<pre>{html.escape(chr(10).join(summary_lines(figures)))}</pre>",
    ]
    estimated = take_estimate_lines(density_path)
    if estimated:
        dens.append(
            "<h3>Estimated from the take (input cameras only)</h3><p class='note'>Per-view photometric gains, "
            "the refined camera poses and the chosen model of the space-time reconstruction.</p>"
            f"<pre>{html.escape(chr(10).join(estimated))}</pre>"
        )
    t0 = int(stored[0]) if len(stored) else 0
    buf = io.BytesIO()
    if cameras_dir and pathlib.Path(cameras_dir).is_dir():
        try:
            lines = compare_heldout(density_path, take_path, cameras_dir, buf, t0, force=force)
            dens += [
                "<h2>Held-out comparison</h2>",
                f"<pre>{html.escape(chr(10).join(lines))}</pre>",
                _img(buf.getvalue(), "image/png", "held-out comparison"),
            ]
        except InputError as e:
            dens.append(f"<p class='note'>No held-out comparison: {html.escape(str(e))}</p>")
    buf = io.BytesIO()
    _, truth = plot_slices(density_path, buf, t0, take_path)
    dens += [
        f"<h2>Slices and maximum projections{' beside the truth' if truth else ''}</h2>",
        _img(buf.getvalue(), "image/png", "slices"),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        gif = os.path.join(tmp, "turntable.gif")
        render(density_path, gif, turntable_frames=turntable_frames, size=(240, 180), fps=6)
        dens += [
            "<h2>Turntable</h2><p class='note'>The stored timesteps play once while it turns.</p>",
            _img(pathlib.Path(gif).read_bytes(), "image/gif", "turntable"),
        ]
    buf = io.BytesIO()
    plot_summary(density_path, buf)
    dens += [
        "<h2>Quality per timestep</h2>",
        _img(buf.getvalue(), "image/png", "quality per timestep"),
        "<h2>Provenance</h2>",
        f"<pre>{html.escape(json.dumps(prov, indent=2, sort_keys=True))}</pre>",
    ]
    return "".join(dens)


def write_report(
    take_path, out, density_path=None, cameras_dir=None, turntable_frames: int = 12, force: bool = False
) -> int:
    """Build the page and write it to `out` (via a temporary file, renamed at the end); returns its size."""
    out = check_output(out, [take_path, density_path, cameras_dir])  # capture.safeio: device and inode
    text = build_report(take_path, density_path, cameras_dir, turntable_frames, force)
    write_text(out, text)
    return len(text)
