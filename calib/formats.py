"""Camera calibrations in common formats -> mrcal camera models in firerig's world frame (metres, z up).

Conventions (each tested by projecting a known point, tests/test_formats.py):

- mrcal: a model's extrinsics ``rt_cam_ref`` map world points to camera coordinates; the camera looks down
  +z with +x right and +y down; pixel coordinates have integer values at pixel centres.
- NeRF transforms JSON (``camera_angle_x``, per frame a 4 x 4 ``transform_matrix``): camera-to-world; the
  camera looks down -z with +x right and +y up. f = 0.5 W / tan(0.5 camera_angle_x) for both axes unless
  ``camera_angle_y`` / ``fl_x`` / ``fl_y`` say otherwise; principal point (W/2, H/2) as NeRF's ray code
  uses it (pixel i's ray through (i - W/2) / f), or ``cx`` / ``cy``; distortion ``k1 k2 p1 p2`` if present.
- OpenCV (YAML or JSON): K (3 x 3), distortion (OpenCV order k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4]]]),
  world-to-camera R (3 x 3, or a Rodrigues ``rvec``) and t: x_cam = R x_world + t; image size.
- World up: a source world with +y up (NeRF data such as ScalarFlow) is turned into z up by the rotation
  about +x by +90 degrees, (x, y, z) -> (x, -z, y): right-handed, metres unchanged, no translation. ``up``
  names the source world's up axis: "z" (no change), "y" or "-y".
"""

from __future__ import annotations

import json
import math
import pathlib
from typing import Any

import mrcal
import numpy as np

from recon.errors import InputError

UP_AXES = ("z", "y", "-y")
# R_zup_from_src: rotation taking the source world's up axis onto +z (proper rotations, det +1).
_UP_ROTATIONS = {
    "z": np.eye(3),
    "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),  # about +x by +90 deg: +y -> +z, +z -> -y
    "-y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),  # about +x by -90 deg: -y -> +z
}

# OpenCV/mrcal camera axes expressed in a NeRF (OpenGL) camera's axes: x same, y and z flipped.
_CV_FROM_GL = np.diag([1.0, -1.0, -1.0])
OPENCV_LENSMODELS = {
    0: "LENSMODEL_PINHOLE",
    4: "LENSMODEL_OPENCV4",
    5: "LENSMODEL_OPENCV5",
    8: "LENSMODEL_OPENCV8",
    12: "LENSMODEL_OPENCV12",
}


class FormatError(InputError):
    """A calibration file that cannot be read; one line naming the file and the problem."""


def up_rotation(up: str) -> np.ndarray:
    """R (3, 3) with x_zup = R x_src for a source world whose up axis is `up` (one of UP_AXES)."""
    if up not in _UP_ROTATIONS:
        raise FormatError(f"world up axis must be one of {', '.join(UP_AXES)}, not {up!r}")
    return _UP_ROTATIONS[up]


def make_model(intrinsics, size, R_cam_world, t_cam_world, lensmodel: str = "LENSMODEL_PINHOLE"):
    """An mrcal model from intrinsics [fx, fy, cx, cy, dist...], size (W, H) px and x_cam = R x_world + t (m)."""
    R = np.asarray(R_cam_world, float)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise FormatError("camera rotation is not a proper rotation matrix (orthonormal, det +1)")
    Rt = np.vstack([R, np.asarray(t_cam_world, float).reshape(1, 3)])
    return mrcal.cameramodel(
        intrinsics=(lensmodel, np.asarray(intrinsics, float)),
        imagersize=np.array([int(size[0]), int(size[1])]),
        rt_cam_ref=mrcal.rt_from_Rt(Rt),
    )


def world_pose(model) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with x_cam = R x_world + t."""
    Rt = mrcal.Rt_from_rt(model.rt_cam_ref())
    return Rt[:3], Rt[3]


def rotate_world(model, R_new_old: np.ndarray):
    """The same camera in a world rotated by R_new_old (x_new = R x_old)."""
    R, t = world_pose(model)
    lens, intr = model.intrinsics()
    return make_model(intr, model.imagersize(), R @ R_new_old.T, t, lens)


def rotate_box(lo, hi, R_new_old: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The axis-aligned bounds (lo, hi) of a box's 8 corners after x_new = R x_old; refuses a box that a
    rotation other than a signed axis permutation would tilt (it would no longer be axis-aligned)."""
    if not np.allclose(np.abs(R_new_old), np.round(np.abs(R_new_old)), atol=1e-6):
        raise FormatError("the volume box would not be axis-aligned in the z-up world")
    corners = (
        np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        @ R_new_old.T
    )
    return corners.min(axis=0), corners.max(axis=0)


