"""recon.resolution (binning images and models, the automatic factor and slice count), the exact-ray
RayOperator (matrix and matrix-free, float32 against float64, independent of the thread count) and the
refinement's matrix-free blob-to-voxel operator."""

import numba
import numpy as np
import pytest

import recon
from capture.rig import CameraSpec, load_rig
from capture.simrig import sim_camera_model, sim_camera_models
from recon import refine, render, resolution
from recon.geometry import Volume, project

from .conftest import SIM_RIG

RIG = load_rig(SIM_RIG)
CAMS = sim_camera_models(RIG)
VOL = Volume(tuple(RIG.volume_min), tuple(RIG.volume_max), (24, 16, 16))


def scaled_camera(name: str, f: int):
    """The rig's camera `name` with an f-times larger sensor and focal length (same field of view)."""
    spec = RIG.camera(name)
    o = spec.options
    return sim_camera_model(
        CameraSpec(
            name,
            spec.backend,
            spec.role,
            {**o, "size": [int(v) * f for v in o["size"]], "focal_px": float(o["focal_px"]) * f},
        )
    )


def test_bin_image_block_means_and_odd_edges():
    a = np.arange(5 * 7, dtype=np.uint8).reshape(5, 7)
    b = resolution.bin_image(a, 2, keep_dtype=False)
    assert b.shape == (2, 3) and b[0, 0] == np.mean(a[:2, :2]) and b[1, 2] == np.mean(a[2:4, 4:6])
    assert resolution.bin_image(a, 2).dtype == np.uint8 and np.array_equal(resolution.bin_image(a, 2), np.rint(b))
    rgb = np.stack([a, a + 1, a + 2], axis=-1)
    assert resolution.bin_image(rgb, 3, keep_dtype=False).shape == (1, 2, 3)
    assert resolution.bin_image(a, 1) is a


