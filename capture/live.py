"""What a running take shows to the outside (the dashboard): a snapshot the recorder publishes.

The recorder's writer thread calls :meth:`LiveState.publish` at most every ``interval_s`` (default 0.25 s)
with a small dict: counters and, per camera, its latest image strided down to at most ``thumb_px`` wide
(a copy of ~0.1 MB, never the frame itself). Readers (the dashboard's threads) take :meth:`LiveState.snapshot`
under a lock held only to swap one reference; nothing they do reaches back into the recorder, except
:meth:`request_stop`, which sets the recorder's stop flag.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np

THUMB_PX = 320


def thumbnail(image: np.ndarray, px: int = THUMB_PX) -> np.ndarray:
    """(h, w) copy of a frame (H, W) or (H, W, 3) strided to at most px wide (colour: its green channel)."""
    img = image[..., 1] if image.ndim == 3 else image
    step = max(1, -(-img.shape[1] // px))
    return np.ascontiguousarray(img[::step, ::step])


@dataclasses.dataclass
class LiveState:
    """The live view of one take: the recorder publishes, the dashboard reads.

    meta: what stays fixed for the take (rig name, sync mode, PTP status per camera, take path).
    """

    interval_s: float = 0.25
    thumb_px: int = THUMB_PX
    meta: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        self._lock = threading.Lock()
        self._snap: dict | None = None
        self._stop_request: str | None = None
        self._recorder = None
        self.version = 0
        self.preview: dict | None = None  # the latest reconstruction preview (pipeline.livepreview)
        self.preview_tiles: list[np.ndarray] = []  # its pictures (uint8), added to the recorder's --preview PNG

    # -- recorder side ---------------------------------------------------------------------------------
    def attach(self, recorder) -> None:
        """Called by the recorder as its take starts; a stop requested before that applies at once."""
        self._recorder = recorder
        if self._stop_request is not None:
            recorder.request_stop(self._stop_request)

    def publish(self, snap: dict) -> None:
        """Replace the snapshot (the recorder's writer thread: a reference swap)."""
        snap["published"] = time.time()
        with self._lock:
            self._snap = snap
            self.version += 1

    # -- reader side -----------------------------------------------------------------------------------
    def snapshot(self) -> dict | None:
        """The latest snapshot (do not modify it), or None before the take's first."""
        with self._lock:
            return self._snap

    def request_stop(self, reason: str = "stopped from the dashboard") -> None:
        """Ask the recorder to end the take as it would at its target: the file is closed complete."""
        self._stop_request = reason
        if self._recorder is not None:
            self._recorder.request_stop(reason)
