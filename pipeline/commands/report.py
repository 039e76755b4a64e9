"""`firerig report TAKE [DENSITY] -o report.html` (pipeline.html_report)."""

from __future__ import annotations

from pipeline.html_report import write_report


def run(args) -> int:
    n = write_report(args.take, args.output, args.density, args.cameras, args.turntable_frames, args.force)
    print(f"report: wrote {args.output} ({n / 1e6:.1f} MB, self-contained)")
    return 0


def register(sub) -> None:
    p = sub.add_parser("report", help="one self-contained HTML page about a take and its reconstruction")
    p.add_argument("take")
    p.add_argument("density", nargs="?", help="a density file made from the take (optional)")
    p.add_argument("-o", "--output", required=True, help="report.html")
    p.add_argument("--cameras", help="camera-model folder (default: the density's, else the take's true models)")
    p.add_argument("--turntable-frames", type=int, default=12, help="frames of the turntable (default 12)")
    p.add_argument(
        "--force",
        action="store_true",
        help="report a density file with a take or models it was not made from (the skipped check is printed)",
    )
    p.set_defaults(func=run)
