"""The recorder: one grab thread per camera, a bounded queue per camera, one writer (the calling thread).

    grab thread (per camera) --Frame, seq--> bounded queue --> writer: RecordingWriter.append,
    (software trigger thread fires every camera)                FramesetAssembler -> /framesets,
                                                                 flush, progress line, preview PNG

- Grab threads never block on the disk: a full queue drops the frame, counts it (queue_drops) and says
  that the disk cannot keep up. They number frames (sync.DropDetector) before queueing, so queue drops are
  not mistaken for camera drops.
- Software trigger: the trigger thread fires trigger() on every live camera, then the next one once every
  camera answered (or 3 periods passed) and not before 1/frame_rate. Frame 0 of every camera is trigger 0.
- A camera that delivers nothing for ``lost_after_s`` (while it should) is lost: the others keep recording,
  its framesets are marked -1 and the summary says so.
- Disk full (``recording.DiskFull`` before the disk runs out, or ENOSPC): the take stops cleanly.
- Live view (``live``, a capture.live.LiveState): the writer thread publishes a small snapshot (counters,
  each camera's latest frame strided down) every ``live.interval_s``; readers never touch the recorder.
  ``request_stop(reason)`` ends the take as its target would (the file complete).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
import os
import queue
import statistics
import threading
import time
from typing import Any

import numpy as np

from .base import Camera, CaptureError, CaptureTimeout, Frame
from .live import thumbnail
from .recording import RecordingWriter, is_disk_full
from .rig import RigError
from .sync import DropCounts, DropDetector, FramesetAssembler

log = logging.getLogger(__name__)
COUNTER_KEYS = ("n_failures", "n_underruns", "n_timeouts", "n_missing_packets", "n_resent_packets")


@dataclasses.dataclass
class SyncConfig:
    """How frames become framesets: mode (rig [sync] mode), match "index" (trigger index) or "timestamp",
    clock "host" or "device" (the timestamps matched and stored), window_ns (timestamp match tolerance,
    default half a period).

    Software trigger matches by index (firerig fires every trigger, frame k answers trigger k). Hardware
    trigger and free-run match by timestamp: a trigger generator already running when recording starts
    may give one camera its first frame a trigger later (or earlier) than the others, which an index match
    would pair with the wrong frames; the timestamps, on device clocks when they agree (PTP locked or
    simulated) and else on the host clock, place each frame in its trigger's frameset."""

    mode: str = "free-run"
    frame_rate_hz: float = 30.0
    match: str = "timestamp"
    clock: str = "host"
    window_ns: float | None = None
    lost_after_s: float = 2.0

    @property
    def period_ns(self) -> float:
        return 1e9 / self.frame_rate_hz

    @classmethod
    def from_rig(cls, sync: dict, device_clock_ok: bool) -> SyncConfig:
        """From a rig's [sync] table: mode, frame_rate_hz, match, clock, window_ms, lost_after_s."""
        mode = sync.get("mode", "free-run")
        match = sync.get("match", "index" if mode == "software" else "timestamp")
        clock = sync.get("clock", "device" if device_clock_ok else "host")
        if match not in ("index", "timestamp") or clock not in ("host", "device"):
            raise RigError(f"[sync] match must be index or timestamp ({match!r}), clock host or device ({clock!r})")
        window = sync.get("window_ms")
        return cls(
            mode,
            float(sync.get("frame_rate_hz", 30.0)),
            match,
            clock,
            None if window is None else float(window) * 1e6,
            float(sync.get("lost_after_s", 2.0)),
        )


@dataclasses.dataclass
class CameraReport:
    name: str
    counts: DropCounts
    written: int = 0
    fps: float = 0.0
    counters: dict = dataclasses.field(default_factory=dict)
    lost: str | None = None  # why the camera stopped delivering, None if it did not


