"""`firerig bench recon`: the Pareto front, the presets, the scoring projector, and the bench's smallest path
(every study on a coarse scene through the same functions as the full run)."""

import argparse
import csv

import numpy as np
import pytest

from bench import harness, plots, scenes
from bench import recon as B
from capture.rig import load_rig
from recon import ReconOptions, presets
from recon.render import render_image
from tests.conftest import SIM_RIG

SHAPE = (16, 16, 16)


def test_pareto_front_marks_exactly_the_non_dominated_points():
    #            fast+bad  dominated  middle  slow+good  dup of middle  dominated by middle
    times = [1.0, 2.0, 2.0, 5.0, 2.0, 3.0]
    errors = [0.5, 0.6, 0.3, 0.1, 0.3, 0.3]
    assert harness.pareto_front(times, errors).tolist() == [True, False, True, True, True, False]
    assert harness.pareto_front([], []).tolist() == []
    assert harness.pareto_front([1.0], [1.0]).tolist() == [True]


def test_preset_options():
    assert set(presets.PRESETS) == {"fast", "balanced", "accurate", "preview", "spacetime"}
    assert set(presets.BLOB_PRESETS) == {"fast", "balanced", "accurate", "preview"}
    assert presets.SPACETIME.method == "voxels" and presets.SPACETIME.transport > 0
    assert presets.BALANCED == ReconOptions() and presets.PRESETS["fast"] is presets.FAST
    fast = presets.options("fast", I_inf=240.0)
    assert fast["I_inf"] == 240.0 and {k: v for k, v in fast.items() if k != "I_inf"} == presets.FAST.to_dict()
    assert fast["blobs_per_ray"] == 0.25 and fast["refine_iterations"] == 0 and fast["binning"] == "auto:1"
    fast["blobs_per_ray"] = -1  # a copy: the registry is untouched
    assert presets.FAST.blobs_per_ray == 0.25
    assert presets.options("accurate", blobs_per_ray=0.3)["blobs_per_ray"] == 0.3
    with pytest.raises(ValueError, match="unknown preset 'bogus'.*fast, balanced, accurate, preview, spacetime"):
        presets.options("bogus")
    with pytest.raises(ValueError, match="option blobs_per_ray must be > 0"):
        presets.options("fast", blobs_per_ray=0)


def test_preset_options_are_reconstruct_options():
    for name, opts in presets.PRESETS.items():
        assert set(presets.options(name)) == set(ReconOptions.keys()), name
        assert ReconOptions.from_dict(presets.options(name)) == opts


@pytest.fixture(scope="module")
def tiny_scene():
    rig = load_rig(SIM_RIG)
    az = scenes.all_azimuths(B.camera_counts("tiny"))
    scene = scenes.make_scene("plume", rig, az, shape=SHAPE)
    return scene, scenes.Projector(scene.volume, scene.models)


def test_projector_matches_render_image(tiny_scene):
    scene, proj = tiny_scene
    rho = np.random.default_rng(0).random(SHAPE).astype(np.float32)
    for name in (scenes.cam_name(0.0), scenes.cam_name(33.75)):
        for d in (scene.truth, rho):
            ref = render_image(d, scene.volume, scene.models[name], scene.sigma_t, scene.I_inf)
            got = proj.render(d, name, scene.sigma_t, scene.I_inf)
            assert np.abs(got - ref).max() < 1e-3  # DN; float32 matrix vs float64 sampling


