"""recon.reconstruct: Algorithm 2's options, colour, and numerical stability at the extremes.

Scenes are rendered with recon.render through the simulated rig's true models; a coarse volume grid
and few slices keep each reconstruction well under a second.
"""

import warnings

import numpy as np
import pytest

import recon
from capture.rig import CameraSpec, load_rig
from capture.simrig import sim_camera_model, sim_camera_models
from recon.metrics import relative_rmse
from recon.render import render_image

from .conftest import SIM_RIG

RIG = load_rig(SIM_RIG)
MODELS = sim_camera_models(RIG)
INPUTS = ["cam0", "cam1", "cam2", "cam3", "cam4"]
VOLUME = recon.Volume(tuple(RIG.volume_min), tuple(RIG.volume_max), (24, 32, 32))
FAST = dict(n_slices=6, I_inf=240.0, resample_steps=0)  # resampling where a test asks for it


def blob_scene(volume=VOLUME):
    z, y, x = np.meshgrid(volume.axis("z"), volume.axis("y"), volume.axis("x"), indexing="ij")
    return (
        np.exp(-((x - 0.03) ** 2 + y**2) / (2 * 0.03**2)) * (z < 0.35)
        + 0.6 * np.exp(-((x + 0.05) ** 2 + (y - 0.03) ** 2) / (2 * 0.02**2))
    ).astype(np.float32)


@pytest.fixture(scope="module")
def scene():
    rho = blob_scene()
    images = {n: render_image(rho, VOLUME, MODELS[n], 10.0, 240.0) for n in INPUTS + ["val0"]}
    return rho, images


def run(images, options=None, models=None, **kw):
    models = models or MODELS
    return recon.reconstruct(
        {n: images[n] for n in images if n != "val0"},
        {n: models[n] for n in images if n != "val0"},
        VOLUME,
        options,
        **{**FAST, **kw},
    )


def finite_nonneg(result, shape=VOLUME.shape):
    rho = result.density(shape)
    assert np.all(np.isfinite(rho)) and rho.min() >= 0
    return rho


def test_coarse_pass_reproduces_inputs_and_heldout(scene):
    rho, images = scene
    res = run(images, sigma_t=10.0, hull=0)  # the coarse pass shares one blob set (no visual hull)
    assert res.options["blobs_per_slice"] < np.mean([len(s.weights) for s in res.slices]) + 1
    held = relative_rmse(res.render(MODELS["val0"]), images["val0"])
    assert held < 0.2
    assert relative_rmse(res.render(MODELS["cam2"]), images["cam2"]) < held + 0.05


@pytest.mark.parametrize(
    "opts",
    [
        dict(resample_steps=1),
        dict(resample_steps=2, resample_by="density"),
        dict(resample_steps=1, variance="nn-min", smooth_slices=1, resample_neighbours=True),
    ],
)
def test_resampling_options_stay_accurate(scene, opts):
    rho, images = scene
    res = run(images, sigma_t=10.0, **opts)
    finite_nonneg(res)
    assert relative_rmse(res.render(MODELS["val0"]), images["val0"]) < 0.25
    # resampled blobs moved off the uniform lattice and got individual sigmas
    assert np.ptp(res.slices[3].sigmas) > 0


def test_delaunay_covers_better_than_nearest_neighbour(scene):
    """Thesis Table 5.1: nearest-neighbour variances leave gaps and overfit; Delaunay covers the field."""
    rho, images = scene
    errs = {
        v: relative_rmse(run(images, sigma_t=10.0, resample_steps=1, variance=v).density(), rho)
        for v in ("nn", "delaunay")
    }
    assert errs["delaunay"] < errs["nn"]


def test_resampling_is_deterministic_for_a_seed(scene):
    _, images = scene
    a = run(images, resample_steps=1, seed=3).density()
    b = run(images, resample_steps=1, seed=3).density()
    c = run(images, resample_steps=1, seed=4).density()
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_smoothing_over_slices_matches_the_stacked_system():
    """Eq. 5.10 with normalized weights equals the stacked system of Eq. 5.11 (same A for every slice)."""
    rng = np.random.default_rng(1)
    A = rng.uniform(0, 1, (40, 10))
    bs = rng.uniform(0, 1, (3, 40))
    k = np.array([0.5, 1.0, 0.5]) / 2.0
    stacked = np.vstack([np.sqrt(ki) * A for ki in k])
    rhs = np.concatenate([np.sqrt(ki) * b for ki, b in zip(k, bs)])
    x_stacked = recon.solve.nnls(stacked, rhs)
    x_smoothed = recon.solve.nnls(A, k @ bs)
    np.testing.assert_allclose(x_stacked, x_smoothed, atol=1e-10)


