"""`firerig serve` and `firerig record --serve`: argparse in, pipeline.dashboard out."""

from __future__ import annotations

import sys

from recon.errors import OptionError

DEFAULT_PORT = 8470


def parse_address(text: str) -> tuple[str, int]:
    """'HOST:PORT', 'PORT' or 'HOST' -> (host, port); default 127.0.0.1:8470."""
    host, port = "127.0.0.1", DEFAULT_PORT
    text = text.strip()
    if text.isdigit():
        return host, int(text)
    if text.startswith("[") and "]" in text:  # [::1]:8470
        h, _, rest = text[1:].partition("]")
        host, text = h, rest.lstrip(":") or str(port)
        return host, _port(text)
    if text.count(":") == 1:
        h, p = text.split(":")
        return h or host, _port(p)
    return (text or host), port


def _port(p: str) -> int:
    if not p.isdigit():
        raise OptionError(f"--serve: port {p!r} is not a number")
    return int(p)


def register(sub) -> None:
    p = sub.add_parser(
        "serve",
        help="a web dashboard of a rig: live cameras, counters, preview; start and stop takes",
        description="firerig serve RIG --folder DIR: serve the rig's dashboard on 127.0.0.1:8470 (--host 0.0.0.0 "
        "serves the network and needs a token every request carries: --token, else one is made and printed). "
        "The page starts takes into DIR (take-DATE-TIME.h5) and stops them, and lists DIR's takes and reports.",
    )
    p.add_argument("rig", help="rig file (rigs/*.toml)")
    p.add_argument("--folder", required=True, help="folder the takes are written into")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT})")
    p.add_argument("--token", help="the token every request must carry (?token=...); needed off loopback")
    n = p.add_mutually_exclusive_group()
    n.add_argument("--seconds", type=float, help="length of a take started from the page (default 3600: until Stop)")
    n.add_argument("--frames", type=int, help="framesets of a take started from the page")
    add_live_arguments(p)
    p.set_defaults(func=run)


def add_live_arguments(p) -> None:
    """Options shared by `serve` and `record --serve`."""
    p.add_argument(
        "--saturation-warn",
        type=float,
        default=0.01,
        metavar="F",
        help="warn when more than this fraction of a camera's pixels is saturated (default 0.01)",
    )
    p.add_argument(
        "--live-recon",
        metavar="CAMERAS",
        help="reconstruct every Nth frameset (preset preview) in a process of its own with the models in "
        "CAMERAS/ and show it on the dashboard and in the --preview PNG",
    )
    p.add_argument("--live-every", type=int, default=10, metavar="N", help="with --live-recon: N (default 10)")


def _check_saturation(f: float) -> None:
    if not 0 <= f < 1:
        raise OptionError(f"--saturation-warn {f}: must be a fraction in [0, 1)")


def run(args) -> int:
    from capture.rig import load_rig
    from pipeline.dashboard import Dashboard, TakeStarter, check_folder

    rig = load_rig(args.rig)
    folder = check_folder(args.folder)
    _check_saturation(args.saturation_warn)
    if args.frames is not None and args.frames < 1 or args.seconds is not None and not 0 < args.seconds <= 1e7:
        raise OptionError("--frames must be >= 1 and --seconds > 0")
    length = {"frames": args.frames} if args.frames is not None else {"seconds": args.seconds or 3600.0}
    if args.live_recon is not None:
        from pipeline.livepreview import check_models

        check_models(args.live_recon, rig)
    if args.live_every < 1:
        raise OptionError(f"--live-every {args.live_every}: must be at least 1")
    starter = TakeStarter(args.rig, folder, **length, live_recon=args.live_recon, live_every=args.live_every)
    dash = Dashboard(
        rig.name,
        args.host,
        args.port,
        args.token,
        folder=folder,
        start_take=starter,
        saturation_warn=args.saturation_warn,
    ).start()
    print(f"dashboard of rig {rig.name}: {dash.url}  (Ctrl-C ends)", file=sys.stderr, flush=True)
    try:
        _wait_for_ctrl_c()
        if dash.live is not None and not dash.live.meta.get("ended"):
            print("serve: interrupted; ending the take", file=sys.stderr, flush=True)
            dash.live.request_stop("interrupted")
            if starter.thread is not None:
                starter.thread.join(30)
    finally:
        dash.close()
    print("serve: stopped", file=sys.stderr, flush=True)
    return 0


def _wait_for_ctrl_c() -> None:
    """Block until SIGINT, through pipeline.process.Interrupt's flag (a KeyboardInterrupt raised inside a
    finaliser is lost)."""
    from pipeline.process import POLL_S, Interrupt

    interrupt = Interrupt()
    with interrupt.installed():
        while not interrupt.flag.wait(POLL_S):
            pass


def start_record_dashboard(args, rig_path: str, take: str):
    """`record --serve`: the dashboard of this take, bound before any camera opens; (Dashboard, LiveState)."""
    from capture.live import LiveState
    from capture.rig import load_rig
    from pipeline.dashboard import Dashboard

    _check_saturation(args.saturation_warn)
    host, port = parse_address(args.serve)
    live = LiveState(meta={"take": take})
    dash = Dashboard(load_rig(rig_path).name, host, port, args.token, saturation_warn=args.saturation_warn).start()
    dash.set_live(live)
    print(f"record: dashboard at {dash.url}", file=sys.stderr, flush=True)
    return dash, live
