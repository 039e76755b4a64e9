"""calibration: `firerig calibrate --images` against OpenCV's stereoCalibrate on real stereo chessboards.

The images are OpenCV's own stereo samples (Debian opencv-doc: left01..14.jpg, right01..14.jpg, 13 pairs,
640 x 480, 9 x 6 inner corners), found by :func:`opencv_samples`. Both solvers get the same corners
(firerig's detector). OpenCV: calibrateCamera per camera, then stereoCalibrate refining everything
(CALIB_USE_INTRINSIC_GUESS), with 5 distortion terms and with the rational model (8, as mrcal's OPENCV8).
Reported: the RMS reprojection error over both cameras' corners (px; the same definition for both: the
root mean square 2D distance) and the baseline (distance of the camera centres, in squares).
"""

from __future__ import annotations

import os
import pathlib
import sys
import tempfile

import cv2
import mrcal
import numpy as np

SAMPLE_DIRS = ("/usr/share/doc/opencv-doc/examples/data",)  # installed opencv-doc
SQUARE_M = 0.025  # the samples' true square size is unknown; every length below is also given in squares


def opencv_samples() -> pathlib.Path | None:
    """The folder with left01.jpg.. right14.jpg: $FIRERIG_OPENCV_DATA, an installed opencv-doc, or where
    scripts/setup.sh unpacks it ($VENV/share/opencv-examples); None when absent."""
    candidates = [os.environ.get("FIRERIG_OPENCV_DATA", ""), *SAMPLE_DIRS, f"{sys.prefix}/share/opencv-examples"]
    for c in candidates:
        if c and (pathlib.Path(c) / "left01.jpg").is_file() and (pathlib.Path(c) / "right01.jpg").is_file():
            return pathlib.Path(c)
    return None


def split_pairs(src: pathlib.Path, dst: pathlib.Path) -> dict[str, pathlib.Path]:
    """Copy (link) left*.jpg and right*.jpg of src into dst/left and dst/right: one folder per camera."""
    out = {}
    for side in ("left", "right"):
        d = dst / side
        d.mkdir(parents=True, exist_ok=True)
        for p in sorted(src.glob(f"{side}[0-9][0-9].jpg")):
            (d / p.name).symlink_to(p.resolve())
        out[side] = d
    return out


def opencv_stereo(obj: np.ndarray, left: np.ndarray, right: np.ndarray, size, rational: bool) -> dict:
    """OpenCV's calibration of a pair from shared views: obj (N, P, 3) m, left/right (N, P, 2) px.

    rms_px: stereoCalibrate's return, sqrt(sum of squared 2D errors of both cameras / (2 N P)); baseline_m."""
    flags = cv2.CALIB_RATIONAL_MODEL if rational else 0
    o = [v.astype(np.float32) for v in obj]
    pl, pr = ([v.astype(np.float32) for v in x] for x in (left, right))
    _, K1, d1, _, _ = cv2.calibrateCamera(o, pl, size, None, None, flags=flags)
    _, K2, d2, _, _ = cv2.calibrateCamera(o, pr, size, None, None, flags=flags)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-9)
    rms, *_, R, T, _, _ = cv2.stereoCalibrate(
        o, pl, pr, K1, d1, K2, d2, size, flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS, criteria=crit
    )
    return dict(rms_px=float(rms), baseline_m=float(np.linalg.norm(T)))


def firerig_pair(sources: dict[str, pathlib.Path], out: pathlib.Path, lensmodel: str) -> dict:
    """firerig's calibration of the pair: rms_px, baseline_m, outliers, and the manifest."""
    from calib.config import BoardSpec
    from calib.images import calibrate_images
    from calib.solve import load_models

    man = calibrate_images(sources, out, BoardSpec(9, 6, SQUARE_M), lensmodel=lensmodel)
    models = load_models(out)
    c = [m.Rt_ref_cam()[3] for m in models.values()]
    return dict(
        rms_px=man["rms_px"],
        baseline_m=float(np.linalg.norm(c[0] - c[1])),
        outliers=sum(v["outliers"] for v in man["cameras"].values()),
        manifest=man,
    )


def shared_corners(man_dir: pathlib.Path):
    """From a firerig calibration of the pair: object points (N, P, 3) m, left and right corners (N, P, 2) px
    of the views both cameras saw (their observations, before outlier rejection), and the image size."""
    oi = mrcal.cameramodel(str(man_dir / "left.cameramodel")).optimization_inputs()
    obs, idx = oi["observations_board"], oi["indices_frame_camintrinsics_camextrinsics"]
    frames = sorted(set(idx[:, 0]))
    both = [f for f in frames if {0, 1} <= set(idx[idx[:, 0] == f, 1])]
    pick = {(int(f), int(c)): obs[i, ..., :2].reshape(-1, 2) for i, (f, c, _) in enumerate(idx)}
    left = np.stack([pick[(f, 0)] for f in both])
    right = np.stack([pick[(f, 1)] for f in both])
    P = mrcal.ref_calibration_object(9, 6, oi["calibration_object_spacing"]).reshape(-1, 3)
    return np.broadcast_to(P, (len(both), *P.shape)), left, right, tuple(int(v) for v in oi["imagersizes"][0])


def add_arguments(p) -> None:
    p.add_argument("--images", metavar="DIR", help="folder with left01.jpg..right14.jpg (default: found)")


def run(args) -> int:
    src = pathlib.Path(args.images) if args.images else opencv_samples()
    if src is None:
        print("bench calibration: skipped: OpenCV's stereo samples not found (scripts/setup.sh unpacks opencv-doc)")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        sources = split_pairs(src, pathlib.Path(tmp) / "img")
        rows = []
        for lensmodel, rational in (("LENSMODEL_OPENCV5", False), ("LENSMODEL_OPENCV8", True)):
            ours = firerig_pair(sources, pathlib.Path(tmp) / lensmodel, lensmodel)
            obj, left, right, size = shared_corners(pathlib.Path(tmp) / lensmodel)
            peer = opencv_stereo(obj, left, right, size, rational)
            rows.append((lensmodel, ours, peer))
    print(f"{len(obj)} pairs, {SQUARE_M * 1000:.0f} mm squares (baselines also in squares)")
    print(
        f"{'lens model':18} {'firerig RMS':>11} {'OpenCV RMS':>10} {'ratio':>6} {'firerig base':>12} "
        f"{'OpenCV base':>11} {'ratio':>7} {'outliers':>8}"
    )
    for lm, o, p in rows:
        print(
            f"{lm:18} {o['rms_px']:9.3f}px {p['rms_px']:8.3f}px {o['rms_px'] / p['rms_px']:6.3f} "
            f"{o['baseline_m'] / SQUARE_M:9.3f} sq {p['baseline_m'] / SQUARE_M:8.3f} sq "
            f"{o['baseline_m'] / p['baseline_m']:7.4f} {o['outliers']:8d}"
        )
    return 0
