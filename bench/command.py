"""`firerig bench TARGET`: the benchmarks of this package, each registered as a subcommand. It reaches the
command line through the `firerig.commands` entry point (pyproject.toml), so no product module imports bench.

Each target is the module bench.<target> with `add_arguments(parser)` and `run(args) -> int`.
"""

from __future__ import annotations

import importlib

from bench import TARGETS


def register(sub) -> None:
    p = sub.add_parser("bench", help="run a benchmark: " + ", ".join(TARGETS))
    bench_sub = p.add_subparsers(dest="target", required=True)
    for target in TARGETS:
        module = importlib.import_module(f"bench.{target}")
        q = bench_sub.add_parser(target, help=(module.__doc__ or "").strip().splitlines()[0])
        module.add_arguments(q)
        q.set_defaults(func=module.run)
