"""The benchmarks' shared harness: BLAS threads, a log that is also kept, CSV in and out, the Pareto front.

Each bench (bench.recon, bench.capture, bench.pipeline) measures and writes CSV; bench.plots draws from the
rows alone (so `--replot` redraws from a run's CSV without measuring again).
"""

from __future__ import annotations

import csv
import os
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
SIM_RIG = ROOT / "rigs" / "sim-5cam.toml"
# Real captures for the benches (not part of the repository): the ScalarFlow folder beside the checkout, or
# FIRERIG_SCALARFLOW; the benches skip or refuse with a clear line when it is absent.
SCALARFLOW_DATA = pathlib.Path(os.environ.get("FIRERIG_SCALARFLOW", ROOT.parent / "shared" / "data" / "scalarflow"))


def limit_blas_threads(n: int = 1) -> list[str]:
    """Every loaded OpenBLAS (numpy's and scipy's) set to n threads, and the variables for child processes
    (pipeline.blas, the one place that pins BLAS); returns the libraries set.

    On shared cores a multi-threaded BLAS under contention makes recon's Cholesky/NNLS calls 10-20x
    slower and the timings meaningless, so the bench runs single-threaded BLAS, like recon's solver tests.
    """
    from pipeline.blas import pin_blas_threads

    return pin_blas_threads(n)


class Log:
    """print() that also keeps every line (for a run's summary.txt)."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def __call__(self, msg: str = "") -> None:
        print(msg, flush=True)
        self.lines.append(msg)

    def write(self, path: pathlib.Path) -> None:
        path.write_text("\n".join(self.lines) + "\n")


def pareto_front(times, errors) -> np.ndarray:
    """(n,) bool: True where no other point is at least as fast and as accurate and better in one of them."""
    t, e = np.asarray(times, float), np.asarray(errors, float)
    front = np.ones(len(t), bool)
    for i in range(len(t)):
        dominated = (t <= t[i]) & (e <= e[i]) & ((t < t[i]) | (e < e[i]))
        front[i] = not dominated.any()
    return front


def write_csv(path, rows, columns) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({c: _fmt(r.get(c, "")) for c in columns})


def read_csv(path) -> list[dict]:
    """Rows written by write_csv, with numbers, booleans and empty cells (None) parsed back."""

    def parse(v):
        if v == "":
            return None
        if v in ("True", "False"):
            return v == "True"
        for kind in (int, float):
            try:
                return kind(v)
            except ValueError:
                pass
        return v

    with open(path, newline="") as f:
        return [{k: parse(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    return "" if v is None else v
