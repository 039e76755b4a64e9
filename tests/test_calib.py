"""calib/: simulated chessboard take -> corners -> mrcal calibration -> world frame, report, rectification."""

import argparse
import json

import h5py
import mrcal
import numpy as np
import pytest
import scipy.ndimage

import calib
from calib import simboard
from calib.config import BoardSpec, CalibError, calib_config
from calib.corners import canonical_order, detect
from capture.recording import file_sha256
from capture.rig import load_rig, parse_rig
from capture.simrig import sim_camera_models
from pipeline.commands.calibrate import register

RIG = "rigs/sim-5cam.toml"
N_VIEWS = 30


@pytest.fixture(scope="module")
def rig():
    return load_rig(RIG)


@pytest.fixture(scope="module")
def true_models(rig):
    return sim_camera_models(rig)


@pytest.fixture(scope="module")
def take(rig, true_models, tmp_path_factory):
    path = tmp_path_factory.mktemp("take") / "chessboard.h5"
    simboard.write_take(path, rig, true_models, N_VIEWS, seed=3)
    return path


@pytest.fixture(scope="module")
def calibrated(take, tmp_path_factory):
    out = tmp_path_factory.mktemp("cameras")
    return out, calib.calibrate_take(take, out)


def volume_points(rig, n=2000):
    return np.random.default_rng(0).uniform(rig.volume_min, rig.volume_max, (n, 3))


def project(model, P):
    return mrcal.project(mrcal.transform_point_Rt(model.Rt_cam_ref(), P), *model.intrinsics())


def test_take_layout(take, rig):
    with h5py.File(take) as f:
        g = f["calibration"]
        assert list(g.attrs["board_corners"]) == [10, 7] and g.attrs["board_spacing_m"] == 0.03
        assert parse_rig(f.attrs["rig"]).name == rig.name
        for c in rig.cameras:
            d = g[c.name]["frames"]
            assert d.shape == (N_VIEWS, 240, 320) and d.dtype == np.uint8 and d.chunks == (1, 240, 320)


def test_corner_order_is_canonical(take, rig, true_models):
    """Detected corners match the true projections, whatever order OpenCV returned them in."""
    board = calib_config(rig).board
    with h5py.File(take) as f:
        image, Rt = f["calibration/cam2/frames"][1], f["calibration/true_Rt_world_board"][1]
    c = detect(image, board)
    truth = project(true_models["cam2"], mrcal.transform_point_Rt(Rt, board.points()))
    assert np.sqrt(np.mean(np.sum((c - truth) ** 2, axis=-1))) < 0.2
    for scrambled in (c[::-1], c[:, ::-1], c[::-1, ::-1]):
        np.testing.assert_array_equal(canonical_order(image, scrambled), c)


def test_models_match_truth(calibrated, rig, true_models, take):
    out, man = calibrated
    models = calib.load_models(out)
    assert list(models) == [c.name for c in rig.cameras]
    P = volume_points(rig)
    for name, m in models.items():
        t = true_models[name]
        # the same world point through the true and the recovered model (intrinsics, extrinsics and world frame)
        d = np.linalg.norm(project(m, P) - project(t, P), axis=-1)
        assert np.sqrt(np.mean(d**2)) < 0.1, name
        # mrcal's comparison of the two lenses (implied rotation fitted), over the volume's image region
        difflen, _, q0, _ = mrcal.projection_diff((t, m), distance=1.2, use_uncertainties=False, gridn_width=40)
        q = project(t, P)
        region = np.all((q0 >= q.min(axis=0)) & (q0 <= q.max(axis=0)), axis=-1)
        assert np.sqrt(np.mean(difflen[region] ** 2)) < 0.1, name
        # the world's up axis seen from the camera
        up_t, up_m = t.Rt_cam_ref()[:3] @ [0, 0, 1], m.Rt_cam_ref()[:3] @ [0, 0, 1]
        assert np.degrees(np.arccos(min(up_t @ up_m, 1.0))) < 0.2, name
        s = man["cameras"][name]
        assert s["rms_px"] < 0.2 and s["worst_px"] < 1.0 and s["views_used"] + len(s["views_not_found"]) == N_VIEWS
    assert man["world_frame"]["reference_seen_by"] == list(models)  # view 0 seen by all
    assert sum(c["views_used"] for c in man["cameras"].values()) / N_VIEWS > 4  # most views by several cameras
    np.testing.assert_array_equal(calib.load_manifest(out)["volume"]["min"], rig.volume_min)
    assert man["source_take"]["sha256"] == file_sha256(take)
    assert json.loads((out / "manifest.json").read_text())["lensmodel"] == "LENSMODEL_OPENCV8"


def test_corners_cache_is_reused(calibrated, take, monkeypatch):
    out, man = calibrated

    def fail(*a):
        raise AssertionError("corners were detected again")

    monkeypatch.setattr(calib.corners, "detect", fail)
    again = calib.calibrate_take(take, out)
    assert again["cameras"]["cam1"]["rms_px"] == pytest.approx(man["cameras"]["cam1"]["rms_px"], rel=1e-6)


