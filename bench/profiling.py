"""`firerig bench pipeline --profile`: where one space-time window's time goes (issue 22).

1. cProfile of one window of the realistic take in this process (one BLAS and numba thread, caches warmed by
   the window before it): the functions with the most cumulative time.
2. The same windows on 2 local workers and on a 2-worker Dask cluster at once (two per worker, as a take
   runs them): each task's wall and CPU seconds, minor page faults and context switches of its own thread
   (getrusage RUSAGE_THREAD), and the parent's CPU seconds.
"""

from __future__ import annotations

import cProfile
import io
import pstats
import resource
import time

from recon.errors import OptionError


def task_usage(task) -> dict:
    """Run a process Task; its thread's wall/CPU seconds, minor faults and context switches."""
    from pipeline.reconstruct import run_task

    who = getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF)
    r0, t0 = resource.getrusage(who), time.perf_counter()
    run_task(task)
    r1 = resource.getrusage(who)
    return {
        "wall_s": round(time.perf_counter() - t0, 2),
        "cpu_s": round(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime, 2),
        "minor_faults": r1.ru_minflt - r0.ru_minflt,
        "voluntary_switches": r1.ru_nvcsw - r0.ru_nvcsw,
        "involuntary_switches": r1.ru_nivcsw - r0.ru_nivcsw,
    }


def profile(take, cams, n: int, log=print) -> list[dict]:
    """The two measurements on the first `n` timesteps of `take` (preset spacetime); returns the rows of 2."""
    import numba

    from pipeline.blas import pin_blas_threads
    from pipeline.process import executor, plan
    from pipeline.reconstruct import run_task

    tasks, *_ = plan(take, cams, slice(0, n), "spacetime")
    if len(tasks) < 3:
        raise OptionError(f"--profile needs 3 windows: give --realistic 24 or more (got {len(tasks)})")
    pin_blas_threads(1)
    numba.set_num_threads(1)
    run_task(tasks[0])
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.runcall(run_task, tasks[1])
    log(f"one window ({len(tasks[1].window)} framesets) in this process: {time.perf_counter() - t0:.2f} s")
    text = io.StringIO()
    pstats.Stats(prof, stream=text).sort_stats("cumulative").print_stats(18)
    for line in text.getvalue().splitlines():
        if line.strip():
            log(line)
    rows = []
    for label, scheduler in (("2 local workers", None), ("Dask, 2 workers", "local-dask:2")):
        with executor(2, scheduler) as (results, _):
            c0 = time.process_time()
            tasks_usage = list(results(task_usage, [tasks[1], tasks[2], tasks[1], tasks[2]]))
            parent = time.process_time() - c0
        total = {k: round(sum(u[k] for u in tasks_usage), 2) for k in tasks_usage[0]}
        rows.append({"mode": label, "parent_cpu_s": round(parent, 2), **total})
        log(f"{label}: 4 windows, summed over tasks {total}; parent CPU {parent:.2f} s")
    return rows
