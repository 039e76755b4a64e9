"""`firerig process` interrupted by Ctrl-C (SIGINT to the whole job, as a terminal sends it) stops its
workers at once, keeps what it stored and says so; a --scheduler address where nothing listens is refused
in one line before any output exists."""

import os
import re
import signal
import socket
import subprocess
import sys
import time

import h5py
import hdf5plugin  # noqa: F401

from bench.pipeline import grow_take
from pipeline.cli import main
from tests.test_pipeline import one_line_error, process_argv

from .conftest import ROOT


def _stored_lines(log) -> int:
    return open(log).read().count(" INFO timestep ") if os.path.exists(log) else 0


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def test_ctrl_c_stops_the_workers_keeps_what_was_stored_and_resumes(sim_take, tmp_path):
    take, cams = sim_take
    long = tmp_path / "take8.h5"
    grow_take(take, long, 4)  # 8 framesets: far more work than the interrupt leaves time for
    out = tmp_path / "d.h5"
    argv = process_argv(long, cams, out, "--workers", "2")
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", *argv],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: the signal reaches the parent and its workers
        env={**os.environ, "PYTHONFAULTHANDLER": "1"},  # SIGABRT: every thread's stack on stderr
    )
    try:
        while _stored_lines(f"{out}.log") == 0 and proc.poll() is None:
            time.sleep(0.05)
        seen = _stored_lines(f"{out}.log")
        os.killpg(proc.pid, signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:  # say where it waits, then fail
            os.kill(proc.pid, signal.SIGABRT)
            stacks = proc.communicate(timeout=30)[1]
            raise AssertionError(f"no exit 120 s after Ctrl-C; its stacks:\n{stacks}") from None
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    said = r"firerig: interrupted: (\d) of 8 timesteps stored in (.+); run the same command again to resume"
    m = re.fullmatch(said, lines[-1])
    assert m and m.group(2) == str(out), lines
    k = int(m.group(1))
    # the workers were stopped mid-task: at most the results already on their way (one per worker) came in
    assert 1 <= seen <= k <= seen + 2 < 8
    for _ in range(200):  # every worker of the job has exited (count-based: polled, no time bound)
        if not _group_alive(proc.pid):
            break
        time.sleep(0.05)
    assert not _group_alive(proc.pid)
    with h5py.File(out) as f:
        assert not f.attrs["complete"] and int(f["done"][()].sum()) == k
    assert main(argv) == 0  # the same command resumes and finishes
    with h5py.File(out) as f:
        assert f.attrs["complete"] and int(f["done"][()].sum()) == 8


def test_a_scheduler_address_where_nothing_listens_is_one_line_before_any_output(sim_take, tmp_path, capsys):
    take, cams = sim_take
    with socket.socket() as s:  # a port nothing listens on: bound, never listened to, then released
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "d.h5"
    assert main(process_argv(take, cams, out, "--scheduler", f"tcp://127.0.0.1:{port}")) == 2
    one_line_error(capsys, f"--scheduler tcp://127.0.0.1:{port}: no Dask scheduler answers there")
    assert not out.exists() and not (tmp_path / "d.h5.log").exists()
    assert main(process_argv(take, cams, out, "--scheduler", "tcp://nohost")) == 2
    one_line_error(capsys, "expected tcp://HOST:PORT")