# ------------------------------------------------------------------------------------------------ NeRF
def _matrix(value, shape, what: str, path) -> np.ndarray:
    try:
        a = np.asarray(value, float)
    except (TypeError, ValueError):
        raise FormatError(f"{path}: {what} is not numeric") from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise FormatError(f"{path}: {what} must be a finite {' x '.join(map(str, shape))} array, got shape {a.shape}")
    return a


def _frame_name(frame: dict, i: int) -> str:
    name = frame.get("file_name") or frame.get("file_path") or f"cam{i}"
    return pathlib.PurePosixPath(str(name)).stem


def nerf_model(frame: dict, defaults: dict, size, path="<nerf>"):
    """One NeRF frame (transform_matrix, camera_angle_x...) -> an mrcal model in the file's own world."""
    c2w = _matrix(frame.get("transform_matrix"), (4, 4), "transform_matrix", path)

    def get(k: str) -> Any:
        return frame.get(k, defaults.get(k))

    W, H = (int(v) for v in size)
    if get("fl_x") is not None:
        fx = float(get("fl_x"))
    elif get("camera_angle_x") is not None:
        fx = 0.5 * W / math.tan(0.5 * float(get("camera_angle_x")))
    else:
        raise FormatError(f"{path}: a frame has neither camera_angle_x nor fl_x")
    if get("fl_y") is not None:
        fy = float(get("fl_y"))
    elif get("camera_angle_y") is not None:
        fy = 0.5 * H / math.tan(0.5 * float(get("camera_angle_y")))
    else:
        fy = fx
    cx = float(get("cx")) if get("cx") is not None else 0.5 * W
    cy = float(get("cy")) if get("cy") is not None else 0.5 * H
    dist = [float(get(k) or 0.0) for k in ("k1", "k2", "p1", "p2")]
    lens = "LENSMODEL_OPENCV4" if any(dist) else "LENSMODEL_PINHOLE"
    intr = [fx, fy, cx, cy] + (dist if any(dist) else [])
    if not (fx > 0 and fy > 0):
        raise FormatError(f"{path}: focal length must be > 0 (camera_angle_x in radians, 0 < angle < pi)")
    R_world_gl = c2w[:3, :3]
    R_world_cv = R_world_gl @ _CV_FROM_GL  # camera-to-world rotation of the OpenCV-axes camera
    centre = c2w[:3, 3]
    R = R_world_cv.T
    return make_model(intr, (W, H), R, -R @ centre, lens)


def read_nerf(path, sizes: dict | None = None) -> tuple[dict, dict]:
    """A NeRF transforms JSON -> (name -> model in the file's world, extras).

    Frames come from ``frames`` or ScalarFlow's ``train_videos`` / ``test_videos``; a frame's name is the
    stem of its file_name/file_path. Image size: ``camera_hw`` [H, W], ``w`` / ``h``, or sizes[name] (W, H)
    from the images themselves. extras: holdout (names of test_videos), frame_rate, box (lo, hi) from
    ``voxel_matrix`` / ``voxel_scale`` (the unit cube scaled by voxel_scale, then mapped by voxel_matrix)
    when present.
    """
    try:
        doc = json.loads(pathlib.Path(path).read_text())
    except OSError as e:
        raise FormatError(f"{path}: cannot read ({e.strerror})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FormatError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(doc, dict):
        raise FormatError(f"{path}: expected a JSON object with frames")
    groups = [("frames", "input"), ("train_videos", "input"), ("test_videos", "holdout")]
    models: dict[str, Any] = {}
    holdout: list[str] = []
    rates: list[float] = []
    for key, role in groups:
        frames = doc.get(key, [])
        if not isinstance(frames, list):
            raise FormatError(f"{path}: {key} must be a list")
        for i, fr in enumerate(frames):
            if not isinstance(fr, dict):
                raise FormatError(f"{path}: {key}[{i}] is not an object")
            name = _frame_name(fr, len(models))
            if name in models:
                raise FormatError(f"{path}: camera {name!r} appears twice")
            hw = fr.get("camera_hw", doc.get("camera_hw"))
            w, h = fr.get("w", doc.get("w")), fr.get("h", doc.get("h"))
            if hw is not None:
                size = (int(hw[1]), int(hw[0]))
            elif w is not None and h is not None:
                size = (int(w), int(h))
            elif sizes and name in sizes:
                size = sizes[name]
            else:
                raise FormatError(f"{path}: no image size for camera {name!r} (camera_hw, w/h, or its images)")
            models[name] = nerf_model(fr, doc, size, path)
            if role == "holdout":
                holdout.append(name)
            if fr.get("frame_rate") is not None:
                rates.append(float(fr["frame_rate"]))
    if not models:
        raise FormatError(f"{path}: no camera frames (frames, train_videos or test_videos)")
    extras: dict[str, Any] = {"holdout": holdout, "frame_rate": rates[0] if rates else None, "box": None}
    if "voxel_matrix" in doc:
        M = _matrix(doc["voxel_matrix"], (4, 4), "voxel_matrix", path)
        scale = _matrix(doc.get("voxel_scale", [1.0, 1.0, 1.0]), (3,), "voxel_scale", path)
        unit = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float) * scale
        corners = unit @ M[:3, :3].T + M[:3, 3]
        extras["box"] = (corners.min(axis=0), corners.max(axis=0))
    return models, extras


