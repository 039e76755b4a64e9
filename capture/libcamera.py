"""Cameras through libcamera's Python bindings (Raspberry Pi CSI sensors, UVC, libcamera's virtual cameras).

No Debian package has the bindings: ``make libcamera LIBCAMERA_SRC=libcamera-0.7.1+rpt20260429.tar.gz``
(scripts/build-libcamera-bindings.sh) builds libcamera with them (opt-in, minutes). Imported lazily: without
them every entry point raises one CaptureError.

Rig-file options of a ``backend = "libcamera"`` camera: ``camera`` (an index into the camera list or a
substring of the camera id; default 0), ``n_buffers`` (4), ``stream_role`` ("Viewfinder", "StillCapture",
"VideoRecording", "Raw"), ``buffers`` ("allocator": libcamera's FrameBufferAllocator, dma-bufs, what real
sensors need; "memfd": buffers the backend makes from memfd_create(2), which only libcamera's virtual pipeline
handler can fill; machines without /dev/dma_heap or /dev/udmabuf have no other way to stream from it), plus
the usual settings (size or roi without offset, pixel_format, exposure_us, gain_db as analogue gain,
frame_rate_hz). Only free-run. Frame ids are FrameMetadata.sequence, device timestamps FrameMetadata.timestamp
(ns, CLOCK_BOOTTIME on most pipelines: the sensor's start of exposure).
"""

from __future__ import annotations

import collections
import itertools
import math
import mmap
import os
import select
from typing import Any

import numpy as np

from .base import Camera, CameraSettings, CaptureError, CaptureTimeout, Frame, host_now_ns

NOT_INSTALLED = (
    "libcamera Python bindings are not installed: build them with `make libcamera "
    "LIBCAMERA_SRC=<libcamera source tarball>` (docs/libcamera-and-actions.md)"
)
# firerig names -> libcamera (DRM fourcc) names. libcamera's RGB888 is B,G,R in memory; BGR888 is R,G,B.
PIXEL_FORMATS = {"Mono8": "R8", "Mono16": "R16", "RGB8": "BGR888", "BGR8": "RGB888"}
BYTES_PER_PIXEL = {
    "R8": 1,
    "R10": 2,
    "R12": 2,
    "R16": 2,
    "RGB888": 3,
    "BGR888": 3,
    "XRGB8888": 4,
    "XBGR8888": 4,
    "YUYV": 2,
    "NV12": 1,
}
BUFFER_KINDS = ("allocator", "memfd")
_cookies = itertools.count(1)
_owners: dict[int, LibcameraCamera] = {}  # request cookie -> camera, as ready requests of all cameras mix


def _libcamera():
    try:
        import libcamera
    except ImportError:
        raise CaptureError(NOT_INSTALLED) from None
    return libcamera


def _manager():
    """The CameraManager, or one line saying why libcamera cannot start (e.g. no sysfs media devices)."""
    lc = _libcamera()
    try:
        return lc.CameraManager.singleton()
    except (RuntimeError, OSError) as e:
        hint = (
            ""
            if os.path.isdir("/sys/bus/media/devices")
            else " (no /sys/bus/media/devices: this kernel has no media controller devices)"
        )
        raise CaptureError(f"libcamera cannot start its camera manager: {_one_line(e)}{hint}") from None


def _one_line(e) -> str:
    return " ".join(str(e).split())


def _check(ret, what: str, name: str):
    """Older bindings return negative errno, newer raise: make both a CaptureError."""
    if isinstance(ret, int) and ret < 0:
        raise CaptureError(f"camera {name}: libcamera {what} failed ({os.strerror(-ret)})")
    return ret


def list_devices() -> list[dict]:
    rows = []
    for i, cam in enumerate(_manager().cameras):
        props = {getattr(k, "name", str(k)): v for k, v in cam.properties.items()}
        rows.append(
            {
                "backend": "libcamera",
                "id": cam.id,
                "address": str(i),
                "vendor": None,
                "model": props.get("Model"),
                "serial": None,
            }
        )
    return rows


