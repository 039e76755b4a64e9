"""recon.spacetime: the voxel fit, per-view gains, pose refinement, velocity and the sequence solver at its
extremes, on a synthetic plume seen by the simulated rig's cameras (images binned 4x to 80 x 60)."""

import json

import numpy as np
import pytest

from capture.rig import load_rig
from capture.simrig import sim_camera_models
from recon import ReconOptions, resolution, spacetime
from recon.geometry import Volume
from recon.metrics import relative_rmse
from recon.render import render_image

from .conftest import SIM_RIG

CAMS = {n: resolution.binned_model(m, 4) for n, m in sim_camera_models(load_rig(SIM_RIG)).items()}
INPUTS = ("cam0", "cam1", "cam2", "cam3", "cam4")
VOL = Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.48), (24, 16, 16))
OPTS = ReconOptions(method="voxels", binning=1, pose_rounds=0)
SCENE = {"I_inf": 256.0, "sigma_t": 1.0}


def plume(shift_z: float = 0.0) -> np.ndarray:
    """(24, 16, 16) rho: two Gaussian puffs (1/m), moved up by shift_z metres."""
    zs, ys, xs = (VOL.axis(a) for a in "zyx")
    Z, Y, X = np.meshgrid(zs, ys, xs, indexing="ij")
    rho = 8.0 * np.exp(-((X - 0.02) ** 2 + Y**2 + (Z - 0.16 - shift_z) ** 2) / (2 * 0.04**2))
    rho += 5.0 * np.exp(-((X + 0.05) ** 2 + (Y - 0.03) ** 2 + (Z - 0.28 - shift_z) ** 2) / (2 * 0.03**2))
    return rho.astype(np.float32)


def images_of(rho, names=INPUTS, cams=CAMS) -> dict:
    return {n: np.round(render_image(rho, VOL, cams[n], 1.0, 256.0)).astype(np.uint8) for n in names}


def heldout_error(rho) -> float:
    truth = render_image(plume(), VOL, CAMS["val0"], 1.0, 256.0)
    return relative_rmse(render_image(rho, VOL, CAMS["val0"], 1.0, 256.0), truth)


def test_fit_reproduces_a_held_out_view_and_recovers_gains():
    res = spacetime.fit_frame(images_of(plume()), CAMS, VOL, OPTS.replace(gains=False), **SCENE)
    assert res.rho.shape == VOL.shape and res.rho.dtype == np.float32 and (res.rho >= 0).all()
    assert res.figures["input_rmse"] < 0.6  # DN, 8-bit quantized images
    assert heldout_error(res.rho) < 0.03
    brighter = images_of(plume())
    brighter["cam2"] = np.clip(np.round(brighter["cam2"] * 1.2), 0, 255).astype(np.uint8)
    res = spacetime.fit_frame(brighter, CAMS, VOL, OPTS, **SCENE)
    others = np.exp(np.mean([np.log(res.gains[n]) for n in INPUTS if n != "cam2"]))
    assert res.gains["cam2"] / others == pytest.approx(1.2, rel=0.04)


def test_pose_refinement_finds_a_turned_camera():
    cams = dict(CAMS)
    cams["cam1"] = spacetime.rotated(CAMS["cam1"], (0.0, 2.0))  # the model believes a 2 px turn that is not there
    frames = [images_of(plume())]
    before = spacetime.fit_frame(frames[0], cams, VOL, OPTS, **SCENE)
    refined, shifts = spacetime.refine_poses(frames, cams, VOL, OPTS.replace(pose_rounds=2), **SCENE)
    after = spacetime.fit_frame(frames[0], refined, VOL, OPTS, **SCENE)
    relative = np.array(shifts["cam1"]) - np.mean([shifts[n] for n in INPUTS if n != "cam1"], axis=0)
    assert relative[1] == pytest.approx(-2.0, abs=0.6) and abs(relative[0]) < 0.6
    assert after.figures["input_rmse"] < 0.8 * before.figures["input_rmse"]
    assert "val0" not in shifts  # only the cameras given (the inputs) are refined


