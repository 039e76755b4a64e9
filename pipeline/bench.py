"""`firerig bench TARGET`: benchmarks that compare against a peer in the same run and report ratios.

Each target lives in pipeline/bench_<target>.py with `add_arguments(parser)` and `run(args) -> int`.
"""
from __future__ import annotations

import importlib

TARGETS = ("recon", "capture", "pipeline", "render")


def register(sub) -> None:
    p = sub.add_parser("bench", help="run a benchmark: " + ", ".join(TARGETS))
    bench_sub = p.add_subparsers(dest="target", required=True)
    for target in TARGETS:
        try:
            module = importlib.import_module(f"pipeline.bench_{target}")
        except ModuleNotFoundError as err:
            if err.name != f"pipeline.bench_{target}":
                raise
            continue
        q = bench_sub.add_parser(target, help=(module.__doc__ or "").strip().splitlines()[0])
        module.add_arguments(q)
        q.set_defaults(func=module.run)