@dataclasses.dataclass
class RecordSummary:
    cameras: dict  # name -> CameraReport
    framesets: int = 0
    incomplete_framesets: int = 0  # framesets with a camera missing (-1)
    missing_frames: int = 0  # -1 cells in /framesets/index
    late: int = 0  # frames written after their frameset had gone (in no frameset)
    edge: int = 0  # framesets left out at the start and end, before every camera streamed or after one stopped
    skew_ns: dict = dataclasses.field(default_factory=dict)  # "host"/"device" -> (median, max)
    seconds: float = 0.0
    bytes_written: int = 0
    stopped: str = "done"  # done | duration | disk full | interrupted | error
    message: str = ""

    @property
    def dropped(self) -> int:
        """Frames the cameras dropped (framesets missing a camera are counted apart)."""
        return sum(r.counts.dropped for r in self.cameras.values())

    def failed(self, allow_drops: bool = False) -> bool:
        """A lost camera, a full disk, or (unless allowed) dropped frames or incomplete framesets."""
        return bool(
            self.lost_cameras
            or self.stopped in ("disk full", "error")
            or not allow_drops
            and (self.dropped or self.missing_frames)
        )

    @property
    def lost_cameras(self) -> list[str]:
        return [n for n, r in self.cameras.items() if r.lost]

    def lines(self) -> list[str]:
        """The end-of-take summary, one line per camera and one for the framesets."""
        out = []
        for r in self.cameras.values():
            c = r.counts
            counters = ", ".join(f"{k[2:]} {r.counters[k]}" for k in COUNTER_KEYS if r.counters.get(k))
            out.append(
                f"  {r.name}: {r.written} frames, {r.fps:.1f} fps, dropped {c.dropped} (lost {c.lost}, "
                f"incomplete {c.incomplete}, timestamp gaps {c.timestamp_gaps}, queue {c.queue_drops})"
                + (f"; stream: {counters}" if counters else "")
                + (f"; LOST: {r.lost}" if r.lost else "")
            )
        skew = "; ".join(
            f"{k} skew median {m / 1e6:.2f} ms, max {x / 1e6:.2f} ms" for k, (m, x) in self.skew_ns.items()
        )
        out.append(
            f"  framesets: {self.framesets}, {self.incomplete_framesets} missing a camera "
            f"({self.missing_frames} frames)" + (f"; {skew}" if skew else "")
        )
        out.append(
            f"  {self.bytes_written / 1e6:.1f} MB in {self.seconds:.1f} s "
            f"({self.bytes_written / 1e6 / max(self.seconds, 1e-9):.1f} MB/s); stopped: {self.stopped}"
        )
        return out


class _Cam:
    """A camera's grab-side state (written by its grab thread, read by the others)."""

    def __init__(self, cam: Camera, period_ns: float | None):
        self.cam, self.name = cam, cam.name
        self.detector = DropDetector(cam, period_ns)
        self.q: queue.Queue | None = None
        self.thread: threading.Thread | None = None
        self.last_frame = time.monotonic()
        self.received = 0  # frames delivered (a trigger is answered by one frame)
        self.unanswered_since: float | None = None  # software trigger: the first trigger not answered yet
        self.triggering = None  # its trigger() call in flight (a Future)
        self.lost: str | None = None
        self.latest: np.ndarray | None = None
        self.counters: dict = {}