@pytest.mark.parametrize("mode", ["shared", "per-channel"])
def test_colour(scene, mode):
    rho, _ = scene
    tint = np.array([1.0, 0.6, 0.25])  # a flame redder than it is blue: per-channel sigma_t
    images = {
        n: np.stack([render_image(rho * t, VOLUME, MODELS[n], 10.0, 240.0) for t in tint], -1)
        for n in INPUTS + ["val0"]
    }
    res = run(images, sigma_t=10.0, colour=mode)
    dens = finite_nonneg(res)
    assert dens.shape == VOLUME.shape + (3,)
    ratio = dens[..., 1].sum() / dens[..., 0].sum()
    assert ratio == pytest.approx(0.6, rel=0.1)
    img = res.render(MODELS["val0"])
    assert img.shape == (240, 320, 3) and relative_rmse(img, images["val0"]) < 0.2


# --- numerical stability at the extremes: finite, non-negative, warned where degenerate ---


def test_all_saturated_and_all_black():
    sat = {n: np.full((240, 320), 255, np.uint8) for n in INPUTS}
    with pytest.warns(UserWarning, match="saturated"):
        res = run(sat, I_inf=None)
    finite_nonneg(res)
    black = {n: np.zeros((240, 320), np.uint8) for n in INPUTS}
    with pytest.warns(UserWarning, match="no image shows any fire"):
        res = run(black, I_inf=None)
    assert finite_nonneg(res).max() == 0


def test_single_hot_pixel():
    """One saturated pixel: a finite, bounded answer (at most what explains that one ray), no blow-up."""
    imgs = {n: np.zeros((240, 320), np.uint16) for n in INPUTS}
    for v in range(100, 140):  # a hot pixel in each row of a column, so some slices sample one
        imgs["cam2"][v, 160 + (v % 2)] = 65535
    res = run(imgs, I_inf=None, n_slices=None)
    rho = finite_nonneg(res)
    L_max = np.log(65536.0)
    sigma = res.options["blob_spacing"] / res.options["k"]
    assert 0 < rho.max() <= L_max / sigma  # sigma_t = 1: one blob carrying the whole saturated ray


@pytest.mark.parametrize("thickness", [1e-4, 1e-2, 1.0, 10.0])
def test_optical_thickness_range(thickness):
    rho = blob_scene()
    peak = max(render_image(rho, VOLUME, MODELS["cam2"], 1.0, 1.0).max(), 1e-12)  # ∫rho along the worst ray
    sigma_t = thickness / (-np.log1p(-peak)) if peak < 1 else thickness
    images = {n: render_image(rho, VOLUME, MODELS[n], sigma_t, 240.0) for n in INPUTS}
    with warnings.catch_warnings(record=True):
        res = run(images, sigma_t=sigma_t, I_inf=241.0)
    est = finite_nonneg(res)
    if thickness <= 1.0:  # below saturation the density is recovered in absolute units
        assert relative_rmse(est, rho) < 0.6


@pytest.mark.parametrize("n_cams", [1, 2, 20])
def test_number_of_cameras(n_cams):
    rho = blob_scene()
    base = RIG.camera("cam0")
    specs = [
        CameraSpec(f"c{i}", "sim", "input", {**base.options, "azimuth_deg": a})
        for i, a in enumerate(np.linspace(0, 90, n_cams) if n_cams > 1 else [45.0])
    ]
    models = {s.name: sim_camera_model(s) for s in specs}
    images = {n: render_image(rho, VOLUME, m, 10.0, 240.0) for n, m in models.items()}
    if n_cams == 1:
        with pytest.warns(UserWarning, match="one camera"):
            res = recon.reconstruct(images, models, VOLUME, sigma_t=10.0, **FAST)
    else:
        res = recon.reconstruct(images, models, VOLUME, sigma_t=10.0, **FAST)
    est = finite_nonneg(res)
    if n_cams == 20:
        assert relative_rmse(est, rho) < 0.45


