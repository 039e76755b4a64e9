"""bench.scale's ScalarFlow loader (NeRF cameras into firerig's z-up world) and its preset list;
skipped without ../shared/data/scalarflow."""

import json

import numpy as np
import pytest

from bench import scale as S
from recon import presets
from recon.geometry import camera_center, project

pytestmark = pytest.mark.skipif(
    not (S.SCALARFLOW / "info.json").is_file(), reason=f"no ScalarFlow data at {S.SCALARFLOW}"
)


def test_scalarflow_cameras_see_the_box_from_its_side_and_below_its_top():
    info = json.loads((S.SCALARFLOW / "info.json").read_text())
    models, vol = S.scalarflow_models(info), S.scalarflow_volume(info, S.REAL_SHAPE)
    assert set(models) == set(S.REAL_INPUTS) | {S.REAL_HELDOUT} and vol.shape == S.REAL_SHAPE
    assert np.allclose(vol.voxel, vol.voxel[0], rtol=1e-6)  # cubic 7.7 mm voxels
    centre = 0.5 * (np.asarray(vol.lo) + np.asarray(vol.hi))
    for m in models.values():
        C = camera_center(m)
        assert 1.1 < np.linalg.norm(C - centre) < 1.6 and C[2] < centre[2]  # ~1.3 m away, looking up
        u, v = project(m, centre[None])[0]
        assert abs(u - 539.5) < 200 and abs(v - 959.5) < 400  # the box centre near the image centre
        top = project(m, np.array([[centre[0], centre[1], vol.hi[2]]]))[0]
        assert top[1] < v  # z up in the world is up in the image


def test_scalarflow_smoke_lies_inside_the_projected_box():
    import cv2

    info = json.loads((S.SCALARFLOW / "info.json").read_text())
    m, vol = S.scalarflow_models(info)["train00"], S.scalarflow_volume(info, S.REAL_SHAPE)
    img = S.scalarflow_frames(S.SCALARFLOW, "train00", [5])[0]
    assert img.shape == (1920, 1080) and img.dtype == np.uint8
    g = np.stack(np.meshgrid(*[np.linspace(vol.lo[i], vol.hi[i], 6) for i in range(3)], indexing="ij"), -1)
    hull = cv2.convexHull(project(m, g.reshape(-1, 3)).astype(np.float32)).astype(np.int32)
    mask = np.zeros(img.shape, np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    smoke = img > 20
    assert smoke.sum() > 1000 and (smoke & (mask > 0)).sum() >= 0.99 * smoke.sum()


def test_preset_candidates_are_reconstruct_options():
    from recon.options import ReconOptions

    known = set(ReconOptions.keys())
    for _, opts, f in S.PRESET_CANDIDATES:
        assert (opts is None or set(opts) <= known) and f in (1, 2, 4)
    assert set(presets.options("preview")) <= known
