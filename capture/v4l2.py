"""V4L2 cameras (UVC webcams, CSI sensors behind a V4L2 driver) through linuxpy, MMAP streaming.

Rig-file options of a ``backend = "v4l2"`` camera: ``device`` ("/dev/video0" or an index), ``n_buffers`` (4),
plus the usual settings (roi or size, pixel_format, exposure_us, gain_db, frame_rate_hz). V4L2 has no
trigger: only ``trigger = "free-run"``. Frame ids are the kernel's buffer sequence numbers and device
timestamps the kernel's buffer timestamps (CLOCK_MONOTONIC on most drivers), both passed through unchanged,
so a gap in ``frame_id`` is a frame the driver dropped.
"""

from __future__ import annotations

import errno
import os
import time
from typing import Any

import numpy as np

from .base import Camera, CameraSettings, CaptureError, CaptureTimeout, Frame, host_now_ns

# firerig / GenICam names -> V4L2 fourcc; raw fourccs ("YUYV", "MJPG"...) are accepted as they are.
PIXEL_FORMATS = {"Mono8": "GREY", "Mono16": "Y16 ", "RGB8": "RGB3", "BGR8": "BGR3", "YUV422_8": "YUYV"}


def _linuxpy():
    try:
        from linuxpy.video import device as vdev
    except ImportError:
        raise CaptureError("linuxpy is not installed (pip install linuxpy)") from None
    return vdev


def _fourcc(code: int) -> str:
    return "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))


def decode(data, fmt) -> tuple[np.ndarray, bool]:
    """(image, complete) from a V4L2 frame's bytes and its linuxpy Format; raises CaptureError if unknown."""
    w, h, bpl = fmt.width, fmt.height, fmt.bytes_per_line
    code = _fourcc(int(fmt.pixel_format))
    buf = np.frombuffer(data, np.uint8)
    if code in ("MJPG", "JPEG"):
        import cv2

        img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
        if img is None:
            return np.zeros((h, w, 3), np.uint8), False
        return np.ascontiguousarray(img[..., ::-1]), True
    bytes_pp = {"GREY": 1, "Y16 ": 2, "Y10 ": 2, "Y12 ": 2, "RGB3": 3, "BGR3": 3, "YUYV": 2}.get(code)
    if bytes_pp is None:
        raise CaptureError(f"V4L2 pixel format {code!r} is not supported by firerig (use GREY, Y16, RGB3, YUYV, MJPG)")
    bpl = bpl or w * bytes_pp
    complete = buf.size >= bpl * (h - 1) + w * bytes_pp
    rows = np.zeros(bpl * h, np.uint8)
    rows[: min(buf.size, rows.size)] = buf[: rows.size]
    px = rows.reshape(h, bpl)[:, : w * bytes_pp]
    if code == "GREY":
        img = px.copy()
    elif bytes_pp == 2 and code != "YUYV":
        img = px.copy().view("<u2").reshape(h, w)
    elif code == "YUYV":
        import cv2

        img = cv2.cvtColor(px.reshape(h, w, 2), cv2.COLOR_YUV2RGB_YUYV)
    else:
        img = px.reshape(h, w, 3)
        img = np.ascontiguousarray(img[..., ::-1] if code == "BGR3" else img)
    return img, complete