def test_collinear_views_warn():
    a = RIG.camera("cam1")
    near = CameraSpec("near", "sim", "input", {**a.options, "distance_m": 0.9})
    models = {"far": sim_camera_model(a), "near": sim_camera_model(near)}
    images = {n: np.zeros((240, 320), np.uint8) for n in models}
    images["far"][100:140, 150:170] = 120
    images["near"][100:140, 150:170] = 120
    with pytest.warns(UserWarning, match="collinear"):
        res = recon.reconstruct(images, models, VOLUME, **FAST)
    finite_nonneg(res)


def test_blobs_below_half_a_pixel_warn(scene):
    _, images = scene
    small = recon.Volume((-0.03, -0.03, 0.2), (0.03, 0.03, 0.25), (4, 8, 8))  # ~1000 blobs of 1 mm
    with pytest.warns(UserWarning, match="below half a pixel"):
        res = recon.reconstruct(
            {n: images[n] for n in ("cam0", "cam4")}, MODELS, small, I_inf=240.0, blob_spacing=0.002, n_slices=1
        )
    assert len(res.slices[0].sigmas) > 500
    finite_nonneg(res, small.shape)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_input_dtypes_agree(scene, dtype):
    rho, images = scene
    scale = {np.uint8: 1.0, np.uint16: 257.0, np.float32: 1.0 / 240.0}[dtype]
    conv = {
        n: (images[n] * scale).round().astype(dtype) if dtype != np.float32 else (images[n] * scale).astype(dtype)
        for n in INPUTS
    }
    res = run(conv, sigma_t=10.0, I_inf=240.0 * scale)
    assert relative_rmse(res.density(), rho) < 0.6


def test_flame_leaving_the_volume():
    big = recon.Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.72), (36, 32, 32))
    z, y, x = np.meshgrid(big.axis("z"), big.axis("y"), big.axis("x"), indexing="ij")
    rho = np.exp(-(x**2 + y**2) / (2 * 0.03**2)).astype(np.float32)  # a column through the box's top
    images = {n: render_image(rho, big, MODELS[n], 10.0, 240.0) for n in INPUTS}
    res = run(images, sigma_t=10.0)
    assert finite_nonneg(res).max() > 0


@pytest.mark.parametrize(
    "kw,msg",
    [
        (dict(solver="magic"), "unknown solver 'magic'; choose from nnls, nnls_ws, fista"),
        (dict(k=0), "option k must be > 0, got 0"),
        (dict(refine_iterations=-1), "option refine_iterations must be >= 0"),
        (dict(resample_steps=1.5), "option resample_steps must be an integer or 'auto'"),
        (dict(blobs_per_ray="many"), "option blobs_per_ray must be a number or 'auto'"),
        (dict(resample_neighbours="yes"), "option resample_neighbours must be true or false"),
        (dict(bogus=1), "unknown option 'bogus'"),
        (dict(colour="rgb"), "unknown colour"),
        (dict(variance="far"), "unknown variance"),
    ],
)
def test_invalid_options_are_clear_errors(scene, kw, msg):
    _, images = scene
    with pytest.raises(ValueError, match=msg):
        run(images, **kw)


def test_options_round_trip_and_resolve(scene):
    """ReconOptions: presets are instances, to_dict/from_dict round-trip, and a result's options are concrete."""
    from recon import presets

    _, images = scene
    opts = presets.FAST.replace(n_slices=6, resample_steps=0)
    assert recon.ReconOptions.from_dict(opts.to_dict()) == opts and dict(**opts) == opts.to_dict()
    res = run(images, opts)
    assert res.resolved.blob_spacing == pytest.approx(res.options["blob_spacing"])
    assert res.resolved.blobs_per_ray == presets.FAST.blobs_per_ray
    again = recon.reconstruct({n: images[n] for n in INPUTS}, MODELS, VOLUME, res.resolved, I_inf=240.0)
    assert np.array_equal(again.density(), res.density())  # the resolved options reproduce the result
    assert recon.ReconOptions.parse_set(["n_slices=24", "solver=fista", "I_inf=200"]) == {
        "n_slices": 24,
        "solver": "fista",
        "I_inf": 200,
    }
    with pytest.raises(ValueError, match="--set 'nope=1': expected KEY=VALUE"):
        recon.ReconOptions.parse_set(["nope=1"])
    with pytest.raises(ValueError, match="option n_slices must be >= 1"):
        recon.ReconOptions.parse_set(["n_slices=0"])


