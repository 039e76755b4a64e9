"""`firerig calibrate`: a rig from a take's chessboard frames or from image folders/videos, or a report (calib)."""

from __future__ import annotations

import argparse

from calib.config import CalibError
from calib.report import quality_report
from calib.solve import DEFAULT_LENSMODEL, calibrate_take

from . import add_force


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "calibrate",
        help="mrcal calibration of the rig from chessboard captures",
        description="firerig calibrate TAKE.h5 -o DIR: detect the board in /calibration/<camera>/frames, "
        "calibrate every camera jointly, write DIR/<camera>.cameramodel and DIR/manifest.json. "
        "firerig calibrate --images left=DIR right=clip.mp4 --board 9x6 --square 0.025 -o DIR: the same from "
        "folders of images or videos per camera (view i of every camera shows the same board pose). "
        "firerig calibrate --report DIR: quality summary, DIR/report.txt and DIR/report_<camera>.png.",
    )
    p.add_argument("take", nargs="?", metavar="TAKE.h5", help="recording with /calibration/<camera>/frames")
    p.add_argument("-o", "--output", "--out", dest="out", metavar="DIR", help="output directory for the camera models")
    p.add_argument(
        "--lensmodel",
        default=DEFAULT_LENSMODEL,
        help="mrcal lens model (default %(default)s; e.g. "
        "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg=60)",
    )
    p.add_argument("--rig", metavar="RIG.toml", help="rig file to use instead of the take's 'rig' attribute")
    p.add_argument("--no-cache", action="store_true", help="re-detect corners even if DIR/corners.npz matches")
    p.add_argument("--report", metavar="DIR", help="report on the calibration in DIR instead")
    p.add_argument(
        "--images",
        nargs="+",
        metavar="NAME=DIR",
        help="per camera, a folder of board images (natural name order) or a video, instead of TAKE.h5",
    )
    p.add_argument("--board", metavar="COLSxROWS", help="with --images: inner corners of the board, e.g. 9x6")
    p.add_argument("--square", type=float, metavar="M", help="with --images: the board's square size, metres")
    p.add_argument("--every", type=int, default=1, metavar="N", help="with --images: keep every Nth image/frame")
    add_force(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    if args.report:
        if args.take or args.out:
            raise CalibError("--report DIR takes no TAKE.h5 or -o")
        print(quality_report(args.report)[0], end="")
        return 0
    if args.images:
        return _run_images(args)
    if args.board or args.square is not None:
        raise CalibError("--board and --square go with --images (a take's board is in its rig file)")
    if not args.take or not args.out:
        raise CalibError("calibrate needs TAKE.h5 and -o DIR (or --report DIR)")
    from capture.safeio import check_output_dir

    check_output_dir(args.out, [args.take, args.rig], ["*.cameramodel", "manifest.json", "corners.npz", "report*"])
    man = calibrate_take(args.take, args.out, rig=args.rig, lensmodel=args.lensmodel, use_cache=not args.no_cache)
    print(
        f"{len(man['cameras'])} cameras, {man['lensmodel']}, RMS {man['rms_px']:.3f} px, "
        f"solve {man['solve_seconds']:.1f} s -> {args.out}"
    )
    _print_cameras(man)
    return 0


def _run_images(args) -> int:
    from calib.images import calibrate_images, parse_board, parse_sources
    from capture.safeio import check_output_dir

    if args.take:
        raise CalibError("give either TAKE.h5 or --images, not both")
    if not args.out or not args.board or args.square is None:
        raise CalibError("calibrate --images needs --board COLSxROWS, --square M and -o DIR")
    board, sources = parse_board(args.board, args.square), parse_sources(args.images)
    check_output_dir(args.out, [args.rig, *sources.values()], ["*.cameramodel", "manifest.json", "report*"])
    man = calibrate_images(sources, args.out, board, lensmodel=args.lensmodel, every=args.every, rig=args.rig)
    print(f"{len(man['cameras'])} cameras, {man['lensmodel']}, RMS {man['rms_px']:.3f} px -> {args.out}")
    _print_cameras(man)
    return 0


def _print_cameras(man: dict) -> None:
    for n, c in man["cameras"].items():
        missed = c.get("images_not_found") or c["views_not_found"]
        note = f", board not found in {len(missed)} views ({', '.join(map(str, missed[:8]))})" if missed else ""
        print(f"  {n}: {c['views_used']} views, RMS {c['rms_px']:.3f} px, worst {c['worst_px']:.3f} px{note}")
