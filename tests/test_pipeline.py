"""`firerig process` and friends on the simulated take: workers and Dask agree bit for bit, a killed run
resumes to the same data, mismatched or corrupt inputs are refused in one line, inspect and render work."""

import dataclasses
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys

import h5py
import hdf5plugin  # noqa: F401
import mrcal
import numpy as np
import pytest
from PIL import Image

from capture.recording import Take
from pipeline import handover
from pipeline.cli import main
from pipeline.density import sha256
from pipeline.rendering import turntable_cameras
from recon.geometry import Volume, project
from recon.presets import PRESETS

ROOT = pathlib.Path(__file__).resolve().parents[1]
TIMING = ("quality/seconds", "quality/task_seconds")


def process_argv(take, cams, out, *extra):
    return ["process", str(take), "--cameras", str(cams), "-o", str(out), "--preset", "fast", *extra]


def datasets(path) -> dict:
    """Every dataset of a file except the timings, by name."""
    out: dict[str, np.ndarray] = {}
    with h5py.File(path) as f:
        f.visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset) else None)
    return {k: v for k, v in out.items() if k not in TIMING}


def assert_same_data(a, b):
    da, db = datasets(a), datasets(b)
    assert da.keys() == db.keys()
    for k in da:
        assert da[k].dtype == db[k].dtype and np.array_equal(da[k], db[k], equal_nan=True), k


def one_line_error(capsys, needle):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("firerig: error:") and needle in err[0], err


@pytest.fixture(scope="module")
def runs(sim_take, tmp_path_factory):
    """The fast preset over both framesets with 1 and 2 local workers and on a 2-worker Dask LocalCluster."""
    take, cams = sim_take
    d = tmp_path_factory.mktemp("process")
    outs = {}
    for name, how in (
        ("w1", ["--workers", "1"]),
        ("w2", ["--workers", "2"]),
        ("dask", ["--scheduler", "local-dask:2"]),
    ):
        outs[name] = d / f"{name}.h5"
        assert main(process_argv(take, cams, outs[name], *how)) == 0
    return outs


def test_workers_and_dask_write_identical_complete_files(runs, sim_take):
    take, cams = sim_take
    assert_same_data(runs["w1"], runs["w2"])
    assert_same_data(runs["w1"], runs["dask"])
    with h5py.File(runs["w2"]) as f:
        assert (
            f.attrs["complete"] and f.attrs["signal"] == "density" and list(f.attrs["axes"]) == ["time", "z", "y", "x"]
        )
        d = f["density"]
        assert d.shape == (2, 96, 64, 64) and d.chunks == (1, 96, 64, 64)
        assert d.id.get_create_plist().get_filter(0)[3] == b"blosc"
        assert f["done"][()].all() and f["blobs/offsets"][-1] == len(f["blobs/weight"])
        prov = json.loads(f.attrs["provenance"])
        q = {k: f["quality"][k][()] for k in f["quality"]}
        assert np.all(np.isfinite(d[()])) and d[()].min() >= 0
    assert prov["take_sha256"] == sha256(take) and prov["preset"] == "fast"
    assert prov["camera_sha256"]["val0"] == sha256(cams / "val0.cameramodel")
    assert prov["parameters"] == {"I_inf": 240.0, "sigma_t": 12.0, "background": 0.0, **PRESETS["fast"]}
    # 3D: measured 0.383 / 0.391 (fast); the truth at half its value scores 0.50, without height 0.89, zero 1.0
    assert np.all(q["heldout_rel_rmse"] < 0.2) and np.all(q["density_nrmse"] < 0.45)
    assert np.all(q["task_seconds"] >= q["seconds"]) and np.all(q["seconds"] > 0)
    log = pathlib.Path(f"{runs['w2']}.log").read_text()
    assert "timestep 0 (frameset 0)" in log and "timestep 1 (frameset 1)" in log and "done: 2 computed" in log
    assert runs["w2"].with_suffix(".summary.png").stat().st_size > 10_000
    mine = f"{handover.PREFIX}{os.getpid()}-"  # the local workers' results' files: removed with their folder
    assert not [n for n in os.listdir(handover.base_folder()) if n.startswith(mine)]


def test_resume_after_kill_gives_the_uninterrupted_data(runs, sim_take, tmp_path, capsys):
    take, cams = sim_take
    out = tmp_path / "killed.h5"
    argv = process_argv(take, cams, out, "--workers", "1")
    killed = subprocess.run(
        [sys.executable, "-m", "tests.kill_after", "1", *argv], cwd=ROOT, capture_output=True, timeout=120
    )
    assert killed.returncode == -9
    assert main(["inspect", str(out)]) == 0
    assert "1/2 timesteps stored, INCOMPLETE" in capsys.readouterr().out
    assert main(argv) == 0
    assert "1 computed on 1 local worker process, 1 stored before" in capsys.readouterr().out
    assert_same_data(out, runs["w1"])
    with h5py.File(out) as f:
        assert f.attrs["complete"]
    assert main(argv) == 0  # finished: nothing to do
    assert "all stored before" in capsys.readouterr().out


