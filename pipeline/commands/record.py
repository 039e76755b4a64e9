"""`firerig record RIG -o TAKE.h5`: a take (or a part of one) from a rig's cameras (pipeline.record)."""

from __future__ import annotations

import sys

from . import add_force


def run(args) -> int:
    """Exit 0, or 1 when a camera was lost, the disk filled up, or frames were dropped (unless --allow-drops)."""
    from pipeline.record import record

    dash = live = None
    if args.serve is not None:
        from .serve import start_record_dashboard

        dash, live = start_record_dashboard(args, args.rig, args.output)
    try:
        summary = record(
            args.rig,
            args.output,
            args.frames,
            args.seconds,
            part=args.part,
            compress=args.compress,
            preview=args.preview,
            queue_mb=args.queue_mb,
            force=args.force,
            live=live,
            live_recon=args.live_recon,
            live_every=args.live_every,
        )
    finally:
        if dash is not None:
            dash.close()
    if summary.stopped == "interrupted":
        raise KeyboardInterrupt
    if summary.failed(args.allow_drops):
        hint = "" if summary.lost_cameras or summary.stopped != "done" else " (--allow-drops accepts them)"
        print(
            f"firerig: record: {summary.message}{hint}; {summary.framesets} framesets kept in {args.output}",
            file=sys.stderr,
        )
        return 1
    print(
        f"record: wrote {summary.framesets} framesets to {args.output}"
        + (f" ({summary.message}, allowed)" if summary.message else "")
    )
    return 0


def register(sub) -> None:
    from capture.recording import COMPRESSORS

    from .serve import add_live_arguments

    r = sub.add_parser("record", help="record a take (or a background/calibration part of one) from a rig file")
    r.add_argument("rig", help="rig file (rigs/*.toml)")
    n = r.add_mutually_exclusive_group(required=True)
    n.add_argument("--frames", type=int, help="number of framesets")
    n.add_argument("--seconds", type=float, help="duration")
    r.add_argument("-o", "--output", required=True, help="take file (.h5): created, or the part added to it")
    r.add_argument("--part", default="cameras", help="cameras (the take, default), background, calibration...")
    r.add_argument(
        "--compress",
        choices=COMPRESSORS,
        default="none",
        help="frame compression (lz4/zstd: Blosc via hdf5plugin; readers need `import hdf5plugin`)",
    )
    r.add_argument("--preview", metavar="PNG", help="refresh a downscaled grid of the cameras every second")
    r.add_argument("--queue-mb", type=float, default=128, help="bound of each camera's queue (default 128)")
    r.add_argument("--allow-drops", action="store_true", help="exit 0 even when frames were dropped")
    r.add_argument(
        "--serve",
        nargs="?",
        const="127.0.0.1:8470",
        metavar="[HOST:]PORT",
        help="show the take on a web dashboard (default 127.0.0.1:8470; its Stop button ends the take)",
    )
    r.add_argument("--token", help="with --serve: the token every request must carry (needed off loopback)")
    add_live_arguments(r)
    add_force(r)
    r.set_defaults(func=run)
