"""Issue 13: output safety, rig validation, bounded-time HDF5 opens, the error contract, timestamp-matched
framesets and option checks. Small inputs (tests.reliability_fixtures); subprocesses only where a hang
must be bounded by a timeout."""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

from pipeline.cli import main  # first: pins BLAS before numpy loads
from tests import reliability_fixtures as fx

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return fx.make_inputs(tmp_path_factory.mktemp("tiny"), main)


def one_error(capsys, *needles) -> str:
    err = capsys.readouterr().err.strip()
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("firerig: error:"), err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


# -- 1. output safety -------------------------------------------------------------------------------------
def test_an_input_is_never_an_output_whatever_the_flags(tiny, tmp_path, capsys):
    take, cams, dens = (str(tiny[k]) for k in ("take", "cameras", "density"))
    before = {k: fx.sha(v) for k, v in tiny.items()}
    link = tmp_path / "link.h5"
    link.symlink_to(take)
    os.link(take, tmp_path / "hard.h5")
    for argv in (
        ["process", take, "--cameras", cams, "-o", take, "--force"],
        ["process", take, "--cameras", cams, "-o", str(link), "--force"],
        ["process", take, "--cameras", cams, "-o", str(tmp_path / "hard.h5"), "--force"],
        ["process", take, "--cameras", cams, "-o", str(tmp_path / "d.h5"), "--log", take],
        ["render", dens, "--turntable", "--frames", "1", "-o", dens, "--force"],
        ["evaluate", dens, "--take", take, "--cameras", cams, "--png", take, "--force"],
        ["inspect", dens, "--plot", dens],
    ):
        assert main(argv) == 2, argv
        one_error(capsys, "is the input")
    assert {k: fx.sha(v) for k, v in tiny.items()} == before


def test_a_file_of_another_kind_needs_force(tiny, tmp_path, capsys):
    notes = tmp_path / "notes.png"
    notes.write_text("not an image")
    argv = ["render", str(tiny["density"]), "--turntable", "--frames", "1", "--size", "32x24", "-o", str(notes)]
    assert main(argv) == 2
    one_error(capsys, "exists and is a text, not a PNG image", "--force")
    assert notes.read_text() == "not an image"
    assert main(argv + ["--force"]) == 0
    assert notes.read_bytes().startswith(b"\x89PNG")
    assert not list(tmp_path.glob(".notes.png.*"))  # the temporary name is gone


def test_replacing_leaves_the_old_file_when_the_writer_fails(tmp_path):
    from capture.safeio import replacing

    target = tmp_path / "out.png"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with replacing(target) as tmp:
            pathlib.Path(tmp).write_bytes(b"half")
            raise RuntimeError("writer died")
    assert target.read_bytes() == b"old" and list(tmp_path.iterdir()) == [target]


# -- 2. rig files -----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "old,new,needles",
    [
        ("size = [48, 36]", "size = [0, 36]", ("[camera_defaults] (for [[cameras]] 'cam0') size", "[width, height]")),
        (
            "focal_px = 69.0",
            "focal_pxx = 69.0",
            ("[camera_defaults] (for [[cameras]] 'cam0'): unknown key 'focal_pxx'",),
        ),  # noqa: E501
        ('name = "cam1"', 'name = "cam1"\nfocal_pxx = 3', ("[[cameras]] 'cam1': unknown key 'focal_pxx'",)),
        ('"LENSMODEL_PINHOLE"', '"LENSMODEL_FOO"', ("lensmodel: must be an mrcal lens model", "'LENSMODEL_FOO'")),
        ("size = [48, 36]", "size = [200000, 200000]", ("size",)),
        ("frame_rate_hz = 100.0", "frame_rate_hz = 0", ("[sync] frame_rate_hz", "> 0")),
        ("frame_rate_hz = 100.0", 'frame_rate_hz = "fast"', ("[sync] frame_rate_hz", "'fast' (str)")),
        ("lost_after_s = 30.0", "lost_after_s = 30.0\nframe_rte_hz = 3", ("unknown key 'frame_rte_hz'",)),
        ('[sync]\nmode = "software"\nframe_rate_hz = 100.0\nlost_after_s = 30.0\n', "", ("[sync] table is required",)),
        ("lost_after_s = 30.0", "lost_after_s = 30.0\naction_group_key = 1", ('only valid with mode = "action"',)),
        ('mode = "software"', 'mode = "action"\naction_group_mask = 4294967296', ("action_group_mask",)),
        ('mode = "software"', 'mode = "action"\naction_lead_ms = 0.0', ("action_lead_ms",)),
        ("focal_px = 69.0", "focal_px = 0.0", ("focal_px",)),
    ],
)
def test_rig_errors_name_file_key_and_problem(tmp_path, capsys, old, new, needles):
    rig = tmp_path / "bad.toml"
    rig.write_text(fx.TINY_RIG.replace(old, new, 1))
    assert main(["sim-models", str(rig), "-o", str(tmp_path / "m")]) == 2
    one_error(capsys, str(rig), *needles)
    assert not (tmp_path / "m").exists()


