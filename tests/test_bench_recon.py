"""`firerig bench recon`: the Pareto front, the presets, the scoring projector, and the bench's smallest path
(every study on a coarse scene through the same functions as the full run)."""
import argparse
import csv

import numpy as np
import pytest

from capture.rig import load_rig
from pipeline import bench_recon as B
from recon import presets
from recon.render import render_image
from tests.conftest import SIM_RIG

SHAPE = (16, 16, 16)


def test_pareto_front_marks_exactly_the_non_dominated_points():
    #            fast+bad  dominated  middle  slow+good  dup of middle  dominated by middle
    times = [1.0, 2.0, 2.0, 5.0, 2.0, 3.0]
    errors = [0.5, 0.6, 0.3, 0.1, 0.3, 0.3]
    assert B.pareto_front(times, errors).tolist() == [True, False, True, True, True, False]
    assert B.pareto_front([], []).tolist() == []
    assert B.pareto_front([1.0], [1.0]).tolist() == [True]


def test_preset_options():
    assert set(presets.PRESETS) == {"fast", "balanced", "accurate", "preview"}
    fast = presets.options("fast", I_inf=240.0)
    assert fast["I_inf"] == 240.0 and {k: v for k, v in fast.items() if k != "I_inf"} == presets.PRESETS["fast"]
    fast["blobs_per_ray"] = -1  # a copy: the registry is untouched
    assert presets.PRESETS["fast"].get("blobs_per_ray") != -1
    assert presets.options("accurate", blobs_per_ray=0.3)["blobs_per_ray"] == 0.3
    with pytest.raises(ValueError, match="unknown preset 'bogus'.*fast, balanced, accurate, preview"):
        presets.options("bogus")


def test_preset_options_are_reconstruct_keywords():
    import inspect

    import recon

    params = inspect.signature(recon.reconstruct).parameters
    for name in presets.PRESETS:
        assert set(presets.options(name)) <= set(params), name


@pytest.fixture(scope="module")
def tiny_scene():
    rig = load_rig(SIM_RIG)
    az = B.all_azimuths(B.camera_counts("tiny"))
    scene = B.make_scene("plume", rig, az, shape=SHAPE)
    return scene, B.Projector(scene.volume, scene.models)


def test_projector_matches_render_image(tiny_scene):
    scene, proj = tiny_scene
    rho = np.random.default_rng(0).random(SHAPE).astype(np.float32)
    for name in (B.cam_name(0.0), B.cam_name(33.75)):
        for d in (scene.truth, rho):
            ref = render_image(d, scene.volume, scene.models[name], scene.sigma_t, scene.I_inf)
            got = proj.render(d, name, scene.sigma_t, scene.I_inf)
            assert np.abs(got - ref).max() < 1e-3  # DN; float32 matrix vs float64 sampling


def test_binned_model_maps_points_to_binned_pixels(tiny_scene):
    from recon.geometry import project

    scene, _ = tiny_scene
    m = scene.models[B.cam_name(22.5)]
    small = B.binned_model(m, 2)
    pts = np.array([[0.0, 0.0, 0.24], [0.05, -0.03, 0.1]])
    assert np.allclose(project(small, pts), (project(m, pts) + 0.5) / 2 - 0.5, atol=1e-9)
    img = np.arange(24, dtype=np.uint8).reshape(4, 6)
    assert B.bin_image(img).shape == (2, 3) and B.bin_image(img)[0, 0] == np.rint((0 + 1 + 6 + 7) / 4)


def test_smallest_bench_path_writes_every_study(tiny_scene, tmp_path):
    scene, proj = tiny_scene
    lines = []
    rows, solver_rows = B.run_scene(scene, proj, "tiny", lines.append)
    studies = {r["study"] for r in rows}
    assert studies == {"reference", "presets", "peers", "table51", "table52", "fig511", "fig512", "pareto"}
    for r in rows:
        assert np.isfinite(r["heldout_rel_rmse"]) and r["mse_all"] >= 0 and r["seconds"] >= 0, r["label"]
    truth = next(r for r in rows if r["study"] == "reference")
    assert truth["nrmse_3d"] == 0 and truth["heldout_clean_rel_rmse"] < 1e-5 < truth["heldout_rel_rmse"]
    pareto = [r for r in rows if r["study"] == "pareto"]
    assert any(r["pareto"] for r in pareto)
    assert {r["resolution"] for r in pareto} == {1, 2}
    assert {r["cameras"] for r in rows if r["study"] == "fig512"} == {2, 5}
    nnls = [r for r in solver_rows if r["solver"] == "nnls"]
    assert nnls and {r["solver"] for r in solver_rows} == {"nnls", "nnls_ws", "fista"}
    ws = next(r for r in solver_rows if r["solver"] == "nnls_ws")
    assert abs(ws["objective_gap_max"]) < 1e-6  # exact solver: the same objective as scipy's nnls

    B.write_csv(tmp_path / "results.csv", rows, B.COLUMNS)
    B.write_csv(tmp_path / "solvers.csv", solver_rows, B.SOLVER_COLUMNS)
    with open(tmp_path / "results.csv") as f:
        table = list(csv.DictReader(f))
    assert tuple(table[0]) == B.COLUMNS and len(table) == len(rows)
    with open(tmp_path / "solvers.csv") as f:
        assert tuple(next(csv.DictReader(f))) == B.SOLVER_COLUMNS
    verdicts, _ = B.summarize(rows, solver_rows, lines.append)
    assert any("solver" in v for v in verdicts) and all(v.startswith(("target PASS", "target FAIL")) for v in verdicts)
    if any(r["label"] == "astra_sart" for r in rows):
        assert any("ratio [plume] balanced / non-negative SART" in line for line in lines)
        assert any("plume, 5 cameras: balanced held-out" in v for v in verdicts)
    pngs = B.plot(rows, solver_rows, tmp_path)
    assert {p.name for p in pngs} == {"table51.png", "table52.png", "fig511.png", "fig512.png", "peers.png", "pareto.png"}
    assert all(p.stat().st_size > 1000 for p in pngs)

    # --replot: the CSVs read back give the same verdicts and redraw every plot
    back = B.read_csv(tmp_path / "results.csv")
    assert [r["heldout_rel_rmse"] for r in back] == pytest.approx([r["heldout_rel_rmse"] for r in rows], rel=1e-5)
    assert [r["pareto"] for r in back if r["study"] == "pareto"] == [r["pareto"] for r in pareto]
    assert B.summarize(back, B.read_csv(tmp_path / "solvers.csv"), [].append)[0] == verdicts
    for p in pngs:
        p.unlink()
    assert B.run(argparse.Namespace(out=str(tmp_path), replot=True)) == 0
    assert all(p.is_file() for p in pngs)
    with pytest.raises(ValueError, match="no results.csv or solvers.csv to replot"):
        B.run(argparse.Namespace(out=str(tmp_path / "none"), replot=True))
    assert not (tmp_path / "none").exists()


def test_bench_recon_is_a_bench_target():
    from pipeline.cli import build_parser

    args = build_parser().parse_args(["bench", "recon", "--quick", "--out", "x"])
    assert args.func is B.run and args.quick and args.scene is None
