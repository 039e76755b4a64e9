"""The `firerig` command line. The error contract (docs/errors.md): an expected failure (recon.errors.
FirerigError and its subclasses) is one line `firerig: error: ...` on stderr and exit status 2; anything
else is a bug: exit 1 with the traceback. `--debug` shows the traceback for expected errors too."""

from __future__ import annotations

from .blas import pin_env

pin_env(1)  # before numpy loads (pipeline.blas)

import argparse  # noqa: E402
import importlib  # noqa: E402
import os  # noqa: E402
import pathlib  # noqa: E402
import sys  # noqa: E402
import traceback  # noqa: E402
import warnings  # noqa: E402

from recon.errors import FirerigError, OptionError  # noqa: E402

from .timesteps import parse_timesteps as _timesteps  # noqa: E402,F401 (the old name, for callers)

EXIT_BAD_INPUT = 2
WRITERS = ("record", "sim-models", "sim-chessboard", "reconstruct", "evaluate", "render", "inspect", "calibrate")


class Parser(argparse.ArgumentParser):
    """argparse with the error contract: a usage error is one `firerig: error:` line and exit 2."""

    def error(self, message):
        cmd = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        self.exit(EXIT_BAD_INPUT, f"firerig: error: {cmd + ': ' if cmd else ''}{message} (see {self.prog} --help)\n")


def cmd_record(args) -> int:
    """Exit 0, or 1 when a camera was lost, the disk filled up, or frames were dropped (unless --allow-drops)."""
    from .record import record

    dash = live = None
    if args.serve is not None:
        from .serve_cmd import start_record_dashboard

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


def cmd_sim_models(args) -> int:
    from capture.rig import RigError, load_rig
    from capture.safeio import check_output, check_output_dir, replacing
    from capture.simrig import sim_camera_models

    out = pathlib.Path(args.output)
    rig = load_rig(args.rig)
    models = sim_camera_models(rig)
    if not models:
        raise RigError(f"{args.rig}: has no simulated cameras")
    check_output_dir(out, [args.rig], ["*.cameramodel"])
    out.mkdir(parents=True, exist_ok=True)
    for name, m in models.items():
        target = check_output(out / f"{name}.cameramodel", [args.rig], "camera model", args.force)
        with replacing(target) as tmp:
            m.write(tmp)
    print(f"sim-models: wrote {len(models)} true camera models to {out}/")
    return 0


def cmd_sim_chessboard(args) -> int:
    from calib.simboard import write_take
    from capture.rig import RigError, load_rig
    from capture.safeio import check_output, replacing
    from capture.simrig import sim_camera_models

    rig = load_rig(args.rig)
    models = sim_camera_models(rig)
    if not models:
        raise RigError(f"{args.rig}: has no simulated cameras")
    if args.views is not None and not 1 <= args.views <= 10000:
        raise OptionError(f"--views must be 1..10000, not {args.views}")
    check_output(args.output, [args.rig], "chessboard take", args.force)
    with replacing(args.output) as tmp:
        write_take(tmp, rig, models, args.views, args.seed)
    views = args.views or "the rig file's"
    print(f"sim-chessboard: wrote a chessboard take ({views} views) to {args.output}")
    return 0


def cmd_reconstruct(args) -> int:
    """Issue 2's command: `firerig process` with one worker and the balanced preset."""
    from .process import cmd_process

    options = [f"{k}={v}" for k, v in (("k", args.k), ("blobs_per_ray", args.blobs_per_ray)) if v is not None]
    return cmd_process(args, workers=1, options=options)


def cmd_evaluate(args) -> int:
    from capture.safeio import check_output, replacing

    from .report import compare_heldout, predict_lines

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


def _add_evaluate(sub) -> None:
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
    from .render_cmd import add_method_arguments

    add_method_arguments(e)  # --method ray|mlvr|ldi, --layers (recon.ibr)
    e.set_defaults(func=cmd_evaluate)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="firerig", description="Capture, calibrate and reconstruct fire.")
    p.add_argument("--debug", action="store_true", help="show the traceback of expected errors too")
    sub = p.add_subparsers(dest="command", required=True)

    from capture.recording import COMPRESSORS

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
    from .serve_cmd import add_live_arguments

    add_live_arguments(r)
    r.set_defaults(func=cmd_record)

    s = sub.add_parser("sim-models", help="write a simulated rig's true camera models")
    s.add_argument("rig")
    s.add_argument("-o", "--output", required=True, help="folder for <name>.cameramodel")
    s.set_defaults(func=cmd_sim_models)

    b = sub.add_parser("sim-chessboard", help="render a simulated rig's chessboard calibration take")
    b.add_argument("rig")
    b.add_argument("--views", type=int, default=None, help="board poses (default: the rig's [calibration] views)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("-o", "--output", required=True, help="chessboard take (.h5)")
    b.set_defaults(func=cmd_sim_chessboard)

    c = sub.add_parser("reconstruct", help="reconstruct every frameset of a take")
    c.add_argument("take")
    c.add_argument("--cameras", required=True, help="folder of <name>.cameramodel")
    c.add_argument("-o", "--output", required=True, help="density file (.h5)")
    c.add_argument("--timesteps", type=_timesteps, default=None, help="A:B (framesets A..B-1) or N")
    c.add_argument("--k", type=float, default=None, help="blob spacing / sigma (thesis: 2)")
    c.add_argument("--blobs-per-ray", type=float, default=None, help="blobs per slice / rays per slice")
    c.add_argument("--log", help="log file (default: OUTPUT.log)")
    c.set_defaults(func=cmd_reconstruct)

    _add_evaluate(sub)

    for module in (
        "capture.cli",
        "calib.cli",
        "pipeline.process",
        "pipeline.inspect_cmd",
        "pipeline.render_cmd",
        "pipeline.bench",
        "pipeline.export",
        "pipeline.html_report",
        "pipeline.import_cmd",
        "pipeline.verify",
        "pipeline.serve_cmd",
    ):
        try:
            importlib.import_module(module).register(sub)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise
    for name, sp in sub.choices.items():  # every command that writes takes --force (capture.safeio)
        if name in WRITERS and not any("--force" in a.option_strings for a in sp._actions):
            sp.add_argument(
                "--force", action="store_true", help="replace an existing output of another kind (never an input)"
            )
    return p


def _finish_progress() -> None:
    """Close any live progress bar (tqdm) so that the error line starts a line of its own."""
    try:
        from tqdm import tqdm
    except ImportError:
        return
    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()
    sys.stderr.flush()


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or a usage error (2, its one line printed by Parser.error)
        return e.code if isinstance(e.code, int) else EXIT_BAD_INPUT
    warnings.simplefilter("ignore", DeprecationWarning)
    warnings.formatwarning = lambda msg, cat, *a, **k: f"firerig: warning: {msg}\n"
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # `firerig inspect ... | head`: the reader left; say nothing more (Python docs' recipe)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, as a shell reports it
    except KeyboardInterrupt:
        _finish_progress()
        print("firerig: interrupted", file=sys.stderr)
        return 130
    except FirerigError as e:
        _finish_progress()
        if args.debug:
            traceback.print_exc()
        text = " ".join(str(e).split()) or e.__class__.__name__
        print(f"firerig: error: {text}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
