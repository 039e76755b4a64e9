"""Pictures with scale (pipeline.pictures, `render`, `inspect --slices`): a render of the simulator's truth
through the held-out camera is the recorded image in DN; annotated frames carry the colour bar and the box;
a turntable plays the timesteps while it turns; slices show the truth beside the reconstruction."""

import json

import h5py
import mrcal
import numpy as np
import pytest
from PIL import Image

from calib.formats import load_camera_models
from capture.recording import Take
from pipeline.cli import main
from pipeline.density import DensityWriter, sha256, volume_of
from pipeline.pictures import annotated_frame, box_edges_px
from pipeline.rendering import turntable_cameras
from recon.geometry import project
from recon.render import render_image


@pytest.fixture(scope="module")
def truth_density(sim_take, tmp_path_factory):
    """A density file holding the simulator's own truth of both framesets (the real writer), its provenance
    naming the take and the rig's imaging constants, as `process` writes them."""
    take_path, cams = sim_take
    path = tmp_path_factory.mktemp("pictures") / "truth.h5"
    with Take(take_path) as take:
        sc = take.rig.scene
        params = {"sigma_t": float(sc["sigma_t"]), "I_inf": float(sc["I_inf"]), "background": float(sc["background"])}
        prov = {
            "take": str(take_path),
            "take_sha256": sha256(take_path),
            "cameras_dir": str(cams),
            "cameras": take.input_cameras(),
            "parameters": params,
            "timesteps": [0, 2],
            "preset": "truth",
        }
        w = DensityWriter(path, take.volume(), [0.0, 0.01], prov)
        for t in range(2):
            w.commit(t, take.truth_density(t), [np.zeros((0, 3)), np.zeros(0), np.zeros(0)], {})
        assert w.close()
        recorded = take.images(0, ["val0"])["val0"]
    return path, recorded, params


def test_grey_render_is_in_the_recordings_dn(truth_density, sim_take, tmp_path):
    path, recorded, _ = truth_density
    out = tmp_path / "val0.png"
    assert main(["render", str(path), "--camera", str(sim_take[1] / "val0.cameramodel"), "--grey", "-o", str(out)]) == 0
    grey = np.asarray(Image.open(out)).astype(float)
    assert grey.shape == recorded.shape
    diff = grey - recorded
    assert np.sqrt(np.mean(diff**2)) < 3.0  # shot and read noise only: same scale, same DN
    assert abs(grey.max() - recorded.max()) < 8 and recorded.max() > 100


def test_annotated_frame_has_colour_bar_and_box(truth_density, sim_take):
    recorded = truth_density[1]
    model = load_camera_models(sim_take[1])["val0"]
    with Take(sim_take[0]) as take:
        volume = take.volume()
    edges = box_edges_px(model, volume)
    assert len(edges) == 12
    frame = annotated_frame(recorded.astype(float), 239.0, "gray", "caption", edges)
    H, W = recorded.shape
    assert frame.shape[0] > H and frame.shape[1] > W + 40  # caption above, colour bar to the right
    # the image sits below the caption, unscaled: its pixels away from the box lines are the recording's greys
    top = frame.shape[0] - H
    inner = frame[top:, :W]
    corner = np.rint(project(model, np.array([volume.lo]))[0]).astype(int)
    r, c = corner[1] + top, corner[0]
    patch = frame[r - 1 : r + 2, c - 1 : c + 2].reshape(-1, 3).astype(int)
    assert np.any((patch[:, 2] - patch[:, 0]) > 80)  # the (light blue) box line passes the box's corner
    far = np.abs(recorded.astype(int) - inner[..., 0].astype(int))[::7, ::7]
    assert np.median(far) <= 1
    # the colour bar: a column of greys from black (bottom) to white (top), right of the image
    bar = frame[top + 20 : frame.shape[0] - 20, W + 14]
    assert bar[0].mean() > 230 and bar[-1].mean() < 25 and np.all(np.diff(bar[:, 0].astype(int)) <= 1)


def test_turntable_plays_the_timesteps_and_frames_the_box(truth_density, tmp_path):
    path = truth_density[0]
    gif = tmp_path / "turn.gif"
    assert (
        main(
            [
                "render",
                str(path),
                "--turntable",
                "--frames",
                "4",
                "--size",
                "80x60",
                "--grey",
                "--elevation",
                "40",
                "-o",
                str(gif),
            ]
        )
        == 0
    )
    im = Image.open(gif)
    assert im.n_frames == 4 and im.size == (80, 60)
    with h5py.File(path) as f:
        rho = [f["density"][t] for t in (0, 1)]
        vol = volume_of(f)
    ring = turntable_cameras(vol, 4, (80, 60), 40.0)
    heights = [mrcal.invert_rt(m.rt_cam_ref())[5] for m in ring]
    assert np.allclose(heights, heights[0]) and heights[0] > vol.hi[2] / 2 + 0.3  # raised 40 degrees
    frames = []
    for i in range(4):
        im.seek(i)
        frames.append(np.asarray(im.convert("L")).astype(float))
    for i, m in enumerate(ring):  # frames 0, 1 show timestep 0; frames 2, 3 timestep 1
        want = [np.clip(np.rint(render_image(r, vol, m, 12.0, 240.0)), 0, 255) for r in rho]
        errs = [np.abs(frames[i] - w).mean() for w in want]
        assert np.argmin(errs) == i // 2 and min(errs) < 0.5


def test_zoom_and_bad_options(truth_density, tmp_path, capsys):
    path = truth_density[0]
    with h5py.File(path) as f:
        vol = volume_of(f)
    a, b = turntable_cameras(vol, 1, (80, 60)), turntable_cameras(vol, 1, (80, 60), zoom=2.0)
    assert b[0].intrinsics()[1][0] == pytest.approx(2 * a[0].intrinsics()[1][0])
    for extra, needle in ((["--cmap", "nope"], "not a matplotlib colour map"), (["--zoom", "0"], "--zoom")):
        assert main(["render", str(path), "--turntable", "--frames", "1", *extra, "-o", str(tmp_path / "x.png")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0]


def test_inspect_slices_beside_the_truth(truth_density, tmp_path, capsys):
    path = truth_density[0]
    png = tmp_path / "slices.png"
    assert main(["inspect", str(path), "--slices", str(png), "--timestep", "1"]) == 0
    assert "beside the truth" in capsys.readouterr().out
    img = np.asarray(Image.open(png).convert("RGB"))
    assert img.shape[0] > 1000 and img.shape[1] > 800  # four rows of three panels
    # a density whose provenance names no take: the reconstruction alone (two rows)
    lone = tmp_path / "lone.h5"
    with h5py.File(path) as f:
        prov = {**json.loads(f.attrs["provenance"]), "take": str(tmp_path / "gone.h5"), "timesteps": [0, 1]}
        w = DensityWriter(lone, volume_of(f), [0.0], prov)
        w.commit(0, f["density"][0], [np.zeros((0, 3)), np.zeros(0), np.zeros(0)], {})
        w.close()
    assert main(["inspect", str(lone), "--slices", str(tmp_path / "s2.png")]) == 0
    assert "beside the truth" not in capsys.readouterr().out
    assert np.asarray(Image.open(tmp_path / "s2.png")).shape[0] < img.shape[0] * 0.6
    assert main(["inspect", str(lone), "--slices", str(tmp_path / "s3.png"), "--timestep", "4"]) == 2
    assert "timestep 4 is not stored" in capsys.readouterr().err
