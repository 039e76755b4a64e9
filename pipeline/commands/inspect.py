"""`firerig inspect FILE [--plot PNG] [--slices PNG]`: pipeline.inspection."""

from __future__ import annotations

from pipeline.inspection import inspect_file, plot_slices, plot_summary

from . import add_force


def run(args) -> int:
    for line in inspect_file(args.file):
        print(line)
    if args.plot:
        from capture.safeio import check_output, replacing

        check_output(args.plot, [args.file], "PNG image", args.force, option="--plot")
        with replacing(args.plot) as tmp:
            plot_summary(args.file, tmp)
        print(f"  summary plot: {args.plot}")
    if args.slices:
        from capture.safeio import check_output, replacing

        check_output(args.slices, [args.file, args.take], "PNG image", args.force, option="--slices")
        with replacing(args.slices) as tmp:
            _, truth = plot_slices(args.file, tmp, args.timestep, args.take, args.channel)
        print(f"  slices and projections{' beside the truth' if truth else ''}: {args.slices}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("inspect", help="print the structure and figures of a take or density file")
    p.add_argument("file")
    p.add_argument("--plot", metavar="PNG", help="also write the quality/time summary plot of a density file")
    p.add_argument(
        "--slices",
        metavar="PNG",
        help="density file: orthogonal slices and maximum projections "
        "(metre axes), beside the simulator's truth on simulated takes",
    )
    p.add_argument("--timestep", type=int, default=0, help="--slices: the timestep (default 0)")
    p.add_argument("--channel", help="--slices of a colour density: one channel (default: the channels' sum)")
    p.add_argument("--take", help="--slices: the take holding the truth (default: the one in the provenance)")
    add_force(p)
    p.set_defaults(func=run)
