"""Cameras through libcamera's Python bindings (Raspberry Pi CSI sensors, UVC via libcamera's uvcvideo pipe).

Debian 12 ships libcamera 0.0.3 without the bindings; ``scripts/build-libcamera-bindings.sh`` builds them
(opt-in, minutes). Imported lazily: without them every entry point raises one CaptureError.

Rig-file options of a ``backend = "libcamera"`` camera: ``camera`` (an index into the camera list or a
substring of the camera id; default 0), ``n_buffers`` (4), ``stream_role`` ("Viewfinder", "StillCapture",
"VideoRecording"), plus the usual settings (size or roi without offset, pixel_format, exposure_us,
gain_db as analogue gain, frame_rate_hz). Only free-run. Frame ids are FrameMetadata.sequence, device
timestamps FrameMetadata.timestamp (ns, the sensor's start of exposure on most pipelines).
"""
from __future__ import annotations

import collections
import itertools
import math
import select

import numpy as np

from .base import Camera, CameraSettings, CaptureError, CaptureTimeout, Frame, host_now_ns

NOT_INSTALLED = "libcamera Python bindings are not installed: see README 'libcamera'"
# firerig names -> libcamera (DRM fourcc) names. libcamera's RGB888 is B,G,R in memory; BGR888 is R,G,B.
PIXEL_FORMATS = {"Mono8": "R8", "Mono16": "R16", "RGB8": "BGR888", "BGR8": "RGB888"}
_cookies = itertools.count(1)
_owners: dict[int, "LibcameraCamera"] = {}  # request cookie -> camera, as ready requests of all cameras mix


def _libcamera():
    try:
        import libcamera
    except ImportError:
        raise CaptureError(NOT_INSTALLED) from None
    return libcamera


def _check(ret, what: str, name: str):
    """Older bindings return negative errno, newer raise: make both a CaptureError."""
    if isinstance(ret, int) and ret < 0:
        raise CaptureError(f"camera {name}: libcamera {what} failed (errno {-ret})")
    return ret


def list_devices() -> list[dict]:
    lc = _libcamera()
    rows = []
    for i, cam in enumerate(lc.CameraManager.singleton().cameras):
        props = {getattr(k, "name", str(k)): v for k, v in cam.properties.items()}
        rows.append({"backend": "libcamera", "id": cam.id, "address": str(i), "vendor": None,
                     "model": props.get("Model"), "serial": None})
    return rows


def to_image(plane, fourcc: str, width: int, height: int, stride: int) -> np.ndarray:
    """A numpy image from one mapped plane of a libcamera frame buffer."""
    bpp = {"R8": 1, "R10": 2, "R12": 2, "R16": 2, "RGB888": 3, "BGR888": 3, "XRGB8888": 4, "XBGR8888": 4,
           "YUYV": 2}.get(fourcc)
    if bpp is None:
        raise CaptureError(f"libcamera pixel format {fourcc} is not supported by firerig (use R8, R16, BGR888, YUYV)")
    rows = np.frombuffer(plane, np.uint8, count=stride * height).reshape(height, stride)[:, : width * bpp]
    if bpp == 1:
        return rows.copy()
    if fourcc.startswith("R1"):
        return rows.copy().view("<u2").reshape(height, width)
    if fourcc == "YUYV":
        import cv2

        return cv2.cvtColor(np.ascontiguousarray(rows).reshape(height, width, 2), cv2.COLOR_YUV2RGB_YUYV)
    px = rows.reshape(height, width, bpp)
    # memory order: RGB888/XRGB8888 = B,G,R(,X); BGR888/XBGR8888 = R,G,B(,X)
    rgb = px[..., 2::-1] if fourcc in ("RGB888", "XRGB8888") else px[..., :3]
    return np.ascontiguousarray(rgb)


