"""`firerig render DENSITY`: images, videos or raw TIFFs of a density sequence (pipeline.rendering)."""

from __future__ import annotations

import os
import pathlib
import shutil

from capture.safeio import check_output, check_replaced, replacing
from pipeline.pictures import check_cmap
from pipeline.rendering import FORMATS, Look, render
from pipeline.timesteps import parse_timesteps as _timesteps
from recon.errors import OptionError

from . import add_force


def _render_raw(args) -> int:
    """render --camera MODEL -o DIR/: 32-bit float TIFFs, written into DIR.partial and renamed when complete."""
    out = args.output.rstrip(os.sep) or os.sep
    if os.path.exists(out) and os.listdir(out) and not args.force:
        raise OptionError(f"{out}: the folder is not empty; rerun with --force to replace it")
    check_replaced(out, [args.density, args.camera, args.take, args.cameras])  # capture.safeio
    tmp = out + ".partial"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        n = render(
            args.density,
            tmp,
            args.camera,
            None,
            args.timesteps,
            method=args.method,
            layers=args.layers,
            take=args.take,
            cameras=args.cameras,
            raw=True,
            channel=args.channel,
            force=args.force,
        )
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if os.path.exists(out):
        shutil.rmtree(out)
    os.replace(tmp, out)
    print(f"render: wrote {n} 32-bit TIFF{'s' * (n > 1)} (DN) to {out}/")
    return 0


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise OptionError(f"--size must be WxH, not {text!r}") from None
    if not (1 <= w <= 8192 and 1 <= h <= 8192):
        raise OptionError(f"--size {text}: width and height must be 1..8192")
    return w, h


def look_of(args) -> Look:
    return Look(
        cmap=check_cmap(args.cmap), grey=args.grey, annotate=not args.plain, box=not args.no_box, vmax=args.vmax
    )


def run(args) -> int:
    if not 0 < args.fps <= 1000:
        raise OptionError(f"--fps must be in (0, 1000], got {args.fps}")
    if args.output.endswith(os.sep) or os.path.isdir(args.output):
        return _render_raw(args)
    kind = {".png": "PNG image", ".gif": "GIF image", ".mp4": "MP4 video"}.get(pathlib.Path(args.output).suffix.lower())
    check_output(args.output, [args.density, args.camera, args.take], kind, args.force)  # capture.safeio: inputs first
    if kind is None:
        raise OptionError(f"{args.output}: the output must end in {', '.join(FORMATS)}")
    with replacing(args.output) as tmp:
        n = render(
            args.density,
            tmp,
            args.camera,
            args.frames if args.turntable else None,
            args.timesteps,
            _size(args.size),
            args.fps,
            look=look_of(args),
            elevation_deg=args.elevation,
            zoom=args.zoom,
            method=args.method,
            layers=args.layers,
            take=args.take,
            cameras=args.cameras,
            channel=args.channel,
            force=args.force,
        )
    print(f"render: wrote {n} frame{'s' * (n > 1)} to {args.output}")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "render", help="render a density sequence into an image or a video (ray tracing or --method mlvr|ldi)"
    )
    p.add_argument("density")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--camera", metavar="MODEL", help="an mrcal .cameramodel to look through")
    g.add_argument("--turntable", action="store_true", help="circle the volume")
    p.add_argument(
        "-o",
        "--output",
        required=True,
        help="out.png (first frame), out.gif, out.mp4, or DIR/ (with --camera: a 32-bit float TIFF per timestep, DN)",
    )
    p.add_argument(
        "--timesteps",
        type=_timesteps,
        default=None,
        help="A:B or N, of the stored timesteps (default all). --camera: one frame per timestep "
        "(.png: the first); --turntable: the timesteps play once while it turns (N: one timestep)",
    )
    p.add_argument("--frames", type=int, default=36, help="turntable: frames in one turn")
    p.add_argument("--size", default="320x240", help="turntable: image size WxH")
    p.add_argument("--elevation", type=float, default=15.0, help="turntable: degrees above the box's centre")
    p.add_argument("--zoom", type=float, default=1.0, help="turntable: > 1 closer, < 1 wider (1: the box fills it)")
    p.add_argument("--fps", type=float, default=10.0)
    p.add_argument("--channel", help="a colour density's channel to render alone (default: colour images)")
    add_look_arguments(p)
    add_method_arguments(p)
    p.add_argument(
        "--take", default=None, help="mlvr/ldi: the take the density was made from (default: its provenance's)"
    )
    p.add_argument(
        "--cameras", default=None, help="mlvr/ldi: folder of the input cameras' models (default: provenance's)"
    )
    add_force(p)
    p.set_defaults(func=run)


def add_look_arguments(p) -> None:
    p.add_argument("--cmap", default="inferno", help="matplotlib colour map (inferno, magma, gray, ...)")
    p.add_argument(
        "--vmax",
        type=float,
        default=None,
        help="top of the colour scale, DN (default: the recording's full scale, I_inf - 1)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--grey", action="store_true", help="the bare image, pixel value = DN (compare with the recording)")
    g.add_argument("--plain", action="store_true", help="the colour-mapped image alone, no colour bar or caption")
    p.add_argument("--no-box", action="store_true", help="leave out the box outline")


def add_method_arguments(p) -> None:
    """--method and --layers (recon.ibr), for render and evaluate."""
    p.add_argument(
        "--method",
        choices=("ray", "mlvr", "ldi"),
        default="ray",
        help="ray tracing (default), or warp the input images: mlvr, ldi (thesis 5.4)",
    )
    p.add_argument(
        "--layers",
        type=int,
        default=None,
        help="mlvr: planes per input view (default: the box's depth in pixels); ldi: billboards per pixel (default 10)",
    )
