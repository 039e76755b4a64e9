"""pipeline.handover: a worker's result arrays reach the parent through a file, whole and only once."""

import os
import subprocess
import sys

import numpy as np

from pipeline import handover


def _results():
    rng = np.random.default_rng(0)
    return [
        {
            "index": k,
            "density": rng.random((6, 8, 10), dtype=np.float32) + k,
            "velocity": rng.random((40, 32, 16, 3)).astype(np.float32),
            "gains": {"cam0": 1.0},
            "small": np.arange(5.0),
        }
        for k in range(3)
    ]


def test_spilled_arrays_come_back_equal_and_their_file_is_removed(tmp_path):
    results = _results()
    spilled = handover.spill(results, str(tmp_path))
    files = sorted(p.name for p in tmp_path.iterdir())
    assert len(files) == 1 and not files[0].endswith(".part")  # one file per spill, renamed when whole
    assert all(isinstance(r["velocity"], handover.Spilled) for r in spilled)
    assert all(isinstance(r["small"], np.ndarray) for r in spilled)  # below MIN_BYTES: pickled as before
    assert isinstance(results[0]["velocity"], np.ndarray)  # the worker's own results are not changed
    back = handover.load(spilled)
    assert list(tmp_path.iterdir()) == []
    for a, b in zip(results, back):
        assert a.keys() == b.keys() and a["index"] == b["index"] and a["gains"] == b["gains"]
        for k in ("density", "velocity", "small"):
            assert b[k].dtype == a[k].dtype and b[k].shape == a[k].shape
            np.testing.assert_array_equal(b[k], a[k])
    back[0]["velocity"][0, 0, 0] = -1.0  # copy-on-write: the parent may change what it got
    assert back[0]["velocity"][0, 0, 0, 0] == -1.0


def test_results_without_big_arrays_or_not_results_pass_unchanged(tmp_path):
    small = [{"index": 0, "density": np.zeros(3)}]
    assert handover.spill(small, str(tmp_path)) is small
    assert handover.spill(("usage", 1.5), str(tmp_path)) == ("usage", 1.5)
    assert handover.load(("usage", 1.5)) == ("usage", 1.5)
    assert list(tmp_path.iterdir()) == []


def test_results_that_cannot_be_written_there_pass_unchanged(tmp_path):
    results = _results()
    assert handover.spill(results, str(tmp_path / "missing")) is results  # as a full /dev/shm would
    assert list(tmp_path.iterdir()) == []


def test_a_killed_runs_folder_is_removed_by_the_next_run_and_each_run_removes_its_own():
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    with handover.results_folder() as first:
        base = os.path.dirname(first)
        stale = os.path.join(base, f"{handover.PREFIX}{dead.pid}-abc123")
        os.makedirs(stale)
        open(os.path.join(stale, "x.part"), "wb").close()
        with handover.results_folder() as second:
            assert os.path.isdir(second) and second != first
            assert os.path.isdir(first)  # a living run's folder is left alone
            assert not os.path.exists(stale)
        assert not os.path.exists(second)
    assert not os.path.exists(first)


def test_a_worker_spills_where_the_clients_folder_exists_and_returns_arrays_elsewhere(tmp_path):
    """pipeline.process._spilled, as local and Dask workers run it: the client's folder on this machine gets
    the file; a Dask worker on another machine, where that folder does not exist, returns the arrays."""
    from pipeline.process import _spilled

    here = _spilled(lambda k: _results(), str(tmp_path), 0)
    assert isinstance(here[0]["velocity"], handover.Spilled) and len(list(tmp_path.iterdir())) == 1
    elsewhere = _spilled(lambda k: _results(), str(tmp_path / "the-clients-folder"), 0)
    assert isinstance(elsewhere[0]["velocity"], np.ndarray) and not (tmp_path / "the-clients-folder").exists()
    handover.load(here)