def test_binned_model_maps_points_to_the_binned_pixel_grid():
    m = CAMS["cam1"]  # OPENCV4 with distortion: the distortion acts on normalized coordinates
    pts = np.random.default_rng(0).uniform(VOL.lo, VOL.hi, (50, 3))
    for f in (2, 3):
        mb = resolution.binned_model(m, f)
        assert tuple(mb.imagersize()) == (320 // f, 240 // f)
        assert np.abs(project(mb, pts) - ((project(m, pts) + 0.5) / f - 0.5)).max() < 1e-9


def test_auto_factor_matches_two_pixels_a_voxel():
    # the rig's 320x240 cameras see a 5 mm voxel over ~1.9 pixels: no binning; a 640x480 sensor: 2x2
    assert resolution.factors("auto", CAMS, Volume(VOL.lo, VOL.hi, (96, 64, 64)))["cam0"] == 1
    big = {n: scaled_camera(n, 2) for n in ("cam0", "cam2")}
    assert resolution.factors("auto", big, Volume(VOL.lo, VOL.hi, (96, 64, 64))) == {"cam0": 2, "cam2": 2}
    assert resolution.factors("auto:1", {"cam0": CAMS["cam0"]}, Volume(VOL.lo, VOL.hi, (96, 64, 64))) == {"cam0": 2}
    assert resolution.factors(3, big, VOL) == {"cam0": 3, "cam2": 3}
    assert resolution.factors({"cam0": 2}, big, VOL) == {"cam0": 2, "cam2": 1}
    for bad in (0, 2.5, "fine", True, "auto:0", "auto:x"):
        with pytest.raises(ValueError, match="binning"):
            resolution.factors(bad, big, VOL)
    with pytest.raises(ValueError, match="larger than its image"):
        resolution.factors(10_000, big, VOL)


def test_slice_count_follows_the_coarsest_pixel():
    vol = Volume(VOL.lo, VOL.hi, (96, 64, 64))
    assert resolution.slice_count(CAMS, vol) == 96  # 2.6 mm pixels under 5 mm voxels
    coarse = {n: resolution.binned_model(m, 4) for n, m in CAMS.items()}  # 80x60: 10.4 mm pixels
    n = resolution.slice_count(coarse, vol)
    assert n == int(np.ceil(0.48 / max(resolution.footprint(m, vol) for m in coarse.values()))) and 40 <= n < 96


def test_reconstruct_bins_large_images_and_renders_any_size():
    rho = np.zeros(VOL.shape, np.float32)
    rho[8:16, 5:11, 5:11] = 2.0
    names = ("cam0", "cam2", "cam4")
    big = {n: scaled_camera(n, 2) for n in names}
    images = {n: np.rint(render.render_image(rho, VOL, m, 10.0, 240.0)).astype(np.uint8) for n, m in big.items()}
    vol96 = Volume(VOL.lo, VOL.hi, (48, 32, 32))  # 10 mm voxels: auto bins the 640x480 images 4x
    res = recon.reconstruct(
        images, big, vol96, I_inf=240.0, sigma_t=10.0, refine_iterations=3, resample_steps=0, binning="auto"
    )
    assert res.options["binning"] == {n: 4 for n in names}
    assert res.options["image_sizes"]["cam0"] == [160, 120]
    assert res.render(big["cam0"]).shape == (480, 640)
    given = recon.reconstruct(
        images, big, vol96, I_inf=240.0, sigma_t=10.0, refine_iterations=0, resample_steps=0, binning=1
    )
    assert given.options["binning"] == {n: 1 for n in names} and given.options["image_sizes"]["cam0"] == [640, 480]
    with pytest.raises(ValueError, match="binning"):
        recon.reconstruct(images, big, vol96, I_inf=240.0, binning=0)


@pytest.fixture(scope="module")
def operators():
    rng = np.random.default_rng(3)
    rho = rng.random(VOL.shape)
    return rho, {
        name: (
            render.ray_matrix(VOL, CAMS[name]),
            render.ray_operator(VOL, CAMS[name]),
            render.ray_operator(VOL, CAMS[name], max_matrix_bytes=0),
        )
        for name in ("cam0", "val0")
    }


def test_ray_operator_is_ray_matrix_with_and_without_the_matrix(operators):
    rho, ops = operators
    rng = np.random.default_rng(4)
    for P, op, free in ops.values():
        assert op.matrix is not None and free.matrix is None
        live = np.flatnonzero(np.diff(P.indptr) > 0)
        assert np.array_equal(op.rays, live) and np.array_equal(free.rays, live)  # the non-empty rows
        ref = P.astype(np.float64) @ rho.ravel()
        for o in (op, free):
            assert np.abs(o.image(rho).ravel() - ref).max() <= 1e-5 * ref.max()
        r = rng.standard_normal(len(live))
        full = np.zeros(P.shape[0])
        full[live] = r
        back = P.T.astype(np.float64) @ full
        for o in (op, free):
            assert np.abs(o.backproject(r) - back).max() <= 1e-5 * np.abs(back).max()
        x = rng.random(rho.size)
        assert np.isclose(free.project(x) @ r, x @ free.backproject(r), rtol=1e-10)  # exact adjoints


def test_float32_within_1e4th_of_float64_and_threads_do_not_change_results(operators):
    rho, ops = operators
    r = np.random.default_rng(5).standard_normal(len(ops["cam0"][2].rays))
    for free in (ops["cam0"][2],):
        p64, p32 = free.project(rho), free.project(rho.astype(np.float32))
        b64, b32 = free.backproject(r), free.backproject(r.astype(np.float32))
        assert p32.dtype == np.float32 and b32.dtype == np.float32
        assert np.abs(p32 - p64).max() <= 1e-4 * np.abs(p64).max()
        assert np.abs(b32 - b64).max() <= 1e-4 * np.abs(b64).max()
        threads = numba.get_num_threads()
        try:
            numba.set_num_threads(1)
            one = free.project(rho), free.backproject(r)
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
            many = free.project(rho), free.backproject(r)
        finally:
            numba.set_num_threads(threads)
        assert all(np.array_equal(a, b) for a, b in zip(one, many))


@pytest.fixture(scope="module")
def slice_solution():
    rho = np.zeros(VOL.shape, np.float32)
    rho[6:18, 4:12, 4:12] = 1.5
    names = ("cam0", "cam2", "cam4")
    images = {n: render.render_image(rho, VOL, CAMS[n], 10.0, 240.0) for n in names}
    res = recon.reconstruct(
        images, {n: CAMS[n] for n in names}, VOL, I_inf=240.0, sigma_t=10.0, refine_iterations=0, resample_steps=1
    )
    return res, images


@pytest.mark.parametrize("n_slices", [None, 7, 1])
def test_blob_voxel_operator_is_blob_voxel_matrix(slice_solution, n_slices):
    res, images = slice_solution
    if n_slices is not None:
        res = recon.reconstruct(
            images,
            {n: CAMS[n] for n in images},
            VOL,
            I_inf=240.0,
            sigma_t=10.0,
            refine_iterations=0,
            resample_steps=1,
            n_slices=n_slices,
        )
    E = refine.blob_voxel_matrix(res.slices, VOL)
    op = refine.BlobVoxelOperator(res.slices, VOL, np.float64)
    rng = np.random.default_rng(6)
    w, g = rng.random(E.shape[1]), rng.standard_normal(E.shape[0])
    Ew, Etg = E.astype(np.float64) @ w, E.T.astype(np.float64) @ g
    assert np.abs(op.apply(w) - Ew).max() <= 1e-5 * np.abs(Ew).max()
    assert np.abs(op.adjoint(g) - Etg).max() <= 1e-5 * np.abs(Etg).max()


def test_refinement_in_float32_is_float64_to_1e4th(slice_solution):
    res, images = slice_solution
    from recon import imaging

    depth = {n: imaging.to_line_integral(im, 240.0, 0.0, 240.0 / 256)[0][..., None] for n, im in images.items()}
    figures = {}
    for dt in (np.float32, np.float64):
        sl = [type(s)(s.z, s.centres, s.sigmas, s.weights.reshape(len(s.sigmas), -1).copy(), 0.0) for s in res.slices]
        figures[dt] = refine.refine_weights(sl, depth, {n: CAMS[n] for n in images}, VOL, 0, dtype=dt)
    a, b = figures[np.float32]["exact_rms_before"][0], figures[np.float64]["exact_rms_before"][0]
    assert abs(a - b) <= 1e-4 * b


def test_render_image_with_the_matrix_is_the_kernels_render(monkeypatch):
    """render_image(matrix=True) (the held-out renders of every timestep) keeps the camera's ray matrix and
    draws the kernels' image to float rounding; beyond RAY_OPERATOR_MATRIX_BYTES it stays matrix-free."""
    rho = (np.random.default_rng(6).random(VOL.shape) * 4.0).astype(np.float32)
    model = CAMS["val0"]
    kernels = render.render_image(rho, VOL, model, 2.0, 240.0, 10.0)
    product = render.render_image(rho, VOL, model, 2.0, 240.0, 10.0, matrix=True)
    assert render.render_operator(VOL, model, matrix=True).matrix is not None
    assert np.abs(product - kernels).max() <= 1e-4 and np.abs(kernels - 10.0).max() > 50.0  # DN
    monkeypatch.setattr(render, "RAY_OPERATOR_MATRIX_BYTES", 1024)
    render._ray_operator_cache.clear()
    assert render.render_operator(VOL, model, matrix=True).matrix is None
