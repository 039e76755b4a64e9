"""bench.peers on the sim rig's slice rays: a Gaussian-blob phantom with analytic line integrals (Eq. 5.8),
so the voxel peers' own projector is not the one that made the data."""

import numpy as np
import pytest

from bench import peers
from capture.rig import load_rig
from capture.simrig import sim_camera_models
from recon import blobs, slices
from recon.geometry import Volume
from recon.metrics import nrmse
from tests.conftest import SIM_RIG

VOL = Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.48), (96, 48, 48))
needs_astra = pytest.mark.skipif(not peers.astra_available(), reason="astra-toolbox not installed")


@pytest.fixture(scope="module")
def phantom():
    """(rays per camera, b per camera, xs, ys, truth (Y, X) of sigma_t * rho) at mid-height."""
    cams = {n: m for n, m in sim_camera_models(load_rig(SIM_RIG)).items() if n.startswith("cam")}
    rays = [slices.slice_rays(cams[n], VOL, 0.24, slices.fan_angles(cams[n], VOL)) for n in sorted(cams)]
    rng = np.random.default_rng(3)
    c, s, w = rng.uniform(-0.08, 0.08, (6, 2)), rng.uniform(0.015, 0.03, 6), rng.uniform(0.02, 0.05, 6)
    bs = [
        blobs.line_matrix(
            np.broadcast_to(r.origin, (r.valid.sum(), 2)), r.directions[r.valid], c, s, r.path_scale[r.valid]
        )
        @ w
        for r in rays
    ]
    xs, ys = VOL.axis("x"), VOL.axis("y")
    return rays, bs, xs, ys, blobs.evaluate_2d(c, s, w, xs, ys)


def test_ray_matrix_reproduces_analytic_line_integrals(phantom):
    rays, bs, xs, ys, truth = phantom
    r = rays[2]
    W = peers.ray_matrix(r.origin, r.directions[r.valid], r.path_scale[r.valid], xs, ys)
    assert W.shape == (r.valid.sum(), len(xs) * len(ys))
    assert nrmse(W @ truth.ravel(), bs[2]) < 0.01


def _run(method, phantom, iterations=50):
    rays, bs, xs, ys, truth = phantom
    img = peers.peer_reconstruct_slice(method, rays, bs, xs, ys, iterations=iterations)
    assert img.shape == truth.shape and np.all(np.isfinite(img))
    return img, nrmse(img, truth)


def test_skimage_nonnegative_sart_beats_fbp(phantom):
    sart, e_sart = _run("skimage_sart", phantom, iterations=20)
    fbp, e_fbp = _run("fbp", phantom)
    assert sart.min() >= 0 and fbp.min() < 0
    assert e_sart < 0.4 < e_fbp < 1.0


@needs_astra
def test_astra_nonnegative_sart_sirt_beat_cgls(phantom):
    (sart, e_sart), (sirt, e_sirt), (cgls, e_cgls) = (
        _run(m, phantom) for m in ("astra_sart", "astra_sirt", "astra_cgls")
    )
    assert sart.min() >= 0 and sirt.min() >= 0 and cgls.min() < 0
    assert max(e_sart, e_sirt) < 0.3 < e_cgls


@needs_astra
@pytest.mark.parametrize("method", ["astra_cgls", "astra_sirt"])
def test_all_zero_sinogram_gives_zeros_not_nan(method, phantom):
    rays, bs, xs, ys, _ = phantom
    img = peers.peer_reconstruct_slice(method, rays, [np.zeros_like(b) for b in bs], xs, ys, iterations=5)
    assert np.array_equal(img, np.zeros((len(ys), len(xs))))


def test_unknown_method_and_non_square_grid_are_refused(phantom):
    rays, bs, xs, ys, _ = phantom
    with pytest.raises(ValueError, match="unknown peer"):
        peers.peer_reconstruct_slice("lsqlin", rays, bs, xs, ys)
    with pytest.raises(ValueError, match="square"):
        peers.peer_reconstruct_slice("fbp", rays, bs, xs, ys[:-2])


def test_peer_reconstruct_full_volume_from_images():
    """Images of a known density rendered by recon.render, reconstructed slice by slice: (Z, Y, X)."""
    from recon.render import render_image

    cams = {n: m for n, m in sim_camera_models(load_rig(SIM_RIG)).items() if n in ("cam0", "cam2", "cam4")}
    vol = Volume((-0.16, -0.16, 0.20), (0.16, 0.16, 0.28), (3, 32, 32))
    rho = np.broadcast_to(
        blobs.evaluate_2d(np.array([[0.02, -0.03]]), np.array([0.04]), np.array([0.002]), vol.axis("x"), vol.axis("y")),
        vol.shape,
    ).astype(np.float32)
    images = {n: render_image(rho, vol, m, 12.0, 240.0, step=0.004) for n, m in cams.items()}
    method = "astra_sirt" if peers.astra_available() else "skimage_sart"
    out = peers.peer_reconstruct(images, cams, vol, method=method, I_inf=240.0, sigma_t=12.0, iterations=20)
    assert out.shape == vol.shape and out.dtype == np.float32 and out.min() >= 0
    assert nrmse(out, rho) < 0.6


def test_sirt3d_uses_the_exact_rays():
    """SIRT on every pixel's exact ray: non-negative, and its exact-ray misfit shrinks below what slice SART
    (whose rays stay in their slice) can reach on a scene that varies along z."""
    from recon.render import ray_matrix, render_image

    cams = {n: m for n, m in sim_camera_models(load_rig(SIM_RIG)).items() if n.startswith("cam")}
    vol = Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.48), (48, 24, 24))
    z, y, x = np.meshgrid(vol.axis("z"), vol.axis("y"), vol.axis("x"), indexing="ij")
    rho = np.exp(-((x - 0.03) ** 2 + y**2) / (2 * 0.03**2)) * np.exp(-((z - 0.36) ** 2) / (2 * 0.04**2))
    rho = rho.astype(np.float32)
    images = {n: render_image(rho, vol, m, 12.0, 240.0) for n, m in cams.items()}
    kw = dict(I_inf=240.0, sigma_t=12.0)

    def misfit(est):  # exact-ray residual in line-integral units, over all input pixels
        return np.sqrt(np.mean([np.mean((ray_matrix(vol, cams[n]) @ (est - rho).ravel()) ** 2) for n in cams]))

    fits = [peers.peer_reconstruct(images, cams, vol, method="sirt3d", iterations=i, **kw) for i in (20, 200)]
    assert all(f.shape == vol.shape and f.dtype == np.float32 and f.min() >= 0 for f in fits)
    slice_peer = "astra_sart" if peers.astra_available() else "skimage_sart"
    ref = misfit(peers.peer_reconstruct(images, cams, vol, method=slice_peer, iterations=100, **kw))
    assert misfit(fits[1]) < 0.7 * min(misfit(fits[0]), ref)
