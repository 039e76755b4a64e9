"""What a render says about itself: the source frame in its caption (imported takes), the world's axes and
a scale bar in metres on annotated frames (pipeline.pictures)."""

import numpy as np
import pytest

from capture.rig import load_rig
from capture.simrig import sim_camera_model
from pipeline import rendering
from pipeline.cli import main
from pipeline.pictures import annotated_frame, axis_triad_px, scale_bar
from recon.geometry import Volume

from .conftest import ROOT

BOX = Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.48), (8, 6, 6))


@pytest.fixture(scope="module")
def model():
    """cam0 of rigs/sim-small.toml: 80 x 60, focal 115 px, 1.2 m from the axis, 0.24 m up, looking at it."""
    return sim_camera_model(load_rig(ROOT / "rigs" / "sim-small.toml").cameras[0])


def test_scale_bar_is_metres_at_the_box_centre(model):
    metres, px = scale_bar(model, BOX, 80)
    # a 1-2-5 length at most a fifth of the width: 16 px at 115 px / 1.2 m is 0.167 m, so 0.1 m
    assert metres == pytest.approx(0.1)
    assert px == pytest.approx(0.1 * 115.0 / 1.2, rel=0.03)  # pinhole-like at the centre (small distortion)
    assert scale_bar(model, BOX, 800)[0] == pytest.approx(1.0)  # 1.67 m wanted: 1 m


def test_axis_triad_points_along_the_world_axes(model):
    triad = axis_triad_px(model, BOX)
    d = {a: seg[1] - seg[0] for a, seg in triad.items()}
    assert d["z"][1] < -5 and abs(d["z"][0]) < 1  # z up: up the image; the camera is level with the centre
    assert abs(d["x"][1]) < 5 and abs(d["x"][0]) < 3  # cam0 sits on +x: x points at it, nearly a dot
    assert d["y"][0] > 5  # +y to the camera's right (azimuth 0: counter-clockwise seen from above)


def test_annotated_frame_draws_triad_and_bar(model):
    img = np.zeros((60, 80))
    plain = annotated_frame(img, 239.0, "gray", "c")
    drawn = annotated_frame(img, 239.0, "gray", "c", view=(model, BOX))
    assert plain.shape == drawn.shape
    changed = np.any(plain != drawn, axis=-1)
    assert 50 < changed.sum() < 0.2 * changed.size  # marks, not a repaint
    blue = (drawn[..., 2] > 150) & (drawn[..., 0] < 120)  # the z arrow (#42a5f5) on black
    red = (drawn[..., 0] > 150) & (drawn[..., 2] < 120)  # the x arrow (#ef5350)
    white = drawn.min(axis=-1) > 200  # the scale bar and its label
    assert blue.any() and red.any() and white[-20:, :40].any()


def test_caption_names_frameset_and_source_frame(tmp_path, monkeypatch):
    """A density of frames 2..4 of an imported capture (frames 1..2 of its take): the caption gives the
    take's frameset and the source frame it was imported from."""
    from pipeline.density import DensityWriter
    from tests.test_import import make_capture

    src, cal = make_capture(tmp_path)
    take = tmp_path / "take.h5"
    args = ["--calibration", str(cal), "-o", str(take), "--cameras-out", str(tmp_path / "c"), "--frames", "2:5"]
    assert main(["import", str(src), *args]) == 0
    prov: dict = {"take": str(take), "take_sha256": "0" * 64, "cameras_dir": str(tmp_path / "c"), "cameras": []}
    prov |= {"parameters": {"sigma_t": 12.0, "I_inf": 256.0}, "timesteps": [1, 3], "shape": list(BOX.shape)}
    dens = tmp_path / "density.h5"
    w = DensityWriter(str(dens), BOX, [0.0, 0.04], prov)
    for t in range(2):
        w.commit(t, np.full(BOX.shape, 0.2, np.float32), (np.zeros((0, 3)), np.zeros(0), np.zeros(0)), {})
    assert w.close()
    assert rendering.source_offset(prov) == 2 and rendering.source_offset({**prov, "take": "gone.h5"}) is None
    captions = []
    monkeypatch.setattr(
        rendering,
        "annotated_frame",
        lambda image, vmax, cmap, caption, *a, **k: captions.append(caption) or np.zeros((4, 4, 3), np.uint8),
    )
    assert rendering.render(dens, tmp_path / "t.gif", turntable_frames=2, size=(32, 24)) == 2
    assert "timestep 0 (frameset 1, source frame 3)" in captions[0]
    assert "timestep 1 (frameset 2, source frame 4)" in captions[1]
    assert rendering.frameset_text({"timesteps": [5, 9]}, 2, None) == "frameset 7"  # a recorded take
