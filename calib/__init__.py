"""Calibration: chessboard corners -> joint mrcal calibration in the world frame -> models, report, rectification.

calibrate_take(take, out_dir)    models + manifest.json from /calibration/<camera>/frames
load_models(dir), load_manifest(dir)
quality_report(dir)              text summary + PNGs
rectify_pair(models, volume)     epipolar rectification of a pair
simboard                         simulated chessboard takes
"""

from .config import BoardSpec, CalibError, calib_config
from .rectify import RectifiedPair, rectify_pair
from .report import quality_report
from .solve import calibrate_take, load_manifest, load_models

__all__ = [
    "BoardSpec",
    "CalibError",
    "calib_config",
    "RectifiedPair",
    "rectify_pair",
    "quality_report",
    "calibrate_take",
    "load_manifest",
    "load_models",
]
