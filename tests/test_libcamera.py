"""The libcamera backend.

With the bindings built (``make libcamera LIBCAMERA_SRC=...``: libcamera 0.7.1+rpt20260429 with its virtual
pipeline handler) the tests run the real library with virtual cameras, each scenario in a subprocess inside a
private mount namespace (``unshare -m``): the camera manager needs a sysfs media-device folder that these
machines lack, so a tmpfs goes over /sys/bus with an empty /sys/bus/media/devices, and another over the
installed pipeline/virtual folder with the test's virtual.yaml. There: enumerate, acquire (and a second
acquire refused), configure (size, format), validation failures, libcamera's own buffer allocation failing
(no /dev/dma_heap, no /dev/udmabuf) as one line, and streaming from the virtual pipeline into memfd-backed
frame buffers (requests, completion, sequence numbers, sensor timestamps), also through the recorder.

What the virtual pipeline never does (drop a frame, fail or cancel a request) is tested at the bindings'
Python API: a stand-in module with the same objects (CameraManager, Camera, Request, FrameBuffer,
FrameMetadata, MappedFrameBuffer) replays scripted sequence gaps and failed buffers into the backend and the
recorder's drop detection. That part runs everywhere; the real-library part skips with the reason.
"""

from __future__ import annotations

import contextlib
import enum
import importlib.util
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import types

import numpy as np
import pytest

from capture.backends import list_cameras, open_camera
from capture.base import CameraSettings, CaptureError, CaptureTimeout
from capture.libcamera import NOT_INSTALLED, LibcameraCamera, to_image
from capture.rig import CameraSpec
from capture.sync import DropDetector

ROOT = pathlib.Path(__file__).resolve().parents[1]
HAVE_BINDINGS = importlib.util.find_spec("libcamera") is not None


def _child_path() -> str:
    """PYTHONPATH for a child: this tree, and the bindings' folder (they may come from PYTHONPATH, not a .pth)."""
    spec = importlib.util.find_spec("libcamera")
    return os.pathsep.join([str(ROOT)] + ([str(pathlib.Path(spec.origin).parents[1])] if spec and spec.origin else []))


CAN_UNSHARE = shutil.which("unshare") is not None and os.geteuid() == 0
needs_real = pytest.mark.skipif(
    not (HAVE_BINDINGS and CAN_UNSHARE),
    reason="libcamera Python bindings are not built (make libcamera LIBCAMERA_SRC=<libcamera source tarball>)"
    if not HAVE_BINDINGS
    else "needs root and unshare(1) for a private mount namespace (sysfs media folder)",
)

VIRTUAL_YAML = """\
%YAML 1.1
---
"Virtual0":
  supported_formats:
  - width: 640
    height: 480
  - width: 320
    height: 240
  test_pattern: "bars"
  location: "CameraLocationFront"
  model: "firerig virtual A"
"Virtual1":
  supported_formats:
  - width: 320
    height: 240
  test_pattern: "lines"
  location: "CameraLocationBack"
  model: "firerig virtual B"
"""


# -- the real library, in a private mount namespace ---------------------------------------------------------
def run_virtual(scenario: str, timeout: float = 60) -> dict:
    """Run `scenario` (a function of this module's _Scenarios) in a subprocess with libcamera's virtual
    cameras; returns its JSON result (assertion failures inside come back as {"error": ...})."""
    import libcamera

    prefix = pathlib.Path(libcamera.__file__).resolve().parents[4]  # PREFIX/lib/python3.X/site-packages/libcamera
    virtual = prefix / "share" / "libcamera" / "pipeline" / "virtual"
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
        f.write(VIRTUAL_YAML)
    script = (
        f"set -e; mount -t tmpfs firerig-sysbus /sys/bus; mkdir -p /sys/bus/media/devices; "
        f'mount -t tmpfs firerig-virtual "{virtual}"; cp "{f.name}" "{virtual}/virtual.yaml"; '
        f'exec "{sys.executable}" -m tests.test_libcamera {scenario}'
    )
    env = dict(os.environ, PYTHONPATH=_child_path(), LIBCAMERA_LOG_LEVELS="*:ERROR")
    try:
        p = subprocess.run(
            ["unshare", "-m", "bash", "-c", script], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
        )
    finally:
        os.unlink(f.name)
    lines = [line for line in p.stdout.splitlines() if line.startswith("{")]
    assert p.returncode == 0 and lines, f"scenario {scenario} failed ({p.returncode}):\n{p.stdout}\n{p.stderr}"
    return json.loads(lines[-1])