def to_image(planes, fourcc: str, width: int, height: int, stride: int) -> np.ndarray:
    """A numpy image, (H, W) or (H, W, 3), from the mapped planes of one libcamera frame buffer.

    planes: a sequence of buffers (MappedFrameBuffer.planes), or one buffer holding the planes back to back.
    NV12 (what libcamera's virtual cameras give) is converted to RGB.
    """
    bpp = BYTES_PER_PIXEL.get(fourcc)
    if bpp is None:
        raise CaptureError(
            f"libcamera pixel format {fourcc} is not supported by firerig (use R8, R16, BGR888, YUYV, NV12)"
        )
    if isinstance(planes, (bytes, bytearray, memoryview)):
        planes = [planes]
    first = np.frombuffer(planes[0], np.uint8)
    if fourcc == "NV12":
        import cv2

        if len(planes) > 1:
            uv = np.frombuffer(planes[1], np.uint8, count=stride * (height // 2))
            yuv = np.concatenate([first[: stride * height], uv])
        else:
            yuv = first[: stride * height * 3 // 2]
        rows = yuv.reshape(height * 3 // 2, stride)[:, :width]
        return cv2.cvtColor(np.ascontiguousarray(rows), cv2.COLOR_YUV2RGB_NV12)
    rows = first[: stride * height].reshape(height, stride)[:, : width * bpp]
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
    return np.array(rgb)  # a copy: the buffer goes back to the camera


class MappedBuffer:
    """A frame buffer's planes mapped read-only, as memoryviews (what libcamera's uninstalled Python helper
    utils.MappedFrameBuffer does): each plane's fd mapped once, whole, planes sliced at their offsets."""

    def __init__(self, fb: Any) -> None:
        self._maps: dict[int, mmap.mmap] = {}
        self.planes: list[memoryview] = []
        for plane in fb.planes:
            fd = plane.fd
            if fd not in self._maps:
                self._maps[fd] = mmap.mmap(fd, os.lseek(fd, 0, os.SEEK_END), mmap.MAP_SHARED, mmap.PROT_READ)
            self.planes.append(memoryview(self._maps[fd])[plane.offset : plane.offset + plane.length])

    def close(self) -> None:
        for view in self.planes:
            view.release()
        for m in self._maps.values():
            try:
                m.close()
            except BufferError:  # an image still refers to it: the mapping goes with the last reference
                pass
        self.planes, self._maps = [], {}


def plane_sizes(fourcc: str, height: int, stride: int) -> list[int]:
    """Bytes of each plane of a frame (NV12: Y then interleaved UV at half height)."""
    if fourcc == "NV12":
        return [stride * height, stride * (height // 2)]
    return [stride * height]


class LibcameraCamera(Camera):
    """``LibcameraCamera(name, camera=0, n_buffers=4, stream_role="Viewfinder", buffers="allocator")``."""

    backend = "libcamera"

    def __init__(
        self, name: str, camera=0, *, n_buffers: int = 4, stream_role: str = "Viewfinder", buffers: str = "allocator"
    ):
        super().__init__(name)
        if buffers not in BUFFER_KINDS:
            raise CaptureError(f"camera {name}: buffers must be {' or '.join(BUFFER_KINDS)}, not {buffers!r}")
        self.which, self.n_buffers, self.stream_role, self.buffers = camera, int(n_buffers), stream_role, buffers
        # libcamera's CameraManager, Camera, CameraConfiguration, Stream, FrameBufferAllocator: objects of the
        # optional pybind11 bindings, which have no type information (hence Any)
        self._cm: Any = None
        self._cam: Any = None
        self._config: Any = None
        self._stream: Any = None
        self._allocator: Any = None
        self._controls: dict = {}
        self._maps: dict[int, MappedBuffer] = {}
        self._requests: dict[int, object] = {}
        self._fds: list[int] = []
        self._fbs: list = []
        self._ready: collections.deque = collections.deque()
        self._geom: tuple[str, int, int, int, int] | None = None  # (fourcc, width, height, stride, frame size)
        self._started = False

    @classmethod
    def from_spec(cls, spec, rig=None) -> LibcameraCamera:
        o = spec.options
        return cls(
            spec.name,
            o.get("camera", 0),
            n_buffers=o.get("n_buffers", 4),
            stream_role=o.get("stream_role", "Viewfinder"),
            buffers=o.get("buffers", "allocator"),
        )

    def open(self) -> None:
        if self._cam is not None:
            return
        self._cm = _manager()
        cams = list(self._cm.cameras)
        if isinstance(self.which, int) or str(self.which).isdigit():
            i = int(self.which)
            cam = cams[i] if 0 <= i < len(cams) else None
        else:
            cam = next((c for c in cams if str(self.which) in c.id), None)
        if cam is None:
            raise CaptureError(
                f"camera {self.name}: libcamera has no camera {self.which!r} "
                f"({len(cams)} found: {', '.join(c.id for c in cams) or 'none'})"
            )
        try:
            _check(cam.acquire(), "acquire", self.name)
        except (RuntimeError, OSError) as e:
            raise CaptureError(f"camera {self.name}: cannot acquire {cam.id}: {_one_line(e)}") from None
        self._cam = cam

    def configure(self, settings: CameraSettings) -> None:
        if self._cam is None:
            raise CaptureError(f"camera {self.name}: not open")
        if self._started:
            raise CaptureError(f"camera {self.name}: configure before start (or after stop)")
        if settings.trigger != "free-run":
            raise CaptureError(f"camera {self.name}: libcamera cameras only free-run (trigger = {settings.trigger!r})")
        lc = _libcamera()
        role = getattr(lc.StreamRole, self.stream_role, None)
        if role is None:
            raise CaptureError(f"camera {self.name}: unknown stream_role {self.stream_role!r}")
        config = self._cam.generate_configuration([role])
        if config is None:
            raise CaptureError(f"camera {self.name}: {self._cam.id} offers no {self.stream_role} stream")
        sc = config.at(0)
        offered = [str(f) for f in sc.formats.pixel_formats]
        want_fmt = PIXEL_FORMATS.get(settings.pixel_format, settings.pixel_format) if settings.pixel_format else None
        if want_fmt:
            try:
                sc.pixel_format = lc.PixelFormat(want_fmt)
            except (RuntimeError, ValueError, TypeError):
                raise CaptureError(f"camera {self.name}: unknown pixel format {settings.pixel_format!r}") from None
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
        if want_fmt and got_fmt != want_fmt:
            raise CaptureError(
                f"camera {self.name}: pixel format {want_fmt} is not offered by {self._cam.id} "
                f"(libcamera adjusted it to {got_fmt}; offered: {', '.join(offered)})"
            )
        if settings.roi is not None and got != tuple(settings.roi[2:]):
            sizes = sorted({str(s) for f in sc.formats.pixel_formats for s in sc.formats.sizes(f)})
            raise CaptureError(
                f"camera {self.name}: size {settings.roi[2]}x{settings.roi[3]} is not offered by "
                f"{self._cam.id} (libcamera adjusted it to {got[0]}x{got[1]}; offered: "
                f"{', '.join(sizes)})"
            )
        if got_fmt not in BYTES_PER_PIXEL:
            raise CaptureError(
                f"camera {self.name}: libcamera gives {got_fmt}, which firerig cannot convert "
                f"(use one of {', '.join(BYTES_PER_PIXEL)}; offered: {', '.join(offered)})"
            )
        try:
            _check(self._cam.configure(config), "configure", self.name)
        except (RuntimeError, OSError) as e:
            raise CaptureError(f"camera {self.name}: libcamera configure failed: {_one_line(e)}") from None
        self._config, self._stream = config, sc.stream
        self._geom = (got_fmt, got[0], got[1], sc.stride, sc.frame_size)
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
        unknown = [k.name for k in self._controls if k not in self._cam.controls]
        if unknown:
            raise CaptureError(
                f"camera {self.name}: {self._cam.id} has no control {', '.join(unknown)} "
                "(leave exposure_us/gain_db/frame_rate_hz unset for it)"
            )

    def _frame_buffers(self, lc) -> list:
        """The stream's frame buffers: libcamera's allocator (dma-bufs), or memfds."""
        if self.buffers == "memfd":
            assert self._geom is not None  # set by configure()
            fmt, _w, h, stride, _size = self._geom
            sizes = plane_sizes(fmt, h, stride)
            out = []
            for i in range(self.n_buffers):
                fd = os.memfd_create(f"firerig-{self.name}-{i}")
                self._fds.append(fd)
                os.ftruncate(fd, sum(sizes))
                offsets = np.cumsum([0, *sizes[:-1]])
                out.append(lc.FrameBuffer([lc.FrameBuffer.Plane(fd, int(o), int(n)) for o, n in zip(offsets, sizes)]))
            self._fbs = out
            return out
        self._allocator = lc.FrameBufferAllocator(self._cam)
        try:
            _check(self._allocator.allocate(self._stream), "buffer allocation", self.name)
        except (RuntimeError, OSError) as e:
            self._allocator = None
            heaps = [p for p in ("/dev/dma_heap", "/dev/udmabuf") if os.path.exists(p)]
            hint = "" if heaps else " (this machine has neither /dev/dma_heap nor /dev/udmabuf)"
            raise CaptureError(
                f"camera {self.name}: libcamera cannot allocate frame buffers for {self._cam.id}: "
                f"{_one_line(e).removeprefix('Failed to allocate buffers: ')}{hint}"
            ) from None
        return list(self._allocator.buffers(self._stream))

    def start(self) -> None:
        if self._stream is None:
            raise CaptureError(f"camera {self.name}: configure before start")
        if self._requests:
            return
        lc = _libcamera()
        try:
            for fb in self._frame_buffers(lc):
                cookie = next(_cookies)
                req = self._cam.create_request(cookie)
                _check(req.add_buffer(self._stream, fb), "add_buffer", self.name)
                self._maps[cookie] = MappedBuffer(fb)
                self._requests[cookie] = req
                _owners[cookie] = self
            _check(self._cam.start(self._controls), "start", self.name)
            self._started = True
            for req in self._requests.values():
                _check(self._cam.queue_request(req), "queue_request", self.name)
        except CaptureError:  # (a RuntimeError: first)
            self.stop()
            raise
        except (RuntimeError, OSError) as e:
            self.stop()
            raise CaptureError(f"camera {self.name}: libcamera start failed: {_one_line(e)}") from None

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
            assert self._geom is not None  # set by configure()
            fmt, w, h, stride, _size = self._geom
            planes = self._maps[req.cookie].planes if ok else [bytes(n) for n in plane_sizes(fmt, h, stride)]
            image = to_image(planes, fmt, w, h, stride)
            if not ok:
                image[...] = 0
            meta = {getattr(k, "name", str(k)): v for k, v in req.metadata.items()}
            gain = meta.get("AnalogueGain")
            # SensorTimestamp (start of exposure) where the pipeline reports it, else the buffer's timestamp
            device_ns = int(meta.get("SensorTimestamp") or md.timestamp)
            status = "ok" if ok else ("incomplete" if md.status == lc.FrameMetadata.Status.Cancelled else "error")
            return Frame(
                image,
                device_ns,
                host,
                int(md.sequence),
                status,
                float(meta.get("ExposureTime", float("nan"))),
                20 * math.log10(gain) if gain else float("nan"),
            )
        finally:
            if self._started:
                req.reuse()
                _check(self._cam.queue_request(req), "queue_request", self.name)

    def stop(self) -> None:
        if self._started:
            self._started = False
            try:
                self._cam.stop()
            except (RuntimeError, OSError):
                pass
        for m in self._maps.values():
            m.close()
        for cookie in self._requests:
            _owners.pop(cookie, None)
        self._maps, self._requests, self._ready, self._fbs = {}, {}, collections.deque(), []
        if self._allocator is not None and hasattr(self._allocator, "free"):
            self._allocator.free(self._stream)
        self._allocator = None
        for fd in self._fds:
            os.close(fd)
        self._fds = []

    def close(self) -> None:
        self.stop()
        if self._cam is not None:
            self._cam.release()
            self._cam = None
