"""The one camera interface that every backend implements (simulated, Aravis, V4L2, libcamera).

Life cycle: ``open() -> configure(settings) -> start() -> grab()... -> stop() -> close()``.
``grab`` returns one :class:`Frame` or raises :class:`CaptureTimeout`; it never hides a frame the
device delivered: incomplete buffers come back with ``status != "ok"``.
"""

from __future__ import annotations

import abc
import dataclasses
import time
from typing import TYPE_CHECKING

import numpy as np

from recon.errors import FirerigError

if TYPE_CHECKING:
    from .rig import CameraSpec, Rig


class CaptureError(FirerigError, RuntimeError):
    """A camera could not be opened, configured or read; the message is one line for the user."""


class CaptureTimeout(CaptureError):
    """No frame arrived within the timeout."""


# Frame status values stored in the recording's per-frame ``status`` column (uint8).
STATUS_CODES = {"ok": 0, "incomplete": 1, "timeout": 2, "error": 3, "missing": 4}


@dataclasses.dataclass
class Frame:
    """One image as delivered by a camera.

    image: (H, W) or (H, W, 3) uint8/uint16 array.
    device_timestamp_ns: the camera's own clock (or the simulator's), ns.
    host_timestamp_ns: time.time_ns() when the host received the frame.
    frame_id: the device's frame counter (16-bit and wrapping for GigE Vision, the V4L2 sequence number...).
    status: one of STATUS_CODES.
    exposure_us, gain_db: the settings in force for this frame.
    """

    image: np.ndarray
    device_timestamp_ns: int
    host_timestamp_ns: int
    frame_id: int
    status: str = "ok"
    exposure_us: float = float("nan")
    gain_db: float = float("nan")


@dataclasses.dataclass
class CameraSettings:
    """What a rig file may set on a camera; None leaves the device's value alone.

    roi: (x, y, width, height) in pixels. trigger: "free-run", "software" or "hardware".
    """

    roi: tuple[int, int, int, int] | None = None
    pixel_format: str | None = None  # "Mono8", "Mono16", "RGB8", ...
    exposure_us: float | None = None
    gain_db: float | None = None
    frame_rate_hz: float | None = None
    trigger: str = "free-run"
    trigger_line: str | None = None  # hardware trigger: "Line0", ...
    trigger_activation: str | None = None  # "RisingEdge", ...


class Camera(abc.ABC):
    """A camera backend. Subclasses implement the abstract methods; names are the rig file's.

    Parameters
    ----------
    name : str
        The camera's name in the rig file (and in recordings and camera-model folders).

    Notes
    -----
    Used as a context manager, ``with cam:`` opens it and stops and closes it on the way out. Every method
    raises :class:`CaptureError` with a one-line message naming the camera when the device refuses.
    """

    backend: str = "abstract"

    @staticmethod
    def frame_gap(prev: int, cur: int) -> int:
        """Frames from frame id `prev` to `cur` (1 = consecutive): plain counters here (V4L2 sequence
        numbers, libcamera); backends whose ids wrap override it (GigE: 16 bits, 65535 -> 1)."""
        return cur - prev

    def __init__(self, name: str):
        self.name = name

    @classmethod
    def from_spec(cls, spec: CameraSpec, rig: Rig | None = None) -> Camera:
        """The camera of a rig file's camera table (``capture.backends.open_camera``); every backend has one."""
        raise NotImplementedError(f"{cls.__name__} cannot be made from a rig file's camera table")

    @abc.abstractmethod
    def open(self) -> None:
        """Connect to the device (by the rig file's address or id).

        Raises
        ------
        CaptureError
            The device is absent, busy or not the kind the backend expects.
        """

    @abc.abstractmethod
    def configure(self, settings: CameraSettings) -> None:
        """Apply `settings` (ROI, pixel format, exposure, gain, frame rate, trigger) before start().

        Parameters
        ----------
        settings : CameraSettings
            Fields left None keep the device's own value.

        Raises
        ------
        CaptureError
            A value the device does not support (for example an unknown pixel format).
        """

    @abc.abstractmethod
    def start(self) -> None:
        """Start acquisition; frames are then read with grab()."""

    @abc.abstractmethod
    def grab(self, timeout_s: float = 1.0) -> Frame:
        """The next frame the device delivered, in order.

        Parameters
        ----------
        timeout_s : float
            Longest wait for a frame, seconds.

        Returns
        -------
        Frame
            Incomplete buffers are returned too, with ``status != "ok"``: no delivered frame is hidden.

        Raises
        ------
        CaptureTimeout
            No frame within `timeout_s`.
        CaptureError
            The device was lost.
        """

    def trigger(self) -> None:
        """Fire a software trigger (only in trigger='software')."""
        raise CaptureError(f"camera {self.name}: the {self.backend} backend has no software trigger")

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop acquisition; safe to call when not started."""

    def close(self) -> None:
        """Release the device; safe to call twice."""

    def counters(self) -> dict[str, int]:
        """Transport counters (missing packets, resends, failures...), backend-specific names."""
        return {}

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        try:
            self.stop()
        finally:
            self.close()


def host_now_ns() -> int:
    """The host's wall clock, ns since the epoch (the recording's host_timestamp_ns)."""
    return time.time_ns()