def test_rectified_rows(calibrated, rig, true_models):
    out, _ = calibrated
    models = calib.load_models(out)
    P = volume_points(rig)
    for a, b in (("cam1", "cam2"), ("cam0", "cam4")):
        rp = calib.rectify_pair((models[a], models[b]), (rig.volume_min, rig.volume_max))
        # corresponding points: the true images of the same world points
        qr = [rp.rectified_pixels(i, project(true_models[n], P)) for i, n in enumerate((a, b))]
        assert np.sqrt(np.mean((qr[0][:, 1] - qr[1][:, 1]) ** 2)) < 0.05, (a, b)
        for i, n in enumerate((a, b)):  # the maps send those rectified pixels back to the input pixels
            Nel, Naz = rp.maps[i].shape[:2]
            assert np.all((qr[i] >= 0) & (qr[i] < [Naz - 1, Nel - 1]))
            back = np.stack(
                [scipy.ndimage.map_coordinates(rp.maps[i][..., k], qr[i][:, ::-1].T, order=1) for k in range(2)],
                axis=-1,
            )
            np.testing.assert_allclose(back, project(true_models[n], P), atol=0.01)
    with pytest.raises(CalibError):
        calib.rectify_pair(list(models.values())[:3], (rig.volume_min, rig.volume_max))


def test_report_and_cli(calibrated, take, tmp_path, capsys):
    out, _ = calibrated
    parser = argparse.ArgumentParser(prog="firerig")
    register(parser.add_subparsers())
    args = parser.parse_args(["calibrate", str(take), "-o", str(out)])  # corners cached by the fixture
    assert args.func(args) == 0 and "6 cameras, LENSMODEL_OPENCV8" in capsys.readouterr().out
    args = parser.parse_args(["calibrate", "--report", str(out)])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    for name in ("cam0", "val0"):
        assert name in text and (out / f"report_{name}.png").stat().st_size > 10_000
    _, quality = calib.quality_report(out, png=False)
    for q in quality:
        assert 0 < np.median(q.uncertainty_px) < 0.05 and q.coverage > 0.5, q.name
    with pytest.raises(CalibError, match="-o DIR"):
        args = parser.parse_args(["calibrate", str(take)])
        args.func(args)


# ---- bad inputs: small takes of the first views, some frames blanked or attrs changed


def small_take(path, take, rig_text=None, blank=(), board_attrs=True, n=6):
    """The first n views of `take`, cameras in `blank` ("all": every camera) showing an empty scene."""
    with h5py.File(take) as src, h5py.File(path, "w") as f:
        f.attrs["rig"] = rig_text or src.attrs["rig"]
        g = f.create_group("calibration")
        if board_attrs:
            g.attrs.update(src["calibration"].attrs)
        for name, grp in src["calibration"].items():
            if isinstance(grp, h5py.Group):
                frames = grp["frames"][:n]
                if blank == "all" or name in blank:
                    frames[:] = 115
                g.create_dataset(f"{name}/frames", data=frames)
    return path


def test_board_never_found(take, tmp_path):
    with pytest.raises(CalibError, match="not found in any frame"):
        calib.calibrate_take(small_take(tmp_path / "t.h5", take, blank="all"), tmp_path / "out")


def test_camera_never_sees_board(take, tmp_path):
    with pytest.raises(CalibError, match="camera 'cam3' saw the board in 0 of 6 views"):
        calib.calibrate_take(small_take(tmp_path / "t.h5", take, blank=("cam3",)), tmp_path / "out")


def test_wrong_board_size(take, rig, tmp_path):
    wrong = rig.text.replace("corners = [10, 7]", "corners = [9, 6]")
    with pytest.raises(CalibError, match="records a 10x7 board.*rig says 9x6"):
        calib.calibrate_take(small_take(tmp_path / "a.h5", take, wrong), tmp_path / "out")
    with pytest.raises(CalibError, match="9x6 board was not found in any frame"):  # no board recorded in the take
        calib.calibrate_take(small_take(tmp_path / "b.h5", take, wrong, board_attrs=False), tmp_path / "out")
    with pytest.raises(CalibError, match="odd\\+even"):
        BoardSpec(8, 6, 0.03)


def test_missing_camera_and_bad_lensmodel(take, tmp_path):
    t = small_take(tmp_path / "t.h5", take)
    with h5py.File(t, "a") as f:
        del f["calibration/val0"]
    with pytest.raises(CalibError, match="no /calibration frames for camera\\(s\\) val0"):
        calib.calibrate_take(t, tmp_path / "out")
    with pytest.raises(CalibError, match="unknown mrcal lens model"):
        calib.calibrate_take(take, tmp_path / "out", lensmodel="OPENCV9")
