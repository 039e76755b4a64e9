"""calib.formats: each format's own projection of a known point agrees with the imported mrcal model."""

import json
import math

import cv2
import mrcal
import numpy as np
import pytest

from calib import formats
from recon.geometry import camera_center, project


def nerf_project(c2w, angle_x, W, H, p):
    """NeRF's own pinhole: camera looks down -z, +y up; pixel i's ray through ((i - W/2)/f, -(j - H/2)/f, -1)."""
    f = 0.5 * W / math.tan(0.5 * angle_x)
    q = np.linalg.inv(c2w) @ np.append(p, 1.0)
    return np.array([W / 2 + f * q[0] / -q[2], H / 2 - f * q[1] / -q[2]])


def look_c2w(position, target, up):
    """NeRF camera-to-world for a camera at position looking at target (its +y towards `up`)."""
    back = np.asarray(position, float) - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[:3, :3] = np.stack([right, np.cross(back, right), back], axis=1)
    m[:3, 3] = position
    return m


def test_nerf_known_point_and_y_up(tmp_path):
    """A y-up NeRF camera: a point projects where NeRF says; after the y-up -> z-up turn the model sits at
    (x, -z, y), and a point above the target (world +y) appears above the image centre."""
    W, H, angle = 200, 300, 0.6
    c2w = look_c2w([0.3, 0.1, 1.2], np.array([0.0, 0.2, 0.0]), np.array([0.0, 1.0, 0.0]))
    path = tmp_path / "transforms.json"
    path.write_text(
        json.dumps(
            {
                "camera_angle_x": angle,
                "w": W,
                "h": H,
                "frames": [{"file_path": "./images/camA.png", "transform_matrix": c2w.tolist()}],
                "voxel_matrix": np.eye(4).tolist(),
                "voxel_scale": [0.5, 0.4, 0.3],
            }
        )
    )
    models, extras = formats.read_calibration(path)
    assert extras["format"] == "nerf" and extras["up"] == "y" and list(models) == ["camA"]
    m = models["camA"]
    R = formats.up_rotation("y")
    pts = np.array([[0.0, 0.2, 0.0], [0.05, 0.3, -0.02], [-0.04, 0.1, 0.1]])
    for p in pts:
        np.testing.assert_allclose(project(m, R @ p), nerf_project(c2w, angle, W, H, p), atol=1e-6)
    np.testing.assert_allclose(camera_center(m), [0.3, -1.2, 0.1], atol=1e-9)
    centre, above = project(m, R @ pts[0]), project(m, R @ (pts[0] + [0, 0.05, 0]))
    assert above[1] < centre[1] - 5  # up in the world is up in the image
    lo, hi = extras["box"]  # unit cube scaled (0.5, 0.4, 0.3) -> z-up: x [0, .5], y [-.3, 0], z [0, .4]
    np.testing.assert_allclose(lo, [0, -0.3, 0], atol=1e-12)
    np.testing.assert_allclose(hi, [0.5, 0, 0.4], atol=1e-12)


def test_opencv_known_point_with_distortion(tmp_path):
    """OpenCV YAML (FileStorage style, !!opencv-matrix) with distortion: cv2.projectPoints agrees."""
    K = np.array([[400.0, 0, 161.5], [0, 410.0, 118.0], [0, 0, 1]])
    dist = np.array([-0.08, 0.02, 0.001, -0.0005, 0.003])
    rvec, tvec = np.array([0.3, -0.2, 0.1]), np.array([0.05, -0.02, 1.5])

    def node(a):
        a = np.atleast_2d(a)
        data = ", ".join(repr(float(v)) for v in a.ravel())
        return f"!!opencv-matrix\n   rows: {a.shape[0]}\n   cols: {a.shape[1]}\n   dt: d\n   data: [{data}]"

    text = (
        "%YAML:1.0\n---\ncameras:\n  c0:\n    camera_matrix: "
        + node(K).replace("\n", "\n  ")
        + "\n    distortion_coefficients: "
        + node(dist).replace("\n", "\n  ")
        + "\n    rvec: "
        + node(rvec).replace("\n", "\n  ")
        + "\n    tvec: "
        + node(tvec).replace("\n", "\n  ")
        + "\n    image_width: 320\n    image_height: 240\nvolume:\n  min: [-0.1, -0.1, 0]\n  max: [0.1, 0.1, 0.3]\n"
    )
    path = tmp_path / "calib.yaml"
    path.write_text(text)
    models, extras = formats.read_calibration(path)
    m = models["c0"]
    assert m.intrinsics()[0] == "LENSMODEL_OPENCV5"
    pts = np.array([[0.0, 0.0, 0.1], [0.08, -0.05, 0.2], [-0.1, 0.07, 0.0]])
    want = cv2.projectPoints(pts, rvec, tvec, K, dist)[0].reshape(-1, 2)
    np.testing.assert_allclose(project(m, pts), want, atol=1e-6)
    np.testing.assert_allclose(extras["box"][1], [0.1, 0.1, 0.3])


