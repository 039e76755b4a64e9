"""recon.ibr: image-based rendering of a reconstruction (thesis §5.4: MLVR, volumetric LDI, view blending)."""

import warnings

import mrcal
import numpy as np
import pytest
import scipy.ndimage

import recon
from capture.simrig import look_at_rt_cam_ref
from recon import ibr, imaging
from recon.geometry import Volume
from recon.metrics import relative_rmse
from recon.render import ray_line_integrals, render_image

VOL = Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.48), (24, 16, 16))
SIGMA_T, I_INF = 12.0, 240.0
SIZE = (80, 60)
INPUT_AZ = (0.0, 22.5, 45.0, 67.5, 90.0)


def camera(az_deg: float, el_deg: float = 0.0, size=SIZE, distortion=(-0.05, 0.01, 0.0, 0.0)) -> mrcal.cameramodel:
    """An OPENCV4 camera 1.2 m from the box's centre at (azimuth, elevation), looking at it."""
    W, H = size
    f = 115.0 * W / 80
    target = np.array([0.0, 0.0, 0.24])
    az, el = np.radians(az_deg), np.radians(el_deg)
    pos = target + 1.2 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return mrcal.cameramodel(
        intrinsics=("LENSMODEL_OPENCV4", np.array([f, f, (W - 1) / 2, (H - 1) / 2, *distortion])),
        imagersize=np.array([W, H]),
        rt_cam_ref=look_at_rt_cam_ref(pos, target),
    )


