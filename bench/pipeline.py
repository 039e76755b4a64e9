"""Pipeline throughput: timesteps/s on 1 and 2 local workers and on Dask (2 workers); cost as the take grows.

`firerig bench pipeline [--timesteps 8 --preset fast] [--realistic 64] [--real 16] [--repeat 3]`
`firerig bench pipeline --profile --realistic 32 --timesteps 0 --lengths ""`: where a window's time goes
(bench.profiling: cProfile in this process, then getrusage per task on local and Dask workers)

Every figure comes from the same run on the same machine; the peer is one local worker. Three kinds of run:
  short      --timesteps of --preset (fast) on a take grown from 2 recorded framesets (today's quick check),
             and the growth runs (2 workers, --lengths);
  realistic  --realistic timesteps of the default preset (spacetime: windows of 8 as tasks) on a recorded
             take of that many framesets (rigs/sim-5cam.toml, recorded once and kept in --out);
  real       --real timesteps of the default preset on the ScalarFlow capture (four views at 270 x 480,
             bench.real's import; skipped with a line when the data is absent).
Start-up is reported apart from the steady rate: "plan_s" is the parent's own work before any task (checks,
hashes; for spacetime the pose refinement and model selection once per take, and "geometry_s" of it saving the
cameras' geometry for the workers: pipeline.process.shared_geometry), "startup_s" starting the
workers (processes, imports) and "shutdown_s" stopping them after the last result; "rate" counts timesteps
per second from the workers being up to the last result stored (wall time less start-up and shut-down, plan
excluded); "end to end" includes all four. Where a ratio falls short of the workers' count:
"task_s_per_timestep" is the workers' own seconds per timestep (the tasks' task_seconds: grows with contention
for memory bandwidth), "busy" the fraction of the workers' steady time spent in tasks (falls when a worker
waits for the last window: the take's windows do not split evenly). Exactly: speedup = workers x (busy / the
peer's busy) x (the peer's task_s_per_timestep / this row's). Each configuration runs --repeat times,
interleaved, and the table keeps the fastest (the cores are shared) beside the median; "speedup_each_repeat"
gives each repeat's rate against the peer's in the same repeat (the runs nearest in time: this VM's speed
drifts by 10-25 % over minutes, which the fastest-of-N ratio does not cancel). Takes longer than the
recorded one repeat its framesets (grow_take), so their files really grow. Before each repeat bench.ceiling
times kernels without pipeline code (a dgemm, array sweeps) in 1 process and 2 at once: the speedup this
machine gives two processes at that time (ceiling.csv, and lines on the plot).
"""

from __future__ import annotations

import pathlib

import h5py
import hdf5plugin  # noqa: F401  (takes' frames may be Blosc-compressed)
import numpy as np

from pipeline.process import run as process
from pipeline.process import worker_count
from recon.errors import OptionError, ResourceError

from . import ceiling
from .harness import SCALARFLOW_DATA as SCALARFLOW
from .harness import SIM_RIG, write_csv
from .plots import pipeline_plot

MODES = (("1 local worker", 1, None), ("2 local workers", 2, None), ("Dask, 2 workers", None, "local-dask:2"))


def add_arguments(p) -> None:
    p.add_argument("--out", default="out/bench-pipeline", help="folder for takes, outputs, bench.csv, bench.png")
    p.add_argument("--timesteps", type=int, default=8, help="timesteps per short run (a multiple of 2; 0: none)")
    p.add_argument("--lengths", default="4,8,16", help="take lengths, in framesets, for the growth runs ('': none)")
    p.add_argument("--preset", default="fast", help="the short runs' preset")
    p.add_argument(
        "--realistic", type=int, default=64, help="timesteps of the default preset on a recorded take (0: skip)"
    )
    p.add_argument("--real", type=int, default=0, help="timesteps of the default preset on ScalarFlow (0: skip)")
    p.add_argument("--repeat", type=int, default=3, help="runs of each configuration (fastest and median kept)")
    p.add_argument(
        "--profile",
        action="store_true",
        help="instead: where a space-time window of the realistic take spends its time (bench.profiling)",
    )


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


def _steady_s(run: dict) -> float:
    """A run's steady seconds: from the workers being up to the last result stored."""
    return run["wall_s"] - run["startup_s"] - run["shutdown_s"]


def _rates(runs: list[dict]) -> list[float]:
    """Each run's steady rate, timesteps per second."""
    return [r["computed"] / _steady_s(r) for r in runs]


def _row(kind, label, take, n, runs: list[dict], workers: int) -> dict:
    rates = _rates(runs)
    best = runs[int(np.argmax(rates))]
    steady = _steady_s(best)
    return {
        "kind": kind,
        "mode": label,
        "take_framesets": n,
        "take_mb": round(pathlib.Path(take).stat().st_size / 1e6, 1),
        "timesteps": best["computed"],
        "runs": len(runs),
        "plan_s": round(best["plan_s"], 2),
        "geometry_s": round(best["geometry_s"], 2),
        "startup_s": round(best["startup_s"], 2),
        "shutdown_s": round(best["shutdown_s"], 2),
        "wall_s": round(best["wall_s"], 2),
        "rate_per_s": round(max(rates), 4),
        "median_rate_per_s": round(float(np.median(rates)), 4),
        "end_to_end_per_s": round(best["computed"] / (best["plan_s"] + best["wall_s"]), 4),
        "s_per_timestep": round(1 / max(rates), 3),
        "task_s_per_timestep": round(best["task_s"] / max(best["computed"], 1), 3),
        "busy": round(best["task_s"] / (workers * steady), 3),
    }


