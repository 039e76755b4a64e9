"""`firerig sim-models` and `firerig sim-chessboard`: a simulated rig's true models and board take."""

from __future__ import annotations

import pathlib

from recon.errors import OptionError

from . import add_force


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


def register(sub) -> None:
    s = sub.add_parser("sim-models", help="write a simulated rig's true camera models")
    s.add_argument("rig")
    s.add_argument("-o", "--output", required=True, help="folder for <name>.cameramodel")
    add_force(s)
    s.set_defaults(func=cmd_sim_models)

    b = sub.add_parser("sim-chessboard", help="render a simulated rig's chessboard calibration take")
    b.add_argument("rig")
    b.add_argument("--views", type=int, default=None, help="board poses (default: the rig's [calibration] views)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("-o", "--output", required=True, help="chessboard take (.h5)")
    add_force(b)
    b.set_defaults(func=cmd_sim_chessboard)
