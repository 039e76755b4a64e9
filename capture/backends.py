"""Open a rig file's camera with its backend, and list what every backend can see.

Each backend module is imported only when used, so a machine without Aravis, linuxpy or libcamera can
still run the others (and the simulator).
"""

from __future__ import annotations

import glob

from .base import Camera, CameraSettings, CaptureError
from .rig import CameraSpec, Rig

BACKENDS = ("aravis", "v4l2", "libcamera", "sim")


def camera_class(backend: str, name: str = "?") -> type[Camera]:
    """The Camera subclass of a backend name (its module imported now)."""
    cls: type[Camera]
    if backend == "aravis":
        from .aravis import AravisCamera

        cls = AravisCamera
    elif backend == "v4l2":
        from .v4l2 import V4L2Camera

        cls = V4L2Camera
    elif backend == "libcamera":
        from .libcamera import LibcameraCamera

        cls = LibcameraCamera
    elif backend == "sim":
        from .sim import SimCamera

        cls = SimCamera
    else:
        raise CaptureError(f"camera {name}: unknown backend {backend!r} (known: {', '.join(BACKENDS)})")
    return cls


def open_camera(spec: CameraSpec, rig: Rig | None = None) -> Camera:
    """The backend's Camera for ``spec`` (not yet opened: call open() or use it as a context manager)."""
    return camera_class(spec.backend, spec.name).from_spec(spec, rig)


def settings_from_spec(spec: CameraSpec, rig: Rig | None = None) -> CameraSettings:
    """CameraSettings from a camera table: roi (or size), pixel_format, exposure_us, gain_db, frame_rate_hz,
    trigger (default: the rig's [sync] mode), trigger_line, trigger_activation."""
    o = spec.options
    roi = o.get("roi")
    if roi is None and "size" in o:
        roi = (0, 0, *o["size"])
    if roi is not None and len(roi) != 4:
        raise CaptureError(f"camera {spec.name}: roi must be [x, y, width, height], not {roi!r}")
    sync = rig.sync if rig is not None else {}
    rate = o.get("frame_rate_hz", sync.get("frame_rate_hz"))
    return CameraSettings(
        roi=(int(roi[0]), int(roi[1]), int(roi[2]), int(roi[3])) if roi is not None else None,
        pixel_format=o.get("pixel_format"),
        exposure_us=o.get("exposure_us"),
        gain_db=o.get("gain_db"),
        frame_rate_hz=float(rate) if rate is not None else None,
        trigger=o.get("trigger", sync.get("mode", "free-run")),  # capture.rig checks the mode is a trigger mode
        trigger_line=o.get("trigger_line"),
        trigger_activation=o.get("trigger_activation"),
    )


def _v4l2_devices() -> list[dict]:
    out = []
    for path in sorted(glob.glob("/dev/video*"), key=lambda p: (len(p), p)):
        row: dict[str, object] = {"backend": "v4l2", "id": path, "address": path}
        try:
            from linuxpy.video.device import Capability, Device

            with Device(path) as dev:
                info = dev.info
                row.update(
                    vendor=info.driver,
                    model=info.card,
                    serial=info.bus_info,
                    capture=Capability.VIDEO_CAPTURE in info.device_capabilities,
                )
        except ImportError:
            row["error"] = "linuxpy is not installed"
        except OSError as e:
            row["error"] = e.strerror or str(e)
        out.append(row)
    return out


def list_cameras() -> list[dict]:
    """One dict per device every backend sees (backend, id, address, vendor, model, serial); a backend
    that cannot look gives one row with an ``error``."""
    rows: list[dict] = []
    try:
        from .aravis import list_devices

        rows += list_devices()
    except CaptureError as e:
        rows.append({"backend": "aravis", "error": str(e)})
    rows += _v4l2_devices()
    try:
        from .libcamera import list_devices as libcamera_devices

        rows += libcamera_devices()
    except CaptureError as e:
        rows.append({"backend": "libcamera", "error": str(e)})
    return rows
