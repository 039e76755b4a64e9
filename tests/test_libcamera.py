"""The libcamera backend. Debian 12 has no libcamera Python bindings (and libcamera 0.0.3 no virtual camera),
so the capture path cannot run here: what runs is the error without the bindings, the buffer-to-image
conversion, and dispatch. With bindings built (scripts/build-libcamera-bindings.sh) and a camera attached,
the last test captures for real."""
from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from capture.base import CameraSettings, CaptureError
from capture.backends import list_cameras, open_camera
from capture.libcamera import NOT_INSTALLED, LibcameraCamera, to_image
from capture.rig import CameraSpec

HAVE_BINDINGS = importlib.util.find_spec("libcamera") is not None


@pytest.mark.skipif(HAVE_BINDINGS, reason="libcamera bindings are installed")
def test_missing_bindings_give_the_documented_error():
    cam = open_camera(CameraSpec("pi0", "libcamera", "input", {"camera": 0}))
    assert isinstance(cam, LibcameraCamera)
    with pytest.raises(CaptureError) as e:
        cam.open()
    assert str(e.value) == NOT_INSTALLED == "libcamera Python bindings are not installed: see README 'libcamera'"
    assert {"backend": "libcamera", "error": NOT_INSTALLED} in list_cameras()


def test_to_image_strides_and_channel_order():
    h, w, stride = 3, 4, 16
    rows = np.arange(h * stride, dtype=np.uint8).reshape(h, stride)
    mono = to_image(rows.tobytes(), "R8", w, h, stride)
    np.testing.assert_array_equal(mono, rows[:, :w])
    r16 = to_image(rows.tobytes(), "R16", w, h, stride)
    assert r16.dtype == np.uint16 and r16[0, 1] == rows[0, 2] | (rows[0, 3].astype(np.uint16) << 8)
    bgr_mem = to_image(rows.tobytes(), "RGB888", w, h, stride)  # libcamera RGB888 is B,G,R in memory
    assert bgr_mem.shape == (h, w, 3) and list(bgr_mem[0, 0]) == [2, 1, 0]
    assert list(to_image(rows.tobytes(), "BGR888", w, h, stride)[0, 1]) == [3, 4, 5]
    with pytest.raises(CaptureError, match="NV12 is not supported"):
        to_image(rows.tobytes(), "NV12", w, h, stride)


@pytest.mark.skipif(not HAVE_BINDINGS, reason="libcamera Python bindings are not installed (Debian 12 has none; "
                    "scripts/build-libcamera-bindings.sh builds them); libcamera 0.0.3 has no virtual camera")
def test_capture_with_real_bindings():  # pragma: no cover - needs bindings and a camera
    from capture.libcamera import list_devices

    if not list_devices():
        pytest.skip("libcamera sees no camera")
    with LibcameraCamera("c0", 0, n_buffers=4) as cam:
        cam.configure(CameraSettings())
        cam.start()
        frames = [cam.grab(2.0) for _ in range(5)]
    assert all(b.frame_id > a.frame_id for a, b in zip(frames, frames[1:]))
    assert all(b.device_timestamp_ns > a.device_timestamp_ns for a, b in zip(frames, frames[1:]))
