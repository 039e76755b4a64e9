"""Rig files: TOML descriptions of the cameras, their synchronization and (for simulated rigs) the scene.

See rigs/*.toml. ``load_rig(path)`` returns a :class:`Rig`; every camera table is merged over
``[camera_defaults]``. Errors name the file and the key.
"""

from __future__ import annotations

import dataclasses
import pathlib
import tomllib

import numpy as np

from .rigschema import ROLES, SYNC_MODES, RigError, validate  # noqa: F401 (re-exported)


@dataclasses.dataclass
class CameraSpec:
    name: str
    backend: str
    role: str
    options: dict  # everything else in the camera's table, backend-specific


@dataclasses.dataclass
class Rig:
    name: str
    path: str
    text: str  # the TOML source, stored verbatim in recordings
    sync: dict
    volume_min: np.ndarray  # (3,) metres
    volume_max: np.ndarray  # (3,) metres
    scene: dict | None
    cameras: list[CameraSpec]

    @property
    def frame_rate_hz(self) -> float:
        return float(self.sync.get("frame_rate_hz", 30.0))

    def camera(self, name: str) -> CameraSpec:
        for c in self.cameras:
            if c.name == name:
                return c
        raise RigError(f"{self.path}: no camera named {name!r}")


def parse_rig(text: str, path: str = "<rig>") -> Rig:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise RigError(f"{path}: not valid TOML: {' '.join(str(e).split())}") from None
    validate(doc, path)  # capture.rigschema: types, ranges, required tables, unknown keys
    sync = dict(doc["sync"])
    vol = doc.get("volume")
    if not vol or "min" not in vol or "max" not in vol:
        raise RigError(f"{path}: a [volume] table with min = [x, y, z] and max = [x, y, z] is required")
    vmin, vmax = (np.asarray(vol[k], dtype=float) for k in ("min", "max"))
    if vmin.shape != (3,) or vmax.shape != (3,) or np.any(vmax <= vmin):
        raise RigError(f"{path}: [volume] min and max must be 3-vectors with max > min in every axis")
    defaults = dict(doc.get("camera_defaults", {}))
    cams: list[CameraSpec] = []
    for i, table in enumerate(doc.get("cameras", [])):
        merged = {**defaults, **table}
        name = merged.pop("name", None)
        if not name or not isinstance(name, str):
            raise RigError(f"{path}: [[cameras]] entry {i} has no name")
        if any(c.name == name for c in cams):
            raise RigError(f"{path}: camera name {name!r} is used twice")
        backend = merged.pop("backend", None)
        if not backend:
            raise RigError(f"{path}: camera {name!r} has no backend")
        role = merged.pop("role", "input")
        if role not in ROLES:
            raise RigError(f"{path}: camera {name!r}: role must be one of {', '.join(ROLES)}, not {role!r}")
        cams.append(CameraSpec(name, backend, role, merged))
    if not cams:
        raise RigError(f"{path}: no [[cameras]]")
    return Rig(doc.get("name", pathlib.Path(path).stem), path, text, sync, vmin, vmax, doc.get("scene"), cams)


def load_rig(path) -> Rig:
    p = pathlib.Path(path)
    try:
        text = p.read_text()
    except UnicodeDecodeError:
        raise RigError(f"{path}: not a text (UTF-8) rig file") from None
    except OSError as e:
        raise RigError(f"cannot read rig file {path}: {e.strerror}") from None
    return parse_rig(text, str(path))
