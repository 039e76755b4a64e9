"""The live reconstruction preview (pipeline.livepreview): `record --live-recon` on the small simulated rig,
its pictures on the dashboard's state and in the preview PNG, skipping while behind, bad model folders."""

from __future__ import annotations

import json
import shutil
import time
import urllib.request

import h5py
import numpy as np
import pytest
from PIL import Image

from capture.live import LiveState
from capture.rig import load_rig
from capture.sync import Frameset
from pipeline.cli import main
from pipeline.livepreview import LivePreview
from pipeline.record import record
from recon.errors import InputError, OptionError
from tests.test_dashboard import free_port, start_cli

SMALL = "rigs/sim-small.toml"


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    assert main(["sim-models", SMALL, "-o", str(d)]) == 0
    return d


def test_record_with_live_recon(tmp_path, models, capsys):
    """Every 3rd frameset goes to the preview process; its maximum projection and rendered view reach the
    LiveState (the dashboard) and the preview PNG; the take itself loses nothing."""
    live = LiveState(meta={})
    png = tmp_path / "live.png"
    s = record(SMALL, tmp_path / "take.h5", seconds=6, preview=png, live=live, live_recon=models, live_every=3)
    err = capsys.readouterr().err
    assert s.framesets > 60 and s.dropped == 0 and s.missing_frames == 0
    p = live.preview
    assert p["done"] >= 1 and p["error"] is None and p["view"] == "cam0"
    assert p["max_projection"].startswith("data:image/png;base64,") and p["render"].startswith("data:image/png")
    assert f"live preview: {p['done']} of {s.framesets} framesets reconstructed (1 in 3), " in err
    assert p["frameset"] % 3 == 0
    mip, render = live.preview_tiles
    assert mip.shape == (48, 32) and mip.max() >= 254  # (Z, X) of the preview grid, normalized to its peak
    assert render.shape == (60, 80) and render.max() > 50  # the flame in cam0's view
    grid = np.asarray(Image.open(png))
    assert grid.shape == (2 * 60, 3 * 80)  # 3 cameras + 2 preview tiles in a 3 x 2 grid
    with h5py.File(tmp_path / "take.h5") as f:
        assert f.attrs["complete"] and f["framesets/index"].shape[0] == s.framesets


class _Writer:
    pass


def test_skips_while_behind_and_never_blocks(models):
    """Framesets due while the worker is busy are skipped and counted; on_frameset returns at once."""
    rig = load_rig(SMALL)
    live = LiveState()
    lp = LivePreview(rig, models, live, every=1).start()
    try:
        img = np.zeros((60, 80), np.uint8)
        n = 200
        for i in range(n):
            for c in ("cam0", "cam1", "cam2"):
                lp.tap(c, i, type("F", (), {"image": img})())
            lp.on_frameset(_Writer(), Frameset(i, {"cam0": i, "cam1": i, "cam2": i}, {}, {}))
        assert lp.framesets == n and lp.sent + lp.skipped == n
        assert lp.sent >= 1 and lp.skipped > n / 2  # a reconstruction takes far longer than 200 calls
        deadline = time.monotonic() + 120
        while lp.done < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        line = lp.close()
    assert lp.done >= 1 and f"{lp.skipped} skipped while it was behind" in line
    assert live.preview["skipped"] == lp.skipped


def test_bad_model_folders(tmp_path, models):
    rig = load_rig(SMALL)
    with pytest.raises(InputError, match="no such camera-model folder"):
        record(SMALL, tmp_path / "t.h5", frames=2, live_recon=tmp_path / "none", quiet=True)
    some = tmp_path / "some"
    some.mkdir()
    shutil.copy(models / "cam0.cameramodel", some)
    with pytest.raises(InputError, match=r"no model for camera\(s\) cam1, cam2"):
        record(SMALL, tmp_path / "t.h5", frames=2, live_recon=some, quiet=True)
    with pytest.raises(OptionError, match="--live-every 0"):
        LivePreview(rig, models, LiveState(), every=0)
    assert not (tmp_path / "t.h5").exists()


def test_preview_on_the_dashboard_state(tmp_path, models):
    """`record --serve --live-recon`: the dashboard's state carries the preview's pictures."""
    port = free_port()
    argv = ["record", SMALL, "--seconds", 120, "-o", tmp_path / "t.h5", "--serve", port, "--live-recon", models]
    argv.append("--allow-drops")  # on 2 loaded cores the recorder may drop frames (exit 1); not this test's subject
    proc, lines = start_cli([*argv, "--live-every", "4"], "dashboard at")
    try:
        deadline = time.monotonic() + 60
        state: dict = {}
        while not (state.get("preview") or {}).get("done") and time.monotonic() < deadline:
            time.sleep(0.3)
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/state", timeout=10) as r:
                state = json.load(r)
        p = state["preview"]
        assert p["done"] >= 1 and p["every"] == 4 and p["max_projection"].startswith("data:image/png")
        urllib.request.urlopen(urllib.request.Request(f"http://127.0.0.1:{port}/api/stop", method="POST"), timeout=10)
        assert proc.wait(60) == 0, "\n".join(lines)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert any("live preview:" in line and "reconstructed (1 in 4)" in line for line in lines), lines
