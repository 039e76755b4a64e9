"""`firerig process --scheduler tcp://HOST:PORT` against a scheduler and workers started with Dask's own
commands (`dask scheduler`, `dask worker`) as separate processes on loopback, as on a cluster: the tasks
carry paths (the workers read the take themselves), a worker killed with SIGKILL mid-run costs only its
task, which is recomputed elsewhere, and the density file equals a local run's bit for bit."""

import os
import pathlib
import pickle
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from bench.pipeline import grow_take
from pipeline.cli import main
from pipeline.process import plan
from pipeline.workers import WORKER_MALLOC_ENV
from tests.test_pipeline import assert_same_data, process_argv

distributed = pytest.importorskip("distributed")

ROOT = pathlib.Path(__file__).resolve().parents[1]
DASK = pathlib.Path(sys.executable).with_name("dask")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def take4(sim_take, tmp_path_factory):
    """(take of 4 framesets (the fixture's 2, twice), cameras)."""
    take, cams = sim_take
    out = tmp_path_factory.mktemp("dask") / "take4.h5"
    grow_take(take, out, 2)
    return out, cams


@pytest.fixture
def cluster():
    """(address, {worker name: Popen}) of `dask scheduler` and two `dask worker` processes (one thread each,
    no nanny: a killed worker stays dead)."""
    addr = f"tcp://127.0.0.1:{_free_port()}"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    env.update(WORKER_MALLOC_ENV)  # as docs/batch.md gives it to `dask worker`
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
    procs = [
        subprocess.Popen(
            [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", addr.rsplit(":", 1)[1], "--no-dashboard"],
            **quiet,
        )
    ]
    workers = {}
    for name in ("w0", "w1"):
        cmd = [str(DASK), "worker", addr, "--nthreads", "1", "--no-nanny", "--no-dashboard", "--name", name]
        workers[name] = subprocess.Popen(cmd, **quiet)
    procs += workers.values()
    try:
        with distributed.Client(addr, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield addr, workers
    finally:
        for p in procs:
            p.kill()
            p.wait()


def _processing_counts(dask_scheduler) -> dict:
    """key -> how many times the scheduler sent it to a worker (transitions into 'processing')."""
    counts: dict = {}
    for t in dask_scheduler.transition_log:
        if t.finish == "processing":
            counts[t.key] = counts.get(t.key, 0) + 1
    return counts


def test_tasks_carry_paths_not_frames(take4):
    take, cams = take4
    tasks, *_ = plan(take, cams, None, "fast")
    assert len(tasks) == 4 and all(t.take == str(take) for t in tasks)
    assert max(len(pickle.dumps(t)) for t in tasks) < 10_000 < take.stat().st_size // 100


def test_dask_commands_with_a_worker_killed_mid_run_give_the_local_file(take4, cluster, tmp_path):
    take, cams = take4
    addr, workers = cluster
    assert main(process_argv(take, cams, tmp_path / "local.h5", "--workers", "2")) == 0
    killed: dict = {}

    def kill_w1_once_it_computes():
        with distributed.Client(addr, timeout="30s") as c:
            names = {a: w["name"] for a, w in c.scheduler_info()["workers"].items()}
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not killed:
                busy = {names.get(a) for a, keys in c.processing().items() if keys}
                if "w1" in busy:
                    time.sleep(0.5)  # inside its task
                    killed["keys"] = c.processing().get(next(a for a, n in names.items() if n == "w1"), ())
                    workers["w1"].send_signal(signal.SIGKILL)
                time.sleep(0.05)

    killer = threading.Thread(target=kill_w1_once_it_computes)
    killer.start()
    rc = main(process_argv(take, cams, tmp_path / "dask.h5", "--scheduler", addr))
    killer.join()
    assert rc == 0 and killed.get("keys"), "w1 was never seen computing"
    assert workers["w1"].wait(timeout=10) == -signal.SIGKILL
    with distributed.Client(addr, timeout="30s") as c:
        counts = c.run_on_scheduler(_processing_counts)
    lost = set(killed["keys"])
    assert len(counts) == 4 and all(counts[k] == 2 for k in lost)  # the killed worker's task, sent again
    assert all(n == 1 for k, n in counts.items() if k not in lost)  # nothing else was recomputed
    assert_same_data(tmp_path / "local.h5", tmp_path / "dask.h5")


FAULTS = """
import resource, sys
import numpy as np
if sys.argv[1] == "setup":
    from pipeline.workers import ready

    ready()
keep = [np.ones(2_000_000) for _ in range(3)]
for _ in range(5):
    np.ones(2_000_000).sum()  # the heap grown to its working size
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(50):
    np.ones(2_000_000).sum()  # a 16 MB temporary, as the solvers make
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def test_worker_setup_undoes_the_nanny_malloc_setting():
    """Under Dask's nanny variable MALLOC_TRIM_THRESHOLD_=65536 each large temporary costs its pages in
    faults again; a worker set up by pipeline.workers.ready (the Dask plugin runs it) reuses them."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MALLOC_TRIM_THRESHOLD_": "65536"}
    faults = {
        how: int(subprocess.run([sys.executable, "-c", FAULTS, how], env=env, capture_output=True, text=True).stdout)
        for how in ("bare", "setup")
    }
    assert faults["bare"] > 50 * 100  # every temporary faults its pages in again (330 a temporary here)
    assert faults["setup"] < faults["bare"] / 20