def test_float_images_need_I_inf(scene):
    _, images = scene
    with pytest.raises(ValueError, match="explicit I_inf"):
        run({n: images[n].astype(np.float32) for n in INPUTS}, I_inf=None)


def test_auto_chooses_by_held_out_cameras(scene):
    """'auto' scores every candidate on the validation camera and keeps the best one."""
    _, images = scene
    val = {"val0": (images["val0"], MODELS["val0"])}
    res = run(images, sigma_t=10.0, blobs_per_ray="auto", resample_steps="auto", validation=val)
    table = res.options["auto"]
    assert len(table) == 6
    best = min(table, key=lambda row: row["heldout_rel_rmse"])
    assert res.options["resample_steps"] == best["resample_steps"]
    finite_nonneg(res)
    with pytest.raises(ValueError, match="at least three input cameras"):
        run({n: images[n] for n in ("cam0", "cam4")}, blobs_per_ray="auto")


def test_two_cameras_offer_the_sheet_solutions(scene):
    """With two cameras, method='auto' scores the blob method against the §5.2.2 solutions."""
    _, images = scene
    pair = {n: images[n] for n in ("cam0", "cam2")}
    val = {"val0": (images["val0"], MODELS["val0"])}
    res = recon.reconstruct(pair, MODELS, VOLUME, sigma_t=10.0, I_inf=240.0, method="auto", validation=val)
    table = res.options["auto"]
    assert {row["method"] for row in table} == {"blobs", "multiplication", "sheet-a", "sheet-b"}
    best = min(table, key=lambda row: row["heldout_rel_rmse"])
    assert res.options["method"] == best["method"]
    finite_nonneg(res)


def test_exact_ray_refinement_reduces_the_tilted_ray_error(scene):
    """refine_iterations re-fits every blob against the exact (tilted) rays: input and held-out views improve."""
    rho, images = scene
    base = run(images, sigma_t=10.0, n_slices=None, refine_iterations=0)
    refined = run(images, sigma_t=10.0, n_slices=None, refine_iterations=15)
    o = refined.options
    assert o["refine_iterations"] == 15 and o["exact_rms_after"][0] < 0.8 * o["exact_rms_before"][0]
    for cam in ("cam0", "val0"):
        assert relative_rmse(refined.render(MODELS[cam]), images[cam]) < 0.8 * relative_rmse(
            base.render(MODELS[cam]), images[cam]
        )
    assert [len(s.sigmas) for s in refined.slices] == [len(s.sigmas) for s in base.slices]  # same blobs
    finite_nonneg(refined)


@pytest.mark.parametrize("n_slices", [None, 5, 1])
def test_blob_voxel_matrix_is_the_density_operator(scene, n_slices):
    """recon.refine's E maps the blob weights to Reconstruction.density (slices at voxel planes, between
    them and a single one), up to the blobs' truncation at TRUNCATE sigmas."""
    from recon.refine import blob_voxel_matrix

    rho, images = scene
    res = run(images, sigma_t=10.0, n_slices=n_slices, resample_steps=1, refine_iterations=0)
    E = blob_voxel_matrix(res.slices, VOLUME)
    w = np.concatenate([s.weights for s in res.slices])
    dens = res.density()
    assert E.shape == (np.prod(VOLUME.shape), len(w))
    assert np.abs(E @ w / 10.0 - dens.ravel()).max() < 1e-3 * dens.max()


def test_refinement_leaves_dropped_saturated_pixels_out(scene):
    """saturated='drop' keeps saturated pixels out of the exact-ray fit as out of the slices."""
    rho, images = scene
    top = np.floor(0.7 * max(float(np.max(im)) for im in images.values()))  # saturates at 70 % of the peak
    clipped = {n: np.minimum(np.asarray(im), top) for n, im in images.items()}
    res = run(clipped, sigma_t=10.0, I_inf=240.0, eps=240.0 - top, saturated="drop")
    assert (
        res.options["saturated_pixels"] > 0 and res.options["exact_rms_after"][0] < res.options["exact_rms_before"][0]
    )
    finite_nonneg(res)
