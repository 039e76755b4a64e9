"""Epipolar rectification of a camera pair (mrcal.rectified_system, pairs only): rows are epipolar planes.

The rectified system's field of view is fitted to the reconstruction volume when one is given.
"""

from __future__ import annotations

import dataclasses

import mrcal
import numpy as np

from .config import CalibError


@dataclasses.dataclass
class RectifiedPair:
    models: tuple[mrcal.cameramodel, mrcal.cameramodel]  # the input pair (world frame)
    rectified: tuple[mrcal.cameramodel, mrcal.cameramodel]  # LENSMODEL_LATLON, same orientation, baseline on x
    maps: tuple[np.ndarray, np.ndarray]  # (Nel, Naz, 2) float32: input pixel of each rectified pixel (cv2.remap)
    metadata: dict

    def rectify_image(self, i: int, image: np.ndarray) -> np.ndarray:
        """Camera i's image resampled into its rectified view (Nel, Naz)."""
        return mrcal.transform_image(image, self.maps[i])

    def rectified_pixels(self, i: int, q: np.ndarray) -> np.ndarray:
        """Input pixels q (..., 2) of camera i -> rectified pixels (..., 2): the inverse of maps[i]."""
        m, r = self.models[i], self.rectified[i]
        v = mrcal.unproject(q, *m.intrinsics())
        return mrcal.project(
            mrcal.rotate_point_R(mrcal.compose_Rt(r.Rt_cam_ref(), m.Rt_ref_cam())[:3], v), *r.intrinsics()
        )


def _corners(volume) -> np.ndarray:
    lo, hi = (np.asarray(v, float) for v in volume)
    return np.array([[(lo, hi)[k >> j & 1][j] for j in range(3)] for k in range(8)])


def rectify_pair(
    models, volume=None, *, az_fov_deg=None, el_fov_deg=None, margin_deg=2.0, pixels_per_deg=-1.0
) -> RectifiedPair:
    """Rectify two models. volume: (min, max) box (m, world) to cover, fitting the field of view (deg)
    unless az_fov_deg/el_fov_deg are given. pixels_per_deg < 0: a scale on the input resolution."""
    models = tuple(models)
    if len(models) != 2:
        raise CalibError(f"rectification takes exactly two cameras, got {len(models)}")
    kw = dict(pixels_per_deg_az=pixels_per_deg, pixels_per_deg_el=pixels_per_deg)
    if volume is not None and (az_fov_deg is None or el_fov_deg is None):
        rect = mrcal.rectified_system(models, az_fov_deg=30.0, el_fov_deg=30.0, **kw)
        corners = []
        for r in rect:  # latlon pixels -> angles, deg, for the volume's corners seen from each rectified camera
            fxy, cxy = r.intrinsics()[1][:2], r.intrinsics()[1][2:4]
            q = mrcal.project(mrcal.transform_point_Rt(r.Rt_cam_ref(), _corners(volume)), *r.intrinsics())
            corners.append(np.degrees((q - cxy) / fxy))
        azel = np.vstack(corners)
        lo, hi = azel.min(axis=0) - margin_deg, azel.max(axis=0) + margin_deg
        (az0, el0), (az_fov, el_fov) = (lo + hi) / 2, hi - lo
        az_fov_deg, el_fov_deg = az_fov_deg or az_fov, el_fov_deg or el_fov
        kw.update(az0_deg=az0, el0_deg=el0)
    elif az_fov_deg is None or el_fov_deg is None:
        raise CalibError("rectification needs a volume or both az_fov_deg and el_fov_deg")
    rect, meta = mrcal.rectified_system(
        models, az_fov_deg=az_fov_deg, el_fov_deg=el_fov_deg, return_metadata=True, **kw
    )
    return RectifiedPair(models, tuple(rect), tuple(mrcal.rectification_maps(models, rect)), meta)
