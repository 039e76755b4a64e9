"""Drop detection and frameset assembly (injected frames), and the recorder against 3 real
arv-fake-gv-camera-0.8 simulators on loopback: software trigger, free-run, parts of a take."""

from __future__ import annotations

import re
import time

import h5py
import hdf5plugin  # noqa: F401  (reads lz4 frames)
import numpy as np
import pytest

from capture.base import Frame
from capture.sync import DropDetector, FramesetAssembler
from pipeline.cli import main


def frame(fid, ts=0, status="ok", host=0):
    return Frame(np.zeros((2, 2), np.uint8), ts, host, fid, status)


@pytest.mark.parametrize(
    "backend,ids,lost,seqs",
    [
        ("aravis", [65534, 65535, 1, 2], 0, [0, 1, 2, 3]),  # the GigE wrap skips 0
        ("aravis", [65534, 65535, 3], 2, [0, 1, 4]),  # ids 1 and 2 lost across the wrap
        ("sim", [65535, 0, 2], 1, [0, 1, 3]),  # the simulator wraps at 65536
        ("v4l2", [7, 8, 11], 2, [0, 1, 4]),  # plain sequence numbers
        ("aravis", [10, -1, 12, 13], 0, [0, 1, 2, 3]),  # an unknown id (failed buffer) is the frame between
        ("aravis", [10, 11, 11], 0, [0, 1, 2]),  # a repeat is not a loss
    ],
)
def test_frame_id_gaps(backend, ids, lost, seqs):
    d = DropDetector(backend)
    assert [d.add(frame(i, status="incomplete" if i < 0 else "ok")) for i in ids] == seqs
    assert d.counts.lost == lost and d.counts.frames == len(ids)
    assert d.counts.incomplete == ids.count(-1) and d.counts.out_of_order == (
        backend == "aravis" and ids[-1] == ids[-2]
    )


def test_timestamp_gaps_and_incomplete_buffers():
    d = DropDetector("aravis", period_ns=10_000_000)
    ts = [0, 10, 20, 50, 60, 74, 84]  # 20->50: two frames missing with consecutive ids; 74 is jitter
    for i, t in enumerate(ts):
        d.add(frame(i + 1, (t + 1) * 1_000_000, "incomplete" if i == 4 else "ok"))
    d.add(frame(9, 105_000_000))  # the id gap (8 lost) explains the 20 ms: not counted twice
    c = d.counts
    assert (c.timestamp_gaps, c.lost, c.incomplete, c.dropped) == (2, 1, 1, 4)
    software = DropDetector("aravis", period_ns=None)  # triggered: no period, no timestamp check
    for i, t in enumerate(ts):
        software.add(frame(i + 1, (t + 1) * 1_000_000))
    assert software.counts.dropped == 0


def test_assembler_by_index_marks_the_missing_and_stops_waiting_for_a_lost_camera():
    asm = FramesetAssembler(["a", "b", "c"], window=0, stale=100)
    out = []
    for k in range(3):
        for n in "abc":
            if not (n == "b" and k == 1):  # b lost frame 1
                out += asm.add(n, k, k, frame(k, host=k))
    assert [sorted(fs.indices) for fs in out] == [["a", "b", "c"], ["a", "c"], ["a", "b", "c"]]
    out = asm.add("a", 3, 3, frame(3)) + asm.add("c", 3, 3, frame(3))
    assert out == []  # b may still come
    out = asm.camera_done("b", lost=True)
    assert [(fs.key, sorted(fs.indices)) for fs in out] == [(3, ["a", "c"])]
    assert asm.add("a", 1, 9, frame(1)) == [] and asm.late == 1


