"""`firerig process`: every timestep of a take -> a density sequence, on local processes or a Dask cluster.

The parent plans (checks the inputs, hashes them, resolves the preset), sends Tasks (paths and indices) to
worker processes that each read their own frames, and is the one writer: it stores results in timestep
order as they arrive and flushes after each (pipeline.density). Rerunning an interrupted command resumes.
Workers use one BLAS thread each (pipeline.blas) and start by 'spawn': no HDF5 file is ever open across a
fork. Nothing is written to an input (capture.safeio): the output, its log and its summary plot are checked
against the take and the camera models by device and inode.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import fcntl
import json
import logging
import multiprocessing
import os
import pathlib
import re
import shutil
import signal
import socket
import sys
import threading
import time
import warnings
from typing import Any

import numpy as np
from tqdm import tqdm

from calib.formats import load_camera_models
from capture.recording import Take
from capture.safeio import check_log, check_output, replacing
from recon import presets
from recon.errors import InputError, OptionError, OutputError, ResourceError
from recon.options import ReconOptions

from . import handover
from .blas import one_thread_env
from .density import GREY, RGB, DensityWriter, open_h5, read_figures, sha256
from .recon_options import check_memory, check_options, parse_set
from .reconstruct import Task, check_models, run_task, scene_parameters, share_window_geometry, take_estimates
from .workers import WORKER_MALLOC_ENV
from .workers import ready as _ready

RUN_DEFAULTS = {
    "preset": "spacetime",
    "timesteps": None,
    "workers": None,
    "scheduler": None,
    "force": False,
    "log": None,
    "options": None,
    "compress": True,
}


parse_options = parse_set  # the old name: KEY=VALUE strings -> checked options (pipeline.recon_options)


def frameset_range(n: int, timesteps: slice | None, path) -> range:
    """The framesets of --timesteps A:B in a take of n; OptionError when they fall outside it."""
    s = timesteps or slice(None)
    if s.start is not None and s.start >= n or s.stop is not None and s.stop > n:
        raise OptionError(
            f"--timesteps {'' if s.start is None else s.start}:{'' if s.stop is None else s.stop}: "
            f"{path} has {n} framesets (0..{n - 1})"
        )
    ts = range(n)[s]
    if len(ts) == 0:
        raise InputError(f"{path}: no framesets in the requested range")
    return ts


def plan(take_path, cameras_dir, timesteps=None, preset="spacetime", options=None, workers: int = 1):
    """Check the inputs; returns (tasks, volume, times_s, provenance)."""
    take_path, cameras_dir = os.path.abspath(take_path), os.path.abspath(cameras_dir)
    options = check_options(options or {})
    if options.get("method", "blobs") not in ("blobs", "voxels"):  # two-view results are for two cameras
        raise OptionError(
            f"--set method={options['method']}: firerig process stores blob or voxel reconstructions only "
            "(the two-view methods are recon.reconstruct's, for two cameras)"
        )
    with Take(take_path) as take:
        models = load_camera_models(cameras_dir)
        inputs = check_models(take, models, cameras_dir)
        ts = frameset_range(take.n_framesets, timesteps, take_path)
        volume = take.volume()
        params = {**scene_parameters(take), **presets.options(preset), **options}
        sizes = [tuple(int(v) for v in models[n].imagersize()) for n in inputs]
        check_memory(params, sizes, float(np.prod(np.subtract(volume.hi[:2], volume.lo[:2]))), workers)
        times = (take.frameset_ts[list(ts)] - take.frameset_ts[0]) * 1e-9
        take_id, channels = take.take_id, take.channels()
        used = inputs + [h for h in take.holdout_cameras() if h in models]
        backgrounds = [n for n in used if take.background(n) is not None]
        if backgrounds and set(backgrounds) >= set(used):
            params.pop("background", None)  # every camera uses its empty-scene frames: the scalar is unused
        background_used = {
            n: f"mean of /background/{n} ({take.background_frames(n)} frames)"
            if n in backgrounds
            else params.get("background", 0.0)
            for n in used
        }
        if not take.complete:
            warnings.warn(f"{take_path}: the recording was not closed cleanly", stacklevel=1)
    provenance = {
        "take": take_path,
        "take_sha256": sha256(take_path),
        "take_id": take_id,
        "channels": RGB if channels == 3 else GREY,
        "cameras_dir": cameras_dir,
        "cameras": inputs,
        "camera_sha256": {n: sha256(f"{cameras_dir}/{n}.cameramodel") for n in used},
        "parameters": params,
        "preset": preset,
        "timesteps": [ts.start, ts.stop],
        "shape": list(volume.shape),
        "background_images": backgrounds,
        "background_used": background_used,
    }
    tasks = [
        Task(take_path, provenance["take_sha256"], cameras_dir, t, j, tuple(inputs), volume, params)
        for j, t in enumerate(ts)
    ]
    if params.get("method") == "voxels":
        tasks = voxel_windows(tasks, ts, params, provenance, take_path, models, inputs)
    return tasks, volume, times, provenance


def window_sizes(n: int, window: int, overlap: int) -> list[int]:
    """Stored timesteps of each window of an n-timestep take: ceil(n / window) windows whose solved framesets
    (stored + `overlap` warm-up, none before the first) differ by at most one, the larger first. Window 0,
    which has no warm-up, then stores `overlap` more than the others, and workers taking windows in turn finish
    together (64 timesteps, window 8, overlap 2: 10 8 8 8 8 8 7 7, every window solving 9-10 framesets, where
    8 10 10 10 10 10 10 10 left one of 2 workers idle for two framesets). Where that would leave a window
    empty (window <= overlap), the plain split: `window` each, the last shorter."""
    count = -(-n // window)
    solved = n + overlap * (count - 1)
    each = [solved // count + (k < solved % count) for k in range(count)]
    sizes = each[:1] + [c - overlap for c in each[1:]]
    if min(sizes) < 1:
        return [min(window, n - a) for a in range(0, n, window)]
    return sizes


def voxel_windows(tasks: list, ts: range, params: dict, provenance: dict, take_path, models, inputs) -> list:
    """Method voxels: the cameras' refined poses (recorded in the provenance) and one Task per window
    (window_sizes), each solved in sequence after `window_overlap` earlier framesets (warm-up, not stored)."""
    opts = ReconOptions.from_dict({k: v for k, v in params.items() if k in ReconOptions.keys()})
    with Take(take_path) as take:
        est = take_estimates(take, models, inputs, list(ts), params)
    poses = est["poses"]
    provenance["poses"] = poses
    provenance["model_selection"] = est["model_selection"]
    provenance["velocity"] = True
    params["smoothness"] = est["smoothness"]  # the chosen value: every window solves with it
    tasks = [dataclasses.replace(t, options=dict(params)) for t in tasks]
    pose_items = tuple((n, tuple(p["rt_cam_ref"])) for n, p in poses.items())
    out, a = [], 0
    for size in window_sizes(len(tasks), opts.window, opts.window_overlap):
        stored = [t.frameset for t in tasks[a : a + size]]
        warm = list(range(max(ts.start, stored[0] - opts.window_overlap), stored[0]))
        out.append(dataclasses.replace(tasks[a], window=tuple(warm + stored), warmup=len(warm), poses=pose_items))
        a += size
    return out


def _exit_with(parent: int, first: Task | None) -> None:
    """Worker initializer: leave when the parent dies (a killed parent never closes the task queue); import
    and load what a task needs (_ready, with the run's first task or None); leave Ctrl-C to the parent (a
    terminal sends SIGINT to every process of the job: the parent stops the workers itself, executor)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _ready(first)

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