def test_changed_inputs_or_parameters_refused_unless_forced(runs, sim_take, tmp_path, capsys):
    take, cams = sim_take
    out = tmp_path / "d.h5"
    shutil.copy(runs["w1"], out)
    before = sha256(out)
    other_take = tmp_path / "take.h5"
    shutil.copy(take, other_take)
    with h5py.File(other_take, "r+") as f:
        f.attrs["note"] = "edited"
    other_cams = tmp_path / "cams"
    shutil.copytree(cams, other_cams)
    m = mrcal.cameramodel(str(cams / "cam1.cameramodel"))
    m.rt_cam_ref(m.rt_cam_ref() + [0, 0, 0, 0.001, 0, 0])
    m.write(str(other_cams / "cam1.cameramodel"))
    for argv, needle in (
        (process_argv(take, cams, out, "--set", "n_slices=24"), "different parameters"),
        (process_argv(take, cams, out, "--timesteps", "0"), "different timesteps"),
        (process_argv(other_take, cams, out), "different take_sha256"),
        (process_argv(take, other_cams, out), "different camera_sha256"),
    ):
        assert main(argv) == 2
        one_line_error(capsys, needle + "; rerun with --force to start over")
    assert sha256(out) == before
    assert main(process_argv(take, cams, out, "--set", "n_slices=24", "--timesteps", "1", "--force")) == 0
    with h5py.File(out) as f:
        assert f["density"].shape[0] == 1 and json.loads(f.attrs["provenance"])["parameters"]["n_slices"] == 24


