"""The `firerig` command line. Bad input: one line on stderr and exit status 2, never a traceback."""
from __future__ import annotations

import argparse
import importlib
import os
import pathlib
import sys
import warnings

# One BLAS thread: the slice systems are a few hundred columns, where OpenBLAS's threads only contend
# (measured: a 396 x 396 Cholesky 27x slower with 2 threads on a loaded 2-core machine). Set before numpy loads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

EXIT_BAD_INPUT = 2


def _timesteps(text: str) -> slice:
    try:
        a, _, b = text.partition(":")
        return slice(int(a) if a else None, int(b) if b else None) if _ else slice(int(a), int(a) + 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"timesteps must be A:B or N, not {text!r}") from None


def cmd_record(args) -> int:
    """Exit 0, or 1 when a camera was lost, the disk filled up, or frames were dropped (unless --allow-drops)."""
    from .record import record
    summary = record(args.rig, args.output, args.frames, args.seconds, part=args.part, compress=args.compress,
                     preview=args.preview, queue_mb=args.queue_mb)
    if summary.stopped == "interrupted":
        raise KeyboardInterrupt
    if summary.failed(args.allow_drops):
        hint = "" if summary.lost_cameras or summary.stopped != "done" else " (--allow-drops accepts them)"
        print(f"firerig: record: {summary.message}{hint}; {summary.framesets} framesets kept in {args.output}",
              file=sys.stderr)
        return 1
    print(f"record: wrote {summary.framesets} framesets to {args.output}" +
          (f" ({summary.message}, allowed)" if summary.message else ""))
    return 0


def cmd_sim_models(args) -> int:
    from capture.rig import load_rig
    from capture.simrig import sim_camera_models
    out = pathlib.Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    models = sim_camera_models(load_rig(args.rig))
    if not models:
        raise ValueError(f"{args.rig}: has no simulated cameras")
    for name, m in models.items():
        m.write(str(out / f"{name}.cameramodel"))
    print(f"sim-models: wrote {len(models)} true camera models to {out}/")
    return 0


def cmd_sim_chessboard(args) -> int:
    from calib.simboard import write_take
    from capture.rig import load_rig
    from capture.simrig import sim_camera_models
    rig = load_rig(args.rig)
    models = sim_camera_models(rig)
    if not models:
        raise ValueError(f"{args.rig}: has no simulated cameras")
    write_take(args.output, rig, models, args.views, args.seed)
    print(f"sim-chessboard: wrote a chessboard take ({args.views or 'the rig file' + chr(39) + 's'} views) to {args.output}")
    return 0


def cmd_reconstruct(args) -> int:
    """Issue 2's command: `firerig process` with one worker and the balanced preset."""
    from .process import cmd_process
    options = [f"{k}={v}" for k, v in (("k", args.k), ("blobs_per_ray", args.blobs_per_ray)) if v is not None]
    return cmd_process(args, workers=1, options=options)


def cmd_evaluate(args) -> int:
    from .report import compare_heldout
    for line in compare_heldout(args.density, args.take, args.cameras, args.png, args.timestep, args.method, args.layers):
        print(line)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="firerig", description="Capture, calibrate and reconstruct fire.")
    sub = p.add_subparsers(dest="command", required=True)

    from capture.recording import COMPRESSORS
    r = sub.add_parser("record", help="record a take (or a background/calibration part of one) from a rig file")
    r.add_argument("rig", help="rig file (rigs/*.toml)")
    n = r.add_mutually_exclusive_group(required=True)
    n.add_argument("--frames", type=int, help="number of framesets")
    n.add_argument("--seconds", type=float, help="duration")
    r.add_argument("-o", "--output", required=True, help="take file (.h5): created, or the part added to it")
    r.add_argument("--part", default="cameras", help="cameras (the take, default), background, calibration...")
    r.add_argument("--compress", choices=COMPRESSORS, default="none",
                   help="frame compression (lz4/zstd: Blosc via hdf5plugin; readers need `import hdf5plugin`)")
    r.add_argument("--preview", metavar="PNG", help="refresh a downscaled grid of the cameras every second")
    r.add_argument("--queue-mb", type=float, default=128, help="bound of each camera's queue (default 128)")
    r.add_argument("--allow-drops", action="store_true", help="exit 0 even when frames were dropped")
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
    c.set_defaults(func=cmd_reconstruct)

    e = sub.add_parser("evaluate", help="render held-out views of a density file beside the recorded ones")
    e.add_argument("density")
    e.add_argument("--take", required=True)
    e.add_argument("--cameras", required=True)
    e.add_argument("--png", required=True, help="side-by-side comparison image to write")
    e.add_argument("--timestep", type=int, default=0)
    from .render_cmd import add_method_arguments
    add_method_arguments(e)  # --method ray|mlvr|ldi, --layers (recon.ibr)
    e.set_defaults(func=cmd_evaluate)

    for module in ("capture.cli", "calib.cli", "pipeline.process", "pipeline.inspect_cmd", "pipeline.render_cmd", "pipeline.bench"):
        try:
            importlib.import_module(module).register(sub)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore", DeprecationWarning)
    warnings.formatwarning = lambda msg, cat, *a, **k: f"firerig: warning: {msg}\n"
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("firerig: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError, RuntimeError) as e:
        print(f"firerig: error: {str(e).splitlines()[0] if str(e) else e.__class__.__name__}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