class _Scenarios:
    """Run inside the namespace (python -m tests.test_libcamera NAME); each returns a JSON-able dict."""

    @staticmethod
    def enumerate():
        import libcamera

        from capture.libcamera import list_devices

        rows = list_devices()
        a = LibcameraCamera("a", 0)
        a.open()
        b = LibcameraCamera("b", "Virtual1")
        b.open()
        again = LibcameraCamera("again", 0)
        try:
            again.open()
            busy = None
        except CaptureError as e:
            busy = str(e)
        missing = LibcameraCamera("m", "NoSuchCamera")
        try:
            missing.open()
        except CaptureError as e:
            absent = str(e)
        ids = (a._cam.id, b._cam.id)
        a.close()
        b.close()
        after = LibcameraCamera("after", 0)
        after.open()  # released: can be acquired again
        after.close()
        return {
            "rows": rows,
            "ids": ids,
            "busy": busy,
            "absent": absent,
            "version": libcamera.CameraManager.singleton().version,
        }

    @staticmethod
    def configure():
        out = {}
        with LibcameraCamera("c", 0) as cam:
            cam.configure(CameraSettings(roi=(0, 0, 320, 240)))
            out["geom"] = list(cam._geom)
            for key, settings in (
                ("size", CameraSettings(roi=(0, 0, 123, 77))),
                ("format", CameraSettings(pixel_format="Mono8", roi=(0, 0, 640, 480))),
                ("offset", CameraSettings(roi=(8, 0, 320, 240))),
                ("control", CameraSettings(exposure_us=1000)),
                ("trigger", CameraSettings(trigger="software")),
            ):
                try:
                    cam.configure(settings)
                    out[key] = None
                except CaptureError as e:
                    out[key] = str(e)
        return out

    @staticmethod
    def allocate():
        with LibcameraCamera("c", 1) as cam:
            cam.configure(CameraSettings())
            try:
                cam.start()
                return {"error": None}
            except CaptureError as e:
                return {"error": str(e), "requests": len(cam._requests)}

    @staticmethod
    def stream():
        with LibcameraCamera("c", 0, n_buffers=3, buffers="memfd") as cam:
            cam.configure(CameraSettings(roi=(0, 0, 320, 240)))
            cam.start()
            frames = [cam.grab(2.0) for _ in range(12)]
            cam.stop()
            with contextlib.suppress(CaptureError):
                cam.grab(0.1)
                raise AssertionError("grab after stop")
        det = DropDetector("libcamera", period_ns=None)
        seqs = [det.add(f) for f in frames]
        img = frames[-1].image
        return {
            "ids": [f.frame_id for f in frames],
            "seqs": seqs,
            "ts": [f.device_timestamp_ns for f in frames],
            "host": [f.host_timestamp_ns for f in frames],
            "status": [f.status for f in frames],
            "shape": list(img.shape),
            "dtype": str(img.dtype),
            "levels": int(len(np.unique(img))),
            "bars": [int(v) for v in img[120, ::40, 0]],
            "counts": [det.counts.lost, det.counts.incomplete, det.counts.out_of_order],
        }

    @staticmethod
    def record():
        import tempfile

        import h5py

        from pipeline.record import record

        rig = (
            'name = "lc2"\n[sync]\nmode = "free-run"\nframe_rate_hz = 30\n[volume]\nmin = [0, 0, 0]\n'
            'max = [1, 1, 1]\n[camera_defaults]\nbackend = "libcamera"\nbuffers = "memfd"\nsize = [320, 240]\n'
            '[[cameras]]\nname = "v0"\ncamera = "Virtual0"\n[[cameras]]\nname = "v1"\ncamera = "Virtual1"\n'
        )
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "rig.toml")
            with open(path, "w") as f:
                f.write(rig)
            summary = record(path, os.path.join(d, "take.h5"), frames=6, quiet=True)
            with h5py.File(os.path.join(d, "take.h5"), "r") as f:
                keys = sorted(f.keys())
        return {
            "framesets": summary.framesets,
            "dropped": summary.dropped,
            "lost": summary.lost_cameras,
            "written": {n: r.written for n, r in summary.cameras.items()},
            "keys": keys,
            "counts": {n: vars(r.counts) for n, r in summary.cameras.items()},
            "fps": {n: r.fps for n, r in summary.cameras.items()},
        }


