"""`firerig import FRAMES_DIR --calibration C -o TAKE.h5 --cameras-out DIR` (pipeline.importing)."""

from __future__ import annotations

import sys

from calib import formats
from pipeline.importing import ImportInputError, import_take
from pipeline.timesteps import parse_timesteps as _timesteps


def _floats(text: str, n: int, what: str):
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != n:
        raise ImportInputError(f"{what} must be {n} comma-separated numbers, not {text!r}")
    return v


def run(args) -> int:

    box = None
    if args.box is not None:
        v = _floats(args.box, 6, "--box")
        box = (v[:3], v[3:])
    grid = None
    if args.grid is not None:
        g = _floats(args.grid, 3, "--grid")
        if any(x != int(x) for x in g):
            raise ImportInputError(f"--grid must be integers Z,Y,X, not {args.grid!r}")
        grid = tuple(int(x) for x in g)
    frames = _timesteps(args.frames) if args.frames else slice(0, None)
    if frames.start is not None and frames.start < 0 or frames.stop is not None and frames.stop < 0:
        raise ImportInputError(f"--frames must be A:B with 0 <= A < B, not {args.frames!r}")
    scene = {}
    for key in ("I_inf", "sigma_t", "background"):
        if getattr(args, key) is not None:
            scene[key] = getattr(args, key)
    holdout = None if args.holdout is None else [h for h in args.holdout.split(",") if h]
    s = import_take(
        args.frames_dir,
        args.calibration,
        args.output,
        args.cameras_out,
        fmt=args.format,
        up=args.up,
        downscale=args.downscale,
        first=frames.start or 0,
        stop=frames.stop,
        holdout=holdout,
        box=box,
        grid=grid,
        fps=args.fps,
        scene=scene,
        log=lambda m: print(m, file=sys.stderr),
    )
    cams = ", ".join(f"{n} ({r}, {s['sizes'][n][0]}x{s['sizes'][n][1]})" for n, r in s["cameras"].items())
    print(
        f"import: {s['framesets']} framesets of {cams} -> {args.output}; models in {args.cameras_out}/; "
        f"box {s['box'][0]} .. {s['box'][1]} m (z up), grid {list(s['grid'])} (Z, Y, X)"
    )
    return 0


def register(sub) -> None:
    p = sub.add_parser("import", help="turn per-camera videos or image sequences plus a calibration into a take")
    p.add_argument("frames_dir", help="folder of <camera>.mp4 videos or <camera>/ image folders")
    p.add_argument(
        "--calibration",
        required=True,
        help="NeRF transforms JSON, OpenCV YAML/JSON, or .cameramodel file/folder (calib.formats)",
    )
    p.add_argument("--format", choices=formats.FORMATS, help="calibration format (default: from the file)")
    p.add_argument(
        "--up",
        choices=formats.UP_AXES,
        help="the calibration world's up axis (default: y for NeRF, z otherwise); turned into z up",
    )
    p.add_argument("-o", "--output", required=True, help="take file (.h5) to write")
    p.add_argument("--cameras-out", required=True, help="folder for <camera>.cameramodel (z-up world)")
    p.add_argument("--downscale", type=int, default=1, help="bin images N x N (block mean); models follow")
    p.add_argument("--frames", help="A:B: source frames A..B-1 (default: all)")
    p.add_argument("--holdout", help="comma-separated hold-out cameras (default: the calibration's test views)")
    p.add_argument(
        "--box",
        help="volume xmin,ymin,zmin,xmax,ymax,zmax in metres, z-up world (default: the "
        "calibration's, e.g. NeRF voxel_matrix/voxel_scale)",
    )
    p.add_argument("--grid", help="reconstruction grid Z,Y,X (default: 96 voxels along the box's longest side)")
    p.add_argument("--fps", type=float, help="frame rate (default: the calibration's, else 30)")
    p.add_argument("--I-inf", dest="I_inf", type=float, help="intensity of infinitely thick fire (rig [scene])")
    p.add_argument("--sigma-t", dest="sigma_t", type=float, help="extinction per unit density, 1/m ([scene])")
    p.add_argument("--background", type=float, help="scalar background intensity ([scene])")
    p.set_defaults(func=run)