def write_nerf(models: dict, path, holdout=()) -> None:
    """Models (world frame of the file) -> a NeRF transforms JSON (frames with camera_angle_x, fl_x...)."""
    frames = []
    for name, m in models.items():
        lens, intr = m.intrinsics()
        if lens not in ("LENSMODEL_PINHOLE", "LENSMODEL_OPENCV4"):
            raise FormatError(f"camera {name}: NeRF JSON holds pinhole or k1 k2 p1 p2 models, not {lens}")
        R, t = world_pose(m)
        c2w = np.eye(4)
        c2w[:3, :3] = R.T @ _CV_FROM_GL
        c2w[:3, 3] = -R.T @ t
        W, H = (int(v) for v in m.imagersize())
        intr = [float(v) for v in intr]
        fr = {
            "file_path": name,
            "transform_matrix": c2w.tolist(),
            "w": W,
            "h": H,
            "camera_angle_x": 2 * math.atan(0.5 * W / intr[0]),
            "fl_x": intr[0],
            "fl_y": intr[1],
            "cx": intr[2],
            "cy": intr[3],
        }
        fr.update(zip(("k1", "k2", "p1", "p2"), map(float, intr[4:8])))
        frames.append(fr)
    doc = {
        "frames": [f for f in frames if f["file_path"] not in holdout],
        "test_videos": [f for f in frames if f["file_path"] in holdout],
    }
    pathlib.Path(path).write_text(json.dumps(doc, indent=1))