def _takes(args, out: pathlib.Path, main) -> tuple[dict, pathlib.Path, list[tuple]]:
    """kind -> (take path, cameras, preset, timesteps) of each kind asked for, and the growth lengths' takes."""
    base, cams = out / "take2.h5", out / "cameras"
    steps = [] if base.exists() else [["record", str(SIM_RIG), "--frames", "2", "-o", str(base)]]
    if args.realistic:
        long = out / f"recorded{args.realistic}.h5"
        if not long.exists():
            steps.append(["record", str(SIM_RIG), "--frames", str(args.realistic), "-o", str(long)])
    for argv in steps + [["sim-models", str(SIM_RIG), "-o", str(cams)]]:
        if main(argv):
            raise ResourceError(f"firerig {' '.join(argv)} failed")
    kinds: dict = {}
    lengths = sorted({*([args.timesteps] if args.timesteps else []), *(int(v) for v in args.lengths.split(",") if v)})
    grown = {}
    for n in lengths:
        if n % 2:
            raise OptionError(f"take lengths must be multiples of the recorded 2 framesets, got {n}")
        grown[n] = base if n == 2 else out / f"take{n}.h5"
        if n > 2:
            grow_take(base, grown[n], n // 2)
    if args.timesteps:
        kinds["short"] = (grown[args.timesteps], cams, args.preset, args.timesteps)
    if args.realistic:
        kinds["realistic"] = (out / f"recorded{args.realistic}.h5", cams, "spacetime", args.realistic)
    if args.real:
        from .real import import_capture

        if not (SCALARFLOW / "info.json").exists():
            print(f"bench pipeline: no ScalarFlow data at {SCALARFLOW}: the real take's rows are skipped")
        else:
            take, real_cams, _ = import_capture(SCALARFLOW, out, range(args.real), 4, log=lambda m: None)
            kinds["real"] = (take, real_cams, "spacetime", args.real)
    growth = [("growth", "2 local workers", n, 2, None, grown[n], cams) for n in lengths]
    return kinds, cams, growth


def run(args) -> int:
    from pipeline.cli import main

    if args.profile and args.realistic < 24:
        raise OptionError("--profile profiles the realistic take: give --realistic N (N >= 24)")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kinds, _, growth = _takes(args, out, main)
    if args.profile:
        from .profiling import profile

        take, cams, _, n = kinds["realistic"]
        profile(take, cams, n)
        return 0
    configs = [
        (kind, label, n, workers, scheduler, take, cams, preset)
        for kind, (take, cams, preset, n) in kinds.items()
        for label, workers, scheduler in MODES
    ]
    configs += [(*g, args.preset) for g in growth]
    runs: dict[tuple, list[dict]] = {c: [] for c in configs}
    ceilings: list[dict] = []  # per repeat: kernel -> the machine's 2-process speedup (bench.ceiling)
    for _ in range(args.repeat):
        if kinds:
            ceilings.append(ceiling.measure())
        for c in configs:
            kind, _, n, workers, scheduler, take, cams, preset = c
            runs[c].append(
                process(
                    take,
                    cams,
                    out / f"{kind}{n}-{workers or 'dask'}.h5",
                    timesteps=slice(0, n),
                    preset=preset,
                    workers=workers,
                    scheduler=scheduler,
                    force=True,
                    progress=False,
                )
            )
    rows = []
    for c in configs:
        kind, label, n, workers, scheduler, take, _, preset = c
        rows.append({**_row(kind, label, take, n, runs[c], worker_count(workers, scheduler)), "preset": preset})
    peers = {c[0]: _rates(runs[c]) for c in configs if c[1] == MODES[0][0] and c[0] != "growth"}  # kind -> rates
    for c, r in zip(configs, rows):
        peer, rates = peers.get(c[0], []), _rates(runs[c])
        r["speedup"] = round(max(rates) / max(peer), 2) if peer else ""
        r["speedup_each_repeat"] = " ".join(f"{a / b:.2f}" for a, b in zip(rates, peer))  # run i against peer run i
    write_csv(out / "bench.csv", rows, list(rows[0]))
    _print(rows)
    machine = _ceiling_rows(ceilings)
    if machine:
        print("the machine's own 2-process speedup in the same run (bench.ceiling: no pipeline code):")
        _print(machine)
        write_csv(out / "ceiling.csv", machine, list(machine[0]))
    pipeline_plot(rows, out / "bench.png", machine)
    print(f"bench pipeline: wrote {out / 'bench.csv'}{', ceiling.csv' if machine else ''} and {out / 'bench.png'}")
    return 0


def _ceiling_rows(ceilings: list[dict]) -> list[dict]:
    """One row per bench.ceiling kernel: its 2-process speedup, the fastest and median of the repeats."""
    return [
        {
            "kernel": name,
            "speedup": round(max(c[name] for c in ceilings), 2),
            "median_speedup": round(float(np.median([c[name] for c in ceilings])), 2),
            "speedup_each_repeat": " ".join(f"{c[name]:.2f}" for c in ceilings),
        }
        for name in (ceilings[0] if ceilings else ())
    ]


def _print(rows: list[dict]) -> None:
    width = {c: max(len(c), *(len(str(r[c])) for r in rows)) for c in rows[0]}
    for r in [dict(zip(width, width))] + rows:
        print("  ".join(f"{str(r[c]):>{width[c]}}" for c in width))