@needs_real
def test_real_libcamera_enumerates_and_acquires_virtual_cameras():
    r = run_virtual("enumerate")
    assert [row["id"] for row in r["rows"]] == ["Virtual0", "Virtual1"]
    assert [row["model"] for row in r["rows"]] == ["firerig virtual A", "firerig virtual B"]
    assert r["ids"] == ["Virtual0", "Virtual1"] and r["version"].startswith("v0.7.1+rpt20260429")
    assert r["busy"] == "camera again: cannot acquire Virtual0: Failed to acquire camera: Device or resource busy"
    assert r["absent"] == "camera m: libcamera has no camera 'NoSuchCamera' (2 found: Virtual0, Virtual1)"


@needs_real
def test_real_libcamera_configure_and_validation_failures():
    r = run_virtual("configure")
    assert r["geom"][:4] == ["NV12", 320, 240, 320]
    assert r["size"] == (
        "camera c: size 123x77 is not offered by Virtual0 (libcamera adjusted it to 640x480; "
        "offered: 320x240, 400x240, 480x320, 640x360, 640x480)"
    )  # the sizes libcamera lists
    assert r["format"] == (
        "camera c: pixel format R8 is not offered by Virtual0 (libcamera adjusted it to NV12; offered: NV12)"
    )
    assert r["offset"] == "camera c: libcamera ROI offsets are not supported; give [0, 0, w, h]"
    assert r["control"] == (
        "camera c: Virtual0 has no control AeEnable, ExposureTime (leave exposure_us/gain_db/"
        "frame_rate_hz unset for it)"
    )
    assert r["trigger"] == "camera c: libcamera cameras only free-run (trigger = 'software')"


@needs_real
def test_real_libcamera_buffer_allocation_failure_is_one_line():
    r = run_virtual("allocate")
    heaps = os.path.exists("/dev/dma_heap") or os.path.exists("/dev/udmabuf")
    if heaps:
        pytest.skip("this machine has a dma-buf provider: libcamera's allocator works here")
    assert r["error"] == (
        "camera c: libcamera cannot allocate frame buffers for Virtual1: No buffer space available "
        "(this machine has neither /dev/dma_heap nor /dev/udmabuf)"
    )
    assert r["requests"] == 0


@needs_real
def test_real_libcamera_streams_into_memfd_buffers():
    r = run_virtual("stream")
    assert r["ids"] == list(range(12)) and r["seqs"] == list(range(12))  # FrameMetadata.sequence from 0
    assert r["status"] == ["ok"] * 12 and r["counts"] == [0, 0, 0]
    ts = np.array(r["ts"])
    assert np.all(np.diff(ts) > 0) and ts[0] > 0  # SensorTimestamp, ns
    assert r["shape"] == [240, 320, 3] and r["dtype"] == "uint8"
    assert r["levels"] > 4  # the colour-bar pattern, converted from NV12
    assert r["bars"][0] > 200  # white bar first


