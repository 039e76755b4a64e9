"""V4L2Camera against a fake device at linuxpy's ioctl/mmap boundary (like linuxpy's own tests).

These machines have no /dev/video*: the fake answers the ioctls linuxpy sends (QUERYCAP, S_FMT/G_FMT,
REQBUFS, QUERYBUF, QBUF/DQBUF, STREAMON/OFF, S_PARM) and serves mmap'd buffers, so everything above the
kernel (linuxpy's MMAP capture path and our backend) runs for real. The frames carry injected sequence
gaps, an error flag and a short buffer.
"""

from __future__ import annotations

import contextlib
import errno
import time
import types
from unittest import mock

import numpy as np
import pytest

pytest.importorskip("linuxpy")
from linuxpy.video import raw  # noqa: E402

from capture.base import CameraSettings, CaptureError, CaptureTimeout  # noqa: E402
from capture.rig import CameraSpec  # noqa: E402
from capture.v4l2 import V4L2Camera, decode  # noqa: E402


class _Map(bytearray):
    """What the fake's mmap returns: a writable buffer linuxpy slices and closes."""

    closed = False

    def close(self):
        self.closed = True


class FakeV4L2:
    """A V4L2 capture device at the ioctl/mmap boundary.

    frames: (sequence, timestamp_us, flags, fraction of the image delivered) in order; the image of a frame
    is a ramp offset by its sequence number, so tests can check which frame they got.
    align: the driver rounds widths down to a multiple of it (as real drivers do).
    """

    def __init__(self, frames, align=1, pad=0) -> None:
        self.frames, self.align, self.pad = list(frames), align, pad
        self.width, self.height, self.fourcc = 64, 48, raw.PixelFormat.GREY
        self.bufs: list[_Map] = []
        self.queued: list[int] = []
        self.streaming = False
        self.fps = 30
        self.log: list[str] = []
        self.fd = 4242

    # -- format ---------------------------------------------------------------------------------------
    @property
    def bytes_pp(self):
        return 2 if self.fourcc == raw.PixelFormat.Y16 else 1

    @property
    def bytesperline(self):
        return self.width * self.bytes_pp + self.pad

    def image(self, seq) -> np.ndarray:
        dtype = np.uint16 if self.bytes_pp == 2 else np.uint8
        ramp = (np.arange(self.height)[:, None] + np.arange(self.width)[None, :] + seq * 7) % 250
        return ramp.astype(dtype) * (1000 if dtype == np.uint16 else 1)

    # -- the patched calls ----------------------------------------------------------------------------
    def open(self, *args, **kwargs):
        fobj = mock.Mock()
        fobj.fileno.return_value = self.fd
        fobj.closed = False
        return fobj

    def ioctl(self, fd, ioc, arg=None):  # noqa: C901 - one branch per request
        assert (fd if isinstance(fd, int) else fd.fileno()) == self.fd
        if isinstance(arg, raw.v4l2_capability):
            arg.driver, arg.card, arg.bus_info = b"fake", b"fake camera", b"fake:0"
            arg.capabilities = arg.device_caps = raw.Capability.STREAMING | raw.Capability.VIDEO_CAPTURE
        elif isinstance(arg, raw.v4l2_format):
            if ioc == raw.IOC.S_FMT:
                self.width = arg.fmt.pix.width // self.align * self.align
                self.height, self.fourcc = arg.fmt.pix.height, arg.fmt.pix.pixelformat
            arg.fmt.pix.width, arg.fmt.pix.height, arg.fmt.pix.pixelformat = self.width, self.height, self.fourcc
            arg.fmt.pix.bytesperline = self.bytesperline
            arg.fmt.pix.sizeimage = self.bytesperline * self.height
        elif isinstance(arg, raw.v4l2_requestbuffers):
            self.log.append(f"REQBUFS {arg.count}")
            self.bufs = [_Map(self.bytesperline * self.height) for _ in range(arg.count)]
            self.queued = []
        elif isinstance(arg, raw.v4l2_buffer):
            if ioc == raw.IOC.QUERYBUF:
                arg.length, arg.m.offset = len(self.bufs[arg.index]), arg.index * 4096
            elif ioc == raw.IOC.QBUF:
                assert arg.index not in self.queued, "buffer queued twice"
                self.queued.append(arg.index)
            elif ioc == raw.IOC.DQBUF:
                if not (self.streaming and self.frames and self.queued):
                    raise OSError(errno.EAGAIN, "Resource temporarily unavailable")
                seq, ts_us, flags, fraction = self.frames.pop(0)
                index = self.queued.pop(0)
                img = self.image(seq)
                full = np.zeros((self.height, self.bytesperline), np.uint8)
                full[:, : self.width * self.bytes_pp] = img.view(np.uint8).reshape(self.height, -1)
                n = int(full.size * fraction)
                self.bufs[index][:n] = full.reshape(-1)[:n].tobytes()
                arg.index, arg.bytesused, arg.sequence, arg.flags = index, n, seq, flags
                arg.timestamp.secs, arg.timestamp.usecs = divmod(ts_us, 1_000_000)
        elif ioc == raw.IOC.STREAMON:
            self.streaming = True
            self.log.append("STREAMON")
        elif ioc == raw.IOC.STREAMOFF:
            self.streaming = False
            self.log.append("STREAMOFF")
        elif ioc == raw.IOC.S_PARM:
            tpf = arg.parm.capture.timeperframe
            self.fps = tpf.denominator / tpf.numerator
        else:
            raise OSError(errno.EINVAL, "not supported by the fake")
        return 0

    def mmap(self, fd, length, offset=0, **kwargs):
        assert fd == self.fd
        buf = self.bufs[offset // 4096]
        assert len(buf) == length
        return buf

    def select(self, readers, writers, other, timeout=None):
        if self.streaming and self.frames and self.queued:
            return readers, [], []
        time.sleep(min(timeout or 0, 0.02))
        return [], [], []

    @contextlib.contextmanager
    def installed(self):
        with contextlib.ExitStack() as stack:
            stack.enter_context(mock.patch("linuxpy.ioctl.fcntl.ioctl", self.ioctl))
            stack.enter_context(mock.patch("linuxpy.io.open", self.open))
            stack.enter_context(mock.patch("linuxpy.video.device.mmap.mmap", self.mmap))
            stack.enter_context(mock.patch("linuxpy.io.IO.select", types.SimpleNamespace(select=self.select)))
            stack.enter_context(mock.patch("linuxpy.device.os.get_blocking", lambda fd: False))
            yield self


@pytest.fixture
def devpath(tmp_path):
    p = tmp_path / "video7"
    p.touch()  # the backend checks that the device node exists before linuxpy opens it
    return str(p)


ERR = int(raw.BufferFlag.ERROR)
# sequence numbers with gaps (3, 4 and 7, 8 dropped), one error-flagged buffer, one short buffer
SCRIPT = [
    (0, 1_000_000, 0, 1.0),
    (1, 1_033_333, 0, 1.0),
    (2, 1_066_666, 0, 1.0),
    (5, 1_166_666, 0, 1.0),
    (6, 1_200_000, ERR, 1.0),
    (9, 1_300_000, 0, 0.5),
    (10, 1_333_333, 0, 1.0),
]


def test_sequence_gaps_and_timestamps_pass_through(devpath):
    fake = FakeV4L2(SCRIPT, pad=16)
    with fake.installed():
        cam = V4L2Camera("uvc0", devpath, n_buffers=3)
        cam.open()
        cam.configure(CameraSettings(roi=(0, 0, 64, 48), pixel_format="Mono8", frame_rate_hz=30))
        assert fake.fps == 30
        cam.start()
        assert fake.log == ["REQBUFS 3", "STREAMON"] and sorted(fake.queued) == [0, 1, 2]
        frames = [cam.grab(0.5) for _ in SCRIPT]
        with pytest.raises(CaptureTimeout):
            cam.grab(0.05)
        assert sorted(fake.queued) == [0, 1, 2]  # every buffer went back to the driver
        cam.close()
    assert [f.frame_id for f in frames] == [s[0] for s in SCRIPT]
    assert [f.device_timestamp_ns for f in frames] == [s[1] * 1000 for s in SCRIPT]
    gaps = np.diff([f.frame_id for f in frames])
    assert list(np.flatnonzero(gaps > 1)) == [2, 4]  # the two drops are detectable from frame ids
    assert [f.status for f in frames] == ["ok"] * 4 + ["error", "incomplete", "ok"]
    for f, (seq, *_rest) in zip(frames, SCRIPT):
        assert f.image.shape == (48, 64) and f.image.dtype == np.uint8
        if f.status == "ok":
            np.testing.assert_array_equal(f.image, fake.image(seq))  # stride padding removed
    assert all(b.closed for b in fake.bufs) and fake.log[-2:] == ["STREAMOFF", "REQBUFS 0"]
    assert all(abs(f.host_timestamp_ns - time.time_ns()) < 60e9 for f in frames)


def test_mono16_with_padding(devpath):
    fake = FakeV4L2([(41, 5_000_000, 0, 1.0)], pad=8)
    with fake.installed(), V4L2Camera("ir", devpath) as cam:
        cam.configure(CameraSettings(roi=(0, 0, 32, 16), pixel_format="Mono16"))
        cam.start()
        f = cam.grab(0.5)
    assert f.image.dtype == np.uint16 and f.image.shape == (16, 32) and f.frame_id == 41
    np.testing.assert_array_equal(f.image, fake.image(41))


def test_driver_adjusted_format_is_an_error(devpath):
    with FakeV4L2([], align=16).installed(), V4L2Camera("c", devpath) as cam:
        with pytest.raises(CaptureError, match=r"asked for 100x50 GREY, the driver gave 96x50 GREY"):
            cam.configure(CameraSettings(roi=(0, 0, 100, 50), pixel_format="Mono8"))
        with pytest.raises(CaptureError, match="only free-run"):
            cam.configure(CameraSettings(trigger="software"))
        with pytest.raises(CaptureError, match="no exposure_time_absolute control"):
            cam.configure(CameraSettings(exposure_us=1000))


def test_missing_device_is_one_line_error():
    cam = V4L2Camera.from_spec(CameraSpec("c", "v4l2", "input", {"device": 97}))
    with pytest.raises(CaptureError) as e:
        cam.open()
    assert str(e.value) == "camera c: /dev/video97 does not exist (no such V4L2 device)"


def test_decode_rejects_unknown_format():
    fmt = types.SimpleNamespace(width=4, height=2, bytes_per_line=8, pixel_format=raw.PixelFormat.NV12)
    with pytest.raises(CaptureError, match="'NV12' is not supported"):
        decode(bytes(12), fmt)