def test_binned_model_maps_points_to_binned_pixels(tiny_scene):
    from recon.geometry import project

    scene, _ = tiny_scene
    m = scene.models[scenes.cam_name(22.5)]
    small = scenes.binned_model(m, 2)
    pts = np.array([[0.0, 0.0, 0.24], [0.05, -0.03, 0.1]])
    assert np.allclose(project(small, pts), (project(m, pts) + 0.5) / 2 - 0.5, atol=1e-9)
    img = np.arange(24, dtype=np.uint8).reshape(4, 6)
    assert scenes.bin_image(img).shape == (2, 3) and scenes.bin_image(img)[0, 0] == np.rint((0 + 1 + 6 + 7) / 4)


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
    assert nnls and {r["solver"] for r in solver_rows} == {"nnls", "nnls_ws_alone", "nnls_ws", "fista"}
    for name in ("nnls_ws", "nnls_ws_alone"):  # exact solvers: the same objective as scipy's nnls
        ws = next(r for r in solver_rows if r["solver"] == name)
        assert abs(ws["objective_gap_max"]) < 1e-6 and ws["ms_per_slice"] > 0

    harness.write_csv(tmp_path / "results.csv", rows, B.COLUMNS)
    harness.write_csv(tmp_path / "solvers.csv", solver_rows, B.SOLVER_COLUMNS)
    with open(tmp_path / "results.csv") as f:
        table = list(csv.DictReader(f))
    assert tuple(table[0]) == B.COLUMNS and len(table) == len(rows)
    with open(tmp_path / "solvers.csv") as f:
        assert tuple(next(csv.DictReader(f))) == B.SOLVER_COLUMNS
    verdicts, _ = B.summarize(rows, solver_rows, lines.append)
    assert any("solver" in v for v in verdicts) and all(v.startswith(("target PASS", "target FAIL")) for v in verdicts)
    # the solver verdict's speed-up is a timing (the bench's business); its objective gap is asserted above
    by = {(r["study"], r["label"]): r for r in rows}
    # the scores at this size are deterministic: balanced 0.0765 held-out (fast 0.170; an empty reconstruction
    # scores about 1, the rendered truth 0.041, the noise floor); 3D 0.231 (zero density: 1.0)
    assert by["presets", "balanced"]["heldout_rel_rmse"] < 0.11 and by["presets", "balanced"]["nrmse_3d"] < 0.33
    assert by["presets", "accurate"]["heldout_rel_rmse"] < by["presets", "balanced"]["heldout_rel_rmse"]
    assert by["presets", "balanced"]["heldout_rel_rmse"] < by["presets", "fast"]["heldout_rel_rmse"]
    if ("peers", "astra_sart") in by:
        assert any("ratio [plume] balanced / non-negative SART" in line for line in lines)
        # the verdict follows from the scores: balanced / SART = 0.0765 / 0.0619 = 1.24 at this size (the
        # target, <= 0.8x, is met only at full size), so it must say FAIL here; a verdict that ignored the
        # ratio, or inverted it, would say PASS
        ratio = by["presets", "balanced"]["heldout_rel_rmse"] / by["peers", "astra_sart"]["heldout_rel_rmse"]
        (verdict,) = [v for v in verdicts if "plume, 5 cameras: balanced held-out" in v]
        assert ratio > 0.8 and verdict.startswith("target FAIL") and f"{ratio:.3f} x" in verdict, verdict
    pngs = plots.recon_plots(rows, solver_rows, tmp_path)
    assert {p.name for p in pngs} == {
        "table51.png",
        "table52.png",
        "fig511.png",
        "fig512.png",
        "peers.png",
        "pareto.png",
    }
    assert all(p.stat().st_size > 1000 for p in pngs)

    # --replot: the CSVs read back give the same verdicts and redraw every plot
    back = harness.read_csv(tmp_path / "results.csv")
    assert [r["heldout_rel_rmse"] for r in back] == pytest.approx([r["heldout_rel_rmse"] for r in rows], rel=1e-5)
    assert [r["pareto"] for r in back if r["study"] == "pareto"] == [r["pareto"] for r in pareto]
    assert B.summarize(back, harness.read_csv(tmp_path / "solvers.csv"), [].append)[0] == verdicts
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
    assert args.func is B.run and args.quick and args.scene is None and args.only is None
    assert build_parser().parse_args(["bench", "recon", "--only", "twoview"]).only == "twoview"


def test_twoview_study_scores_every_two_view_solution(tiny_scene):
    """The two-camera study: each §5.2.2 solution and the blob method, scored on a held-out noise-free view."""
    scene, proj = tiny_scene
    rows = B.twoview_study(scene, proj, [].append)
    assert [r["method"] for r in rows] == ["sheet-a", "sheet-b", "multiplication", "blobs", "blobs"]
    # measured on a noise-free held-out view: sheet-a 0.130, sheet-b 0.344, multiplication 0.092, blobs 0.182
    # and 0.216; an empty reconstruction scores 1.0, so each bound sits between the two
    bounds = {"sheet-a": 0.2, "sheet-b": 0.5, "multiplication": 0.15, "blobs": 0.3}
    assert all(0 < r["clean_rel_rmse"] < bounds[r["method"]] for r in rows), [r["clean_rel_rmse"] for r in rows]
    assert {r["heldout"] for r in rows} == {scenes.cam_name(B.TWOVIEW_HELDOUT)}


def test_slice_systems_are_reconstructs(tiny_scene):
    """The solver study's systems are recon.reconstruct's: solving them gives its coarse-pass slice weights."""
    import recon

    scene, _ = tiny_scene
    zi = [3, 8]
    systems = B.slice_systems(scene, 5, 0.25, zi)
    images, models = scene.inputs(5)
    res = recon.reconstruct(
        images,
        models,
        scene.volume,
        I_inf=scene.I_inf,
        sigma_t=scene.sigma_t,
        resample_steps=0,
        refine_iterations=0,
        blobs_per_ray=0.25,
        binning=1,
        eps=1.0,
    )
    for (A, b), i in zip(systems, zi, strict=True):
        assert A.shape == (len(b), res.options["blobs_per_slice"])
        assert np.sqrt(np.mean((A @ res.slices[i].weights - b) ** 2)) == pytest.approx(res.slices[i].residual_rms)


def test_every_bench_is_a_target():
    import importlib

    import bench
    from pipeline.cli import build_parser

    for target in bench.TARGETS:
        args = build_parser().parse_args(["bench", target])
        assert args.func is importlib.import_module(f"bench.{target}").run