@needs_real
def test_real_libcamera_two_cameras_through_the_recorder():
    r = run_virtual("record", timeout=120)
    assert r["framesets"] == 6 and r["lost"] == [] and "framesets" in r["keys"]
    assert all(n >= 6 for n in r["written"].values())
    for c in r["counts"].values():  # consecutive sequence numbers, every buffer complete, in order
        assert (c["lost"], c["incomplete"], c["out_of_order"], c["queue_drops"]) == (0, 0, 0, 0)
    # not asserted: timestamp gaps. The virtual pipeline does not pace frames (it completes each request as
    # soon as it is queued, whatever FrameDurationLimits says), so its timestamps follow the host's scheduling.


@pytest.mark.skipif(not HAVE_BINDINGS, reason="libcamera Python bindings are not built")
def test_real_libcamera_without_sysfs_media_devices_is_one_line():
    if os.path.isdir("/sys/bus/media/devices"):
        pytest.skip("this machine has media devices")
    code = "from capture.libcamera import list_devices\ntry:\n    list_devices()\nexcept Exception as e:\n    print(e)"
    p = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        env=dict(os.environ, PYTHONPATH=_child_path(), LIBCAMERA_LOG_LEVELS="*:FATAL"),
    )
    assert p.stdout.strip().startswith("libcamera cannot start its camera manager: ")
    assert p.stdout.strip().endswith("(no /sys/bus/media/devices: this kernel has no media controller devices)")


# -- without the bindings, and at the bindings' API ---------------------------------------------------------
@pytest.mark.skipif(HAVE_BINDINGS, reason="libcamera bindings are installed")
def test_missing_bindings_give_the_documented_error():
    cam = open_camera(CameraSpec("pi0", "libcamera", "input", {"camera": 0}))
    assert isinstance(cam, LibcameraCamera)
    with pytest.raises(CaptureError) as e:
        cam.open()
    assert str(e.value) == NOT_INSTALLED
    assert {"backend": "libcamera", "error": NOT_INSTALLED} in list_cameras()