SCHEDULER_TIMEOUT_S = 10.0  # a Dask scheduler's address must answer within this (TCP connect, then Dask's handshake)


def check_execution(workers: int | None, scheduler: str | None) -> None:
    """OptionError for a bad --workers or --scheduler; ResourceError when nothing listens at a tcp:// address
    (checked before any output is written)."""
    if workers is not None and not 1 <= workers <= 1024:
        raise OptionError(f"--workers must be 1..1024, got {workers}")
    if scheduler is not None and not (re.fullmatch(r"local-dask:[1-9][0-9]{0,2}", scheduler) or "://" in scheduler):
        raise OptionError(f"--scheduler {scheduler!r}: expected local-dask:N or tcp://HOST:PORT")
    if scheduler is not None and scheduler.startswith("tcp://"):
        host, _, port = scheduler[len("tcp://") :].rpartition(":")
        if not port.isdigit() or not host:
            raise OptionError(f"--scheduler {scheduler!r}: expected tcp://HOST:PORT")
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=SCHEDULER_TIMEOUT_S).close()
        except OSError as e:
            raise ResourceError(
                f"--scheduler {scheduler}: no Dask scheduler answers there ({e.strerror or e}); start one with "
                "`dask scheduler` or check the address"
            ) from None


POLL_S = 0.25  # how often the parent, waiting for results, looks at the Ctrl-C flag


