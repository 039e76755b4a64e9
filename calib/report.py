"""Quality report of a calibration directory: residuals, board coverage and projection uncertainty over the
reconstruction volume, per camera. Text summary + one PNG per camera (report_<camera>.png).

Coverage: the volume box is sampled on a grid and projected; the fraction of those image cells (16 px)
that hold at least one observed board corner. Uncertainty: mrcal.projection_uncertainty (default method,
'worstdirection-stdev', pixel noise inferred from the residuals) at the volume's grid points.
"""

from __future__ import annotations

import dataclasses
import pathlib

import mrcal
import numpy as np
from matplotlib.figure import Figure

from .solve import load_manifest, load_models

CELL_PX = 16
WARN_COVERAGE, WARN_VIEWS, WARN_UNCERTAINTY_PX = 0.6, 10, 0.5


@dataclasses.dataclass
class CameraQuality:
    name: str
    rms_px: float
    worst_px: float
    views_used: int
    views_not_found: list[int]
    outliers: int
    coverage: float  # fraction of the volume's image cells with board corners
    uncertainty_px: np.ndarray  # (Npoints,) worst-direction 1-sigma at the volume grid points
    warnings: list[str]


def volume_grid(vmin, vmax, n=(6, 6, 8)) -> np.ndarray:
    """(nx*ny*nz, 3) points filling the box, m."""
    axes = [np.linspace(a, b, k) for a, b, k in zip(vmin, vmax, n)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _observed(model: mrcal.cameramodel) -> tuple[np.ndarray, np.ndarray]:
    """Inlier board corners (N, 2) px of this camera and their residuals (N, 2) px."""
    oi = model.optimization_inputs()
    x, obs = mrcal.measurements_board(oi, icam_intrinsics=model.icam_intrinsics(), return_observations=True)
    return obs, x


def camera_quality(name: str, model: mrcal.cameramodel, stats: dict, volume) -> tuple[CameraQuality, dict]:
    """Quality figures of one camera; also the arrays its plot needs."""
    obs, res = _observed(model)
    P = volume_grid(*volume)
    p_cam = mrcal.transform_point_Rt(model.Rt_cam_ref(), P)
    q_vol = mrcal.project(p_cam, *model.intrinsics())
    W, H = model.imagersize()

    def inside(q):
        return (q[:, 0] >= 0) & (q[:, 1] >= 0) & (q[:, 0] < W) & (q[:, 1] < H)

    def cells(q):
        return set(map(tuple, np.floor(q[inside(q)] / CELL_PX).astype(int)))

    dense = mrcal.project(
        mrcal.transform_point_Rt(model.Rt_cam_ref(), volume_grid(volume[0], volume[1], n=(16, 16, 24))),
        *model.intrinsics(),
    )
    vol_cells = cells(dense)
    coverage = len(vol_cells & cells(obs)) / max(len(vol_cells), 1)
    in_view = inside(dense).mean()
    unc = mrcal.projection_uncertainty(p_cam, model, what="worstdirection-stdev")
    warn = []
    if coverage < WARN_COVERAGE:
        warn.append(f"board corners cover only {coverage:.0%} of the volume's image region")
    if stats["views_used"] < WARN_VIEWS:
        warn.append(f"only {stats['views_used']} board views")
    if unc.max() > WARN_UNCERTAINTY_PX:
        warn.append(f"projection uncertainty reaches {unc.max():.2f} px in the volume")
    if in_view < 0.99:
        warn.append(f"{1 - in_view:.0%} of the volume projects outside the image")
    q = CameraQuality(
        name,
        stats["rms_px"],
        stats["worst_px"],
        stats["views_used"],
        stats["views_not_found"],
        stats["outliers"],
        coverage,
        unc,
        warn,
    )
    return q, dict(obs=obs, res=res, q_vol=q_vol, size=(W, H))


def plot_camera(q: CameraQuality, d: dict, path: pathlib.Path) -> None:
    """report_<camera>.png: residual vectors, residual histogram, uncertainty over the volume."""
    fig = Figure(figsize=(15, 4.2), layout="constrained")
    a, b, c = fig.subplots(1, 3)
    W, H = d["size"]
    mag = np.linalg.norm(d["res"], axis=-1)
    scale = 0.1 * W / max(np.percentile(mag, 99), 1e-9)
    a.quiver(
        d["obs"][:, 0],
        d["obs"][:, 1],
        d["res"][:, 0] * scale,
        -d["res"][:, 1] * scale,
        mag,
        angles="xy",
        scale_units="xy",
        scale=1,
        width=0.002,
        cmap="viridis",
    )
    a.set(xlim=(0, W), ylim=(H, 0), aspect="equal", title=f"{q.name}: residuals x{scale:.0f}, RMS {q.rms_px:.3f} px")
    b.hist(mag, bins=50)
    b.set(xlabel="residual, px", ylabel="corners", title=f"worst {q.worst_px:.3f} px, {q.outliers} outliers")
    s = c.scatter(d["q_vol"][:, 0], d["q_vol"][:, 1], c=q.uncertainty_px, s=12, cmap="magma")
    c.plot(d["obs"][:, 0], d["obs"][:, 1], ",", color="0.7")
    fig.colorbar(s, ax=c, label="projection uncertainty, px (1 sigma, worst direction)")
    c.set(
        xlim=(0, W),
        ylim=(H, 0),
        aspect="equal",
        title=f"uncertainty over the volume: median {np.median(q.uncertainty_px):.3f}, "
        f"max {q.uncertainty_px.max():.3f} px\nboard coverage {q.coverage:.0%}",
    )
    fig.savefig(path, dpi=90)


def _source(man: dict) -> str:
    """The manifest's input: a take's path, or the image folders/videos per camera."""
    if "source_take" in man:
        return str(man["source_take"]["path"])
    return ", ".join(f"{n}={p}" for n, p in man.get("source_images", {}).items()) or "(unknown)"


def quality_report(directory, png: bool = True) -> tuple[str, list[CameraQuality]]:
    """Text summary of a calibration directory (also written to report.txt) and report_<camera>.png files."""
    d = pathlib.Path(directory)
    man, models = load_manifest(d), load_models(d)
    volume = (man["volume"]["min"], man["volume"]["max"])
    lines = [
        f"calibration of rig {man['rig']} ({man['lensmodel']}) from {_source(man)}",
        f"world frame: {man['world_frame']['description']}; reference seen by "
        f"{', '.join(man['world_frame']['reference_seen_by'])}",
        f"volume: min {volume[0].tolist()} max {volume[1].tolist()} m; overall RMS {man['rms_px']:.3f} px",
        f"{'camera':8} {'views':>5} {'missed':>6} {'RMS px':>7} {'worst':>6} {'outl':>4} {'cover':>5} "
        f"{'unc med':>7} {'unc max':>7}",
    ]
    quality, warnings = [], []
    for name, m in models.items():
        q, data = camera_quality(name, m, man["cameras"][name], volume)
        quality.append(q)
        lines.append(
            f"{name:8} {q.views_used:5d} {len(q.views_not_found):6d} {q.rms_px:7.3f} {q.worst_px:6.3f} "
            f"{q.outliers:4d} {q.coverage:5.0%} {np.median(q.uncertainty_px):7.3f} "
            f"{q.uncertainty_px.max():7.3f}"
        )
        warnings += [f"warning: {name}: {w}" for w in q.warnings]
        if q.views_not_found:
            nf = man["cameras"][name].get("images_not_found") or q.views_not_found  # file names when from images
            nf = nf if len(nf) <= 12 else nf[:12] + ["..."]
            warnings.append(f"note: {name}: board not found in views {', '.join(map(str, nf))}")
        if png:
            plot_camera(q, data, d / f"report_{name}.png")
    if len(man["world_frame"]["reference_seen_by"]) < 2:
        warnings.append("warning: the reference board (world frame) was seen by one camera only")
    text = "\n".join(lines + warnings) + "\n"
    (d / "report.txt").write_text(text)
    return text, quality
