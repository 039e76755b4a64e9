"""recon.hull: the noise estimate, the hull of two orthogonal views, and reconstruct(hull=...)."""

import warnings

import mrcal
import numpy as np

import recon
from capture.simrig import look_at_rt_cam_ref
from recon import hull
from recon.geometry import Volume
from recon.render import render_image


def test_noise_sigma_ignores_the_flame_and_clipping():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:120, 0:160]
    flame = 0.5 * np.exp(-((xx - 80) ** 2 + (yy - 60) ** 2) / (2 * 15.0**2))
    noise = rng.normal(0, 0.01, flame.shape)
    assert abs(hull.noise_sigma(flame + noise) - 0.01) < 0.0015
    clipped = np.maximum(flame + noise, 0)  # a black background clips half the noise to exactly 0
    assert 0.005 < hull.noise_sigma(clipped) < 0.012
    assert hull.noise_sigma(np.zeros((10, 10))) == 1e-6


def _camera(az_deg, size=(96, 96), f=150.0):
    a = np.radians(az_deg)
    pos = [1.0 * np.cos(a), 1.0 * np.sin(a), 0.1]
    return mrcal.cameramodel(
        intrinsics=("LENSMODEL_PINHOLE", np.array([f, f, (size[0] - 1) / 2, (size[1] - 1) / 2])),
        imagersize=np.array(size),
        rt_cam_ref=look_at_rt_cam_ref(pos, [0, 0, 0.1]),
    )


def _ball_scene():
    vol = Volume((-0.15, -0.15, 0.0), (0.15, 0.15, 0.2), (20, 30, 30))
    zs, ys, xs = np.meshgrid(vol.axis("z"), vol.axis("y"), vol.axis("x"), indexing="ij")
    rho = np.exp(-((xs - 0.04) ** 2 + (ys + 0.03) ** 2 + (zs - 0.1) ** 2) / (2 * 0.025**2)).astype(np.float32)
    cams = {f"c{a}": _camera(a) for a in (0, 45, 90)}
    rng = np.random.default_rng(1)
    imgs = {
        n: np.clip(np.rint(render_image(rho, vol, m, 10.0, 240.0) + rng.normal(0, 0.8, (96, 96))), 0, 255).astype(
            np.uint8
        )
        for n, m in cams.items()
    }
    return vol, rho, cams, imgs


def test_hull_holds_the_ball_and_little_else():
    vol, rho, cams, imgs = _ball_scene()
    depth = {n: recon.imaging.to_line_integral(im.astype(float), 240.0, 0.0, 1.0)[0] for n, im in imgs.items()}
    h = hull.VisualHull.from_depth(depth, cams, k=3.0, dilate_px=1)
    zs, ys, xs = (vol.axis(a) for a in "zyx")
    inside = np.stack([h.slice_mask(z, xs, ys) for z in zs])
    assert rho[inside].sum() / rho.sum() > 0.99  # the ball is in its hull
    assert inside.mean() < 0.35  # and most of the box is not
    assert not h.contains([[-0.12, 0.12, 0.1]])[0]  # a corner every camera sees as background
    assert h.contains([[0.04, -0.03, 0.1]])[0]


def test_reconstruct_with_hull_keeps_blobs_in_the_hull():
    vol, rho, cams, imgs = _ball_scene()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        off = recon.reconstruct(imgs, cams, vol, I_inf=240.0, sigma_t=10.0, refine_iterations=3, binning=1)
        on = recon.reconstruct(imgs, cams, vol, I_inf=240.0, sigma_t=10.0, refine_iterations=3, hull=3.0, binning=1)
    assert on.options["coarse_blobs"] < 0.6 * off.options["coarse_blobs"]
    depth = {
        n: recon.imaging.to_line_integral(im.astype(float), 240.0, 0.0, 1.0)[0][..., None] for n, im in imgs.items()
    }
    used = hull.hull_for(depth, cams, 3.0, on.options["blob_spacing"] / on.options["k"], vol, floor=-np.log1p(-1 / 240))
    # the blobs, tiled or resampled, are centred in the hull (resampled ones to within half a cell of 1/96
    # of the box), and without it many are not
    out_on = sum((~used.keep(s.centres, s.z)).sum() for s in on.slices)
    out_off = sum((~used.keep(s.centres, s.z)).sum() for s in off.slices)
    assert out_on <= 0.02 * on.n_blobs and out_off > 0.1 * off.n_blobs
    assert on.density().sum() > 0.5 * rho.sum()