@pytest.mark.parametrize(
    "fmt,suffix", [("nerf", ".json"), ("opencv", ".json"), ("opencv", ".yaml"), ("mrcal", ".cameramodel")]
)
def test_round_trips(tmp_path, fmt, suffix):
    """Write models in a format, read them back (world z up, no turn): every pixel of a point cloud agrees."""
    rng = np.random.default_rng(3)
    models = {}
    for i, lens in enumerate(["LENSMODEL_PINHOLE", "LENSMODEL_OPENCV4"]):
        az = 0.7 * i
        pos = np.array([1.2 * math.cos(az), 1.2 * math.sin(az), 0.3])
        rt = mrcal.rt_from_Rt(np.vstack([*(R := _look(pos, [0, 0, 0.2])), -R @ pos]))
        intr = [450.0 + i, 455.0, 159.5, 121.0] + ([-0.05, 0.01, 0.001, 0.0] if lens != "LENSMODEL_PINHOLE" else [])
        models[f"cam{i}"] = mrcal.cameramodel(
            intrinsics=(lens, np.array(intr)), imagersize=np.array([320, 240]), rt_cam_ref=rt
        )
    if fmt == "mrcal":
        path = tmp_path / "models"
        path.mkdir()
        for n, m in models.items():
            m.write(str(path / f"{n}{suffix}"))
    else:
        path = tmp_path / f"cal{suffix}"
        (formats.write_nerf if fmt == "nerf" else formats.write_opencv)(models, path)
    back, _ = formats.read_calibration(path, fmt, up="z")
    assert sorted(back) == sorted(models)
    pts = rng.uniform([-0.15, -0.15, 0], [0.15, 0.15, 0.4], (50, 3))
    for n, m in models.items():
        np.testing.assert_allclose(project(back[n], pts), project(m, pts), atol=1e-6)


def _look(pos, target):
    f = np.asarray(target, float) - pos
    f /= np.linalg.norm(f)
    r = np.cross(f, [0, 0, 1.0])
    r /= np.linalg.norm(r)
    return np.stack([r, np.cross(f, r), f])


def test_binned_model_matches_binned_pixels():
    """A point at pixel (u, v) of the full image lands at ((u - (f-1)/2)/f, ...) of the f x f binned one
    (recon.resolution.binned_model: the one model of binned images, import's too)."""
    from recon.resolution import binned_model

    m = mrcal.cameramodel(
        intrinsics=("LENSMODEL_PINHOLE", np.array([500.0, 500.0, 200.0, 150.0])),
        imagersize=np.array([401, 301]),
        rt_cam_ref=np.zeros(6),
    )
    s = binned_model(m, 4)
    assert list(s.imagersize()) == [100, 75]
    p = np.array([[0.01, -0.02, 1.0], [0.1, 0.05, 2.0]])
    np.testing.assert_allclose(project(s, p), (project(m, p) - 1.5) / 4, atol=1e-9)


def test_bad_files_one_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(formats.FormatError, match="not valid JSON"):
        formats.read_calibration(bad, "nerf")
    bad.write_text(
        json.dumps(
            {"frames": [{"file_path": "a", "transform_matrix": [[1, 0], [0, 1]]}], "w": 4, "h": 4, "camera_angle_x": 1}
        )
    )
    with pytest.raises(formats.FormatError, match="transform_matrix must be a finite 4 x 4"):
        formats.read_calibration(bad)
    y = tmp_path / "c.yaml"
    y.write_text(
        "cameras:\n  a:\n    K: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n    dist: [0.1, 0.2, 0.3]\n"
        "    R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n    t: [0, 0, 1]\n    image_size: [4, 4]\n"
    )
    with pytest.raises(formats.FormatError, match="3 distortion coefficients"):
        formats.read_calibration(y)
    with pytest.raises(formats.FormatError, match="up axis"):
        formats.up_rotation("x")