def test_velocity_of_a_rising_plume_and_prediction_beats_persistence():
    dt = 1 / 30
    rho0, rho1 = plume(), plume(0.03)  # 3 cm up in one frame: 0.9 m/s, 1.5 voxels
    v = spacetime.estimate_velocity(rho0, rho1, VOL, dt)
    assert v.shape == (*VOL.shape, 3) and np.isfinite(v).all()
    smoke = rho0 + rho1 > 1.0
    assert np.median(v[smoke][:, 2]) == pytest.approx(0.9, rel=0.35)
    assert abs(np.median(v[smoke][:, 0])) < 0.2 and abs(np.median(v[smoke][:, 1])) < 0.2
    predicted = spacetime.advect(rho0, v, VOL, dt)
    assert np.abs(predicted - rho1).mean() < 0.2 * np.abs(rho0 - rho1).mean()


def test_fused_jacobi_sweeps_are_horn_schunck_iterations():
    """recon._kernels.flow fuses SWEEP iterations per pass: against a plain float64 Jacobi loop on
    scipy's box mean, and split runs give the same bits as one run across the sweeps' boundaries."""
    import scipy.ndimage

    from recon._kernels.flow import SWEEP, jacobi_iterations

    rng = np.random.default_rng(3)
    shape = (13, 7, 9)  # odd sizes: the edges and the rings' z % 3 slots at every phase
    grads = (0.3 * rng.standard_normal((3, *shape))).astype(np.float32)
    It = (0.1 * rng.standard_normal(shape)).astype(np.float32)
    denom = 0.05**2 + (grads.astype(float) ** 2).sum(axis=0)
    du = np.zeros((3, *shape))
    n = SWEEP + 3
    for _ in range(n):
        avg = np.stack([scipy.ndimage.uniform_filter(c, size=3, mode="nearest") for c in du])
        du = avg - grads * ((grads * avg).sum(axis=0) + It) / denom
    args = (grads, It, denom.astype(np.float32))
    fused = jacobi_iterations(np.zeros((3, *shape), np.float32), *args, n)
    assert np.abs(fused - du).max() < 1e-5 * np.abs(du).max()
    split = jacobi_iterations(jacobi_iterations(np.zeros((3, *shape), np.float32), *args, 5), *args, n - 5)
    assert np.array_equal(split, fused)
    assert np.array_equal(jacobi_iterations(np.ones((3, *shape), np.float32), *args, 0), np.ones((3, *shape)))


def test_grid_kernels_sample_as_scipy_does():
    """recon._kernels.grid against scipy.ndimage: resample as zoom(order=1) (down, up, odd sizes, an axis of
    one sample), warp as map_coordinates(order=1) at np.indices - disp, edges repeated or zero beyond them."""
    import scipy.ndimage

    from recon._kernels.grid import resample, warp

    rng = np.random.default_rng(5)
    for shape, target in (((12, 8, 10), (6, 4, 5)), ((6, 4, 5), (12, 8, 10)), ((7, 1, 5), (3, 4, 9))):
        a = rng.random(shape)
        zoomed = scipy.ndimage.zoom(a, [t / s for t, s in zip(target, shape)], order=1)
        assert np.allclose(resample(a, target), zoomed, rtol=0, atol=1e-12)
    a = rng.random((9, 7, 8))
    disp = 3.0 * rng.standard_normal((3, *a.shape))  # many points beyond the edges
    disp[:, 0, 0, :3] = [[0.0, -1e-9, 1e-9]] * 3  # on, just outside and just inside the edge
    grid = np.indices(a.shape, dtype=float) - disp
    for clamp, mode in ((True, "nearest"), (False, "constant")):
        want = scipy.ndimage.map_coordinates(a, grid, order=1, mode=mode)
        assert np.allclose(warp(a, disp, clamp), want, rtol=0, atol=1e-12), mode
    disp[:, 4, 3, 2] = [np.nan, 0.0, np.inf]  # e.g. a velocity read from an incomplete file
    assert (
        np.isnan(warp(a, disp, True)[4, 3, 2])
        and np.isfinite(np.delete(warp(a, disp, True).ravel(), 4 * 56 + 3 * 8 + 2)).all()
    )


