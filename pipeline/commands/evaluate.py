"""`firerig evaluate DENSITY --take T --cameras C`: held-out comparison (--png) or --predict K (pipeline.report)."""

from __future__ import annotations

from recon.errors import OptionError


def run(args) -> int:
    from capture.safeio import check_output, replacing
    from pipeline.report import compare_heldout, predict_lines

    if args.predict is None and not args.png:
        raise OptionError("evaluate: give --png (the comparison image) or --predict K")
    if args.predict is not None:
        for line in predict_lines(args.density, args.take, args.cameras, args.predict, args.force):
            print(line)
        return 0
    check_output(args.png, [args.density, args.take, args.cameras], "PNG image", args.force, option="--png")
    with replacing(args.png) as tmp:
        lines = compare_heldout(
            args.density, args.take, args.cameras, tmp, args.timestep, args.method, args.layers, args.force
        )
    for line in lines:
        print(line.replace(tmp, str(args.png)))
    return 0


def register(sub) -> None:
    """`firerig evaluate`: held-out comparison (--png), or --predict K."""
    e = sub.add_parser("evaluate", help="render held-out views of a density file beside the recorded ones")
    e.add_argument("density")
    e.add_argument("--take", required=True)
    e.add_argument("--cameras", required=True)
    e.add_argument("--png", help="side-by-side comparison image to write (required unless --predict)")
    e.add_argument("--timestep", type=int, default=0)
    e.add_argument(
        "--predict",
        type=int,
        metavar="K",
        help="advect each density K timesteps by its velocity and score the held-out view against frameset t+K, "
        "beside persistence (needs a density file with velocity; --png is not written)",
    )
    e.add_argument(
        "--force",
        action="store_true",
        help="replace an existing --png of another kind, and score a take or models that are not those the density "
        "was made from (each skipped check is printed)",
    )
    from .render import add_method_arguments

    add_method_arguments(e)  # --method ray|mlvr|ldi, --layers (recon.ibr)
    e.set_defaults(func=run)