def test_action_mode_keys_are_valid_in_action_mode():
    from capture.rig import parse_rig

    text = fx.TINY_RIG.replace(
        'mode = "software"',
        'mode = "action"\naction_device_key = 1\naction_group_key = 2\n'
        "action_group_mask = 4294967295\naction_lead_ms = 5.0",
    )
    assert parse_rig(text).sync["action_group_mask"] == 2**32 - 1


# -- 3. truncated HDF5 never hangs ------------------------------------------------------------------------
@pytest.mark.parametrize("which,cut", [("density", 0.5), ("take", 1024)])
def test_truncated_files_give_one_line_in_bounded_time(tiny, tmp_path, which, cut):
    src = tiny[which]
    bad = fx.truncated(src, tmp_path / "cut.h5", **({"fraction": cut} if cut < 1 else {"size": cut}))
    p = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "inspect", str(bad)],
        cwd=ROOT,
        capture_output=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert p.returncode == 2 and p.stderr.decode().strip().startswith("firerig: error:"), p.stderr
    assert "truncated HDF5 file" in p.stderr.decode() and len(p.stderr.decode().strip().splitlines()) == 1


def test_the_superblock_check_and_a_killed_writer(tmp_path):
    from capture.h5io import open_h5
    from recon.errors import InputError

    script = (
        "import h5py, numpy as np, os, signal, sys\n"
        "f = h5py.File(sys.argv[1], 'w', libver='latest')\n"
        "d = f.create_dataset('x', shape=(0, 8), maxshape=(None, 8), chunks=(1, 8))\n"
        "f.swmr_mode = True\nd.resize(3, axis=0); d[:] = 1; f.flush()\nos.kill(os.getpid(), signal.SIGKILL)\n"
    )
    path = tmp_path / "killed.h5"
    subprocess.run([sys.executable, "-c", script, str(path)], timeout=60)
    with open_h5(path) as f:  # a killed SWMR writer's file: readable (read-only SWMR), as it stands
        assert f.swmr_mode and f["x"].shape == (3, 8)
    fx.truncated(path, tmp_path / "cut.h5", size=os.path.getsize(path) - 1)
    with pytest.raises(InputError, match="truncated HDF5 file"):
        open_h5(tmp_path / "cut.h5")
    (tmp_path / "junk.h5").write_bytes(b"x" * 5000)
    with pytest.raises(InputError, match="not a readable HDF5 file"):
        open_h5(tmp_path / "junk.h5")


def test_inspect_says_a_take_has_no_rate_instead_of_dividing_by_zero(tiny, tmp_path, capsys):
    """Equal frameset timestamps (a damaged clock) gave numpy's 'divide by zero' warning and 'inf/s'."""
    capsys.readouterr()
    take = fx.edited_take(
        tiny["take"],
        tmp_path / "t.h5",
        lambda f: fx.replace_dataset(f, "framesets/timestamp_ns", np.full(f["framesets/timestamp_ns"].shape, 5)),
    )
    assert main(["inspect", str(take)]) == 0
    out, err = capsys.readouterr()
    assert "timestamps not increasing, no rate" in out and "inf" not in out and err == ""
    assert main(["inspect", str(tiny["take"])]) == 0
    assert re.search(r"framesets \([0-9.]+/s\)", capsys.readouterr().out)


def test_structure_of_takes_density_files_and_models(tiny, tmp_path, capsys):
    take = fx.edited_take(
        tiny["take"],
        tmp_path / "t.h5",
        lambda f: fx.replace_dataset(f, "framesets/index", np.full((2, 3), 9, np.int64)),
    )
    assert main(["inspect", str(take)]) == 2
    one_error(capsys, "column 'cam0' holds 9..9, outside -1..1")
    dens = fx.edited_take(
        tiny["density"], tmp_path / "d.h5", lambda f: fx.replace_dataset(f, "density", np.zeros((2, 6, 6), np.float32))
    )
    assert main(["inspect", str(dens)]) == 2
    one_error(capsys, "/density must be float32 [T, Z, Y, X(, C)]")
    cams = fx.model_folder(tiny["cameras"], tmp_path / "c", drop=["cam1"])
    assert main(["process", str(tiny["take"]), "--cameras", str(cams), "-o", str(tmp_path / "o.h5")]) == 2
    one_error(capsys, "no model for the take's input camera cam1")


