"""Reconstruction on real smoke: ScalarFlow's captures, four views in, train02 held out.

`firerig bench real [--data DIR] [--frames 20,35,50] [--downscale 4] [--variant NAME:K=V,...] [--quick] [--out DIR]`

The captures (ScalarFlow, Eckert et al. 2019; default ../shared/data/scalarflow beside the repository, see
its README) are imported by `firerig import` (pipeline.importing: NeRF y-up world -> z up, the
voxel_matrix box, a 96 x 64 x 64 grid) at 1080 x 1920 / downscale (default 4: 270 x 480). Per frame and
method: held-out relative RMSE of the reconstruction's render (recon.render) in train02 against its
recorded image, MSE (input) over the four input views, seconds, and two banding figures:

  banding_image  over the held-out view's smoke pixels, RMS of vertical neighbour differences / RMS of
                 horizontal ones in the render, divided by the same ratio in the recorded image (1: the
                 render is no more striped across rows than the smoke; > 1: horizontal banding)
  banding_3d     RMS of the density's differences between adjacent z slices / RMS of its differences
                 between adjacent y and x voxels (the grid is cubic; slice-to-slice steps raise it)

`--protocol hyfluid` instead runs HyFluid's published protocol (PSNR and SSIM of train02 at 540 x 960)
through `firerig import`, `process` and `render --camera -o DIR/`, one row per variant (bench.hyfluid).

Methods: the default options, the fast and accurate presets, ASTRA non-negative SART and sirt3d
(bench.peers), and any --variant; ratios default/SART and default/sirt3d from the same run, and the issue-10
target (held-out <= 0.75 x sirt3d). A picture: held-out image | default's render | sirt3d's render.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time
import warnings
from collections.abc import Callable

import numpy as np

from recon.errors import OptionError
from recon.geometry import Volume

from . import harness
from .independent import parse_variant

DATA = harness.SCALARFLOW_DATA
PEERS = ("astra_sart", "sirt3d")
COLUMNS = (
    "frame",
    "label",
    "method",
    "options",
    "seconds",
    "heldout_rel_rmse",
    "mse_input",
    "banding_image",
    "banding_3d",
    "n_blobs",
)


def banding_image(render, recorded, threshold: float = 4.0) -> float:
    """Vertical over horizontal neighbour-difference RMS of `render`, relative to `recorded`'s, over the
    recorded smoke (pixels above `threshold` DN, dilated by 3 px)."""
    from scipy import ndimage

    smoke = ndimage.binary_dilation(np.asarray(recorded, float) > threshold, iterations=3)

    def ratio(img):
        a = np.asarray(img, float)
        dv = (a[1:, :] - a[:-1, :])[smoke[1:, :] & smoke[:-1, :]]
        dh = (a[:, 1:] - a[:, :-1])[smoke[:, 1:] & smoke[:, :-1]]
        return np.sqrt(np.mean(dv**2)) / max(np.sqrt(np.mean(dh**2)), 1e-12)

    return float(ratio(render) / max(ratio(recorded), 1e-12))


def banding_3d(rho) -> float:
    """RMS of z-neighbour differences over RMS of y- and x-neighbour differences of rho (Z, Y, X)."""
    r = np.asarray(rho, float)
    dz = np.diff(r, axis=0)
    dxy = np.concatenate([np.diff(r, axis=1).ravel(), np.diff(r, axis=2).ravel()])
    return float(np.sqrt(np.mean(dz**2)) / max(np.sqrt(np.mean(dxy**2)), 1e-12))


def import_capture(data: pathlib.Path, out: pathlib.Path, frames, downscale: int, log=print):
    """The take and models of frames min..max of `data` at `downscale` (reused when already imported)."""
    from pipeline.importing import import_take

    first, stop = min(frames), max(frames) + 1
    tag = f"f{first}-{stop}-d{downscale}"
    take, cams = out / f"scalarflow-{tag}.h5", out / f"cameras-{tag}"
    if not take.exists() or not cams.is_dir():
        t = time.perf_counter()
        import_take(data, data / "info.json", take, cams, downscale=downscale, first=first, stop=stop, log=log)
        log(f"imported {data} frames {first}..{stop - 1} at 1/{downscale} in {time.perf_counter() - t:.1f} s")
    return take, cams, first


def add_arguments(p) -> None:
    p.add_argument("--data", default=str(DATA), help="ScalarFlow folder (info.json, train0N.mp4)")
    p.add_argument("--out", default="out/bench-real", help="folder for results.csv, summary.txt, heldout.png")
    p.add_argument("--frames", default="20,35,50", help="source frames to reconstruct (default 20,35,50)")
    p.add_argument("--downscale", type=int, default=4, help="image binning (default 4: 270 x 480)")
    p.add_argument("--grid", default=None, help="reconstruction grid Z,Y,X (default: the import's 96,64,64)")
    p.add_argument("--presets", default="default,fast,accurate", help="preset rows")
    p.add_argument("--peers", default=",".join(PEERS), help="peer rows (bench.peers methods)")
    p.add_argument("--variant", action="append", default=[], metavar="LABEL:K=V,...")
    p.add_argument(
        "--quick", action="store_true", help="one frame, downscale 8, a 48 x 32 x 32 grid, default and peers"
    )
    p.add_argument("--blas-threads", type=int, default=1)
    p.add_argument(
        "--protocol",
        choices=("frames", "hyfluid"),
        default="frames",
        help="frames: the table below per --frames; hyfluid: HyFluid's PSNR/SSIM through import, process and "
        "render (bench.hyfluid; --variant LABEL:PRESET[:K=V,...], --span, --workers)",
    )
    p.add_argument("--span", default=None, help="hyfluid: frames A:B (default every frame of the videos)")
    p.add_argument("--workers", type=int, default=2, help="hyfluid: process workers (default 2)")


@dataclasses.dataclass
class Scorer:
    """Scores one reconstruction of `frame` (held-out relative RMSE, input MSE, banding), appending a row to
    `rows`, its held-out render to `pictures` and a line to `log`."""

    volume: Volume
    models: dict
    held: str
    inputs: list
    rows: list
    pictures: dict
    log: Callable[[str], None]
    frame: int
    imgs: dict
    I_inf: float

    def __call__(self, label, method, rho, seconds, opts=None, n_blobs=None) -> None:
        from recon.metrics import mse, relative_rmse
        from recon.render import render_image

        v, m, held, imgs = self.volume, self.models, self.held, self.imgs
        ren = render_image(rho, v, m[held], 1.0, self.I_inf, 0.0)
        row = {
            "frame": self.frame,
            "label": label,
            "method": method,
            "options": json.dumps(opts or {}),
            "seconds": seconds,
            "heldout_rel_rmse": relative_rmse(ren, imgs[held]),
            "mse_input": float(
                np.mean([mse(render_image(rho, v, m[n], 1.0, self.I_inf, 0.0), imgs[n]) for n in self.inputs])
            ),
            "banding_image": banding_image(ren, imgs[held]),
            "banding_3d": banding_3d(rho),
            "n_blobs": n_blobs,
        }
        self.rows.append(row)
        self.pictures.setdefault(self.frame, {})[label] = ren
        self.log(
            f"  frame {self.frame:3d} {label:20s} {seconds:7.1f} s  held-out {row['heldout_rel_rmse']:.4f}  "
            f"MSE in {row['mse_input']:7.2f}  "
            f"banding image {row['banding_image']:.2f} 3D {row['banding_3d']:.2f}"
        )


def run(args) -> int:
    import recon
    from calib.formats import load_camera_models
    from capture.recording import Take
    from recon.presets import options as preset_options

    from . import peers as recon_peers

    data = pathlib.Path(args.data)
    if not (data / "info.json").is_file():
        raise OptionError(f"{data}: no ScalarFlow captures (info.json) here; give --data")
    try:
        frames = [int(f) for f in args.frames.split(",")]
    except ValueError:
        raise OptionError(f"--frames must be comma-separated frame numbers, not {args.frames!r}") from None
    if args.protocol == "hyfluid":
        from .hyfluid import run_protocol

        return run_protocol(args, print)
    presets = [p for p in args.presets.split(",") if p]
    peer_names = [p for p in args.peers.split(",") if p]
    downscale, grid = args.downscale, args.grid
    if args.quick:
        frames, downscale, presets, grid = frames[:1], 8, ["default"], grid or "48,32,32"
    variants = [parse_variant(v) for v in args.variant]
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines: list[str] = []

    def log(msg=""):
        print(msg, flush=True)
        lines.append(msg)

    t0 = time.perf_counter()
    harness.limit_blas_threads(args.blas_threads)
    take_path, cams_dir, first = import_capture(data, out, frames, downscale, log)
    models = load_camera_models(cams_dir)
    rows: list[dict] = []
    pictures: dict[int, dict[str, np.ndarray]] = {}
    with Take(take_path) as take, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        volume = take.volume()
        if grid:
            volume = volume.with_shape(tuple(int(v) for v in grid.split(",")))
        inputs, held = take.input_cameras(), take.holdout_cameras()[0]
        W, H = (int(v) for v in models[held].imagersize())
        log(
            f"bench real: ScalarFlow frames {frames}, {W}x{H} images, inputs {', '.join(inputs)}, held out {held}, "
            f"grid {volume.shape}"
        )
        for frame in frames:
            imgs = take.images(frame - first)
            I_inf = recon.api.default_I_inf(imgs[held])

            score = Scorer(volume, models, held, inputs, rows, pictures, log, frame, imgs, I_inf)
            for label, opts in [(p, {} if p == "default" else preset_options(p)) for p in presets] + variants:
                res = recon.reconstruct({n: imgs[n] for n in inputs}, {n: models[n] for n in inputs}, volume, **opts)
                # a blob reconstruction: two-view ones (explicit or 'auto') need exactly two inputs, the take has four
                assert isinstance(res, recon.Reconstruction)
                score(label, "blobs", res.density(), res.seconds, opts, res.n_blobs)
            for m in peer_names:
                if m == "astra_sart" and not recon_peers.astra_available():
                    log("  astra_sart: ASTRA not importable, skipped")
                    continue
                t = time.perf_counter()
                rho = recon_peers.peer_reconstruct(
                    {n: imgs[n] for n in inputs}, {n: models[n] for n in inputs}, volume, method=m
                )
                score(m, m, rho, time.perf_counter() - t)
            pictures[frame]["recorded"] = imgs[held]
    harness.write_csv(out / "results.csv", rows, COLUMNS)
    log()
    summarize(rows, log)
    png = picture(pictures[frames[0]], frames[0], held, out / "heldout.png")
    log(f"wrote {out / 'results.csv'}, {png.name} and summary.txt in {time.perf_counter() - t0:.0f} s")
    (out / "summary.txt").write_text("\n".join(lines) + "\n")
    return 0


def summarize(rows, log=print) -> dict:
    labels = list(dict.fromkeys(r["label"] for r in rows))
    means = {
        lab: {
            k: float(np.mean([r[k] for r in rows if r["label"] == lab]))
            for k in ("heldout_rel_rmse", "mse_input", "banding_image", "banding_3d", "seconds")
        }
        for lab in labels
    }
    log(f"mean over {len({r['frame'] for r in rows})} frames: {'method':18s} held-out  MSE in  banding img/3D  s")
    for lab, m in means.items():
        log(
            f"  {lab:20s} {m['heldout_rel_rmse']:.4f}  {m['mse_input']:7.2f}  {m['banding_image']:.2f} / "
            f"{m['banding_3d']:.2f}  {m['seconds']:7.1f}"
        )
    for lab in labels:
        for peer in PEERS:
            if lab in PEERS or peer not in means:
                continue
            ratios = [
                a["heldout_rel_rmse"] / b["heldout_rel_rmse"]
                for a in rows
                if a["label"] == lab
                for b in rows
                if b["label"] == peer and b["frame"] == a["frame"]
            ]
            log(
                f"  {lab}/{peer}: held-out ratio mean {np.mean(ratios):.3f} (range {min(ratios):.3f}-{max(ratios):.3f})"
            )
    if "default" in means and "sirt3d" in means:
        r = means["default"]["heldout_rel_rmse"] / means["sirt3d"]["heldout_rel_rmse"]
        log(f"  target held-out <= 0.75 x sirt3d: {r:.3f} (ratio of the means) -> {'met' if r <= 0.75 else 'NOT met'}")
    return means


def picture(renders: dict, frame: int, held: str, path: pathlib.Path) -> pathlib.Path:
    """held-out image | default's render | sirt3d's render (same grey scale) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("recorded", f"{held} (held out), frame {frame}"), ("default", "default"), ("sirt3d", "sirt3d")]
    panels = [(k, t) for k, t in panels if k in renders]
    vmax = float(np.percentile(renders["recorded"], 99.9)) or 1.0
    fig, axes = plt.subplots(1, len(panels), figsize=(3 * len(panels), 5))
    for ax, (k, title) in zip(np.atleast_1d(axes), panels):
        ax.imshow(renders[k], cmap="gray", vmin=0, vmax=vmax)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
