"""HyFluid's evaluation protocol on ScalarFlow through the command line a user runs (`firerig bench real
--protocol hyfluid`).

Per variant: `firerig import` of the five videos and info.json at --downscale (default 4: 270 x 480 inputs),
`firerig process` (pipeline.process.run, --workers) with the variant's preset and options, `firerig render
--camera train02 -o DIR/` (32-bit TIFFs) with train02's model imported at half resolution (540 x 960), then
per frame PSNR and skimage SSIM on rows 90:960, columns 45:540 of both images scaled to [0, 1] (HyFluid's
configs/scalarflowreal.txt and run_nerf_density.py), averaged over the frames. train02 is held out of every
fit: it is the take's held-out camera, which process never reads for reconstruction, pose refinement or gains.

Outputs in --out: hyfluid.csv (one row per variant and frame), hyfluid-summary.txt and hyfluid-psnr.png.
"""

from __future__ import annotations

import pathlib
import shutil
import time

import numpy as np

from recon.errors import OptionError

from . import harness

CROP = (slice(90, 960), slice(45, 540))  # HyFluid's crop of the 540 x 960 (W x H) test image
COLUMNS = ("label", "frame", "psnr", "ssim")
VARIANTS: tuple[tuple[str, str, dict], ...] = (
    ("default", "spacetime", {}),
    ("per-timestep", "spacetime", {"transport": 0.0}),
    ("no-pose-refinement", "spacetime", {"pose_rounds": 0}),
    ("no-gains", "spacetime", {"gains": False}),
    ("blobs-balanced", "balanced", {}),
)


def psnr_ssim(rendered: np.ndarray, recorded: np.ndarray) -> tuple[float, float]:
    """HyFluid's figures of one frame: PSNR (dB) and SSIM of the crop of two (960, 540) DN images / 255."""
    from skimage.metrics import structural_similarity

    a = np.clip(np.asarray(rendered, float) / 255.0, 0, 1)[CROP]
    b = np.clip(np.asarray(recorded, float) / 255.0, 0, 1)[CROP]
    mse = float(np.mean((a - b) ** 2))
    return -10.0 * np.log10(max(mse, 1e-12)), float(structural_similarity(a, b, data_range=1.0))


def parse_span(text: str | None, n: int) -> tuple[int, int]:
    """'A:B' -> (A, B) within 0..n; None -> (0, n)."""
    if not text:
        return 0, n
    try:
        a, b = (int(v) if v else d for v, d in zip(text.split(":"), (0, n)))
    except ValueError:
        raise OptionError(f"--span must be A:B (frames A..B-1), not {text!r}") from None
    if not 0 <= a < b <= n:
        raise OptionError(f"--span {text}: the videos hold frames 0..{n - 1}")
    return a, b


def variant_list(specs: list[str]) -> list[tuple[str, str, dict]]:
    """The default variants, or --variant LABEL:KEY=VALUE,... (bench.independent.parse_variant) over the
    spacetime preset ('preset' is not an option: name the preset with the variant's label 'preset-NAME')."""
    from .independent import parse_variant

    if not specs:
        return list(VARIANTS)
    out = []
    for spec in specs:
        label, opts = parse_variant(spec)
        preset = label.removeprefix("preset-") if label.startswith("preset-") else "spacetime"
        out.append((label, preset, opts))
    return out


def run_protocol(args, log) -> int:
    from capture.recording import Take
    from pipeline.importing import import_take
    from pipeline.process import run as process
    from pipeline.rendering import render

    data, out = pathlib.Path(args.data), pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with Take(_imported(data, out, 2, import_take, log)[0]) as truth_take:
        n = truth_take.n_framesets
        first, stop = parse_span(args.span, n)
        truth = {t: truth_take.images(t, ["train02"])["train02"] for t in range(first, stop)}
    take, cams = _imported(data, out, args.downscale, import_take, log)
    model = _imported(data, out, 2, import_take, log)[1] / "train02.cameramodel"
    rows: list[dict] = []
    summary = []
    import tifffile

    for label, preset, opts in variant_list(args.variant):
        density = out / f"hyfluid-{label}.h5"
        t0 = time.perf_counter()
        stats = process(
            take, cams, density, slice(first, stop), preset, dict(opts), args.workers, None, True, progress=False
        )
        wall = time.perf_counter() - t0
        frames_dir = out / f"hyfluid-{label}-renders"
        shutil.rmtree(frames_dir, ignore_errors=True)
        t1 = time.perf_counter()
        render(density, frames_dir, str(model), raw=True)
        render_s = time.perf_counter() - t1
        scores = []
        for k, t in enumerate(range(first, stop)):
            p, s = psnr_ssim(tifffile.imread(frames_dir / f"timestep_{k:05d}.tif"), truth[t])
            rows.append({"label": label, "frame": t, "psnr": p, "ssim": s})
            scores.append((p, s))
        sc = np.array(scores)
        per_t = wall / (stop - first)
        summary.append((label, sc[:, 0].mean(), sc[:, 1].mean(), per_t, stats["startup_s"], render_s))
        log(
            f"  {label:20s} PSNR {sc[:, 0].mean():6.3f} dB  SSIM {sc[:, 1].mean():.4f}  {per_t:5.2f} s/timestep "
            f"(process {wall:.0f} s incl. start-up {stats['startup_s']:.1f} s, {args.workers} workers; "
            f"render {render_s:.0f} s)  [{preset} {opts}]"
        )
    harness.write_csv(out / "hyfluid.csv", rows, COLUMNS)
    log(f"\nHyFluid protocol, ScalarFlow frames {first}..{stop - 1}, train02 held out, inputs 1/{args.downscale}:")
    for label, p, s, per_t, _, _ in summary:
        mark = "met" if p >= 32.5 and s >= 0.95 and per_t <= 10 else "NOT met"
        log(f"  {label:20s} {p:6.3f} dB  SSIM {s:.4f}  {per_t:5.2f} s/timestep  target 32.5 / 0.95 / 10 s: {mark}")
    _plot(rows, out / "hyfluid-psnr.png")
    return 0


def _imported(data: pathlib.Path, out: pathlib.Path, downscale: int, import_take, log):
    """(take, cameras folder) of every frame of `data` at `downscale`, imported once."""
    take, cams = out / f"scalarflow-all-d{downscale}.h5", out / f"cameras-all-d{downscale}"
    if not take.exists() or not cams.is_dir():
        t = time.perf_counter()
        import_take(data, data / "info.json", take, cams, downscale=downscale, log=log)
        log(f"imported {data} at 1/{downscale} in {time.perf_counter() - t:.1f} s")
    return take, cams


def _plot(rows: list[dict], path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for label in dict.fromkeys(r["label"] for r in rows):
        sel = [r for r in rows if r["label"] == label]
        ax.plot([r["frame"] for r in sel], [r["psnr"] for r in sel], label=label, lw=1.2)
    ax.axhline(32.5, color="k", ls="--", lw=0.8, label="target 32.5 dB")
    ax.axhline(31.63, color="grey", ls=":", lw=0.8, label="HyFluid density stage 31.6 dB")
    ax.set_xlabel("ScalarFlow frame")
    ax.set_ylabel("held-out train02 PSNR (dB)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
