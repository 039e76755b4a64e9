"""`firerig calibrate`: calibrate a rig from a take's chessboard frames, or report on a calibration."""

from __future__ import annotations

import argparse

from .config import CalibError
from .report import quality_report
from .solve import DEFAULT_LENSMODEL, calibrate_take


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "calibrate",
        help="mrcal calibration of the rig from chessboard captures",
        description="firerig calibrate TAKE.h5 -o DIR: detect the board in /calibration/<camera>/frames, "
        "calibrate every camera jointly, write DIR/<camera>.cameramodel and DIR/manifest.json. "
        "firerig calibrate --report DIR: quality summary, DIR/report.txt and DIR/report_<camera>.png.",
    )
    p.add_argument("take", nargs="?", metavar="TAKE.h5", help="recording with /calibration/<camera>/frames")
    p.add_argument("-o", "--out", metavar="DIR", help="output directory for the camera models")
    p.add_argument(
        "--lensmodel",
        default=DEFAULT_LENSMODEL,
        help="mrcal lens model (default %(default)s; e.g. "
        "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg=60)",
    )
    p.add_argument("--rig", metavar="RIG.toml", help="rig file to use instead of the take's 'rig' attribute")
    p.add_argument("--no-cache", action="store_true", help="re-detect corners even if DIR/corners.npz matches")
    p.add_argument("--report", metavar="DIR", help="report on the calibration in DIR instead")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    if args.report:
        if args.take or args.out:
            raise CalibError("--report DIR takes no TAKE.h5 or -o")
        print(quality_report(args.report)[0], end="")
        return 0
    if not args.take or not args.out:
        raise CalibError("calibrate needs TAKE.h5 and -o DIR (or --report DIR)")
    from capture.safeio import check_output_dir

    check_output_dir(args.out, [args.take, args.rig], ["*.cameramodel", "manifest.json", "corners.npz", "report*"])
    man = calibrate_take(args.take, args.out, rig=args.rig, lensmodel=args.lensmodel, use_cache=not args.no_cache)
    print(
        f"{len(man['cameras'])} cameras, {man['lensmodel']}, RMS {man['rms_px']:.3f} px, "
        f"solve {man['solve_seconds']:.1f} s -> {args.out}"
    )
    for n, c in man["cameras"].items():
        missed = f", board not found in {len(c['views_not_found'])} views" if c["views_not_found"] else ""
        print(f"  {n}: {c['views_used']} views, RMS {c['rms_px']:.3f} px, worst {c['worst_px']:.3f} px{missed}")
    return 0
