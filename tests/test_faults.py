"""Faults, against real arv-fake-gv-camera-0.8 simulators: the recorder killed with SIGKILL, a camera
killed mid-take, the disk filling up (a 2 MB tmpfs, and an injected ENOSPC), a wrong address and an
unsupported pixel format."""

from __future__ import annotations

import errno
import os
import re
import signal
import subprocess
import sys
import threading
import time

import h5py
import numpy as np
import pytest

from bench.capture import fake_rig_text
from pipeline.cli import main
from tests import aravis_sim
from tests.aravis_sim import port_free, simulators

sims = aravis_sim.sims  # the module-scoped pytest fixture, bound here so the tests below can request it

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def rig_file(tmp_path, sims, **kw):
    p = tmp_path / "rig.toml"
    p.write_text(fake_rig_text(sims, **kw))
    return str(p)


def kill_after_three_flushes(proc):
    """SIGKILL `proc` once its progress line reported three flushes; (frames saved per flush, stderr)."""
    err, saved = b"", []
    os.set_blocking(proc.stderr.fileno(), False)
    deadline = time.monotonic() + 20
    while len(saved) < 3 and time.monotonic() < deadline:
        time.sleep(0.1)
        err += proc.stderr.read() or b""
        saved = [int(n) for n in re.findall(rb"saved (\d+)", err)]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return saved, err


def test_sigkill_leaves_a_readable_file_with_every_flushed_frame(tmp_path):
    with simulators(3) as fakes:  # its own: a killed client holds a simulator's control for a while
        rig, out = rig_file(tmp_path, fakes, mode="free-run", rate_hz=20.0), tmp_path / "take.h5"
        proc = subprocess.Popen(
            [sys.executable, "-m", "pipeline.cli", "record", rig, "--seconds", "60", "-o", str(out)],
            cwd=ROOT,
            stderr=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
        )
        saved, err = kill_after_three_flushes(proc)
    assert len(saved) >= 3 and saved[-1] > 0, err.decode(errors="replace")
    with pytest.raises(OSError, match="h5clear"):
        h5py.File(out, "r")  # HDF5 refuses a plain open of a file a SWMR writer left open ...
    with h5py.File(out, "r", swmr=True) as f:  # ... and a SWMR reader opens it as it stands
        assert not f.attrs["complete"] and f.attrs["stopped"] == "recording"
        n = [f[f"cameras/cam{i}/frame_id"].shape[0] for i in range(3)]
        assert sum(n) >= saved[-1]
        for i in range(3):
            assert f[f"cameras/cam{i}/frames"].shape[0] >= n[i]
            assert f[f"cameras/cam{i}/frames"][n[i] - 1].any()  # the pixels, not just the columns
        idx = f["framesets/index"][()]
        assert len(idx) > 0 and np.all(idx < np.array(n))


@pytest.mark.timeout(300)  # record --seconds 4.5 must end on its own, a lost camera or not
def test_a_camera_killed_mid_take(tmp_path, capsys):
    with simulators(3) as fakes:
        rig, out = rig_file(tmp_path, fakes, mode="software", rate_hz=10.0), tmp_path / "take.h5"

        def kill_when_recording():
            while not out.exists():
                time.sleep(0.05)
            time.sleep(1.0)
            fakes[1].proc.kill()

        threading.Thread(target=kill_when_recording, daemon=True).start()
        rc = main(["record", rig, "--seconds", "4.5", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert re.search(r"firerig: record: camera cam1 stopped delivering \(no frame for 2\.\d s", err), err
    assert "LOST" in err
    with h5py.File(out) as f:
        assert f.attrs["complete"]
        idx = f["framesets/index"][()]
        n1 = f["cameras/cam1/frames"].shape[0]
        assert 5 <= n1 <= 15 and np.all(idx[:n1, 1] == np.arange(n1))  # cam1 until it died ...
        assert np.all(idx[n1:, 1] == -1) and len(idx) - n1 >= 10  # ... then marked missing
        assert np.all(idx[:, [0, 2]] == np.arange(len(idx))[:, None])  # the others kept recording


def test_disk_full_stops_cleanly(sims, tmp_path, capsys):
    small = tmp_path / "small"
    small.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(small)]).returncode:
        pytest.skip("cannot mount a tmpfs")
    try:
        rig, out = rig_file(tmp_path, sims, mode="free-run", rate_hz=20.0, roi=(0, 0, 256, 256)), small / "take.h5"
        assert main(["record", rig, "--seconds", "20", "-o", str(out)]) == 1
        err = capsys.readouterr().err
        assert "record: disk full: stopped after" in err and "the disk is full: the take stopped early" in err
        with h5py.File(out, "r") as f:  # closed cleanly: a plain open works
            assert f.attrs["stopped"] == "disk full" and f.attrs["complete"]
            n = f["cameras/cam0/frame_id"].shape[0]
            assert n > 3 and f["cameras/cam0/frames"].shape[0] == n and len(f["framesets/index"]) > 0
            assert n < 20 * 20  # stopped early: 20 s at 20 Hz would be 400 frames
    finally:
        subprocess.run(["umount", str(small)], check=False)


def test_injected_enospc_stops_cleanly(sims, tmp_path, capsys, monkeypatch):
    from capture.recording import RecordingWriter

    append, calls = RecordingWriter.append, []

    def failing_append(self, name, frame):
        calls.append(name)
        if len(calls) > 12:
            raise OSError(errno.ENOSPC, "No space left on device")
        return append(self, name, frame)

    monkeypatch.setattr(RecordingWriter, "append", failing_append)
    rig, out = rig_file(tmp_path, sims, mode="software", rate_hz=20.0), tmp_path / "take.h5"
    assert main(["record", rig, "--frames", "50", "-o", str(out)]) == 1
    assert "disk full: stopped after 12 frames (No space left on device)" in capsys.readouterr().err
    with h5py.File(out) as f:
        assert f.attrs["stopped"] == "disk full" and sum(f[f"cameras/cam{i}/frames"].shape[0] for i in range(3)) == 12


@pytest.mark.parametrize("kind", ["address", "pixel_format"])
def test_bad_camera_is_one_line_and_exit_2(sims, tmp_path, capsys, kind):
    if kind == "address":
        address = next(f"127.0.0.{i}" for i in range(250, 200, -1) if port_free(f"127.0.0.{i}"))
        rig, needle = (
            rig_file(tmp_path, [sims[0], type(sims[0])(address, "x", None)]),
            f"no camera answers at '{address}'",
        )
    else:
        rig, needle = (
            rig_file(tmp_path, sims, pixel_format="Mono12"),
            "camera cam0: pixel format 'Mono12' is not offered",
        )
    assert main(["record", rig, "--frames", "3", "-o", str(tmp_path / "t.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("firerig: error:") and needle in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "t.h5").exists()
