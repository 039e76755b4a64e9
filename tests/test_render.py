"""recon.render.ray_matrix: the renderer's line integrals as one cached sparse matrix per camera."""

import mrcal
import numpy as np

from capture.rig import load_rig
from capture.simrig import sim_camera_models
from recon.geometry import Volume
from recon.render import ray_line_integrals, ray_matrix

from .conftest import SIM_RIG

CAMS = sim_camera_models(load_rig(SIM_RIG))


def test_ray_matrix_is_ray_line_integrals():
    rng = np.random.default_rng(3)
    for vol in (
        Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.48), (20, 12, 16)),
        Volume((-0.16, -0.16, 0.2), (0.16, 0.16, 0.22), (2, 8, 8)),
    ):  # two planes of voxels
        rho = rng.random(vol.shape).astype(np.float32)
        for name in ("cam0", "cam3", "val0"):
            P = ray_matrix(vol, CAMS[name])
            W, H = CAMS[name].imagersize()
            ref = ray_line_integrals(rho, vol, CAMS[name])
            assert P.shape == (H * W, rho.size) and P.dtype == np.float32 and P.nnz > 0
            assert np.abs((P @ rho.ravel()).reshape(H, W) - ref).max() <= 1e-5 * ref.max()


def test_ray_matrix_cache_and_a_camera_that_misses_the_box():
    vol = Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.48), (8, 8, 8))
    m = CAMS["cam1"]
    assert ray_matrix(vol, m) is ray_matrix(vol, m)  # cached per camera and box
    turn = mrcal.R_from_r(np.array([0.0, np.pi, 0.0]))  # half a turn about the camera's own y axis
    rt = m.rt_cam_ref()
    rt = np.concatenate([mrcal.r_from_R(turn @ mrcal.R_from_r(rt[:3])), turn @ rt[3:]])  # same centre, facing away
    away = mrcal.cameramodel(intrinsics=m.intrinsics(), imagersize=m.imagersize(), rt_cam_ref=rt)
    P = ray_matrix(vol, away)
    assert P is not ray_matrix(vol, m) and P.nnz == 0
    assert ray_matrix(vol.with_shape((8, 8, 4)), m).shape[1] == 8 * 8 * 4