class Interrupt:
    """Ctrl-C while the parent waits for workers: SIGINT only sets a flag, which the waiting loops check every
    POLL_S and turn into a KeyboardInterrupt. The handler raises nothing itself: a KeyboardInterrupt raised
    while Python runs a weakref callback or a finaliser is dropped, with a traceback printed on stderr (seen
    under load)."""

    def __init__(self):
        self.flag = threading.Event()

    @contextlib.contextmanager
    def installed(self):
        if threading.current_thread() is not threading.main_thread():  # signals reach the main thread only
            yield self
            return

        def handler(signum, frame):
            self.flag.set()

        old = signal.signal(signal.SIGINT, handler)
        try:
            yield self
        finally:
            signal.signal(signal.SIGINT, old)

    def check(self) -> None:
        if self.flag.is_set():
            raise KeyboardInterrupt


def worker_count(workers: int | None, scheduler: str | None) -> int:
    """The workers a run plans for: `workers`, else N of a 'local-dask:N' scheduler, else this machine's cores
    (a remote scheduler's workers are not known before it answers)."""
    if workers:
        return workers
    if scheduler and scheduler.startswith("local-dask:"):
        return int(scheduler.partition(":")[2])
    return len(os.sched_getaffinity(0))


@contextlib.contextmanager
def executor(workers: int, scheduler: str | None, first: Task | None = None):
    """Yields (results(fn, items) -> iterator in completion order, description); workers are started and warm:
    imports done and, given the run's first task (a Task), its take and shared geometry loaded."""
    alone = scheduler is None and workers == 1  # one worker alone may run numba's kernels on every core (issue 12)
    with one_thread_env(numba=not alone, extra=WORKER_MALLOC_ENV), Interrupt().installed() as interrupt:
        with _local(workers, interrupt, first) if scheduler is None else _dask(scheduler, interrupt, first) as ex:
            yield ex


@contextlib.contextmanager
def _local(workers: int, interrupt: Interrupt, first: Task | None):
    """executor's local worker processes (spawn), stopped at once on Ctrl-C or an error. Their results'
    arrays come back through a file each (pipeline.handover), not the pool's pipe."""
    with (
        handover.results_folder() as folder,
        concurrent.futures.ProcessPoolExecutor(
            workers, multiprocessing.get_context("spawn"), initializer=_exit_with, initargs=(os.getpid(), first)
        ) as pool,
    ):
        starting = {pool.submit(os.getpid) for _ in range(workers)}  # returns once workers have started
        while starting:
            _, starting = concurrent.futures.wait(starting, POLL_S)
            interrupt.check()

        def results(fn, items):
            pending = {pool.submit(_spilled, fn, folder, x) for x in items}
            try:
                while pending:
                    done, pending = concurrent.futures.wait(pending, POLL_S, concurrent.futures.FIRST_COMPLETED)
                    interrupt.check()
                    for fut in done:
                        yield handover.load(fut.result())
            finally:
                for fut in pending:
                    fut.cancel()

        try:
            yield results, f"{workers} local worker process{'es' * (workers > 1)}"
        except BaseException:  # Ctrl-C or an error: the running tasks' results are not wanted
            _stop_workers(pool)
            raise


def _spilled(fn, folder: str, x):
    """In a worker: fn(x) with its results' arrays in a file in `folder` (pipeline.handover). A Dask worker on
    another machine has no such folder: its results are returned as they are, through Dask."""
    return handover.spill(fn(x), folder)