def test_sequence_at_the_extremes():
    empty = {n: np.zeros((60, 80), np.uint8) for n in INPUTS}
    saturated = images_of(plume())
    saturated["cam3"] = np.full((60, 80), 255, np.uint8)
    missing = {n: im for n, im in images_of(plume()).items() if n != "cam4"}
    fast = images_of(plume(0.25))  # the smoke moved half the box in one frame
    frames = [images_of(plume()), empty, saturated, missing, fast]
    res = spacetime.reconstruct_sequence(frames, CAMS, VOL, OPTS, np.arange(5) / 30, **SCENE)
    assert len(res) == 5
    for r in res:
        assert np.isfinite(r.rho).all() and (r.rho >= 0).all()
        assert r.velocity is not None and np.isfinite(r.velocity).all()
    assert res[1].rho.max() == 0 and res[1].figures["hull_voxels"] == 0
    assert set(res[3].gains) == set(INPUTS) - {"cam4"}
    per_frame = spacetime.fit_frame(fast, CAMS, VOL, OPTS, **SCENE)
    truth = render_image(plume(0.25), VOL, CAMS["val0"], 1.0, 256.0)
    err_seq = relative_rmse(render_image(res[4].rho, VOL, CAMS["val0"], 1.0, 256.0), truth)
    err_alone = relative_rmse(render_image(per_frame.rho, VOL, CAMS["val0"], 1.0, 256.0), truth)
    assert err_seq < 1.1 * err_alone  # transport never drags far-moved smoke back
    two = spacetime.reconstruct_sequence(frames[:2], CAMS, VOL, OPTS, [0.0, 1 / 30], **SCENE)
    assert len(two) == 2 and two[0].velocity is not None


def test_sequence_refuses_mismatched_times():
    with pytest.raises(ValueError, match="times"):
        spacetime.reconstruct_sequence([images_of(plume())], CAMS, VOL, OPTS, [0.0, 1.0], **SCENE)


def test_process_render_export_and_predict_through_the_cli(sim_take, tmp_path, capsys):
    import h5py
    import tifffile

    from pipeline.cli import main

    take, cams = sim_take
    out = tmp_path / "d.h5"
    # the default preset is spacetime; two rounds of pose refinement keep the test short
    assert main(["process", str(take), "--cameras", str(cams), "-o", str(out), "--set", "pose_rounds=1"]) == 0
    with h5py.File(out, "r") as f:
        prov = json.loads(f.attrs["provenance"])
        assert prov["parameters"]["method"] == "voxels" and set(prov["poses"]) == set(prov["cameras"])
        assert "val0" not in prov["poses"]  # the held-out camera is never refined
        sel = prov["model_selection"]
        assert [r["smoothness"] for r in sel["table"]] == list(spacetime.SMOOTHNESS_CHOICES)
        best = min(r["cv_rel_rmse"] for r in sel["table"])
        chosen = next(r for r in sel["table"] if r["smoothness"] == sel["chosen"])
        assert chosen["cv_rel_rmse"] <= 1.005 * best and prov["parameters"]["smoothness"] == sel["chosen"]
        v, g = f["velocity"][()], f["gains"][()]
        assert (
            v.shape == (2, *f["density"].shape[1:], 3)
            and np.isfinite(v).all()
            and f["velocity"].attrs["units"] == "m/s"
        )
        assert np.isfinite(g).all() and np.exp(np.log(g).mean(axis=1)) == pytest.approx(1.0, abs=1e-6)
        assert f["quality/heldout_rel_rmse"][()].max() < 0.15
        assert np.isfinite(f["quality/velocity_rel_rmse"][()]).all()
    capsys.readouterr()
    assert main(["inspect", str(out)]) == 0
    text = capsys.readouterr().out
    assert "pose turned by" in text and "gain" in text and "velocity (m/s)" in text
    raw = tmp_path / "renders"
    assert main(["render", str(out), "--camera", str(cams / "val0.cameramodel"), "-o", f"{raw}/"]) == 0
    tifs = sorted(raw.glob("*.tif"))
    assert len(tifs) == 2 and not (tmp_path / "renders.partial").exists()
    img = tifffile.imread(tifs[0])
    assert img.dtype == np.float32 and img.shape == (240, 320) and img.max() > 10
    assert main(["export", str(out), "--format", "zarr", "-o", str(tmp_path / "d.zarr")]) == 0
    import zarr

    assert zarr.open_group(str(tmp_path / "d.zarr"), mode="r")["velocity"].shape == v.shape
    assert main(["evaluate", str(out), "--take", str(take), "--cameras", str(cams), "--predict", "1"]) == 0
    assert "persistence" in capsys.readouterr().out
    png = tmp_path / "h.png"
    assert (
        main(["evaluate", str(out), "--take", str(take), "--cameras", str(cams), "--png", str(png), "--timestep", "1"])
        == 0
    )
    line = next(x for x in capsys.readouterr().out.splitlines() if "velocity against the simulator" in x)
    assert 0 < float(line.split("relative RMSE ")[1].split()[0]) < 1.5
    assert main(["inspect", str(out), "--slices", str(tmp_path / "s.png"), "--timestep", "1"]) == 0
    assert (tmp_path / "s.png").stat().st_size > 10000
    assert main(["report", str(take), str(out), "-o", str(tmp_path / "r.html")]) == 0
    page = (tmp_path / "r.html").read_text()
    assert "Estimated from the take" in page and "pose turned by" in page


