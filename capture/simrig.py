"""Geometry of simulated rigs: the true mrcal camera models that the simulator renders with."""

from __future__ import annotations

import mrcal
import numpy as np

from .rig import CameraSpec, Rig, RigError


def look_at_rt_cam_ref(position, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """mrcal rt_cam_ref (6,) for a camera at `position` (m, world) looking at `target`.

    Camera axes follow mrcal: x right, y down, z forward. World is z up.
    """
    p, t, u = (np.asarray(v, dtype=float) for v in (position, target, up))
    forward = t - p
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, u)
    if np.linalg.norm(right) < 1e-9:
        raise RigError("a simulated camera looks straight along the up axis; give it another look_at")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R_cam_ref = np.stack([right, down, forward])  # rows: camera axes in world coordinates
    Rt = np.vstack([R_cam_ref, -R_cam_ref @ p])
    return mrcal.rt_from_Rt(Rt)


def sim_camera_model(spec: CameraSpec) -> mrcal.cameramodel:
    """The true model of a simulated camera from its rig-file table.

    Keys: azimuth_deg (about the z axis, from +x), distance_m, height_m, look_at [x, y, z],
    focal_px, size [W, H], lensmodel, distortion (the lens model's coefficients after fx fy cx cy).
    """
    o = spec.options
    try:
        az = np.radians(float(o["azimuth_deg"]))
        d, h = float(o["distance_m"]), float(o["height_m"])
        W, H = (int(v) for v in o["size"])
        f = float(o["focal_px"])
        lensmodel = o.get("lensmodel", "LENSMODEL_PINHOLE")
        distortion = [float(v) for v in o.get("distortion", [])]
        look_at = o.get("look_at", [0.0, 0.0, h])
    except KeyError as e:
        raise RigError(f"simulated camera {spec.name!r}: missing key {e.args[0]!r}") from None
    nconfig = mrcal.lensmodel_num_params(lensmodel) - 4
    if len(distortion) != nconfig:
        raise RigError(
            f"simulated camera {spec.name!r}: {lensmodel} takes {nconfig} distortion values, got {len(distortion)}"
        )
    intrinsics = np.array([f, f, (W - 1) / 2.0, (H - 1) / 2.0, *distortion])
    position = np.array([d * np.cos(az), d * np.sin(az), h])
    return mrcal.cameramodel(
        intrinsics=(lensmodel, intrinsics),
        imagersize=np.array([W, H]),
        rt_cam_ref=look_at_rt_cam_ref(position, look_at),
    )


def sim_camera_models(rig: Rig) -> dict[str, mrcal.cameramodel]:
    """True models of every simulated camera of the rig, by name."""
    return {c.name: sim_camera_model(c) for c in rig.cameras if c.backend == "sim"}