def test_assembler_by_timestamp_window_and_edges():
    ms = 1_000_000
    asm = FramesetAssembler(["a", "b"], window=5 * ms, stale=1000 * ms)
    out = []
    for t in range(0, 100, 20):  # b starts 2 frames late and stops 1 early; 3 ms apart
        out += asm.add("a", t * ms, t // 20, frame(0, host=t * ms))
        if 40 <= t < 80:
            out += asm.add("b", (t + 3) * ms, t // 20, frame(0, host=(t + 3) * ms))
    out += asm.camera_done("a", lost=False) + asm.camera_done("b", lost=False) + asm.finish()
    assert [fs.key for fs in out] == [40 * ms, 60 * ms] and asm.edge == 3
    assert all(fs.spread_ns("host") == 3 * ms and fs.timestamp_ns("host") == fs.key for fs in out)


def test_assembler_keeps_every_frameset_within_the_window():
    """Any two frames of a frameset are at most `window` apart, not each within `window` of the first: a
    camera 35 ms early and one 45 ms late (window 50 ms) are not one frameset (a free-run start seen in a
    fresh clone's make test)."""
    ms = 1_000_000
    asm = FramesetAssembler(["a", "b", "c"], window=50 * ms, stale=1000 * ms)
    out = []
    for k, (a, b, c) in enumerate([(100, 145, 65), (200, 202, 198), (300, 302, 298)]):
        for n, t in zip("abc", (a, b, c)):
            out += asm.add(n, t * ms, k, frame(k, host=t * ms))
    out += asm.finish()
    assert all(fs.spread_ns("host") <= 50 * ms for fs in out)
    assert [sorted(fs.indices) for fs in out] == [["a", "b"], ["a", "b", "c"], ["a", "b", "c"]]
    assert asm.edge == 1  # c's early frame: b had not started then, so it is in no frameset (but recorded)


# -- against the real library ----------------------------------------------------------------------------
from tests import aravis_sim  # noqa: E402
from tests.aravis_sim import fake_rig_text, gige_frame_gap  # noqa: E402

sims = aravis_sim.sims  # the module-scoped pytest fixture, bound here so the tests below can request it


def record(tmp_path, sims, *args, mode="software", rate=20.0, name="take.h5", **rig):
    rig_path = tmp_path / f"{mode}.toml"
    rig_path.write_text(fake_rig_text(sims, mode=mode, rate_hz=rate, **rig))
    out = tmp_path / name
    return main(["record", str(rig_path), "-o", str(out), *args]), out


def consecutive(f, part="cameras"):
    for n in f["framesets"].attrs["cameras"]:
        ids = f[f"{part}/{n}/frame_id"][()]
        assert [gige_frame_gap(a, b) for a, b in zip(ids, ids[1:])] == [1] * (len(ids) - 1), (n, ids)
        assert not f[f"{part}/{n}/status"][()].any()


def test_software_trigger_three_cameras(sims, tmp_path, capsys):
    png = tmp_path / "preview.png"
    rc, out = record(tmp_path, sims, "--frames", "24", "--compress", "lz4", "--preview", str(png))
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "framesets: 24, 0 missing a camera" in err and "host skew median" in err and "fps" in err
    with h5py.File(out) as f:
        assert f.attrs["complete"] and f.attrs["stopped"] == "done"
        idx = f["framesets/index"][()]
        np.testing.assert_array_equal(idx, np.repeat(np.arange(24)[:, None], 3, axis=1))
        consecutive(f)
        assert f["cameras/cam0/frames"].shape == (24, 96, 128) and f["cameras/cam1/frames"][5].any()
        assert "32001" in f["cameras/cam0/frames"]._filters  # Blosc
        skew = f["framesets/skew_ns"][()]
        assert f["framesets"].attrs["clock"] == "host" and np.all((skew >= 0) & (skew < 0.5e9))
        ts = f["framesets/timestamp_ns"][()]
        assert np.all(np.diff(ts) > 0)
    from PIL import Image

    assert Image.open(png).size == (2 * 128, 2 * 96)  # a 2x2 grid of the three cameras


def test_free_run_timestamp_matching(sims, tmp_path, capsys):
    rc, out = record(tmp_path, sims, "--seconds", "2", "--allow-drops", mode="free-run", rate=10.0)
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "free-run, framesets by timestamp, host clock" in err and "PTP cam0 not offered" in err
    with h5py.File(out) as f:
        consecutive(f)
        idx = f["framesets/index"][()]
        assert 15 <= len(idx) <= 25 and f.attrs["stopped"] == "duration"
        skew = f["framesets/skew_ns"][()]
        assert np.all(skew[skew >= 0] <= 50e6)  # within half a period
        for c, n in enumerate(f["framesets"].attrs["cameras"]):
            got = idx[idx[:, c] >= 0, c]
            assert np.all(np.diff(got) >= 1)
            # a frameset misses this camera only where its timestamps skip a slot (the simulator under load)
            # (a short interval, like the simulator's first one after AcquisitionStart, skips nothing)
            skipped = np.clip(np.round(np.diff(f[f"cameras/{n}/timestamp_ns"][()]) / 1e8) - 1, 0, None)
            assert (idx[:, c] < 0).sum() <= skipped.sum() + 1


def test_background_part_added_to_a_take(sims, tmp_path, capsys):
    assert record(tmp_path, sims, "--frames", "4")[0] == 0
    rc, out = record(tmp_path, sims, "--frames", "3", "--part", "background")
    assert rc == 0, capsys.readouterr().err
    from capture.recording import Take

    with Take(out) as take:
        assert take.n_framesets == 4 and take.complete
        assert take.background("cam2").shape == (96, 128)
    with h5py.File(out) as f:
        assert f["background/cam0"].shape == (3, 96, 128) and f["cameras/cam0/frames"].shape[0] == 4
        assert f["parts/background"].attrs["complete"] and f["parts/background/framesets/index"].shape == (3, 3)
        ids = f["parts/background/cameras/cam1/frame_id"][()]
        assert [gige_frame_gap(a, b) for a, b in zip(ids, ids[1:])] == [1, 1]
    capsys.readouterr()
    assert record(tmp_path, sims, "--frames", "3", "--part", "background")[0] == 2
    assert "already holds part 'background'" in capsys.readouterr().err


def test_a_disk_that_cannot_keep_up_drops_loudly_with_bounded_queues(sims, tmp_path, capsys, monkeypatch):
    """A writer slower than the cameras: the bounded queues fill, the recorder says so, counts the frames it
    had to drop, keeps every frame it did queue, and exits 1 (frames were lost)."""
    from capture import recording

    slow = recording.RecordingWriter.append

    def append(self, *a, **k):
        time.sleep(0.05)  # a 20 frames/s disk against 3 cameras at 50 frames/s
        return slow(self, *a, **k)

    monkeypatch.setattr(recording.RecordingWriter, "append", append)
    rc, out = record(tmp_path, sims, "--seconds", "2", "--queue-mb", "0.01", mode="free-run", rate=50.0)
    err = capsys.readouterr().err
    assert rc == 1 and "the disk cannot keep up" in err and "frames dropped" in err
    queued = [int(m) for m in re.findall(r"queue (\d+)\)", err)]
    assert sum(queued) > 0
    with h5py.File(out, "r") as f:
        assert f.attrs["complete"]
        written = sum(f[f"cameras/{n}/frames"].shape[0] for n in f["framesets"].attrs["cameras"])
    assert 0 < written < 3 * 50 * 2  # far fewer than delivered: the queues stayed bounded


class _SlowTriggeredCamera:
    """A software-triggered camera that needs 0.3 s per frame (like the simulator rendering a flame)."""

    backend = "sim"

    def __init__(self, name):
        self.name, self.pending, self.next = name, [], 0

    def start(self):
        pass

    def trigger(self):
        self.pending.append(self.next)
        self.next += 1

    def grab(self, timeout_s=1.0):
        from capture.base import CaptureTimeout, Frame

        if not self.pending:
            time.sleep(0.01)
            raise CaptureTimeout("no trigger")
        time.sleep(0.3)
        t = self.pending.pop(0)
        return Frame(np.full((4, 4), t, np.uint8), t * 10_000_000, time.time_ns(), t)

    def counters(self):
        return {}

    def stop(self):
        pass

    def close(self):
        pass


def test_slow_cameras_answer_every_queued_trigger(tmp_path):
    """Triggers outpace a slow camera (3 periods of waiting, then the next fires): the recorder keeps
    grabbing until every trigger has its frame, so a 3-frameset take holds 3 framesets and no drop."""
    from capture.recorder import Recorder, SyncConfig
    from capture.recording import RecordingWriter

    cams = [_SlowTriggeredCamera("a"), _SlowTriggeredCamera("b")]
    sync = SyncConfig.from_rig({"mode": "software", "frame_rate_hz": 100.0, "lost_after_s": 5.0}, False)

    def open_writer(shapes):
        return RecordingWriter(tmp_path / "t.h5", "", shapes)

    summary = Recorder(cams, open_writer, sync, frames=3).run()
    assert summary.framesets == 3 and summary.dropped == 0 and not summary.lost_cameras
    with h5py.File(tmp_path / "t.h5") as f:
        np.testing.assert_array_equal(f["cameras/a/frame_id"][()], [0, 1, 2])
