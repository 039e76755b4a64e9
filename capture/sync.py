"""Frame sequencing, drop detection and frameset assembly (no threads, no I/O: the recorder drives them).

- :class:`DropDetector` (one per camera, fed in delivery order) turns frame ids into a sequence number and
  counts what went missing: frame-id gaps (each camera says how its ids count: ``Camera.frame_gap``; 16-bit
  GigE ids wrap 65535 -> 1, simulated ids at 65536, V4L2/libcamera sequence numbers are plain counters),
  timestamp gaps over 1.5 frame periods that the ids do not explain, and incomplete buffers (status != "ok").
  frame_id -1 is unknown.
- :class:`FramesetAssembler` groups frames of several cameras into framesets by a key: the sequence number
  (trigger index: software trigger, where firerig fires every trigger itself) or a timestamp within a window
  (hardware trigger and free-run: half a trigger period, so a camera that saw its first edge one trigger
  late or early is matched by time, not by its frame count). A frameset is
  emitted once every live camera has moved past it, or once it is ``stale`` behind the newest key; a camera
  that never delivered its frame is -1 there, and counted.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from .base import Camera, Frame


def frame_gap_function(camera) -> Callable[[int, int], int]:
    """gap(prev_id, cur_id) -> frames from prev to cur (1 = consecutive): the camera's own rule
    (Camera.frame_gap), from a Camera, its class, a gap function, or a backend name."""
    if hasattr(camera, "frame_gap"):
        return camera.frame_gap
    if isinstance(camera, str) or isinstance(getattr(camera, "backend", None), str):
        from .backends import camera_class

        try:
            return camera_class(camera if isinstance(camera, str) else camera.backend).frame_gap
        except Exception:  # an unknown backend (a test double): plain counters
            return Camera.frame_gap
    return camera


@dataclasses.dataclass
class DropCounts:
    frames: int = 0  # delivered by the camera (kept, whatever their status)
    lost: int = 0  # never delivered: frame-id gaps
    incomplete: int = 0  # delivered with status != "ok"
    timestamp_gaps: int = 0  # frames missing by the timestamps (over 1.5 periods) that the ids did not show
    out_of_order: int = 0  # an id that repeats or goes backwards
    queue_drops: int = 0  # delivered, but discarded because the writer could not keep up (set by the recorder)

    @property
    def dropped(self) -> int:
        return self.lost + self.incomplete + self.timestamp_gaps + self.queue_drops


class DropDetector:
    """Sequence numbers and drop counts of one camera's frames.

    camera: the Camera (or its class, or gap function: frame_gap_function). period_ns: the nominal frame period
    for timestamp-gap checks (None: no check, e.g. software trigger).
    """

    def __init__(self, camera, period_ns: float | None = None):
        self.gap = frame_gap_function(camera)
        self.period_ns = period_ns
        self.counts = DropCounts()
        self.seq = -1  # of the last frame
        self._prev_id: int | None = None
        self._prev_seq = -1  # read only once _prev_id is set
        self._prev_ts: int | None = None

    def add(self, frame: Frame) -> int:
        """Count one frame; returns its sequence number (0 for the first frame)."""
        c = self.counts
        c.frames += 1
        if frame.status != "ok":
            c.incomplete += 1
        if frame.frame_id < 0 or self._prev_id is None:  # unknown id: assume the next frame
            self.seq += 1
            gap = 1
        else:
            gap = self.gap(self._prev_id, frame.frame_id)
            if gap <= 0:
                c.out_of_order += 1
                self.seq += 1
            else:
                unknown_between = self.seq - self._prev_seq  # frames with unknown ids since prev
                c.lost += max(0, gap - 1 - unknown_between)
                self.seq = max(self.seq + 1, self._prev_seq + gap)
        if frame.frame_id >= 0:
            self._prev_id, self._prev_seq = frame.frame_id, self.seq
        ts = frame.device_timestamp_ns
        if ts > 0:
            if self._prev_ts is not None and self.period_ns and ts - self._prev_ts > 1.5 * self.period_ns:
                c.timestamp_gaps += max(0, round((ts - self._prev_ts) / self.period_ns) - max(gap, 1))
            self._prev_ts = ts
        return self.seq


@dataclasses.dataclass
class Frameset:
    key: float
    indices: dict  # camera -> frame index in the recording
    host_ns: dict  # camera -> host timestamp
    device_ns: dict  # camera -> device timestamp (0 unknown)
    keys: dict = dataclasses.field(default_factory=dict)  # camera -> the key it was matched by

    def admits(self, key: float, window: float) -> bool:
        """Whether a frame of `key` keeps this frameset's keys (one at least) within `window` of each other."""
        return max(*self.keys.values(), key) - min(*self.keys.values(), key) <= window

    def timestamp_ns(self, clock: str) -> int:
        ts = [v for v in (self.device_ns if clock == "device" else self.host_ns).values() if v > 0]
        return min(ts) if ts else -1

    def spread_ns(self, clock: str) -> int:
        """Spread (max - min) of the frames' timestamps on `clock`; -1 with fewer than two frames."""
        ts = [v for v in (self.device_ns if clock == "device" else self.host_ns).values() if v > 0]
        return max(ts) - min(ts) if len(ts) > 1 else -1


