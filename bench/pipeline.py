"""Pipeline throughput: timesteps/s on 1 and 2 local workers and on Dask (2 workers); cost as the take grows.

Every figure comes from the same run on the same machine. "rate" counts timesteps per second once the
workers are up (wall time less their start-up); "end to end" includes the start-up. Each configuration
runs --repeat times, interleaved, and the table keeps the fastest (the cores are shared: the others are
slowed by someone else) beside the median. Takes longer than the recorded one repeat its framesets
(grow_take), so their files really grow.
"""

from __future__ import annotations

import csv
import pathlib

import h5py
import hdf5plugin  # noqa: F401  (takes' frames may be Blosc-compressed)
import numpy as np

from pipeline.process import run as process
from recon.errors import OptionError, ResourceError

from .harness import SIM_RIG
from .plots import pipeline_plot

MODES = (("1 local worker", 1, None), ("2 local workers", 2, None), ("Dask, 2 workers", None, "local-dask:2"))


def add_arguments(p) -> None:
    p.add_argument("--out", default="out/bench-pipeline", help="folder for takes, outputs, bench.csv, bench.png")
    p.add_argument("--timesteps", type=int, default=8, help="timesteps per scaling run (a multiple of 2)")
    p.add_argument("--lengths", default="4,8,16", help="take lengths, in framesets, for the growth runs")
    p.add_argument("--preset", default="fast")
    p.add_argument("--repeat", type=int, default=3, help="runs of each configuration (fastest and median kept)")


def grow_take(src, dst, reps: int) -> None:
    """Write `src` repeated `reps` times along time: frames, framesets and truth, with times running on."""
    with h5py.File(src, "r") as a, h5py.File(dst, "w", libver="latest") as b:
        T = a["framesets/index"].shape[0]
        ts = a["framesets/timestamp_ns"][()]
        period = int(ts[-1] - ts[0] + (np.median(np.diff(ts)) if T > 1 else 1e9 / 30))
        b.attrs.update(a.attrs)

        def copy(name, obj):
            if isinstance(obj, h5py.Group):
                b.require_group(name).attrs.update(obj.attrs)
                return
            data = obj[()]
            n = len(data) if obj.shape else 0
            if name.startswith(("cameras/", "framesets/", "truth/density")) and n:
                k = np.repeat(np.arange(reps), n).reshape(-1, *([1] * (data.ndim - 1)))
                data = np.concatenate([data] * reps)
                if name.endswith(("timestamp_ns", "host_timestamp_ns")):
                    data = data + k * period
                elif name.endswith("frame_id"):
                    data = data + k * n
                elif name == "framesets/index":
                    frames = np.array([a[f"cameras/{c}/frames"].shape[0] for c in a["framesets"].attrs["cameras"]])
                    data = np.where(data >= 0, data + k * frames, -1)
            ds = b.create_dataset(  # the source's creation properties: its chunks and filters (e.g. Blosc)
                name,
                data=data,
                maxshape=(None, *data.shape[1:]) if obj.chunks else None,
                dcpl=obj.id.get_create_plist(),
            )
            ds.attrs.update(obj.attrs)

        a.visititems(copy)


def _row(kind, label, take, n, runs: list[dict]) -> dict:
    rates = [r["computed"] / (r["wall_s"] - r["startup_s"]) for r in runs]
    best = runs[int(np.argmax(rates))]
    return {
        "kind": kind,
        "mode": label,
        "take_framesets": n,
        "take_mb": round(pathlib.Path(take).stat().st_size / 1e6, 1),
        "timesteps": best["computed"],
        "runs": len(runs),
        "startup_s": round(best["startup_s"], 2),
        "wall_s": round(best["wall_s"], 2),
        "rate_per_s": round(max(rates), 3),
        "median_rate_per_s": round(float(np.median(rates)), 3),
        "end_to_end_per_s": round(best["computed"] / best["wall_s"], 3),
        "s_per_timestep": round(1 / max(rates), 3),
    }


def run(args) -> int:
    from pipeline.cli import main

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base, cams = out / "take2.h5", out / "cameras"
    for argv in ([] if base.exists() else [["record", str(SIM_RIG), "--frames", "2", "-o", str(base)]]) + [
        ["sim-models", str(SIM_RIG), "-o", str(cams)]
    ]:
        if main(argv):
            raise ResourceError(f"firerig {' '.join(argv)} failed")
    lengths = sorted({args.timesteps, *(int(v) for v in args.lengths.split(","))})
    takes = {}
    for n in lengths:
        if n % 2:
            raise OptionError(f"take lengths must be multiples of the recorded 2 framesets, got {n}")
        takes[n] = out / f"take{n}.h5"
        grow_take(base, takes[n], n // 2)
    configs = [("scaling", label, args.timesteps, workers, scheduler) for label, workers, scheduler in MODES]
    configs += [("growth", "2 local workers", n, 2, None) for n in lengths]
    runs: dict[tuple, list[dict]] = {c: [] for c in configs}
    for _ in range(args.repeat):
        for c in configs:
            kind, _, n, workers, scheduler = c
            runs[c].append(
                process(
                    takes[n],
                    cams,
                    out / f"{kind}{n}.h5",
                    preset=args.preset,
                    workers=workers,
                    scheduler=scheduler,
                    force=True,
                    progress=False,
                )
            )
    rows = [_row(kind, label, takes[n], n, runs[(kind, label, n, w, s)]) for kind, label, n, w, s in configs]
    base_rate = rows[0]["rate_per_s"]
    for r in rows:
        r["speedup"] = round(r["rate_per_s"] / base_rate, 2) if r["kind"] == "scaling" else ""
    with open(out / "bench.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    width = {c: max(len(c), *(len(str(r[c])) for r in rows)) for c in rows[0]}
    for r in [dict(zip(width, width))] + rows:
        print("  ".join(f"{str(r[c]):>{width[c]}}" for c in width))
    pipeline_plot(rows, out / "bench.png")
    print(f"bench pipeline: preset {args.preset}; wrote {out / 'bench.csv'} and {out / 'bench.png'}")
    return 0