@contextlib.contextmanager
def _dask(scheduler: str, interrupt: Interrupt, first: Task | None):
    """executor's Dask client: a local cluster it starts (local-dask:N) or the scheduler at an address. Workers
    on this machine hand their results' arrays over through a file (pipeline.handover), the others through Dask."""
    import dask
    import distributed

    from .dask_setup import QUIET_CONFIG, WorkerSetup

    with contextlib.ExitStack() as stack:
        folder = stack.enter_context(handover.results_folder())  # removed after the cluster and client have gone
        target = scheduler
        if scheduler.startswith("local-dask:"):
            stack.enter_context(dask.config.set(QUIET_CONFIG))  # the nannies pass it on to their workers
            target = stack.enter_context(
                distributed.LocalCluster(
                    n_workers=worker_count(None, scheduler),
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
            )
        client = stack.enter_context(distributed.Client(target, timeout=f"{SCHEDULER_TIMEOUT_S}s"))
        client.register_plugin(WorkerSetup(first))  # every worker, also one that joins or restarts later

        def results(fn, items):
            futures = [client.submit(_spilled, fn, folder, x, pure=False) for x in items]
            ready = distributed.as_completed(futures)
            try:
                while not ready.is_empty():
                    interrupt.check()
                    batch = ready.next_batch(block=False)
                    if not batch:
                        time.sleep(POLL_S)
                    for fut in batch:
                        yield handover.load(fut.result())
                        fut.release()
            finally:
                client.cancel(futures)

        yield results, f"Dask cluster {client.scheduler.address} ({len(client.nthreads())} workers)"


def _stop_workers(pool: concurrent.futures.ProcessPoolExecutor) -> None:
    """End a pool's worker processes now, mid-task (shutdown alone waits for the running tasks)."""
    processes = list(getattr(pool, "_processes", {}).values())  # CPython's pool keeps them there (3.9-3.13)
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        proc.terminate()
    for proc in processes:
        proc.join(5)


def _logger(path) -> logging.Logger:
    """The run's log file, locked so that a second run on the same output refuses to start."""
    log = logging.getLogger("firerig.process")
    log.setLevel(logging.INFO)
    log.propagate = False
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    assert handler.stream is not None  # FileHandler opens its file unless delay=True
    try:
        fcntl.flock(handler.stream.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handler.close()
        raise OutputError(f"{path}: locked: another firerig process is writing this output") from None
    log.addHandler(handler)
    return log


def _compute(writer, tasks, workers, scheduler, logger, stats: dict, t_start: float, progress: bool) -> None:
    """Fan writer.todo out to the workers; store (and log) results as they arrive."""
    n = workers or min(len(os.sched_getaffinity(0)), len(writer.todo))
    todo = set(writer.todo)
    pending = [t for t in tasks if todo & set(range(t.index, t.index + max(len(t.window) - t.warmup, 1)))]
    with executor(n, scheduler, pending[0] if pending else None) as (results, where):
        stats["workers"], stats["startup_s"] = where, time.perf_counter() - t_start
        logger.info("started %s in %.1f s", where, stats["startup_s"])
        with tqdm(
            total=len(writer.times),
            initial=writer.resumed,
            unit="timestep",
            desc="process",
            file=sys.stderr,
            disable=not progress,
            dynamic_ncols=True,
        ) as bar:
            frameset = {}
            for t in tasks:
                for k, f in enumerate(t.window[t.warmup :] or (t.frameset,)):
                    frameset[t.index + k] = f
            for r in (x for batch in results(run_task, pending) for x in batch):
                if r["index"] not in todo:
                    continue  # a window's timestep stored before an interruption
                extra = {k: r[k] for k in ("velocity", "gains") if r.get(k) is not None}
                for j, q in writer.commit(r["index"], r["density"], r["blobs"], r["quality"], **extra):
                    stats["computed"] += 1
                    stats["task_s"] += q.get("task_seconds", 0.0)
                    bar.update()
                    logger.info(
                        "timestep %d (frameset %d): %s",
                        j,
                        frameset[j],
                        json.dumps({k: round(v, 6) for k, v in q.items()}),
                    )
            t_last = time.perf_counter()
    stats["shutdown_s"] = time.perf_counter() - t_last  # stopping the workers after the last result


def check_outputs(out, provenance: dict, log, force: bool) -> tuple[str, str]:
    """(log path, summary-plot path) of `out`, after refusing any of the three that is an input (the take,
    the models) or, without force, a file of another kind (capture.safeio)."""
    inputs = [
        provenance["take"],
        provenance["cameras_dir"],
        *(f"{provenance['cameras_dir']}/{n}.cameramodel" for n in provenance["camera_sha256"]),
    ]
    # an HDF5 file of another kind is DensityWriter's to refuse (resume semantics), a PNG or text file is ours
    check_output(
        out, inputs, "density file", force, same_kinds=("HDF5 file", "damaged HDF5 file", "take", "chessboard take")
    )
    log_path = log or f"{out}.log"
    check_log(log_path, inputs + [out])
    plot_path = str(pathlib.Path(out).with_suffix(".summary.png"))
    check_output(plot_path, inputs + [out, log_path], "PNG image", force)
    return log_path, plot_path


def _interrupted(logger, stats: dict, total: int, out) -> KeyboardInterrupt:
    """Ctrl-C: logged, and the KeyboardInterrupt the CLI prints, saying what was kept."""
    stored = stats.get("resumed", 0) + stats["computed"]
    logger.error("interrupted: %d of %d timesteps stored", stored, total)
    return KeyboardInterrupt(f"{stored} of {total} timesteps stored in {out}; run the same command again to resume")


def run(
    take,
    cameras,
    out,
    timesteps=None,
    preset="spacetime",
    options=None,
    workers=None,
    scheduler=None,
    force=False,
    log=None,
    progress=True,
    compress=True,
) -> dict:
    """Reconstruct (or finish reconstructing) timesteps `timesteps` (a slice of framesets, default all) of the
    take at `take` into the density file `out`, with the camera models of the folder `cameras`: `preset`
    (recon.presets) overridden by `options`; on `workers` local processes or a Dask `scheduler`
    ('local-dask:N' or an address). force: start over when the output's fingerprint differs; log: the log
    file (default out + '.log'); compress: Blosc (False: plain HDF5). Hasinoff (2002) Algorithm 2 per
    timestep, or recon.spacetime's windows.

    Returns a dict: log, computed and resumed (timesteps), plan_s (checks, hashes, poses and model selection
    before any task; geometry_s of it saving the cameras' geometry for the workers), startup_s, wall_s (after
    plan_s: startup_s, the tasks until the last result is stored, then shutdown_s stopping the workers),
    task_s (the computed timesteps' task_seconds summed: the workers' busy seconds), workers, complete,
    figures, plot (summary PNG).
    Bad inputs raise InputError / OptionError (one line, exit 2 from the CLI) before any output is written.
    """
    check_execution(workers, scheduler)
    n_workers = worker_count(workers, scheduler)
    t_plan = time.perf_counter()
    tasks, volume, times, provenance = plan(take, cameras, timesteps, preset, options, n_workers)
    log_path, plot_path = check_outputs(out, provenance, log, force)
    geometry = f"{out}.geometry"  # for the workers, removed at the end (shared_geometry)
    t_geometry = time.perf_counter()
    tasks = shared_geometry(tasks, geometry)
    stats: dict[str, Any] = {
        "log": log_path,
        "computed": 0,
        "startup_s": 0.0,
        "shutdown_s": 0.0,
        "task_s": 0.0,
        "workers": "none",
    }
    stats["geometry_s"] = time.perf_counter() - t_geometry
    stats["plan_s"] = time.perf_counter() - t_plan  # the parent's own start-up (for voxels: poses, model)
    logger = _logger(log_path)
    handler = logger.handlers[-1]
    t_start = time.perf_counter()
    try:
        writer = DensityWriter(out, volume, times, provenance, force, compress)
        stats["resumed"] = writer.resumed
        _log_start(logger, f"{take} -> {out}", len(times), preset, provenance, stats)
        try:
            if writer.todo:
                _compute(writer, tasks, workers, scheduler, logger, stats, t_start, progress)
        finally:
            stats["complete"] = writer.close()
        stats["wall_s"] = time.perf_counter() - t_start
        with open_h5(out) as f:
            stats["figures"] = read_figures(f)
        from .inspection import plot_summary

        with replacing(plot_path) as tmp:
            plot_summary(out, tmp)
        stats["plot"] = plot_path
        logger.info("done: %d computed, %d resumed, %.1f s", stats["computed"], stats["resumed"], stats["wall_s"])
    except KeyboardInterrupt:
        raise _interrupted(logger, stats, len(times), out) from None
    except BaseException as e:
        logger.error("failed: %s: %s", e.__class__.__name__, e)
        raise
    finally:
        shutil.rmtree(geometry, ignore_errors=True)
        logger.removeHandler(handler)
        handler.close()
    return stats


def _log_start(logger, what: str, n: int, preset: str, provenance: dict, stats: dict) -> None:
    logger.info(
        "process %s: %d timesteps, %d stored before, preset %s, parameters %s",
        what,
        n,
        stats["resumed"],
        preset,
        json.dumps(provenance["parameters"]),
    )
    logger.info(
        "planned in %.1f s (inputs checked and hashed%s; %.1f s the workers' camera geometry)",
        stats["plan_s"],
        ", poses and model" * ("poses" in provenance),
        stats["geometry_s"],
    )


def shared_geometry(tasks: list, folder: str) -> list:
    """Window tasks (method voxels) with the camera geometry they all need built once here and saved in
    `folder` for the workers (pipeline.reconstruct.share_window_geometry); a worker that cannot see the folder
    (a cluster without it on a shared filesystem) builds its own. Other tasks as they are."""
    if not tasks or not tasks[0].window:
        return tasks
    shutil.rmtree(folder, ignore_errors=True)
    os.makedirs(folder)
    try:
        share_window_geometry(tasks[0], folder)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return [dataclasses.replace(t, geometry=os.path.abspath(folder)) for t in tasks]
