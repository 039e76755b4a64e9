"""capture: cameras (GigE Vision through Aravis, V4L2, libcamera, simulated), genlocked recording, the take.

    load_rig(path) -> Rig                 a rig file (TOML: cameras, sync, scene)
    open_camera(spec, rig), list_cameras  a camera of any backend; what is attached
    Recorder(rig, path).run(...)          genlocked framesets -> a take, nothing lost or hidden
    RecordingWriter, Take                 the take's layout, written and read (its one owner)
    sim_camera_models(rig)                the simulated rig's true mrcal models

Names resolve on first use (PEP 562), so importing the package loads no camera library.
"""

from __future__ import annotations

import importlib
from typing import Any

_FACE = {
    "load_rig": "rig",
    "Rig": "rig",
    "CameraSpec": "rig",
    "open_camera": "backends",
    "list_cameras": "backends",
    "Recorder": "recorder",
    "RecordSummary": "recorder",
    "RecordingWriter": "recording",
    "Take": "recording",
    "sim_camera_models": "simrig",
}
__all__ = list(_FACE)


def __getattr__(name: str) -> Any:
    if name not in _FACE:
        raise AttributeError(f"module 'capture' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_FACE[name]}", __name__), name)
