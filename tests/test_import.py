"""`firerig import`: videos / image sequences + a calibration -> a take and z-up models that agree with them."""

import json
import math
import pathlib

import cv2
import numpy as np
import pytest

from calib.formats import load_camera_models
from capture.recording import Take
from pipeline.cli import main
from recon.geometry import project
from tests.test_formats import look_c2w, nerf_project

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCALARFLOW = ROOT.parent / "shared" / "data" / "scalarflow"
W, H, ANGLE, N = 160, 120, 0.7, 6


def points(i):
    """The moving dot of frame i, in the y-up world of the NeRF file (metres)."""
    return np.array([0.02 * i - 0.05, 0.25 + 0.01 * i, 0.01])


def make_capture(tmp_path, video=True):
    """Three y-up NeRF cameras (one a test view) seeing a dot that moves each frame: videos or PNG folders."""
    frames, test = [], []
    src = tmp_path / "frames"
    src.mkdir()
    for k, az in enumerate((-0.5, 0.0, 0.5)):
        name = f"cam{k}"
        c2w = look_c2w(
            [1.0 * math.sin(az), 0.3, 1.0 * math.cos(az)], np.array([0.0, 0.3, 0.0]), np.array([0.0, 1.0, 0.0])
        )
        entry = {
            "file_name": f"{name}.avi" if video else name,
            "transform_matrix": c2w.tolist(),
            "camera_angle_x": ANGLE,
            "camera_hw": [H, W],
            "frame_rate": 25,
        }
        (test if k == 1 else frames).append(entry)
        imgs = []
        for i in range(N):
            img = np.zeros((H, W, 3), np.uint8)
            u, v = nerf_project(c2w, ANGLE, W, H, points(i))
            cv2.circle(img, (int(round(u)), int(round(v))), 3, (200, 200, 200), -1)
            imgs.append(img)
        if video:
            vw = cv2.VideoWriter(str(src / f"{name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (W, H))
            assert vw.isOpened()
            for img in imgs:
                vw.write(img)
            vw.release()
        else:
            (src / name).mkdir()
            for i, img in enumerate(imgs):
                cv2.imwrite(str(src / name / f"{i:04d}.png"), img)
    scale = [0.4, 0.5, 0.4]
    M = np.eye(4)
    M[:3, 3] = [-0.2, 0.0, -0.2]
    cal = tmp_path / "info.json"
    cal.write_text(
        json.dumps({"train_videos": frames, "test_videos": test, "voxel_matrix": M.tolist(), "voxel_scale": scale})
    )
    return src, cal


def dot_centre(img):
    yy, xx = np.nonzero(img > 100)
    return np.array([xx.mean(), yy.mean()])


@pytest.mark.parametrize("video", [True, False])
def test_import_nerf_capture(tmp_path, video, capsys):
    src, cal = make_capture(tmp_path, video)
    out, cams = tmp_path / "take.h5", tmp_path / "cams"
    rc = main(
        [
            "import",
            str(src),
            "--calibration",
            str(cal),
            "-o",
            str(out),
            "--cameras-out",
            str(cams),
            "--downscale",
            "2",
            "--frames",
            "1:5",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    models = load_camera_models(cams)
    with Take(out) as take:
        assert take.n_framesets == 4 and sorted(take.names) == ["cam0", "cam1", "cam2"]
        assert take.holdout_cameras() == ["cam1"] and take.input_cameras() == ["cam0", "cam2"]
        assert take.rig.frame_rate_hz == 25.0
        np.testing.assert_allclose(np.diff(take.frameset_ts), 4e7)
        vol = take.volume()  # the y-up box [-0.2, 0.2] x [0, 0.5] x [-0.2, 0.2] -> z up
        np.testing.assert_allclose(vol.lo, [-0.2, -0.2, 0.0], atol=1e-12)
        np.testing.assert_allclose(vol.hi, [0.2, 0.2, 0.5], atol=1e-12)
        assert vol.shape == (96, 77, 77)
        R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
        for t in range(4):
            imgs = take.images(t)
            for n, img in imgs.items():
                assert img.shape == (H // 2, W // 2) and img.dtype == np.uint8  # grey, binned
                got = dot_centre(img)
                want = project(models[n], R @ points(t + 1))
                assert np.linalg.norm(got - want) < 0.75, (n, t, got, want)
    assert not list(tmp_path.glob(".*importing"))


def test_import_bad_input_one_line(tmp_path, capsys):
    src, cal = make_capture(tmp_path)
    out = tmp_path / "take.h5"
    cases = [
        (["--downscale", "0"], "--downscale must be an integer >= 1"),
        (["--frames", "5:2"], "--frames must be A:B"),
        (["--holdout", "nope"], "--holdout nope: not a camera"),
        (["--box", "1,2,3"], "--box must be 6 comma-separated numbers"),
        (["--frames", "50:60"], "has no frame 50"),
        (["--frames", f"0:{N + 100}"], f"the longest source ends at frame {N - 1} ({N} frames); give --frames 0:{N}"),
    ]
    for extra, msg in cases:
        rc = main(
            ["import", str(src), "--calibration", str(cal), "-o", str(out), "--cameras-out", str(tmp_path / "c")]
            + extra
        )
        err = capsys.readouterr().err
        assert rc == 2 and msg in err and len(err.strip().splitlines()) == 1, (extra, err)
        assert not out.exists()
    (src / "cam0.avi").write_bytes(b"not a video")
    rc = main(["import", str(src), "--calibration", str(cal), "-o", str(out), "--cameras-out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert rc == 2 and "cam0.avi: not a video OpenCV can decode" in err and not out.exists()
    cal.write_text('{"frames": [}')
    rc = main(["import", str(src), "--calibration", str(cal), "-o", str(out), "--cameras-out", str(tmp_path / "c")])
    assert rc == 2 and "not valid JSON" in capsys.readouterr().err


@pytest.mark.parametrize("header", [b"RIFF\x00\x10\x00\x00AVI LIST", b"\x00\x00\x00\x18ftypmp42"])
def test_corrupt_video_gives_the_error_line_alone(tmp_path, header):
    """A damaged video (an AVI or MP4 header, then garbage): OpenCV's and FFmpeg's own complaints (written by
    C code to stderr: "Unexpected list type", "moov atom not found") are dropped; the one error line stays.
    In a fresh process, as a user runs it (cv2 and FFmpeg set themselves up when first used)."""
    import subprocess
    import sys

    src, cal = make_capture(tmp_path)
    (src / "cam0.avi").unlink()
    (src / ("cam0.avi" if b"AVI" in header else "cam0.mp4")).write_bytes(header + np.random.default_rng(0).bytes(3000))
    args = ["import", str(src), "--calibration", str(cal), "-o", str(tmp_path / "t.h5"), "--cameras-out", "c"]
    done = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 2 and done.stderr.startswith("firerig: error: "), done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "not a video OpenCV can decode" in done.stderr, done.stderr


@pytest.mark.skipif(
    not (SCALARFLOW / "info.json").exists(),
    reason=f"ScalarFlow captures not present at {SCALARFLOW} (see its README): real-data import not run",
)
def test_import_scalarflow_box_around_smoke(tmp_path):
    """ScalarFlow (y-up NeRF): in every view the box projects around the smoke, with up in the world up in
    the image and the young plume in the lower half of the box (it rises from the bottom)."""
    import matplotlib.path

    out, cams = tmp_path / "sf.h5", tmp_path / "cams"
    assert (
        main(
            [
                "import",
                str(SCALARFLOW),
                "--calibration",
                str(SCALARFLOW / "info.json"),
                "-o",
                str(out),
                "--cameras-out",
                str(cams),
                "--downscale",
                "4",
                "--frames",
                "10:12",
            ]
        )
        == 0
    )
    models = load_camera_models(cams)
    with Take(out) as take:
        assert take.holdout_cameras() == ["train02"] and len(take.input_cameras()) == 4
        vol = take.volume()
        lo, hi = np.array(vol.lo), np.array(vol.hi)
        corners = np.array(
            [[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
        )
        mid = 0.5 * (lo + hi)
        for n, img in take.images(1).items():
            assert img.shape == (480, 270) and img.dtype == np.uint8
            p = project(models[n], corners)
            from scipy.spatial import ConvexHull

            outline = matplotlib.path.Path(p[ConvexHull(p).vertices])
            yy, xx = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
            inside = outline.contains_points(np.c_[xx.ravel(), yy.ravel()]).reshape(img.shape)
            s = img.astype(float)
            assert s[inside].sum() / s.sum() > 0.99, n
            bottom, top = project(models[n], [[mid[0], mid[1], lo[2]], [mid[0], mid[1], hi[2]]])
            assert top[1] < bottom[1] - 100, n  # z up is up in the image
            smoke_v = (yy * s).sum() / s.sum()
            assert smoke_v > 0.5 * (top[1] + bottom[1]), n