class Recorder:
    """Record synchronized cameras into one recording: one grab thread per camera, one writer thread.

    Parameters
    ----------
    cameras : list of Camera
        Opened and configured, not started; run() starts, stops and closes them.
    open_writer : callable
        open_writer(shapes) -> capture.recording.RecordingWriter, with shapes: name -> (shape, dtype) from each
        camera's first frame.
    sync : SyncConfig
        The rig's [sync] mode and frame rate (software trigger, hardware trigger or free-run).
    frames, seconds : int or float
        Stop after `frames` framesets or `seconds` of streaming (exactly one of them).
    queue_mb : float
        Bound of each camera's queue (at least 4 frames).
    on_frameset : callable, optional
        on_frameset(writer, Frameset), called by the writer thread after each frameset.
    progress : text stream, optional
        Where the live line goes (None: quiet).
    preview : path, optional
        A PNG refreshed every second with a downscaled grid of the cameras.
    first_frame_timeout_s, grab_timeout_s : float
        How long to wait for each camera's first frame, and per grab.
    live : capture.live.LiveState, optional
        Receives a snapshot every live.interval_s (the dashboard's view of the take); its preview_tiles
        are added to the preview PNG.
    on_frame : callable, optional
        on_frame(camera, index, Frame), called by the writer thread after each frame is appended (it must
        only keep a reference: the live preview's tap).

    Raises
    ------
    ValueError
        Neither or both of frames and seconds, or a non-positive one.
    """

    def __init__(
        self,
        cameras: list[Camera],
        open_writer,
        sync: SyncConfig,
        *,
        frames: int | None = None,
        seconds: float | None = None,
        queue_mb: float = 128,
        on_frameset=None,
        progress=None,
        preview=None,
        first_frame_timeout_s: float = 5.0,
        grab_timeout_s: float = 0.2,
        live=None,
        on_frame=None,
    ):
        if (frames is None) == (seconds is None):
            raise ValueError("give either frames or seconds")
        if frames is not None and frames < 1 or seconds is not None and seconds <= 0:
            raise ValueError(f"--frames must be >= 1 and --seconds > 0 (got {frames if seconds is None else seconds})")
        self.sync, self.frames, self.seconds = sync, frames, seconds
        self.software = sync.mode in ("software", "action")  # action: trigger() sends the frameset's action command
        self.cams = [_Cam(c, None if self.software else sync.period_ns) for c in cameras]
        self.open_writer, self.on_frameset = open_writer, on_frameset
        self.queue_mb, self.progress, self.preview = queue_mb, progress, preview
        self.first_frame_timeout_s, self.grab_timeout_s = first_frame_timeout_s, grab_timeout_s
        self.stop = threading.Event()
        self.ready = threading.Semaphore(0)
        self.cv = threading.Condition()
        self.triggers_fired = 0
        self.last_trigger = 0.0
        self.triggers_done = threading.Event()
        self._pool = concurrent.futures.ThreadPoolExecutor(len(self.cams), thread_name_prefix="trigger")
        self.writer: RecordingWriter | None = None
        self._warned_queue = 0.0
        self._line_open = False  # a live progress line without its newline yet
        self.live, self.on_frame = live, on_frame
        self._stop_reason: str | None = None

    def request_stop(self, reason: str = "requested") -> None:
        """End the take from another thread as its target would: frames already grabbed are written, the
        framesets finished, the file closed complete; the summary's `stopped` is `reason`."""
        self._stop_reason = reason
        self.stop.set()

    # -- grab side -------------------------------------------------------------------------------------
    def _fire(self):
        """Software trigger: every live camera at once, each on its own worker, so that one that hangs
        (a dead camera's GVCP write times out) delays no other; it gets no trigger until it returns."""
        now = time.monotonic()
        for cs in self.cams:
            if not cs.lost and (cs.triggering is None or cs.triggering.done()):
                if cs.unanswered_since is None:
                    cs.unanswered_since = now
                cs.triggering = self._pool.submit(self._trigger_one, cs)
        with self.cv:
            self.triggers_fired += 1
            self.last_trigger = now

    @staticmethod
    def _trigger_one(cs: _Cam):
        try:
            cs.cam.trigger()
        except CaptureError as e:  # a camera that no longer answers: lost, the others go on
            cs.lost = cs.lost or str(e)

    def _trigger_loop(self):
        period = 1.0 / self.sync.frame_rate_hz
        try:
            while not self.stop.is_set():
                if self.frames is not None and self.triggers_fired >= self.frames:
                    break
                if self.seconds is not None and time.monotonic() - self.t0 >= self.seconds:
                    break
                t = self.last_trigger
                with self.cv:  # wait for every live camera's answer, or 3 periods
                    self.cv.wait_for(
                        lambda t=t: self.stop.is_set() or all(cs.lost or cs.last_frame >= t for cs in self.cams),
                        timeout=max(3 * period, 0.25),
                    )
                time.sleep(max(0.0, t + period - time.monotonic()))
                if not self.stop.is_set():
                    self._fire()
        finally:
            self.triggers_done.set()

    def _finished(self, cs: _Cam, now: float) -> bool:
        """Software trigger: as many frames as triggers (a slow camera may still hold queued triggers), or
        none for lost_after_s since the last trigger and the last frame (those that never came are lost)."""
        return self.triggers_done.is_set() and (
            cs.received >= self.triggers_fired or now - max(self.last_trigger, cs.last_frame) > self.sync.lost_after_s
        )

    def _grab_loop(self, cs: _Cam):
        try:
            while not self.stop.is_set():
                now = time.monotonic()
                if self.software and self._finished(cs, now) or cs.lost:
                    break
                try:
                    frame = cs.cam.grab(self.grab_timeout_s)
                except CaptureTimeout:
                    now2 = time.monotonic()
                    since = cs.unanswered_since if self.software else cs.last_frame
                    if since is not None and now2 - since > self.sync.lost_after_s:
                        cs.lost = cs.lost or f"no frame for {now2 - since:.1f} s: disconnected or stalled?"
                        break
                    if now2 - now < self.grab_timeout_s / 2:  # a backend that does not wait
                        time.sleep(0.002)
                    continue
                self._deliver(cs, frame)
        except CaptureError as e:
            cs.lost = cs.lost or str(e)
        finally:
            cs.counters = cs.cam.counters()  # as the take ends, before the stream idles without buffers
            if cs.lost:
                log.warning("camera %s lost: %s", cs.name, cs.lost)
            self._put(cs, None)
            with self.cv:
                self.cv.notify_all()

    def _deliver(self, cs: _Cam, frame: Frame):
        assert cs.q is not None  # made by run() before the grab threads start
        seq = cs.detector.add(frame)
        with self.cv:
            cs.last_frame, cs.unanswered_since = time.monotonic(), None
            cs.received += 1
            self.cv.notify_all()
        try:
            cs.q.put_nowait((seq, frame))
            self.ready.release()
        except queue.Full:
            cs.detector.counts.queue_drops += 1
            if time.monotonic() - self._warned_queue > 1:
                self._warned_queue = time.monotonic()
                self._say(
                    f"record: WARNING: the disk cannot keep up: camera {cs.name}'s queue is full "
                    f"({cs.q.maxsize} frames), frames are being dropped"
                )

    def _put(self, cs: _Cam, item):
        assert cs.q is not None  # made by run() before the grab threads start
        while True:  # the end marker must get through; the writer drains the queue
            try:
                cs.q.put(item, timeout=0.1)
                self.ready.release()
                return
            except queue.Full:
                if self.writer_done:
                    return

    # -- the take --------------------------------------------------------------------------------------
    def run(self) -> RecordSummary:
        """Record until the target, a full disk, a lost camera or Ctrl-C; the file is closed either way.

        Returns
        -------
        RecordSummary
            Per-camera frames, drops and counters, framesets written and why the recording stopped
            (`failed()` says whether the exit status should be 1).
        """
        self.writer_done = False
        threads: list[threading.Thread] = []
        summary = None
        if self.live is not None:
            self.live.attach(self)
        try:
            for cs in self.cams:
                cs.cam.start()
            first = self._first_frames()
            self.writer = self.open_writer({n: (f.image.shape, f.image.dtype) for n, f in first.items()})
            self.t0 = time.monotonic()
            grab_threads = []
            for cs in self.cams:
                cs.last_frame, cs.unanswered_since = self.t0, None
                size = max(first[cs.name].image.nbytes, 1)
                cs.q = queue.Queue(max(4, int(self.queue_mb * 1e6 / size)))
                cs.q.put((cs.detector.add(first[cs.name]), first[cs.name]))
                self.ready.release()
                cs.thread = threading.Thread(target=self._grab_loop, args=(cs,), name=f"grab-{cs.name}", daemon=True)
                grab_threads.append(cs.thread)
            threads = grab_threads
            if self.software:
                threads.append(threading.Thread(target=self._trigger_loop, name="trigger", daemon=True))
            for t in threads:
                t.start()
            summary = self._write_loop()
        except BaseException:
            if self._line_open and self.progress is not None:  # the error line starts a line of its own
                print(file=self.progress, flush=True)
                self._line_open = False
            raise
        finally:
            self.stop.set()
            self.writer_done = True
            for t in threads:
                t.join(timeout=5)
            self._pool.shutdown(wait=False)
            self._stop_cameras()
        summary = self._finish(summary)
        if self.live is not None:
            self.live.publish(self._live_snapshot(self._last_stats, time.monotonic(), summary))
        return summary

    def _first_frames(self) -> dict:
        """Each camera's first frame (software: of trigger 0), which sizes the datasets."""
        if self.software:
            self._fire()
        first = {}
        for cs in self.cams:
            try:
                first[cs.name] = cs.cam.grab(self.first_frame_timeout_s)
            except CaptureTimeout:
                raise CaptureError(
                    f"camera {cs.name}: no first frame within {self.first_frame_timeout_s:g} s "
                    f"(trigger mode {self.sync.mode}: is it triggered and streaming?)"
                ) from None
        return first

    def _stop_cameras(self):
        """Stop and close every camera; a lost one (whose GVCP writes time out) in the background."""
        for cs in self.cams:
            if cs.lost:
                threading.Thread(target=cs.cam.close, daemon=True).start()
            else:
                try:
                    cs.cam.stop()
                finally:
                    cs.cam.close()

    def _write_loop(self) -> RecordSummary:
        w = self.writer
        assert w is not None  # opened by run()
        names = [cs.name for cs in self.cams]
        stale = self.sync.frame_rate_hz if self.sync.match == "index" else 1e9  # about a second
        window = 0 if self.sync.match == "index" else (self.sync.window_ns or self.sync.period_ns / 2)
        asm = FramesetAssembler(w.names, window, stale)
        by_name = {cs.name: cs for cs in self.cams}
        open_ = set(names)
        stopped = "done"
        fs_stats: dict[str, Any] = {"framesets": 0, "incomplete": 0, "missing": 0, "host": [], "device": []}
        last_tick = last_live = time.monotonic()
        self._last_stats = fs_stats
        ticks = [(last_tick, dict.fromkeys(names, 0), 0)]
        rr = 0
        try:
            while open_:
                got = self.ready.acquire(timeout=0.1)
                now = time.monotonic()
                if self.seconds is not None and now - self.t0 >= self.seconds and not self.stop.is_set():
                    stopped = "duration"
                    self.stop.set()
                item = self._next_item(names, by_name, rr) if got else None
                if item is not None:
                    rr, name, payload = item
                    if payload is None:
                        open_.discard(name)
                        self._framesets(asm.camera_done(name, lost=bool(by_name[name].lost)), fs_stats)
                    elif not self._target_reached(fs_stats):  # once complete, frames in flight are not kept
                        seq, frame = payload
                        by_name[name].latest = frame.image
                        index = w.append(name, frame)
                        if self.on_frame is not None:
                            self.on_frame(name, index, frame)
                        key = seq if self.sync.match == "index" else self._clock_ns(frame)
                        self._framesets(asm.add(name, key, index, frame), fs_stats)
                if self._target_reached(fs_stats):
                    self.stop.set()
                w.maybe_flush()
                if self.live is not None and now - last_live >= self.live.interval_s:
                    last_live = now
                    self.live.publish(self._live_snapshot(fs_stats, now))
                if now - last_tick >= 1.0:
                    last_tick = now
                    ticks = ticks[-4:] + [(now, dict(w.n), w.bytes_written)]
                    self._tick(ticks, fs_stats)
            if not self._target_reached(fs_stats):
                self._framesets(asm.finish(), fs_stats)
        except KeyboardInterrupt:
            stopped = "interrupted"
        except OSError as e:
            if not is_disk_full(e):
                raise
            stopped = "disk full"
            self._say(f"record: disk full: stopped after {sum(w.n.values())} frames ({e.strerror or e})")
            if not self._target_reached(fs_stats):  # the frames already written still form their framesets
                self._framesets(asm.finish(), fs_stats)
        except BaseException:
            self.stop.set()
            self._close_writer("error")
            raise
        self.stop.set()
        if self._stop_reason is not None and stopped == "done":
            stopped = self._stop_reason
        elapsed = time.monotonic() - self.t0
        self._close_writer(stopped)
        if self.preview:
            self._write_preview()
        return self._summary(by_name, fs_stats, asm, elapsed, stopped)

    def _summary(self, by_name: dict, fs_stats: dict, asm, elapsed: float, stopped: str) -> RecordSummary:
        """The take's summary: per camera its counters, frames and rate; framesets, skew, bytes, how it ended."""
        w = self.writer
        assert w is not None
        reports = {
            n: CameraReport(n, by_name[n].detector.counts, w.n[n], (w.n[n] - 1) / max(elapsed, 1e-9)) for n in by_name
        }
        skew = {k: (statistics.median(v), max(v)) for k in ("host", "device") if (v := fs_stats[k])}
        return RecordSummary(
            reports,
            fs_stats["framesets"],
            fs_stats["incomplete"],
            fs_stats["missing"],
            asm.late,
            asm.edge,
            skew,
            elapsed,
            w.bytes_written,
            stopped,
        )

    @staticmethod
    def _next_item(names, by_name, rr):
        """(next round-robin start, camera, (seq, frame) or None at its end) from the first non-empty queue."""
        for k in range(len(names)):
            name = names[(rr + k) % len(names)]
            try:
                return (rr + k + 1) % len(names), name, by_name[name].q.get_nowait()
            except queue.Empty:
                continue
        return None

    def _close_writer(self, stopped: str):
        w = self.writer
        assert w is not None  # opened by run()
        try:
            w.close(complete=stopped != "error", stopped=stopped)
        except OSError as e:  # a full disk may refuse the last flush: what was flushed stays
            self._say(f"record: could not finish the file cleanly ({' '.join(str(e).split())[:120]})")
            try:
                w.f.close()
            except Exception:
                pass

    def _clock_ns(self, frame: Frame) -> int:
        return (
            frame.device_timestamp_ns
            if self.sync.clock == "device" and frame.device_timestamp_ns > 0
            else frame.host_timestamp_ns
        )

    def _target_reached(self, st) -> bool:
        return self.frames is not None and st["framesets"] >= self.frames

    def _framesets(self, ready, st):
        for fs in ready:
            if self._target_reached(st):
                return
            missing = len(self.writer.names) - len(fs.indices)
            self.writer.add_frameset(fs.indices, fs.timestamp_ns(self.sync.clock), fs.spread_ns(self.sync.clock))
            st["framesets"] += 1
            st["incomplete"] += missing > 0
            st["missing"] += missing
            for k in ("host", "device"):
                if (s := fs.spread_ns(k)) >= 0:
                    st[k].append(s)
            if self.on_frameset is not None:
                self.on_frameset(self.writer, fs)

    # -- live output -----------------------------------------------------------------------------------
    def _live_snapshot(self, st, now: float, summary: RecordSummary | None = None) -> dict:
        """The dashboard's view: counters and each camera's latest frame strided down (capture.live)."""
        w = self.writer
        cams = {}
        for cs in self.cams:
            img = cs.latest
            cams[cs.name] = dict(
                written=w.n[cs.name] if w else 0,
                counts=dataclasses.asdict(cs.detector.counts),
                lost=cs.lost,
                queue=cs.q.qsize() if cs.q is not None else 0,
                image=None if img is None else thumbnail(img, self.live.thumb_px),
                full_scale=None if img is None else float(np.iinfo(img.dtype).max if img.dtype.kind in "ui" else 1),
                size=None if img is None else list(img.shape[:2]),
            )
        return dict(
            state="done" if summary is not None else "recording",
            t=now - self.t0,
            framesets=st["framesets"],
            incomplete=st["incomplete"],
            missing=st["missing"],
            bytes=w.bytes_written if w else 0,
            saved=sum(w.flushed.values()) if w else 0,
            target=dict(frames=self.frames, seconds=self.seconds),
            cameras=cams,
            stopped=None if summary is None else summary.stopped,
            summary=None if summary is None else summary.lines(),
            message=None if summary is None else summary.message,
        )

    def _say(self, text: str):
        if self.progress is not None:
            print("\r" + text, file=self.progress, flush=True)
            self._line_open = False

    def _tick(self, ticks, st):
        (t0, n0, b0), (t1, n1, b1) = ticks[0], ticks[-1]
        dt = max(t1 - t0, 1e-9)
        w = self.writer
        cams = "  ".join(
            f"{cs.name} {(n1[cs.name] - n0[cs.name]) / dt:.1f} fps" + (" LOST" if cs.lost else "") for cs in self.cams
        )
        drops = sum(cs.detector.counts.dropped for cs in self.cams) + st["missing"]
        qmax = max(cs.q.qsize() for cs in self.cams)
        line = (
            f"record {t1 - self.t0:.0f} s | {cams} | framesets {st['framesets']} | drops {drops} | "
            f"queue {qmax} | {(b1 - b0) / dt / 1e6:.1f} MB/s | saved {sum(w.flushed.values())}"
        )
        if self.progress is not None:
            print("\r" + line, end="", file=self.progress, flush=True)
            self._line_open = True
        if self.preview:
            self._write_preview()

    def _write_preview(self):
        """A grid of the latest frames, each downscaled to at most 320 pixels wide, as a PNG."""
        from PIL import Image

        tiles = []
        for cs in self.cams:
            img = cs.latest
            if img is None:
                continue
            img = img.mean(axis=2) if img.ndim == 3 else img
            step = max(1, -(-img.shape[1] // 320))
            tile = img[::step, ::step]
            tiles.append((tile >> 8 if tile.dtype == np.uint16 else tile).astype(np.uint8))
        if self.live is not None:
            tiles += self.live.preview_tiles  # the live reconstruction preview's pictures
        if not tiles:
            return
        cols = int(np.ceil(np.sqrt(len(tiles))))
        rows = -(-len(tiles) // cols)
        h, wd = max(t.shape[0] for t in tiles), max(t.shape[1] for t in tiles)
        grid = np.zeros((rows * h, cols * wd), np.uint8)
        for i, t in enumerate(tiles):
            r, c = divmod(i, cols)
            grid[r * h : r * h + t.shape[0], c * wd : c * wd + t.shape[1]] = t
        tmp = f"{self.preview}.tmp.png"
        Image.fromarray(grid).save(tmp)
        os.replace(tmp, self.preview)

    def _finish(self, summary: RecordSummary) -> RecordSummary:
        for cs in self.cams:
            r = summary.cameras[cs.name]
            r.counters, r.lost = cs.counters, cs.lost
            if self.software:  # triggers that no frame (nor frame-id gap) answered
                r.counts.lost += max(0, self.triggers_fired - (cs.detector.seq + 1))
        if summary.lost_cameras:
            summary.message = (
                f"camera {', '.join(summary.lost_cameras)} stopped delivering "
                f"({'; '.join(summary.cameras[n].lost for n in summary.lost_cameras)})"
            )
        elif summary.stopped == "disk full":
            summary.message = "the disk is full: the take stopped early (the file is readable)"
        elif summary.dropped or summary.missing_frames:
            summary.message = (
                f"{summary.dropped} frames dropped, {summary.incomplete_framesets} framesets missing a camera"
            )
        return summary