class LibcameraCamera(Camera):
    """``LibcameraCamera(name, camera=0, n_buffers=4, stream_role="Viewfinder")``."""

    backend = "libcamera"

    def __init__(self, name: str, camera=0, *, n_buffers: int = 4, stream_role: str = "Viewfinder"):
        super().__init__(name)
        self.which, self.n_buffers, self.stream_role = camera, int(n_buffers), stream_role
        self._cm = self._cam = self._config = self._stream = self._allocator = None
        self._controls: dict = {}
        self._maps: dict[int, object] = {}
        self._requests: dict[int, object] = {}
        self._ready: collections.deque = collections.deque()
        self._geom = None

    @classmethod
    def from_spec(cls, spec, rig=None) -> "LibcameraCamera":
        o = spec.options
        return cls(spec.name, o.get("camera", 0), n_buffers=o.get("n_buffers", 4),
                   stream_role=o.get("stream_role", "Viewfinder"))

    def open(self) -> None:
        if self._cam is not None:
            return
        lc = _libcamera()
        self._cm = lc.CameraManager.singleton()
        cams = list(self._cm.cameras)
        if isinstance(self.which, int) or str(self.which).isdigit():
            i = int(self.which)
            cam = cams[i] if 0 <= i < len(cams) else None
        else:
            cam = next((c for c in cams if str(self.which) in c.id), None)
        if cam is None:
            raise CaptureError(f"camera {self.name}: libcamera has no camera {self.which!r} "
                               f"({len(cams)} found: {', '.join(c.id for c in cams) or 'none'})")
        try:
            _check(cam.acquire(), "acquire", self.name)
        except (RuntimeError, OSError) as e:
            raise CaptureError(f"camera {self.name}: cannot acquire {cam.id}: {e}") from None
        self._cam = cam

    def configure(self, settings: CameraSettings) -> None:
        if self._cam is None:
            raise CaptureError(f"camera {self.name}: not open")
        if settings.trigger != "free-run":
            raise CaptureError(f"camera {self.name}: libcamera cameras only free-run (trigger = {settings.trigger!r})")
        lc = _libcamera()
        role = getattr(lc.StreamRole, self.stream_role, None)
        if role is None:
            raise CaptureError(f"camera {self.name}: unknown stream_role {self.stream_role!r}")
        config = self._cam.generate_configuration([role])
        sc = config.at(0)
        want_fmt = PIXEL_FORMATS.get(settings.pixel_format, settings.pixel_format) if settings.pixel_format else None
        if want_fmt:
            sc.pixel_format = lc.PixelFormat(want_fmt)
        if settings.roi is not None:
            x, y, w, h = settings.roi
            if (x, y) != (0, 0):
                raise CaptureError(f"camera {self.name}: libcamera ROI offsets are not supported; give [0, 0, w, h]")
            sc.size = lc.Size(int(w), int(h))
        sc.buffer_count = self.n_buffers
        status = config.validate()
        if status == lc.CameraConfiguration.Status.Invalid:
            raise CaptureError(f"camera {self.name}: libcamera rejects the configuration {sc}")
        got_fmt, got = str(sc.pixel_format), (sc.size.width, sc.size.height)
        if (want_fmt and got_fmt != want_fmt) or (settings.roi is not None and got != tuple(settings.roi[2:])):
            raise CaptureError(f"camera {self.name}: asked for {want_fmt or got_fmt} "
                               f"{'x'.join(map(str, settings.roi[2:])) if settings.roi else ''}, "
                               f"libcamera adjusted it to {got_fmt} {got[0]}x{got[1]}")
        try:
            _check(self._cam.configure(config), "configure", self.name)
        except (RuntimeError, OSError) as e:
            raise CaptureError(f"camera {self.name}: libcamera configure failed: {e}") from None
        self._config, self._stream = config, sc.stream
        self._geom = (got_fmt, got[0], got[1], sc.stride)
        c, self._controls = lc.controls, {}
        if settings.exposure_us is not None or settings.gain_db is not None:
            self._controls[c.AeEnable] = False
        if settings.exposure_us is not None:
            self._controls[c.ExposureTime] = int(round(settings.exposure_us))
        if settings.gain_db is not None:
            self._controls[c.AnalogueGain] = float(10 ** (settings.gain_db / 20))
        if settings.frame_rate_hz is not None:
            d = int(round(1e6 / settings.frame_rate_hz))
            self._controls[c.FrameDurationLimits] = (d, d)

    def start(self) -> None:
        if self._stream is None:
            raise CaptureError(f"camera {self.name}: configure before start")
        if self._requests:
            return
        lc = _libcamera()
        from libcamera.utils import MappedFrameBuffer

        self._allocator = lc.FrameBufferAllocator(self._cam)
        _check(self._allocator.allocate(self._stream), "buffer allocation", self.name)
        for fb in self._allocator.buffers(self._stream):
            cookie = next(_cookies)
            req = self._cam.create_request(cookie)
            _check(req.add_buffer(self._stream, fb), "add_buffer", self.name)
            self._maps[cookie] = MappedFrameBuffer(fb).__enter__()
            self._requests[cookie] = req
            _owners[cookie] = self
        try:
            _check(self._cam.start(self._controls), "start", self.name)
            for req in self._requests.values():
                _check(self._cam.queue_request(req), "queue_request", self.name)
        except (RuntimeError, OSError) as e:
            self.stop()
            raise CaptureError(f"camera {self.name}: libcamera start failed: {e}") from None

    def _collect(self, timeout_s: float) -> None:
        """Wait on the CameraManager's event fd; hand every ready request to the camera that owns it."""
        if select.select([self._cm.event_fd], [], [], max(0.0, timeout_s))[0]:
            for req in self._cm.get_ready_requests():
                owner = _owners.get(req.cookie)
                if owner is not None:
                    owner._ready.append(req)

    def grab(self, timeout_s: float = 1.0) -> Frame:
        if not self._requests:
            raise CaptureError(f"camera {self.name}: not started")
        lc, t_end = _libcamera(), host_now_ns() + int(timeout_s * 1e9)
        while not self._ready:
            left = (t_end - host_now_ns()) / 1e9
            if left <= 0:
                raise CaptureTimeout(f"camera {self.name}: no frame within {timeout_s:g} s")
            self._collect(left)
        req = self._ready.popleft()
        host = host_now_ns()
        try:
            fb = req.buffers[self._stream]
            md = fb.metadata
            ok = req.status == lc.Request.Status.Complete and md.status == lc.FrameMetadata.Status.Success
            fmt, w, h, stride = self._geom
            if ok:
                image = to_image(self._maps[req.cookie].planes[0], fmt, w, h, stride)
            else:
                image = to_image(bytes(stride * h), fmt, w, h, stride)
            meta = {getattr(k, "name", str(k)): v for k, v in req.metadata.items()}
            gain = meta.get("AnalogueGain")
            return Frame(image, int(md.timestamp), host, int(md.sequence), "ok" if ok else "error",
                         float(meta.get("ExposureTime", float("nan"))),
                         20 * math.log10(gain) if gain else float("nan"))
        finally:
            req.reuse()
            _check(self._cam.queue_request(req), "queue_request", self.name)

    def stop(self) -> None:
        if not self._requests:
            return
        try:
            self._cam.stop()
        finally:
            for cookie, m in self._maps.items():
                m.__exit__(None, None, None)
                _owners.pop(cookie, None)
            self._maps, self._requests, self._ready = {}, {}, collections.deque()
            if self._allocator is not None and hasattr(self._allocator, "free"):
                self._allocator.free(self._stream)
            self._allocator = None

    def close(self) -> None:
        self.stop()
        if self._cam is not None:
            self._cam.release()
            self._cam = None