# ---------------------------------------------------------------------------------------------- OpenCV
def _opencv_yaml(text: str):
    """YAML as OpenCV's FileStorage writes it (a %YAML:1.0 line, !!opencv-matrix tags) or plain YAML."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    def matrix(loader, node):
        return loader.construct_mapping(node, deep=True)

    Loader.add_constructor("tag:yaml.org,2002:opencv-matrix", matrix)
    Loader.add_constructor("opencv-matrix", matrix)
    if text.startswith("%YAML:"):
        text = text.split("\n", 1)[1] if "\n" in text else ""
        text = text.lstrip("-\n ")
    return yaml.load(text, Loader=Loader)


def _cv_value(v):
    """An OpenCV matrix node {rows, cols, data} or a plain (nested) list -> array."""
    if isinstance(v, dict) and "data" in v:
        a = np.asarray(v["data"], float)
        return a.reshape(int(v["rows"]), int(v["cols"])) if "rows" in v and "cols" in v else a
    return np.asarray(v, float)


def _first(d: dict, keys):
    for k in keys:
        if k in d:
            return d[k]
    return None


def opencv_model(cam: dict, name: str, path="<opencv>"):
    """One camera's OpenCV entry -> an mrcal model in the file's world."""
    where = f"{path}: camera {name!r}"
    try:
        K = _cv_value(_first(cam, ("K", "camera_matrix", "cameraMatrix")))
        dist = _cv_value(
            _first(cam, ("dist", "D", "distortion", "distortion_coefficients", "distCoeffs")) or []
        ).ravel()
        R = _first(cam, ("R", "rotation"))
        rvec = _first(cam, ("rvec", "r"))
        t = _first(cam, ("t", "T", "tvec", "translation"))
        size = _first(cam, ("image_size", "size"))
        size = (cam["width"], cam["height"]) if size is None and "width" in cam else size
        size = (cam["image_width"], cam["image_height"]) if size is None and "image_width" in cam else size
    except (TypeError, ValueError):
        raise FormatError(f"{where}: a value is not numeric") from None
    if K is None or K.shape != (3, 3):
        raise FormatError(f"{where}: needs K (3 x 3 camera matrix)")
    if t is None or (R is None and rvec is None) or size is None:
        raise FormatError(f"{where}: needs R (or rvec), t and the image size (image_size [W, H] or width/height)")
    t = _cv_value(t).ravel()
    if R is not None:
        R = _cv_value(R).reshape(-1)
        R = R.reshape(3, 3) if R.size == 9 else mrcal.R_from_r(R) if R.size == 3 else None
    else:
        R = mrcal.R_from_r(_cv_value(rvec).ravel())
    if R is None or t.size != 3:
        raise FormatError(f"{where}: R must be 3 x 3 (or a 3-vector), t a 3-vector")
    if dist.size and not np.any(dist):
        dist = dist[:0]
    if dist.size not in OPENCV_LENSMODELS:
        raise FormatError(f"{where}: {dist.size} distortion coefficients (mrcal takes 0, 4, 5, 8 or 12)")
    intr = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist]
    if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]):
        raise FormatError(f"{where}: K has skew, which mrcal's models do not")
    return make_model(intr, tuple(int(v) for v in np.ravel(size)), R, t, OPENCV_LENSMODELS[dist.size])


def read_opencv(path) -> tuple[dict, dict]:
    """An OpenCV calibration (YAML or JSON: ``cameras: {name: {K, dist, R | rvec, t, image_size}}``, or a
    single camera at the top level named after the file) -> (name -> model, extras with box from an
    optional ``volume: {min, max}``)."""
    p = pathlib.Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise FormatError(f"{path}: cannot read ({e.strerror})") from None
    try:
        doc = json.loads(text) if p.suffix.lower() == ".json" else _opencv_yaml(text)
    except Exception as e:  # yaml raises several types
        raise FormatError(
            f"{path}: not valid {p.suffix.lstrip('.').upper() or 'YAML'} ({str(e).splitlines()[0][:80]})"
        ) from None
    if not isinstance(doc, dict):
        raise FormatError(f"{path}: expected a mapping of cameras")
    cams = doc.get(
        "cameras", {p.stem: doc} if _first(doc, ("K", "camera_matrix", "cameraMatrix")) is not None else None
    )
    if not isinstance(cams, dict) or not cams:
        raise FormatError(f"{path}: no cameras (a 'cameras' mapping of name -> K, dist, R, t, image_size)")
    models = {str(n): opencv_model(c if isinstance(c, dict) else {}, str(n), path) for n, c in cams.items()}
    extras = {"holdout": [str(h) for h in doc.get("holdout", [])], "frame_rate": doc.get("frame_rate"), "box": None}
    vol = doc.get("volume")
    if vol is not None:
        extras["box"] = (
            _matrix(vol.get("min"), (3,), "volume min", path),
            _matrix(vol.get("max"), (3,), "volume max", path),
        )
    return models, extras


def write_opencv(models: dict, path) -> None:
    """Models -> an OpenCV calibration JSON or YAML (by suffix) in the layout read_opencv reads."""
    cams = {}
    for name, m in models.items():
        lens, intr = m.intrinsics()
        if lens not in OPENCV_LENSMODELS.values():
            raise FormatError(f"camera {name}: OpenCV files hold pinhole or OPENCVn models, not {lens}")
        R, t = world_pose(m)
        intr = [float(v) for v in intr]
        K = [[intr[0], 0.0, intr[2]], [0.0, intr[1], intr[3]], [0.0, 0.0, 1.0]]
        cams[name] = {
            "K": K,
            "dist": [float(v) for v in intr[4:]],
            "R": R.tolist(),
            "t": t.tolist(),
            "image_size": [int(v) for v in m.imagersize()],
        }
    p = pathlib.Path(path)
    if p.suffix.lower() == ".json":
        p.write_text(json.dumps({"cameras": cams}, indent=1))
    else:
        import yaml

        p.write_text(yaml.safe_dump({"cameras": cams}))


# ----------------------------------------------------------------------------------------------- mrcal
def read_mrcal(path) -> tuple[dict, dict]:
    """A .cameramodel file or a folder of them -> (name (file stem) -> model, extras)."""
    p = pathlib.Path(path)
    files = sorted(p.glob("*.cameramodel")) if p.is_dir() else [p]
    if not files:
        raise FormatError(f"{path}: holds no .cameramodel files")
    models = {}
    for f in files:
        try:
            models[f.stem] = mrcal.cameramodel(str(f))
        except Exception as e:  # mrcal raises several types for a malformed file
            raise FormatError(f"{f}: not a readable mrcal cameramodel ({str(e).splitlines()[0][:80]})") from None
    return models, {"holdout": [], "frame_rate": None, "box": None}


FORMATS = ("nerf", "opencv", "mrcal")


def detect_format(path) -> str:
    """'mrcal' for .cameramodel files or folders, 'nerf' for JSON with frames / camera_angle_x, else 'opencv'."""
    p = pathlib.Path(path)
    if p.is_dir() or p.suffix == ".cameramodel":
        return "mrcal"
    if p.suffix.lower() == ".json":
        try:
            doc = json.loads(p.read_text())
        except (OSError, ValueError, UnicodeDecodeError):
            return "nerf"  # read_nerf gives the one-line error
        if isinstance(doc, dict) and not ({"frames", "train_videos", "test_videos", "camera_angle_x"} & set(doc)):
            return "opencv"
        return "nerf"
    return "opencv"


def read_calibration(path, fmt: str | None = None, up: str | None = None, sizes: dict | None = None):
    """Any FORMATS file -> (name -> model in the z-up world, extras with box (lo, hi) in the z-up world).

    up: the source world's up axis (UP_AXES); default "y" for NeRF files (NeRF data such as ScalarFlow has
    +y up), "z" for OpenCV and mrcal files.
    """
    fmt = fmt or detect_format(path)
    if fmt not in FORMATS:
        raise FormatError(f"calibration format must be one of {', '.join(FORMATS)}, not {fmt!r}")
    if not pathlib.Path(path).exists():
        raise FormatError(f"{path}: no such calibration file")
    models, extras = {
        "nerf": lambda: read_nerf(path, sizes),
        "opencv": lambda: read_opencv(path),
        "mrcal": lambda: read_mrcal(path),
    }[fmt]()
    R = up_rotation(up or ("y" if fmt == "nerf" else "z"))
    models = {n: rotate_world(m, R) for n, m in models.items()}
    if extras["box"] is not None:
        lo, hi = extras["box"]
        extras["box"] = rotate_box(lo, hi, R)
    extras["format"], extras["up"] = fmt, up or ("y" if fmt == "nerf" else "z")
    return models, extras


# ------------------------------------------------- the calibration output: a folder of mrcal models
def load_camera_models(folder) -> dict[str, mrcal.cameramodel]:
    """Every DIR/<name>.cameramodel, by name."""
    d = pathlib.Path(folder)
    if not d.is_dir():
        raise InputError(f"{folder}: no such camera-model folder")
    models = {}
    for p in sorted(d.glob("*.cameramodel")):
        try:
            models[p.stem] = mrcal.cameramodel(str(p))
        except Exception as e:  # mrcal raises several types for a malformed file
            raise InputError(f"{p}: not a readable mrcal cameramodel ({str(e).splitlines()[0][:100]})") from None
    if not models:
        raise InputError(f"{folder}: holds no .cameramodel files")
    for name, m in models.items():
        check_model(m, f"{d / name}.cameramodel")
    return models


def check_model(m: mrcal.cameramodel, where: str) -> None:
    """A usable model: positive image size, finite intrinsics with positive focal lengths, finite pose."""
    intr = np.asarray(m.intrinsics()[1], float)
    size = np.asarray(m.imagersize())
    if size.shape != (2,) or np.any(size < 1):
        raise InputError(f"{where}: image size {size.tolist()} is not positive")
    if not np.all(np.isfinite(intr)) or len(intr) < 2 or np.any(intr[:2] <= 0):
        raise InputError(f"{where}: focal lengths must be finite and > 0, got {intr[:2].tolist()}")
    if not np.all(np.isfinite(m.extrinsics_rt_fromref())):
        raise InputError(f"{where}: the pose (rt_cam_ref) is not finite")
