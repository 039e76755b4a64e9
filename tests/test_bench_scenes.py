"""The independent-scene bench: its renderer agrees with recon.render where they should, and it runs."""

import csv

import numpy as np

from bench import harness, scenes
from bench import independent as bs
from bench import real as bench_real
from capture.rig import load_rig
from pipeline.cli import main
from recon.geometry import Volume
from recon.render import render_image


def _smooth_density(vol):
    zs, ys, xs = np.meshgrid(vol.axis("z"), vol.axis("y"), vol.axis("x"), indexing="ij")
    # ~0 at the box's faces, where the two renderers' edge conventions differ (recon.render: trilinear to 0
    # half a voxel outside the centres; the march: the edge voxels' values up to the faces)
    return np.exp(-(xs**2 + (ys - 0.01) ** 2) / (2 * 0.04**2) - (zs - 0.24) ** 2 / (2 * 0.06**2)).astype(np.float32)


def test_supersampled_march_agrees_with_recon_render_on_a_smooth_field():
    """One ray per pixel, fine steps: the same line integrals as recon.render's (two implementations);
    2 x 2 subpixels average intensities over the pixel: close but not the same image."""
    rig = load_rig(harness.SIM_RIG)
    m = scenes.binned_model(scenes.camera_models(rig, [22.5])["az022.50"], 4)
    vol = Volume(tuple(rig.volume_min), tuple(rig.volume_max), (24, 16, 16))
    rho = _smooth_density(vol)
    ref = render_image(rho, vol, m, 12.0, 240.0, 0.0)
    one = bs.supersampled_render(rho, vol.lo, vol.hi, m, 12.0, 240.0, 0.0, samples_per_voxel=8, subpixels=1)
    rel = np.sqrt(np.mean((one - ref) ** 2)) / np.sqrt(np.mean(ref**2))
    assert rel < 0.01 and ref.max() > 100
    four = bs.supersampled_render(rho, vol.lo, vol.hi, m, 12.0, 240.0, 0.0, samples_per_voxel=4, subpixels=2)
    rel4 = np.sqrt(np.mean((four - ref) ** 2)) / np.sqrt(np.mean(ref**2))
    assert 1e-4 < rel4 < 0.05


def test_banding_figures():
    rng = np.random.default_rng(0)
    smoke = np.zeros((80, 60))
    smoke[10:70, 15:45] = 100 + rng.normal(0, 5, (60, 30))
    striped = smoke.copy()
    striped[10:70:4] *= 0.6  # every fourth row dimmer: horizontal bands
    assert abs(bench_real.banding_image(smoke, smoke) - 1.0) < 1e-9
    assert bench_real.banding_image(striped, smoke) > 1.5
    vol = rng.random((12, 10, 10))
    assert 0.8 < bench_real.banding_3d(vol) < 1.2
    assert bench_real.banding_3d(np.repeat(rng.random((4, 10, 10)), 3, axis=0)) < 0.9  # constant within slabs


def test_bench_scenes_quick_runs(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["bench", "independent", "--quick", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "results.csv")))
    labels = [r["label"] for r in rows]
    assert labels[:2] == ["truth", "default"] and "sirt3d" in labels
    for r in rows:
        assert np.isfinite(float(r["heldout_rel_rmse"])) and float(r["nrmse_3d"]) >= 0
    default = next(r for r in rows if r["label"] == "default")
    assert 0 < float(default["heldout_rel_rmse"]) < 0.5 and float(default["nrmse_3d"]) < 1.0
    text = (out / "summary.txt").read_text()
    assert "default/sirt3d: held-out ratio" in text and "target held-out <= 0.85 x sirt3d" in text
    assert main(["bench", "independent", "--quick", "--fine", "1", "--out", str(out)]) == 2
    assert "--fine must be >= 2" in capsys.readouterr().err


def test_bench_real_quick_runs(tmp_path):
    """`firerig bench real --quick` end to end on ScalarFlow (imported by `firerig import`); skips without it."""
    import pytest

    if not (bench_real.DATA / "info.json").exists():
        pytest.skip("../shared/data/scalarflow is not here")
    out = tmp_path / "real"
    assert main(["bench", "real", "--quick", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert {r["label"] for r in rows} >= {"default", "astra_sart", "sirt3d"}
    assert all(0 < float(r["heldout_rel_rmse"]) < 1 for r in rows)
    assert (out / "heldout.png").stat().st_size > 0