class FramesetAssembler:
    """Framesets from frames of `names` arriving in any interleaving (each camera's in order).

    window: how far apart keys of one frameset may be, any two of them (0: exact trigger index; timestamps:
    ns), so a frameset's spread is at most `window`.
    stale: a frameset this far behind the newest key is emitted without the cameras still missing.
    Framesets at the edges, missing a camera that had not started yet or had already stopped (not lost),
    are left out (counted in ``edge``): their frames stay in the recording, in no frameset.
    """

    def __init__(self, names, window: float = 0, stale: float = 32):
        self.names = list(names)
        self.window, self.stale = window, stale
        self.first: dict = {}
        self.placed: dict = {}
        self.latest: dict[str, float | None] = dict.fromkeys(self.names)
        self.lost: set[str] = set()
        self.stopped: set[str] = set()
        self.pending: list[Frameset] = []  # sorted by key
        self.last_key: float | None = None
        self.late = 0  # frames too late for their frameset, or a second one in a slot (written, in no frameset)
        self.edge = 0

    def add(self, name: str, key: float, index: int, frame: Frame) -> list[Frameset]:
        """Place one frame; returns the framesets that are now final, oldest first."""
        self.first.setdefault(name, key)
        latest = self.latest[name]
        self.latest[name] = key if latest is None else max(latest, key)
        if self.last_key is not None and key <= self.last_key + self.window:
            self.late += 1
            return self._ready()
        placed = self.placed.get(name, -float("inf"))  # each camera's framesets keep its frames' order
        fits = [fs for fs in self.pending if fs.key > placed and fs.admits(key, self.window)]
        if fits:
            fs = fits[0]  # the earliest
        elif key <= placed:  # a second frame in the slot of the previous one
            self.late += 1
            return self._ready()
        else:
            fs = Frameset(key, {}, {}, {})
            self.pending.append(fs)
            self.pending.sort(key=lambda f: f.key)
        self.placed[name] = fs.key
        fs.indices[name], fs.host_ns[name], fs.device_ns[name], fs.keys[name] = (
            index,
            frame.host_timestamp_ns,
            frame.device_timestamp_ns,
            key,
        )
        return self._ready()

    def camera_done(self, name: str, lost: bool) -> list[Frameset]:
        """`name` delivers no more frames: lost (its framesets get -1) or stopped at the end of the take."""
        (self.lost if lost else self.stopped).add(name)
        return self._ready()

    def finish(self) -> list[Frameset]:
        """Every frameset still pending (but the edges)."""
        out, self.pending = self.pending, []
        return [fs for fs in out if not self._edge(fs)]

    def _edge(self, fs: Frameset) -> bool:
        for n in self.names:
            if (
                n not in fs.indices
                and n not in self.lost
                and (
                    self.first.get(n, -float("inf")) > fs.key + self.window
                    or n in self.stopped
                    and (latest := self.latest[n]) is not None
                    and latest < fs.key - self.window
                )
            ):
                self.edge += 1
                return True
        return False

    def _ready(self) -> list[Frameset]:
        newest = max((k for k in self.latest.values() if k is not None), default=None)
        out = []
        while self.pending:
            fs = self.pending[0]
            assert newest is not None  # a frameset is pending, so some frame has been added
            waiting = [
                n
                for n in self.names
                if n not in fs.indices
                and n not in self.lost | self.stopped
                and ((latest := self.latest[n]) is None or latest <= fs.key + self.window)
            ]
            if waiting and newest - fs.key <= self.stale:
                break
            self.pending.pop(0)
            self.last_key = fs.key
            if not self._edge(fs):
                out.append(fs)
        return out
