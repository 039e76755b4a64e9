"""The `firerig` commands: one thin module each (argparse in, library calls out), registered in this order.

Each module has `register(subparsers)`, which adds its parser(s) with `func` set to the function that runs
them. Commands that live outside the product packages (the benchmarks, `bench.command`) come in through
the `firerig.commands` entry point group, so no product module imports them.
"""

from __future__ import annotations

import importlib
import importlib.metadata

COMMANDS = (
    "cameras",
    "record",
    "sim",
    "calibrate",
    "import_",
    "process",
    "evaluate",
    "render",
    "inspect",
    "export",
    "report",
    "verify",
    "serve",
)
FORCE_HELP = "replace an existing output of another kind (never an input)"


def add_force(parser, help: str = FORCE_HELP) -> None:
    """--force for a command that writes (capture.safeio: it never lets an input be replaced)."""
    parser.add_argument("--force", action="store_true", help=help)


def register_all(sub) -> None:
    """Every command of COMMANDS, then the entry points of group `firerig.commands` (e.g. `bench`)."""
    for name in COMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    for ep in importlib.metadata.entry_points(group="firerig.commands"):
        ep.load()(sub)