# -- 4. the error hierarchy -------------------------------------------------------------------------------
def test_only_firerig_errors_are_one_line(monkeypatch, tiny, capsys):
    import pipeline.commands.inspect as ic
    from recon.errors import FirerigError

    assert issubclass(__import__("capture.rig", fromlist=["RigError"]).RigError, FirerigError)
    monkeypatch.setattr(ic, "inspect_file", lambda path: {}["bug"])
    with pytest.raises(KeyError):  # a bug: not turned into exit 2 (the interpreter prints the traceback, exit 1)
        main(["inspect", str(tiny["take"])])
    monkeypatch.undo()
    assert main(["--debug", "inspect", "/nonexistent.h5"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1] == "firerig: error: /nonexistent.h5: no such file"
    assert main(["record", "x.toml", "--frames", "abc", "-o", "x.h5"]) == 2  # argparse: the same contract
    one_error(capsys, "--frames")


# -- 5. framesets from hardware triggers, by timestamp ----------------------------------------------------
@pytest.mark.parametrize("late", [1, -1])
def test_a_camera_one_trigger_late_or_early_is_matched_by_time(late):
    from capture.base import Frame
    from capture.recorder import SyncConfig
    from capture.sync import FramesetAssembler

    sync = SyncConfig.from_rig({"mode": "hardware", "frame_rate_hz": 100.0}, True)
    assert sync.match == "timestamp" and sync.clock == "device"
    P = sync.period_ns
    rng = np.random.default_rng(0)
    asm = FramesetAssembler(["a", "b"], P / 2, 1e9)
    start = {"a": 0, "b": late if late > 0 else 0}
    if late < 0:
        start["a"] = 1  # b started a trigger earlier than a
    out = []
    for k in range(2, 12):
        for n in ("a", "b"):
            if k - 2 < start[n] - 0:
                continue
            ts = int(k * P + rng.normal(0, 0.05 * P))
            out += asm.add(n, ts, k - 2 - start[n], Frame(np.zeros((2, 2), np.uint8), ts, ts, k))
    out += asm.finish()
    for fs in out:  # every frameset holds frames of one trigger: same trigger k, whatever each camera's count
        ks = {n: round(v / P) for n, v in fs.device_ns.items()}
        assert len(set(ks.values())) == 1 and fs.spread_ns("device") < P / 2
    assert sum(len(fs.indices) == 2 for fs in out) >= 8


def test_free_run_simulated_rig_forms_framesets(tmp_path):
    rig = tmp_path / "free.toml"
    rig.write_text(fx.TINY_RIG.replace('mode = "software"', 'mode = "free-run"'))
    assert main(["record", str(rig), "--frames", "2", "-o", str(tmp_path / "t.h5")]) == 0
    import h5py

    with h5py.File(tmp_path / "t.h5") as f:
        assert f["framesets/index"].shape == (2, 3) and f.attrs["complete"]
        assert np.all(f["framesets/skew_ns"][()] == 0)  # simulated device clocks agree
        assert f["truth/density"].shape[0] == 2


# -- 6. options -------------------------------------------------------------------------------------------
def test_options_are_typed_and_ranged(tiny, capsys, tmp_path):
    from pipeline.recon_options import check_memory, parse_set
    from recon.errors import OptionError, ResourceError

    for bad, needle in (
        (["k=abc"], "--set: option k must be a number, got 'abc'"),
        (["blobs_per_ray=1e9"], "blobs_per_ray must be <= 4"),
        (["bogus=1"], "KEY one of"),
        (["refine_iterations=2.5"], "integer"),
    ):
        with pytest.raises(OptionError, match=needle.replace("(", r"\(").replace(".", r"\.")):
            parse_set(bad)
    assert parse_set(["k=3", "solver=fista", "blobs_per_ray=auto"]) == {
        "k": 3.0,
        "solver": "fista",
        "blobs_per_ray": "auto",
    }
    with pytest.raises(ResourceError, match="GiB"):
        check_memory({"blobs_per_ray": 4.0}, [(60000, 40000)] * 8, 0.1)
    argv = ["process", str(tiny["take"]), "--cameras", str(tiny["cameras"]), "-o", str(tmp_path / "o.h5")]
    assert main(argv + ["--timesteps", "5:9"]) == 2
    one_error(capsys, "has 2 framesets (0..1)")
    assert main(["sim-chessboard", str(tiny["rig"]), "--views", "0", "-o", str(tmp_path / "c.h5")]) == 2
    one_error(capsys, "--views must be 1..10000")