class V4L2Camera(Camera):
    """``V4L2Camera(name, device="/dev/video0", n_buffers=4)``."""

    backend = "v4l2"

    def __init__(self, name: str, device="/dev/video0", *, n_buffers: int = 4):
        super().__init__(name)
        self.path = f"/dev/video{device}" if isinstance(device, int) or str(device).isdigit() else str(device)
        self.n_buffers = int(n_buffers)
        # linuxpy's Device and VideoCapture (linuxpy ships no type information: Any)
        self._dev: Any = None
        self._capture: Any = None
        self._exposure_us = self._gain_db = float("nan")

    @classmethod
    def from_spec(cls, spec, rig=None) -> V4L2Camera:
        o = spec.options
        return cls(spec.name, o.get("device", "/dev/video0"), n_buffers=o.get("n_buffers", 4))

    def open(self) -> None:
        if self._dev is not None:
            return
        vdev = _linuxpy()
        if not os.path.exists(self.path):
            raise CaptureError(f"camera {self.name}: {self.path} does not exist (no such V4L2 device)")
        dev = vdev.Device(self.path)
        try:
            dev.open()
            caps = dev.info.device_capabilities
        except OSError as e:
            raise CaptureError(f"camera {self.name}: cannot open {self.path}: {e.strerror or e}") from None
        if vdev.Capability.VIDEO_CAPTURE not in caps or vdev.Capability.STREAMING not in caps:
            dev.close()
            raise CaptureError(f"camera {self.name}: {self.path} is not a streaming video capture device")
        self._dev = dev

    def _need_open(self):
        if self._dev is None:
            raise CaptureError(f"camera {self.name}: not open")

    def configure(self, settings: CameraSettings) -> None:
        self._need_open()
        vdev, dev = _linuxpy(), self._dev
        if settings.trigger != "free-run":
            raise CaptureError(f"camera {self.name}: V4L2 cameras only free-run (trigger = {settings.trigger!r})")
        cur = dev.get_format(vdev.BufferType.VIDEO_CAPTURE)
        want_fmt = settings.pixel_format
        fourcc = PIXEL_FORMATS.get(want_fmt, want_fmt) if want_fmt else _fourcc(int(cur.pixel_format))
        fourcc = fourcc.ljust(4)
        if settings.roi is not None and tuple(settings.roi[:2]) != (0, 0):
            raise CaptureError(f"camera {self.name}: V4L2 ROI offsets are not supported; give roi = [0, 0, w, h]")
        w, h = (settings.roi[2], settings.roi[3]) if settings.roi is not None else (cur.width, cur.height)
        try:
            dev.set_format(vdev.BufferType.VIDEO_CAPTURE, int(w), int(h), fourcc)
            got = dev.get_format(vdev.BufferType.VIDEO_CAPTURE)
        except OSError as e:
            raise CaptureError(f"camera {self.name}: cannot set format {w}x{h} {fourcc}: {e.strerror or e}") from None
        if (got.width, got.height, _fourcc(int(got.pixel_format))) != (w, h, fourcc):
            raise CaptureError(
                f"camera {self.name}: asked for {w}x{h} {fourcc.strip()}, the driver gave "
                f"{got.width}x{got.height} {_fourcc(int(got.pixel_format)).strip()}"
            )
        if settings.frame_rate_hz is not None:
            try:
                dev.set_fps(vdev.BufferType.VIDEO_CAPTURE, settings.frame_rate_hz)
            except OSError as e:
                raise CaptureError(
                    f"camera {self.name}: cannot set {settings.frame_rate_hz} fps: {e.strerror or e}"
                ) from None
        if settings.exposure_us is not None:
            if self._has_control("auto_exposure"):
                self._set_control("auto_exposure", 1)  # manual mode
            self._set_control("exposure_time_absolute", round(settings.exposure_us / 100))  # units of 100 µs
            self._exposure_us = float(settings.exposure_us)
        if settings.gain_db is not None:
            self._set_control("gain", round(settings.gain_db))  # driver units; V4L2 has no dB gain
            self._gain_db = float(settings.gain_db)

    def _has_control(self, name: str) -> bool:
        try:
            self._dev.controls[name]  # linuxpy looks controls up by config name
            return True
        except (KeyError, OSError):
            return False

    def _set_control(self, name: str, value) -> None:
        try:
            control = self._dev.controls[name]
        except (KeyError, OSError):
            raise CaptureError(f"camera {self.name}: {self.path} has no {name} control") from None
        try:
            control.value = value
        except (OSError, ValueError, AttributeError) as e:
            raise CaptureError(f"camera {self.name}: cannot set {name} = {value}: {e}") from None

    def start(self) -> None:
        self._need_open()
        if self._capture is not None:
            return
        vdev = _linuxpy()
        cap = vdev.VideoCapture(self._dev, size=self.n_buffers, buffer_type=vdev.MemoryMap)
        try:
            cap.open()  # REQBUFS, QUERYBUF + mmap, QBUF all, STREAMON
        except OSError as e:
            raise CaptureError(f"camera {self.name}: cannot start streaming: {e.strerror or e}") from None
        self._capture = cap

    def grab(self, timeout_s: float = 1.0) -> Frame:
        if self._capture is None:
            raise CaptureError(f"camera {self.name}: not started")
        source, deadline = self._capture.buffer, time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise CaptureTimeout(f"camera {self.name}: no frame within {timeout_s:g} s")
            ready, _, _ = self._dev.io.select.select((self._dev,), (), (), left)
            if not ready:
                continue
            try:
                frame = source.raw_read()  # DQBUF, copy out of the mmap, QBUF again
                break
            except BlockingIOError:
                continue
            except OSError as e:
                if e.errno == errno.EAGAIN:
                    continue
                raise CaptureError(f"camera {self.name}: reading {self.path} failed: {e.strerror or e}") from None
        host = host_now_ns()
        buff = frame.buff
        image, complete = decode(frame.data, frame.format)
        status = "ok" if complete else "incomplete"
        if buff.flags & int(_linuxpy().BufferFlag.ERROR):  # the driver says the data may be corrupt
            status = "error"
        device_ns = int(buff.timestamp.secs) * 1_000_000_000 + int(buff.timestamp.usecs) * 1000
        return Frame(image, device_ns, host, int(buff.sequence), status, self._exposure_us, self._gain_db)

    def stop(self) -> None:
        if self._capture is not None:
            cap, self._capture = self._capture, None
            try:
                cap.close()  # STREAMOFF, munmap, REQBUFS 0
            except OSError:
                pass

    def close(self) -> None:
        self.stop()
        if self._dev is not None:
            self._dev.close()
            self._dev = None