def test_to_image_strides_channel_order_and_nv12():
    h, w, stride = 4, 4, 16
    rows = np.arange(h * stride, dtype=np.uint8).reshape(h, stride)
    mono = to_image(rows.tobytes(), "R8", w, h, stride)
    np.testing.assert_array_equal(mono, rows[:, :w])
    r16 = to_image(rows.tobytes(), "R16", w, h, stride)
    assert r16.dtype == np.uint16 and r16[0, 1] == rows[0, 2] | (rows[0, 3].astype(np.uint16) << 8)
    bgr_mem = to_image(rows.tobytes(), "RGB888", w, h, stride)  # libcamera RGB888 is B,G,R in memory
    assert bgr_mem.shape == (h, w, 3) and list(bgr_mem[0, 0]) == [2, 1, 0]
    assert list(to_image(rows.tobytes(), "BGR888", w, h, stride)[0, 1]) == [3, 4, 5]
    # NV12: grey (U = V = 128) of luma 50 and 200, in two planes or back to back; the stride padding ignored
    y = np.full((h, stride), 7, np.uint8)
    y[:, :w] = [[50, 50, 200, 200]] * h
    uv = np.full((h // 2, stride), 128, np.uint8)
    for planes in ([y.tobytes(), uv.tobytes()], y.tobytes() + uv.tobytes()):
        rgb = to_image(planes, "NV12", w, h, stride)
        assert rgb.shape == (h, w, 3) and np.all(np.abs(rgb[:, :2].astype(int) - 41) <= 3)
        assert np.all(np.abs(rgb[:, 2:].astype(int) - 216) <= 3)  # BT.601 video range: 1.164 * (Y - 16)
    with pytest.raises(CaptureError, match="NV21 is not supported"):
        to_image(rows.tobytes(), "NV21", w, h, stride)


class _ControlId(str):
    """A control id (libcamera's have a .name)."""

    @property
    def name(self):
        return str(self)


class FakeLibcamera:
    """libcamera's Python API as the backend uses it, replaying scripted frames: a stand-in module.

    Its allocator's frame buffers are memfds (one plane each), mapped by the backend as real dma-bufs are.
    frames: (sequence, timestamp_ns, request status, metadata status) per completed request, in order.
    Requests complete when queued (one per script entry), written with a ramp offset by the sequence.
    """

    RequestStatus = enum.Enum("RequestStatus", "Pending Complete Cancelled")  # libcamera's Request.Status
    MetaStatus = enum.Enum("MetaStatus", "Success Error Cancelled")  # FrameMetadata.Status
    ConfigStatus = enum.Enum("ConfigStatus", "Valid Adjusted Invalid")  # CameraConfiguration.Status

    def __init__(self, frames, width=32, height=8) -> None:
        self.frames, self.w, self.h = list(frames), width, height
        self.ready: list = []
        self.rfd, self.wfd = os.pipe()
        self.log: list[str] = []
        self.fds: list[int] = []
        fake = self

        class Stream:
            pass

        class Cam:
            id = "fake0"
            properties: dict = {}
            controls: dict = {}

            def acquire(self_):
                fake.log.append("acquire")

            def release(self_):
                fake.log.append("release")

            def generate_configuration(self_, roles):
                sc = types.SimpleNamespace(
                    pixel_format="R8",
                    size=types.SimpleNamespace(width=fake.w, height=fake.h),
                    stride=fake.w + 8,
                    frame_size=(fake.w + 8) * fake.h,
                    buffer_count=0,
                    stream=Stream(),
                    formats=types.SimpleNamespace(pixel_formats=["R8"], sizes=lambda f: []),
                )
                return types.SimpleNamespace(at=lambda i: sc, validate=lambda: fake.ConfigStatus.Valid)

            def configure(self_, config):
                fake.log.append("configure")

            def create_request(self_, cookie):
                return Request(cookie)

            def start(self_, controls):
                fake.log.append("start")

            def stop(self_):
                fake.log.append("stop")

            def queue_request(self_, req):
                if not fake.frames:
                    return
                seq, ts, rstatus, mstatus = fake.frames.pop(0)
                fb = req.buffers[req.stream]
                img = (np.arange(fake.h)[:, None] + np.arange(fake.w + 8)[None, :] + seq) % 256
                os.pwrite(fb.planes[0].fd, img.astype(np.uint8).tobytes(), 0)
                fb.metadata = types.SimpleNamespace(
                    sequence=seq, timestamp=ts, status=getattr(fake.MetaStatus, mstatus)
                )
                req.status = getattr(fake.RequestStatus, rstatus)
                req.metadata = {_ControlId("SensorTimestamp"): ts}
                fake.ready.append(req)
                os.write(fake.wfd, b"x")

        class Request:
            def __init__(self_, cookie):
                self_.cookie, self_.buffers, self_.status, self_.metadata = cookie, {}, fake.RequestStatus.Pending, {}

            def add_buffer(self_, stream, fb):
                self_.stream, self_.buffers[stream] = stream, fb

            def reuse(self_):
                self_.status = fake.RequestStatus.Pending

        class Allocator:
            def __init__(self_, cam):
                self_.bufs = []

            def allocate(self_, stream):
                for _ in range(3):
                    fd = os.memfd_create("fake-dmabuf")
                    os.ftruncate(fd, (fake.w + 8) * fake.h)
                    fake.fds.append(fd)
                    plane = types.SimpleNamespace(fd=fd, offset=0, length=(fake.w + 8) * fake.h)
                    self_.bufs.append(types.SimpleNamespace(planes=[plane], metadata=None))
                return len(self_.bufs)

            def buffers(self_, stream):
                return self_.bufs

            def free(self_, stream):
                fake.log.append("free")

        class Manager:
            event_fd = self.rfd
            cameras = [Cam()]

            def get_ready_requests(self_):
                os.read(fake.rfd, 4096)
                out, fake.ready = fake.ready, []
                return out

        manager = Manager()
        self.module = types.SimpleNamespace(
            CameraManager=types.SimpleNamespace(singleton=lambda: manager),
            StreamRole=types.SimpleNamespace(Viewfinder=1),
            PixelFormat=str,
            Size=lambda w, h: types.SimpleNamespace(width=w, height=h),
            CameraConfiguration=types.SimpleNamespace(Status=self.ConfigStatus),
            FrameBufferAllocator=Allocator,
            Request=types.SimpleNamespace(Status=self.RequestStatus),
            FrameMetadata=types.SimpleNamespace(Status=self.MetaStatus),
            controls=types.SimpleNamespace(),
        )

    @contextlib.contextmanager
    def installed(self, monkeypatch):
        monkeypatch.setitem(sys.modules, "libcamera", self.module)
        try:
            yield self
        finally:
            for fd in (self.rfd, self.wfd, *self.fds):
                os.close(fd)


# sequence gaps (3, 4 and 8 never delivered), a failed buffer, a cancelled request
SCRIPT = [
    (0, 1_000_000_000, "Complete", "Success"),
    (1, 1_033_333_333, "Complete", "Success"),
    (2, 1_066_666_666, "Complete", "Success"),
    (5, 1_166_666_666, "Complete", "Success"),
    (6, 1_200_000_000, "Complete", "Error"),
    (7, 1_233_333_333, "Cancelled", "Cancelled"),
    (9, 1_300_000_000, "Complete", "Success"),
]


def test_sequence_gaps_and_failed_requests_reach_the_drop_detection(monkeypatch):
    fake = FakeLibcamera(SCRIPT)
    with fake.installed(monkeypatch):
        cam = LibcameraCamera("pi0", 0, n_buffers=3)
        cam.open()
        cam.configure(CameraSettings(roi=(0, 0, 32, 8)))
        cam.start()
        frames = [cam.grab(0.5) for _ in SCRIPT]
        with pytest.raises(CaptureTimeout):
            cam.grab(0.05)
        cam.close()
    assert fake.log == ["acquire", "configure", "start", "stop", "free", "release"]
    assert [f.frame_id for f in frames] == [s[0] for s in SCRIPT]
    assert [f.device_timestamp_ns for f in frames] == [s[1] for s in SCRIPT]
    assert [f.status for f in frames] == ["ok"] * 4 + ["error", "incomplete", "ok"]
    det = DropDetector("libcamera", period_ns=33_333_333)
    assert [det.add(f) for f in frames] == [0, 1, 2, 5, 6, 7, 9]
    assert (det.counts.lost, det.counts.incomplete, det.counts.timestamp_gaps) == (3, 2, 0)
    for f, (seq, *_rest) in zip(frames, SCRIPT):
        assert f.image.shape == (8, 32) and f.image.dtype == np.uint8
        if f.status == "ok":  # the stride padding removed, the right frame's pixels
            want = (np.arange(8)[:, None] + np.arange(32)[None, :] + seq) % 256
            np.testing.assert_array_equal(f.image, want)
        else:
            assert not f.image.any()


def test_bad_buffers_option_is_one_line():
    with pytest.raises(CaptureError, match=r"^camera c: buffers must be allocator or memfd, not 'dmabuf'$"):
        LibcameraCamera.from_spec(CameraSpec("c", "libcamera", "input", {"buffers": "dmabuf"}))


if __name__ == "__main__":  # a scenario, inside the mount namespace
    print(json.dumps(getattr(_Scenarios, sys.argv[1])()))
