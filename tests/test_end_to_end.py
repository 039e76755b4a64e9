"""The simulated rig end to end: record -> reconstruct -> held-out view and 3D error.

The bound: a reconstruction that reproduces nothing scores a held-out relative RMSE of 1.0, and sensor
noise alone (shot + read noise at the rig's settings) sets a floor of a few percent. The coarse pass
from 5 views measured 0.13 on this scene (2026-12, this repo); the test allows 0.2. It has teeth: the
same pipeline with one camera model yawed by 1.5 degrees (a realistic calibration blunder) exceeds it.
"""

import h5py
import hdf5plugin  # noqa: F401
import mrcal
import numpy as np
import pytest

import recon
from calib.formats import load_camera_models
from capture.recording import Take
from pipeline.cli import main
from recon.metrics import relative_rmse

HELDOUT_BOUND = 0.2


def test_record_reconstruct_recovers_known_scene(sim_take, tmp_path, capsys):
    take, cams = sim_take
    out = tmp_path / "density.h5"
    assert main(["reconstruct", str(take), "--cameras", str(cams), "-o", str(out)]) == 0
    with h5py.File(out) as f:
        assert f.attrs["complete"]
        assert f["density"].shape == (2, 96, 64, 64) and f["density"].chunks == (1, 96, 64, 64)
        rho = f["density"][()]
        q = {k: f["quality"][k][()] for k in f["quality"]}
        offsets = f["blobs/offsets"][()]
        assert offsets[-1] == len(f["blobs/weight"]) and np.all(f["blobs/weight"][()] >= 0)
    assert np.all(np.isfinite(rho)) and rho.min() >= 0
    assert np.all(q["heldout_rel_rmse"] < HELDOUT_BOUND)
    # measured 0.247 / 0.255 (the default, space-time preset); the truth at half its value scores 0.50, a
    # density without height (each column its mean) 0.89, zero 1.0
    assert np.all(q["density_nrmse"] < 0.35)
    png = tmp_path / "heldout.png"
    assert main(["evaluate", str(out), "--take", str(take), "--cameras", str(cams), "--png", str(png)]) == 0
    assert png.stat().st_size > 10_000
    assert "relative RMSE" in capsys.readouterr().out


def test_bound_fails_for_a_miscalibrated_camera(sim_take):
    take_path, cams = sim_take
    models = load_camera_models(cams)
    with Take(take_path) as take:
        images = take.images(0, take.input_cameras())
        held = take.images(0, ["val0"])["val0"]
        volume = take.volume()
    good = recon.reconstruct(images, models, volume, I_inf=240.0, sigma_t=12.0)
    bad_models = dict(models)
    m = mrcal.cameramodel(models["cam2"])
    rt = m.rt_cam_ref().copy()
    rt = mrcal.compose_rt(np.array([0.0, np.radians(1.5), 0.0, 0.0, 0.0, 0.0]), rt)  # pan about its centre
    m.rt_cam_ref(rt)
    bad_models["cam2"] = m
    bad = recon.reconstruct(images, bad_models, volume, I_inf=240.0, sigma_t=12.0)
    err_good = relative_rmse(good.render(models["val0"]), held)
    err_bad = relative_rmse(bad.render(models["val0"]), held)
    assert err_good < HELDOUT_BOUND < err_bad


def test_recording_layout(sim_take):
    take, _ = sim_take
    with h5py.File(take) as f:
        assert f.attrs["complete"] and "sim-5cam" in f.attrs["rig"]
        names = list(f["framesets"].attrs["cameras"])
        assert names == ["cam0", "cam1", "cam2", "cam3", "cam4", "val0"]
        np.testing.assert_array_equal(f["framesets/index"][()], [[0] * 6, [1] * 6])
        g = f["cameras/cam0"]
        assert g["frames"].dtype == np.uint8 and g["frames"].shape == (2, 240, 320)
        assert g["frames"].chunks == (1, 240, 320)
        np.testing.assert_array_equal(g["frame_id"][()], [0, 1])
        assert g["timestamp_ns"][1] - g["timestamp_ns"][0] == pytest.approx(1e9 / 100, abs=1)
        assert f["truth/density"].shape == (2, 96, 64, 64)
        # the frames differ between timesteps (the flame moves) and hold signal
        a, b = g["frames"][0].astype(float), g["frames"][1].astype(float)
        assert a.max() > 50 and np.abs(a - b).mean() > 0.05


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["record", "rigs/nope.toml", "--frames", "1", "-o", "x.h5"], "cannot read rig file"),
        (["reconstruct", "missing.h5", "--cameras", ".", "-o", "d.h5"], "no such"),
        (["record", "rigs/sim-5cam.toml", "--frames", "0", "-o", "x.h5"], "--frames must be >= 1"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, needle, capsys, tmp_path, monkeypatch):
    import pathlib

    monkeypatch.chdir(pathlib.Path(__file__).resolve().parents[1])
    argv = [a if not a.endswith(".h5") or a.startswith("missing") else str(tmp_path / a) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and err.startswith("firerig: error:")


def test_corrupt_take_gives_one_line_error(tmp_path, capsys, sim_take):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"\x89HDF\r\n\x1a\n" + b"garbage" * 100)
    assert main(["reconstruct", str(bad), "--cameras", str(sim_take[1]), "-o", str(tmp_path / "d.h5")]) == 2
    assert "not a readable HDF5 recording" in capsys.readouterr().err


def test_simulated_background_part_sees_the_empty_scene(sim_take, tmp_path):
    """`record --part background` on the simulated rig renders the scene without the flame."""
    import shutil

    from .conftest import SIM_RIG

    take = tmp_path / "take.h5"
    shutil.copy(sim_take[0], take)
    assert main(["record", str(SIM_RIG), "--frames", "2", "--part", "background", "-o", str(take)]) == 0
    with Take(take) as t:
        bg = t.background("cam2")
        flame = t.images(0, ["cam2"])["cam2"]
    assert bg.shape == flame.shape and bg.mean() < 1.0 < flame.mean()  # read noise only (0.8 DN)