def blobs_density(shape=VOL.shape) -> np.ndarray:
    vol = VOL.with_shape(shape)
    z, y, x = np.meshgrid(vol.axis("z"), vol.axis("y"), vol.axis("x"), indexing="ij")
    rho = np.zeros(shape)
    for (cx, cy, cz), s, w in (
        ((0.0, 0.0, 0.12), 0.05, 1.0),
        ((0.05, -0.04, 0.26), 0.035, 0.8),
        ((-0.05, 0.04, 0.36), 0.03, 0.6),
    ):
        rho += w * np.exp(-((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / (2 * s**2))
    return (rho * 0.25).astype(np.float32)


TRUTH = blobs_density()
# An imperfect "reconstruction": the truth blurred, dimmed and moved 2 cm in x and y (a depth error for some
# views, a lateral one for others), so warping the inputs has something to correct and parallax to get wrong.
RECON = (0.8 * scipy.ndimage.gaussian_filter(np.roll(TRUTH, (1, 1), axis=(1, 2)), 1.0)).astype(np.float32)
CAMS = {f"c{i}": camera(a) for i, a in enumerate(INPUT_AZ)}


def images_of(rho, cams, background=0.0):
    """Noise-free float images (no quantization, so that the warps' own errors show)."""
    return {n: render_image(rho, VOL, m, SIGMA_T, I_INF, background) for n, m in cams.items()}


IMAGES = images_of(TRUTH, CAMS)


@pytest.fixture(scope="module")
def renderer():
    return ibr.ImageBasedRenderer(RECON, VOL, SIGMA_T, ibr.InputViews(IMAGES, CAMS, 0.0, I_INF, 1.0))


def in_range(image, background=0.0):
    """What the transform keeps of an image: clamped to [I_bg, I_max] (recon.imaging's rule)."""
    return np.clip(np.asarray(image, float), background, I_INF - 1.0)


@pytest.mark.parametrize("method,layers", [("mlvr", None), ("mlvr", 7), ("ldi", 3), ("ldi", 100)])
def test_an_input_view_is_reproduced_exactly(renderer, method, layers):
    for n in ("c0", "c3"):
        img = renderer.render(CAMS[n], method, layers)
        assert np.abs(img - in_range(IMAGES[n])).max() < 1e-6 * I_INF
        # the warp itself, not only the blending, reproduces it: the view warped into its own camera
        L = (
            renderer.warp_mlvr(n, renderer._novel_view(CAMS[n]), layers)
            if method == "mlvr"
            else renderer.warp_ldi(n, renderer._novel_view(CAMS[n]), layers)
        )
        assert np.abs(L[:, 0] - renderer.L[n][:, 0]).max() < 1e-7 * max(renderer.L[n].max(), 1.0)
    # ray tracing the imperfect density does not
    assert np.abs(renderer.render(CAMS["c0"], "ray") - in_range(IMAGES["c0"])).max() > 5


def test_background_images_and_colour_are_reproduced():
    """Eq. 5.6 with per-camera background images, and three channels of different I_inf."""
    rng = np.random.default_rng(1)
    cams = {n: CAMS[n] for n in ("c0", "c2", "c4")}
    bgs = {n: rng.uniform(5, 30, (SIZE[1], SIZE[0], 3)) for n in cams}
    I_inf = np.array([240.0, 200.0, 250.0])
    imgs = {}
    for n, m in cams.items():
        L = SIGMA_T * ray_line_integrals(TRUTH, VOL, m)
        imgs[n] = np.stack(
            [imaging.forward(L * s, I_inf[c], bgs[n][..., c]) for c, s in enumerate((1.0, 0.7, 1.3))], -1
        )
    rho = np.stack([RECON, 0.5 * RECON, RECON], axis=-1)
    r = ibr.ImageBasedRenderer(rho, VOL, SIGMA_T, ibr.InputViews(imgs, cams, bgs, I_inf, 0.5))
    for method in ("mlvr", "ldi"):
        out = r.render(cams["c2"], method, background=bgs["c2"])
        assert out.shape == (SIZE[1], SIZE[0], 3)
        assert np.abs(out - np.clip(imgs["c2"], bgs["c2"], I_inf - 0.5)).max() < 1e-6 * 250


def test_mlvr_and_ldi100_agree(renderer):
    """Between input views the two warps of the same views differ only by LDI's grouping of the ray's samples
    into 100 runs and its bilinear splat against MLVR's cubic interpolation: measured 0.4-0.6 % relative RMS
    of the line integrals at these views (LDI(10): 0.5-0.7 %), against 26-32 % for ray tracing the same
    density. 2 % is three times the measured gap and an order of magnitude below a wrong warp."""
    for az, el in ((11.25, 0.0), (33.75, 8.0), (56.0, -5.0)):
        m = camera(az, el)
        a, b = renderer.line_integrals(m, "mlvr"), renderer.line_integrals(m, "ldi", 100)
        assert relative_rmse(b, a) < 0.02
        # and both differ from ray tracing the imperfect density by far more
        ray = SIGMA_T * ray_line_integrals(RECON, VOL, m)
        assert relative_rmse(ray, a[..., 0]) > 5 * relative_rmse(b, a)


def test_an_empty_reconstruction_gives_the_background():
    rng = np.random.default_rng(2)
    bgs = {n: rng.uniform(5, 20, (SIZE[1], SIZE[0])) for n in CAMS}
    empty = {n: bgs[n].copy() for n in CAMS}  # the inputs show the background alone
    r = ibr.ImageBasedRenderer(
        np.zeros(VOL.shape, np.float32), VOL, SIGMA_T, ibr.InputViews(empty, CAMS, bgs, I_INF, 1.0)
    )
    novel_bg = rng.uniform(5, 20, (SIZE[1], SIZE[0]))
    for method in ("ray", "mlvr", "ldi"):
        assert np.array_equal(r.render(camera(30.0, 10.0), method, background=novel_bg), novel_bg)
        assert np.all(r.render(camera(30.0), method, background=7.0) == 7.0)


@pytest.mark.parametrize("method", ["mlvr", "ldi"])
def test_the_error_falls_as_the_camera_approaches_an_input_view(renderer, method):
    """Against the noise-free truth render: from halfway between two inputs (11.25 deg) to the input at 22.5."""
    errors = []
    for az in (11.25, 16.0, 20.0, 22.0, 22.5):
        m = camera(az)
        truth = render_image(TRUTH, VOL, m, SIGMA_T, I_INF)
        errors.append(relative_rmse(renderer.render(m, method), truth))
    assert all(b < a for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] < 0.01 and errors[0] > 2 * errors[-2]


def test_blend_weights_delaunay_and_its_fallbacks():
    def dirs(pairs):
        a = np.radians(np.asarray(pairs, float))
        return np.stack([np.cos(a[:, 1]) * np.cos(a[:, 0]), np.cos(a[:, 1]) * np.sin(a[:, 0]), np.sin(a[:, 1])], 1)

    ring = dirs([(a, 0.0) for a in (0, 90, 180, 270)])
    idx, w = ibr.blend_weights(ring, dirs([(100, 0)])[0])  # one ring: the two bracketing views
    assert sorted(idx) == [1, 2] and w[list(idx).index(1)] > w[list(idx).index(2)] and np.isclose(w.sum(), 1)
    idx, w = ibr.blend_weights(ring, dirs([(-20, 5)])[0])  # across the +-180 deg seam of the azimuths
    assert sorted(idx) == [0, 3]
    dome = dirs([(0, 0), (60, 0), (30, 40), (90, 30), (-30, 35)])
    idx, _ = ibr.blend_weights(dome, dirs([(30, 15)])[0])  # inside a Delaunay triangle: its three vertices
    assert sorted(idx) == [0, 1, 2]
    idx, _ = ibr.blend_weights(dome, dirs([(30, -30)])[0])  # below the hull: its nearest edge
    assert sorted(idx) == [0, 1]
    arc = dirs([(0, 0), (45, 0), (90, 0)])
    idx, w = ibr.blend_weights(arc, dirs([(120, 0)])[0])  # beyond an arc's end: the end view and its neighbour
    assert sorted(idx) == [1, 2] and w[list(idx).index(2)] > 0.5
    near_ring = dirs([(-152.3, -14.07), (-124.2, -13.74), (-62.2, -13.64), (-37.7, -13.74)])  # ScalarFlow's rig
    idx, _ = ibr.blend_weights(near_ring, dirs([(-92.0, -14.15)])[0])  # slivers: bracketing, not the hull's long edge
    assert sorted(idx) == [1, 2]
    idx, w = ibr.blend_weights(arc[:2], dirs([(20, 10)])[0])  # two inputs
    assert sorted(idx) == [0, 1] and np.isclose(w.sum(), 1)
    idx, w = ibr.blend_weights(dome, dome[3])  # an input view itself: weight 1 on it alone
    assert list(idx) == [3] and list(w) == [1.0]


def test_reconstruction_render_keeps_its_inputs_and_checks_its_arguments():
    cams = {n: CAMS[n] for n in ("c0", "c2", "c4")}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = recon.reconstruct(
            {n: np.rint(IMAGES[n]).astype(np.uint8) for n in cams},
            cams,
            VOL.with_shape((12, 16, 16)),
            I_inf=I_INF,
            sigma_t=SIGMA_T,
            blobs_per_ray=0.15,
            resample_steps=0,
            refine_iterations=0,
        )
    assert set(rec.inputs.images) == set(cams) and rec.inputs.images["c2"].dtype == np.uint8
    # the default stays ray tracing, unchanged
    assert np.array_equal(rec.render(cams["c2"]), render_image(rec.density(), rec.volume, cams["c2"], SIGMA_T, I_INF))
    for method in ("mlvr", "ldi"):
        assert np.abs(rec.render(cams["c2"], method=method) - in_range(rec.inputs.images["c2"])).max() < 1e-6 * I_INF
    novel = camera(30.0, 5.0)
    assert len(rec.renderers) == 1 and None in rec.renderers  # one renderer for both methods
    kept = rec.renderers.get(None, pytest.fail)
    assert rec.render(novel, method="ldi", layers=5).shape == (SIZE[1], SIZE[0])
    assert rec.renderers.get(None, pytest.fail) is kept  # a turntable builds its layers once
    assert rec.render(novel, method="ldi", shape=(6, 8, 8)).shape == (SIZE[1], SIZE[0])
    assert len(rec.renderers) == 1 and (6, 8, 8) in rec.renderers  # another shape replaces it
    for kwargs, text in (
        (dict(method="splat"), "unknown rendering method"),
        (dict(method="ldi", layers=0), "positive"),
        (dict(method="mlvr", layers=-3), "positive"),
        (dict(method="ldi", layers=2.5), "positive"),
        (dict(method="ray", layers=4), "mlvr and ldi"),
    ):
        with pytest.raises(ValueError, match=text) as e:
            rec.render(novel, **kwargs)
        assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="mrcal.cameramodel"):
        rec.render("cam0.cameramodel", method="ldi")
    rec.inputs = None
    with pytest.raises(ValueError, match="keeps no input images"):
        rec.render(novel, method="mlvr")
    with pytest.raises(ValueError, match="does not match"):
        ibr.ImageBasedRenderer(RECON[:10], VOL, SIGMA_T, ibr.InputViews(IMAGES, CAMS, 0.0, I_INF, 1.0))


def test_cli_render_and_evaluate_by_method(sim_take, tmp_path, capsys):
    """`firerig render` / `evaluate --method ldi|mlvr` warp the take's own input images of that frameset."""
    from PIL import Image

    from capture.recording import Take
    from pipeline.cli import main

    take, cams = sim_take
    dens = tmp_path / "d.h5"
    assert (
        main(
            [
                "process",
                str(take),
                "--cameras",
                str(cams),
                "-o",
                str(dens),
                "--preset",
                "fast",
                "--timesteps",
                "0",
                "--workers",
                "1",
            ]
        )
        == 0
    )
    capsys.readouterr()
    errs = {}
    for method in ("ray", "ldi"):
        assert (
            main(
                [
                    "evaluate",
                    str(dens),
                    "--take",
                    str(take),
                    "--cameras",
                    str(cams),
                    "--png",
                    str(tmp_path / f"{method}.png"),
                    "--method",
                    method,
                ]
            )
            == 0
        )
        line = [s for s in capsys.readouterr().out.splitlines() if s.startswith("  held-out camera val0")][0]
        errs[method] = float(line.split("relative RMSE ")[1].split()[0])
    assert errs["ldi"] < 0.8 * errs["ray"], errs  # the held-out val0, between cam1 and cam2
    png = tmp_path / "cam2.png"
    assert (
        main(
            [
                "render",
                str(dens),
                "--camera",
                str(cams / "cam2.cameramodel"),
                "-o",
                str(png),
                "--method",
                "ldi",
                "--layers",
                "5",
                "--plain",
            ]
        )
        == 0
    )
    with Take(take) as t:
        recorded = t.images(0, ["cam2"])["cam2"]
    from pipeline.rendering import to_rgb  # an input camera: its own image, through the colour map (a value

    # 1e-9 below a colour-map bin's edge may land in the next bin, hence "almost every pixel")
    same = np.all(
        np.asarray(Image.open(png)) == to_rgb(np.clip(recorded, 0, 239.0), 239.0), axis=-1
    )  # --plain: 0..I_inf - 1 DN
    assert same.mean() > 0.99
    gif = tmp_path / "t.gif"
    assert (
        main(
            [
                "render",
                str(dens),
                "--turntable",
                "--frames",
                "2",
                "--size",
                "48x36",
                "-o",
                str(gif),
                "--method",
                "mlvr",
                "--layers",
                "8",
            ]
        )
        == 0
    )
    assert Image.open(gif).n_frames == 2
    capsys.readouterr()
    for argv, needle in (
        (
            ["render", str(dens), "--turntable", "-o", str(gif), "--method", "ldi", "--layers", "0"],
            "layers must be a positive integer",
        ),
        (
            [
                "evaluate",
                str(dens),
                "--take",
                str(take),
                "--cameras",
                str(cams),
                "--png",
                str(png),
                "--method",
                "ray",
                "--layers",
                "3",
            ],
            "not to ray tracing",
        ),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("firerig: error:") and needle in err[0], err


def test_the_benchs_scalarflow_loader():
    """bench.render's private ScalarFlow loader: the box lies in front of every camera and inside
    its picture, the frames decode at 270 x 480."""
    from bench import render as bench_render

    folder = bench_render.SCALARFLOW_DIR
    if not (folder / "info.json").is_file():
        pytest.skip(f"no ScalarFlow data at {folder}")
    import json

    from recon.geometry import project

    info = json.loads((folder / "info.json").read_text())
    lo, hi = bench_render.scalarflow_box(info)
    assert np.all(hi > lo) and np.isclose(hi[2] - lo[2], 0.73635, atol=1e-4)  # voxel_scale's y is the height
    centre = (lo + hi) / 2
    for cam in info["train_videos"] + info["test_videos"]:
        m = bench_render.scalarflow_model(cam, (270, 480))
        assert mrcal.transform_point_rt(m.rt_cam_ref(), centre)[2] > 0.5  # in front, about 1.3 m away
        assert np.all((project(m, centre) > 0) & (project(m, centre) < [270, 480]))
    img = bench_render.read_frame(folder / "train02.mp4", 59, (270, 480))
    assert img.shape == (480, 270) and img.dtype == np.uint8 and img.max() > 100