def test_mismatched_or_truncated_inputs_refused_in_one_line(sim_take, tmp_path, capsys):
    take, cams = sim_take
    small = tmp_path / "small"
    shutil.copytree(cams, small)
    m = mrcal.cameramodel(str(cams / "cam2.cameramodel"))
    mrcal.cameramodel(intrinsics=m.intrinsics(), imagersize=np.array([160, 120]), rt_cam_ref=m.rt_cam_ref()).write(
        str(small / "cam2.cameramodel")
    )
    strangers = tmp_path / "strangers"
    strangers.mkdir()
    shutil.copy(cams / "cam0.cameramodel", strangers / "other.cameramodel")
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(take.read_bytes()[: take.stat().st_size // 2])
    out = tmp_path / "never.h5"
    for argv, needle in (
        (process_argv(take, small, out), "cam2.cameramodel is 160x120, the take's cam2 frames are 320x240"),
        (process_argv(take, strangers, out), "none of the take's input cameras"),
        (process_argv(truncated, cams, out), "truncated.h5: truncated HDF5 file"),
        (process_argv(take, cams, out, "--set", "bogus=1"), "--set 'bogus=1'"),
        (process_argv(take, cams, out, "--scheduler", "nowhere"), "expected local-dask:N"),
    ):
        assert main(argv) == 2
        one_line_error(capsys, needle)
    assert not out.exists()


def test_corrupt_files_give_one_line_errors(sim_take, tmp_path, capsys):
    take, cams = sim_take
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"\x89HDF\r\n\x1a\n" + b"garbage" * 100)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    for argv, needle in (
        (["inspect", str(garbage)], "garbage.h5: not a readable HDF5 file"),
        (["inspect", str(other)], "neither a firerig recording nor a density file"),
        (["render", str(garbage), "--turntable", "-o", str(tmp_path / "a.gif")], "not a readable"),
        (process_argv(take, cams, garbage), "exists and is not a readable HDF5 file"),
        (process_argv(take, cams, other), "exists and is not a resumable firerig density file"),
    ):
        assert main(argv) == 2
        one_line_error(capsys, needle)


def test_inspect_prints_structure_and_figures(runs, sim_take, tmp_path, capsys):
    assert main(["inspect", str(sim_take[0])]) == 0
    out = capsys.readouterr().out
    assert re.search(r"firerig recording of rig sim-5cam, 2 framesets \([0-9.]+/s\), complete", out)
    assert "val0     holdout  2 frames 320x240 uint8, missing in 0 framesets" in out and "frames " in out
    png = tmp_path / "plot.png"
    assert main(["inspect", str(runs["w1"]), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "2/2 timesteps stored, complete" in out and "held-out relative RMSE" in out and "preset fast" in out
    assert re.search(r"density +\(2, 96, 64, 64\) +float32 chunks \(1, 96, 64, 64\) \[blosc\+fletcher32\]", out)
    assert png.stat().st_size > 10_000


def test_turntable_cameras_frame_the_volume():
    vol = Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.48), (8, 8, 8))
    corners = np.array([[x, y, z] for x in (-0.16, 0.16) for y in (-0.16, 0.16) for z in (0.0, 0.48)])
    ring = turntable_cameras(vol, 6, (64, 48))
    for m in ring:
        px = project(m, corners)
        assert np.all(px >= 0) and np.all(px < [64, 48])
    centres = np.array([mrcal.invert_rt(m.rt_cam_ref())[3:] for m in ring])
    assert np.allclose(np.linalg.norm(centres[:, :2], axis=1), np.linalg.norm(centres[0, :2]))


def test_render_png_gif_mp4(runs, sim_take, tmp_path, capsys):
    cams = sim_take[1]
    png, gif, mp4 = tmp_path / "v.png", tmp_path / "t.gif", tmp_path / "t.mp4"
    assert main(["render", str(runs["w1"]), "--camera", str(cams / "val0.cameramodel"), "--plain", "-o", str(png)]) == 0
    img = np.asarray(Image.open(png))
    assert img.shape == (240, 320, 3)
    with Take(sim_take[0]) as t:
        recorded = t.images(0, ["val0"])["val0"].astype(float)
    assert np.corrcoef(img.max(axis=2).ravel(), recorded.ravel())[0, 1] > 0.8  # the flame shows where it was
    small = ["--turntable", "--frames", "3", "--size", "48x36"]
    assert main(["render", str(runs["w1"]), *small, "-o", str(gif)]) == 0
    assert Image.open(gif).n_frames == 3
    assert main(["render", str(runs["w1"]), *small, "-o", str(mp4)]) == 0
    assert mp4.read_bytes()[4:8] == b"ftyp"
    assert "wrote 3 frames" in capsys.readouterr().out


def test_process_offers_recons_presets(capsys):
    assert main(["process", "--help"]) == 0  # main returns argparse's exit status
    out = capsys.readouterr().out
    assert all(name in out for name in PRESETS)


def test_the_takes_background_is_used(runs, sim_take, tmp_path):
    take, cams = sim_take
    with_bg = tmp_path / "take.h5"
    shutil.copy(take, with_bg)
    with h5py.File(with_bg, "r+") as f:
        for n in f["framesets"].attrs["cameras"]:
            f[f"background/{n}"] = np.full((2, *f[f"cameras/{n}/frames"].shape[1:]), 12, np.uint8)
    out = tmp_path / "d.h5"
    assert main(process_argv(with_bg, cams, out, "--timesteps", "0", "--workers", "1")) == 0
    with h5py.File(out) as f, h5py.File(runs["w1"]) as g:
        assert json.loads(f.attrs["provenance"])["background_images"] == [
            "cam0",
            "cam1",
            "cam2",
            "cam3",
            "cam4",
            "val0",
        ]
        assert not np.array_equal(f["density"][0], g["density"][0])  # Eq. 5.6 instead of 5.4


def test_a_worker_loads_the_window_geometry_at_start_up(sim_take, tmp_path, monkeypatch):
    """pipeline.workers.ready(first task) opens the take and loads the camera geometry that the parent shared
    into the worker's caches, so that its first window reads no geometry file; without it the window loads
    them itself. A folder the worker cannot see is skipped (the task then builds its own)."""
    import recon.cache
    from pipeline import process, reconstruct, workers
    from recon import hull, render

    take, cams = sim_take
    options = {"pose_rounds": 0, "select": False, "voxel_iterations": 6, "window": 2}
    tasks, *_ = process.plan(str(take), str(cams), None, "spacetime", options, 1)
    tasks = process.shared_geometry(tasks, str(tmp_path / "geometry"))
    loads: list[str] = []
    load = recon.cache._load
    monkeypatch.setattr(recon.cache, "_load", lambda name, key: loads.append(name) or load(name, key))

    def first_window_loads(first) -> tuple[int, int]:
        for cache in (render._ray_operator_cache, hull._voxel_pixel_cache, reconstruct._open):
            cache.clear()
        loads.clear()
        workers.ready(first)
        at_start = len(loads)
        reconstruct.run_task(tasks[0])
        return at_start, len(loads) - at_start

    at_start, in_task = first_window_loads(tasks[0])
    assert at_start >= 6 and in_task == 0  # 5 fit operators, their hull pixels and the held-out camera's
    assert first_window_loads(None) == (0, at_start)
    assert first_window_loads(dataclasses.replace(tasks[0], geometry=str(tmp_path / "elsewhere")))[0] == 0
