"""`firerig process` (and `firerig reconstruct`, one worker and the balanced preset): pipeline.process."""

from __future__ import annotations

from pipeline import process
from pipeline.process import RUN_DEFAULTS, parse_options
from pipeline.timesteps import parse_timesteps as _timesteps
from recon import presets

from . import add_force


def run(args, **fixed) -> int:
    a = {**RUN_DEFAULTS, **vars(args), **fixed}
    stats = process.run(
        a["take"],
        a["cameras"],
        a["output"],
        a["timesteps"],
        a["preset"],
        parse_options(a["options"]),
        a["workers"],
        a["scheduler"],
        a["force"],
        a["log"],
        compress=a["compress"],
    )
    from pipeline.report import summary_lines

    for line in summary_lines(stats["figures"]):
        print(line)
    how = (
        f"{stats['computed']} computed on {stats['workers']}, {stats['resumed']} stored before"
        if stats["computed"]
        else "all stored before"
    )
    print(
        f"{args.command}: {len(stats['figures'])} timesteps in {a['output']} ({how}); log {stats['log']}; "
        f"plot {stats['plot']}"
    )
    return 0


def register(sub) -> None:
    p = sub.add_parser("process", help="reconstruct every timestep of a take into a density sequence")
    p.add_argument("take")
    p.add_argument("--cameras", required=True, help="folder of <name>.cameramodel")
    p.add_argument("-o", "--output", required=True, help="density file (.h5); rerun the same command to resume")
    p.add_argument("--preset", choices=list(presets.PRESETS), default=RUN_DEFAULTS["preset"])
    p.add_argument("--timesteps", type=_timesteps, default=None, help="A:B (framesets A..B-1) or N")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    g.add_argument(
        "--scheduler",
        help="local-dask:N (a local Dask cluster of N processes) or tcp://HOST:PORT "
        "(an existing one; its workers must see the same paths)",
    )
    p.add_argument(
        "--set",
        dest="options",
        action="append",
        metavar="KEY=VALUE",
        help="a recon.reconstruct option over the preset (repeatable)",
    )
    p.add_argument("--force", action="store_true", help="start over when the output was made differently")
    p.add_argument("--log", help="log file (default: OUTPUT.log)")
    p.add_argument(
        "--no-compress",
        dest="compress",
        action="store_false",
        help="store /density uncompressed (plain h5py, HDFView and ParaView read it without hdf5plugin)",
    )
    p.set_defaults(func=run)
    register_reconstruct(sub)


def cmd_reconstruct(args) -> int:
    """Issue 2's command: `firerig process` with one worker and the balanced preset."""
    options = [f"{k}={v}" for k, v in (("k", args.k), ("blobs_per_ray", args.blobs_per_ray)) if v is not None]
    return run(args, workers=1, options=options)


def register_reconstruct(sub) -> None:
    """`firerig reconstruct`: issue 2's command, `process` with one worker and the balanced preset."""
    c = sub.add_parser("reconstruct", help="reconstruct every frameset of a take")
    c.add_argument("take")
    c.add_argument("--cameras", required=True, help="folder of <name>.cameramodel")
    c.add_argument("-o", "--output", required=True, help="density file (.h5)")
    c.add_argument("--timesteps", type=_timesteps, default=None, help="A:B (framesets A..B-1) or N")
    c.add_argument("--k", type=float, default=None, help="blob spacing / sigma (thesis: 2)")
    c.add_argument("--blobs-per-ray", type=float, default=None, help="blobs per slice / rays per slice")
    c.add_argument("--log", help="log file (default: OUTPUT.log)")
    add_force(c, "start over when the output was made differently")
    c.set_defaults(func=cmd_reconstruct)
