"""calib.images: calibration from folders/videos of real chessboard images (OpenCV's stereo samples from
Debian's opencv-doc), against OpenCV's own stereoCalibrate on the same corners."""

import argparse
import shutil

import cv2
import numpy as np
import pytest

import calib
from bench.calibration import SQUARE_M, firerig_pair, opencv_samples, opencv_stereo, shared_corners, split_pairs
from calib.config import BoardSpec, CalibError
from calib.images import calibrate_images, parse_board, parse_sources
from pipeline.commands.calibrate import register

SAMPLES = opencv_samples()
pytestmark = pytest.mark.skipif(
    SAMPLES is None,
    reason="OpenCV's stereo chessboards (opencv-doc left01.jpg..right14.jpg) not found: scripts/setup.sh "
    "unpacks them into .venv/share/opencv-examples, or set FIRERIG_OPENCV_DATA",
)
BOARD = BoardSpec(9, 6, SQUARE_M)


def cli(argv):
    p = argparse.ArgumentParser()
    register(p.add_subparsers())
    args = p.parse_args(["calibrate", *map(str, argv)])
    return args.func(args)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """firerig's OPENCV8 calibration of the 13 pairs: (sources, out folder, result of firerig_pair)."""
    d = tmp_path_factory.mktemp("opencv")
    sources = split_pairs(SAMPLES, d / "img")
    return sources, d / "cams", firerig_pair(sources, d / "cams", "LENSMODEL_OPENCV8")


def test_agrees_with_opencv_stereo_calibrate(pair):
    """Same corners, both solvers: RMS within 10 %, baseline within 0.5 %; every view found."""
    sources, out, ours = pair
    obj, left, right, size = shared_corners(out)
    assert len(obj) == 13 and size == (640, 480)
    peer = opencv_stereo(obj, left, right, size, rational=True)
    assert 0.9 < ours["rms_px"] / peer["rms_px"] < 1.1, (ours["rms_px"], peer["rms_px"])
    assert abs(ours["baseline_m"] / peer["baseline_m"] - 1) < 0.005, (ours["baseline_m"], peer["baseline_m"])
    assert ours["rms_px"] < 0.5  # sub-pixel fit on real images
    cams = ours["manifest"]["cameras"]
    assert all(c["views_used"] == 13 and c["images_not_found"] == [] for c in cams.values())
    models = calib.load_models(out)
    assert list(models) == ["left", "right"] and models["left"].imagersize().tolist() == [640, 480]


def test_views_without_the_board_are_flagged(tmp_path, capsys):
    """A view whose board is half out of the picture is named in the CLI's output and in the report."""
    sources = split_pairs(SAMPLES, tmp_path / "img")
    bad = sources["left"] / "left05.jpg"
    img = cv2.imread(str(bad.resolve()), cv2.IMREAD_GRAYSCALE)
    bad.unlink()
    shifted = np.full_like(img, 128)
    shifted[:, : img.shape[1] // 2] = img[:, img.shape[1] // 2 :]  # board partly out of view
    cv2.imwrite(str(bad), shifted)
    out = tmp_path / "cams"
    assert (
        cli(
            ["--images", f"left={sources['left']}", f"right={sources['right']}", "--board", "9x6"]
            + ["--square", SQUARE_M, "-o", out]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "left: 12 views" in printed and "board not found in 1 views (left05.jpg)" in printed
    man = calib.load_manifest(out)
    assert man["cameras"]["left"]["images_not_found"] == ["left05.jpg"]
    assert man["cameras"]["right"]["images_not_found"] == [] and man["cameras"]["right"]["views_used"] == 13
    assert man["source_images"]["left"] == str(sources["left"].resolve())
    text, _ = calib.quality_report(out, png=False)
    assert "note: left: board not found in views left05.jpg" in text


def test_video_source(tmp_path, pair):
    """A camera given as a video (MJPG AVI of its images) calibrates like the folder it came from."""
    sources, _, ours = pair
    video = tmp_path / "left.avi"
    frames = [cv2.imread(str(p.resolve())) for p in sorted(sources["left"].iterdir())]
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (640, 480))
    for f in frames:
        w.write(f)
    w.release()
    man = calibrate_images({"left": video, "right": sources["right"]}, tmp_path / "cams", BOARD)
    assert man["cameras"]["left"]["views_used"] == 13
    models = calib.load_models(tmp_path / "cams")
    base = np.linalg.norm(models["left"].Rt_ref_cam()[3] - models["right"].Rt_ref_cam()[3])
    assert abs(base / ours["baseline_m"] - 1) < 0.02


def test_bad_image_inputs(tmp_path, pair):
    sources = pair[0]
    with pytest.raises(CalibError, match="COLSxROWS"):
        parse_board("9by6", 0.02)
    with pytest.raises(CalibError, match="positive"):
        parse_board("9x6", -1)
    with pytest.raises(CalibError, match="does not exist"):
        parse_sources([f"left={tmp_path / 'nope'}"])
    with pytest.raises(CalibError, match="given twice"):
        parse_sources([f"a={sources['left']}", f"a={sources['right']}"])
    with pytest.raises(CalibError, match="NAME=DIR"):
        parse_sources([str(sources["left"])])
    fewer = tmp_path / "fewer"
    shutil.copytree(sources["right"], fewer, symlinks=True)
    (fewer / "right14.jpg").unlink()
    with pytest.raises(CalibError, match="left 13, right 12"):
        calibrate_images({"left": sources["left"], "right": fewer}, tmp_path / "o", BOARD)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CalibError, match="no images"):
        calibrate_images({"left": empty}, tmp_path / "o", BOARD)
    (empty / "x.jpg").write_text("not a jpeg")
    with pytest.raises(CalibError, match="not a readable image"):
        calibrate_images({"left": empty}, tmp_path / "o", BOARD)
    with pytest.raises(CalibError, match="not found in any frame"):  # wrong board size
        calibrate_images(sources, tmp_path / "o", BoardSpec(11, 8, SQUARE_M))
    with pytest.raises(CalibError, match="--board"):
        cli(["--images", f"left={sources['left']}", "-o", tmp_path / "o"])