@pytest.mark.parametrize("window,overlap", [(8, 2), (8, 0), (4, 3), (3, 3), (1, 1), (5, 1)])
def test_windows_store_every_timestep_once_and_solve_equal_shares(window, overlap):
    """window_sizes: ceil(n / window) windows storing n timesteps in all; where no window is left empty their
    solved framesets (stored + warm-up) differ by at most one, the larger first, and none solves more than
    window + overlap (a window's memory); else `window` each, the last shorter."""
    from pipeline.process import window_sizes

    for n in range(1, 70):
        sizes = window_sizes(n, window, overlap)
        assert sum(sizes) == n and len(sizes) == -(-n // window) and min(sizes) >= 1
        solved = sizes[:1] + [s + overlap for s in sizes[1:]]
        plain = [min(window, n - a) for a in range(0, n, window)]
        assert sizes == plain or (max(solved) - min(solved) <= 1 and solved == sorted(solved, reverse=True))
        assert max(solved) <= window + overlap
    assert window_sizes(64, 8, 2) == [10, 8, 8, 8, 8, 8, 7, 7] and window_sizes(32, 8, 2) == [10, 8, 7, 7]


def test_windows_resume_to_the_same_file(sim_take, tmp_path):
    import shutil

    import h5py
    import hdf5plugin  # noqa: F401  (the density is Blosc-compressed)

    from pipeline.cli import main

    take, cams = sim_take
    out, full = tmp_path / "w.h5", tmp_path / "full.h5"
    args = ["process", str(take), "--cameras", str(cams), "-o", str(out), "--workers", "1"]
    quick = ["--set", "window=1", "--set", "window_overlap=1", "--set", "pose_rounds=0", "--set", "select=false"]
    assert main(args + quick) == 0
    shutil.copy(out, full)
    with h5py.File(out, "r+") as f:  # as if killed after the first window
        f["done"][1] = False
        f.attrs["complete"] = False
    assert main(args + quick) == 0
    with h5py.File(out, "r") as a, h5py.File(full, "r") as b:
        assert a.attrs["complete"] and np.array_equal(a["density"][()], b["density"][()])
        assert np.array_equal(a["velocity"][()], b["velocity"][()], equal_nan=True) and np.array_equal(
            a["gains"][()], b["gains"][()]
        )


def test_workers_load_the_parents_camera_geometry(sim_take, tmp_path, monkeypatch):
    """pipeline.process.shared_geometry saves what a window needs of the cameras (fit operators, hull pixels,
    held-out render operators); a worker with the folder builds none of it, and its results are identical."""
    import pickle

    from pipeline.process import plan, shared_geometry
    from pipeline.reconstruct import _open, run_task
    from recon import hull, render

    take, cams = sim_take
    quick = {"window": 2, "window_overlap": 1, "pose_rounds": 0, "select": False}
    tasks, *_ = plan(take, cams, slice(0, 2), "spacetime", quick)
    shared = shared_geometry(tasks, str(tmp_path / "geometry"))
    names = sorted(p.name.split("-")[0] for p in (tmp_path / "geometry").iterdir())
    assert names.count("ray") == 6 and names.count("voxel") == 5  # 5 inputs (fit and hull), 1 held-out render
    for cache in (render._ray_operator_cache, hull._voxel_pixel_cache):
        cache.clear()
    built = run_task(tasks[0])
    for cache in (render._ray_operator_cache, hull._voxel_pixel_cache):
        cache.clear()
    _open.clear()

    def refuse(*args):
        raise AssertionError("a worker with the parent's folder built camera geometry")

    monkeypatch.setattr(render, "_build_ray_operator", refuse)
    monkeypatch.setattr(hull, "pixel_index", refuse)
    loaded = run_task(pickle.loads(pickle.dumps(shared[0])))  # as a worker receives it
    for a, b in zip(built, loaded, strict=True):
        assert np.array_equal(a["density"], b["density"]) and np.array_equal(a["velocity"], b["velocity"])


def test_window_task_seconds_are_the_windows_wall_time_shared_out(sim_take, tmp_path):
    """A window's stored timesteps share its whole wall time (task_seconds, at least the fits' own seconds);
    process reports their sum as task_s, the workers' busy seconds that bench pipeline's "busy" divides."""
    import h5py
    import hdf5plugin  # noqa: F401  (the density is Blosc-compressed)

    from pipeline.process import run

    take, cams = sim_take
    quick = {"window": 2, "window_overlap": 1, "pose_rounds": 0, "select": False}
    stats = run(take, cams, tmp_path / "w.h5", slice(0, 2), "spacetime", quick, workers=1, progress=False)
    with h5py.File(tmp_path / "w.h5", "r") as f:
        task_s, fit_s = f["quality/task_seconds"][()], f["quality/seconds"][()]
    assert stats["computed"] == 2 and task_s[0] == task_s[1]  # one window of 2
    assert task_s.sum() >= fit_s.sum() > 0 and stats["task_s"] == pytest.approx(task_s.sum())
    assert stats["task_s"] <= stats["wall_s"]


def test_laplacian_is_the_sum_of_squared_neighbour_differences_in_the_hull():
    rng = np.random.default_rng(3)
    for shape in [(6, 5, 4), (1, 7, 3), (4, 1, 1)]:
        inside = rng.random(shape) < 0.6
        inside.flat[0] = True
        L = spacetime._laplacian(inside)
        x = np.zeros(shape)
        x[inside] = rng.random(int(inside.sum()))
        expected = 0.0  # brute force over every face-neighbour pair with both voxels in the hull
        for axis in range(3):
            a, b = np.moveaxis(x, axis, 0), np.moveaxis(inside, axis, 0)
            both = b[1:] & b[:-1]
            expected += float((((a[1:] - a[:-1]) ** 2)[both]).sum())
        v = x[inside]
        assert L.has_sorted_indices and (L != L.T).nnz == 0
        assert float(v @ (L @ v)) == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_the_fits_objective_is_the_image_misfit_and_its_gradient():
    """The fused kernel (recon._kernels.fit) against the misfit written out with scipy's products, and its
    gradient against central differences, on the sim rig's hull."""
    images = images_of(plume())
    ims, mods, bgs, _ = resolution.match(images, {n: CAMS[n] for n in INPUTS}, VOL, 1, {})
    inside = spacetime.hull_mask(ims, mods, VOL, spacetime.HULL_DN, spacetime.HULL_DILATE_PX, bgs)
    problem = spacetime._Problem(ims, mods, VOL, inside, 256.0, bgs)
    gains = {n: 1.0 + 0.05 * k for k, n in enumerate(INPUTS)}
    f = spacetime._objective(problem, gains, spacetime._laplacian(inside), 1e-3, None, 0.0)
    rng = np.random.default_rng(5)
    x = rng.random(len(problem.cols)) * 2.0
    value, grad = f(x)
    P = problem.P.astype(np.float64)
    r = problem.ray_gains(gains) * problem.A * (1.0 - np.exp(-(P @ x))) - problem.b
    L = spacetime._laplacian(inside)
    assert value == pytest.approx(float(r @ r) / problem.npix + 1e-3 * float(x @ (L @ x)), rel=1e-12)
    h = 1e-5
    for _ in range(3):
        d = rng.standard_normal(len(x))
        numeric = (f(x + h * d)[0] - f(x - h * d)[0]) / (2 * h)
        assert float(grad @ d) == pytest.approx(numeric, rel=1e-6)
