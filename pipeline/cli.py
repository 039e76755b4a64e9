"""The `firerig` command line. The error contract (docs/errors.md): an expected failure (recon.errors.
FirerigError and its subclasses) is one line `firerig: error: ...` on stderr and exit status 2; anything
else is a bug: exit 1 with the traceback. `--debug` shows the traceback for expected errors too."""

from __future__ import annotations

from .blas import pin_env

pin_env(1)  # before numpy loads (pipeline.blas)

import argparse  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402
import traceback  # noqa: E402
import warnings  # noqa: E402

from recon.errors import FirerigError  # noqa: E402

EXIT_BAD_INPUT = 2


class Parser(argparse.ArgumentParser):
    """argparse with the error contract: a usage error is one `firerig: error:` line and exit 2."""

    def error(self, message):
        cmd = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        self.exit(EXIT_BAD_INPUT, f"firerig: error: {cmd + ': ' if cmd else ''}{message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command (pipeline.commands)."""
    from .commands import register_all

    p = Parser(prog="firerig", description="Capture, calibrate and reconstruct fire.")
    p.add_argument("--debug", action="store_true", help="show the traceback of expected errors too")
    register_all(p.add_subparsers(dest="command", required=True))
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
    except KeyboardInterrupt as e:  # Ctrl-C; a command may say what it kept (pipeline.process)
        _finish_progress()
        print(f"firerig: interrupted{f': {e}' if str(e) else ''}", file=sys.stderr)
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
