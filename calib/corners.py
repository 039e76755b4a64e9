"""Chessboard corners: OpenCV findChessboardCornersSB per camera and view, with a cache.

Corners come back in mrcal's board order (ny, nx): row i along the board's y, column j along its x, the
square between corners (0,0) and (1,1) black. OpenCV's own ordering may be mirrored or turned by 180°;
:func:`canonical_order` fixes it from the image (handedness, then the colour of the first square).
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Any

import cv2
import h5py
import numpy as np

from .config import BoardSpec, CalibError

SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE  # measured on simulated boards: ACCURACY/EXHAUSTIVE add time, not precision
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-3)
CACHE_VERSION = 1


def canonical_order(image: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Reorder corners c (ny, nx, 2) px so the board's x, y axes are right-handed in the image (the printed
    side faces the camera) and the first square is dark."""
    a, b = c[0, 1] - c[0, 0], c[1, 0] - c[0, 0]
    if a[0] * b[1] - a[1] * b[0] < 0:  # mirrored labelling
        c = c[::-1]
    centre = c[:2, :2].reshape(-1, 2).mean(axis=0)
    other = c[-2:, -2:].reshape(-1, 2).mean(axis=0)  # after a 180° turn this square would be first
    x, y = np.rint(np.stack([centre, other])).astype(int).T
    h, w = image.shape[:2]
    if np.all((x >= 0) & (x < w) & (y >= 0) & (y < h)) and image[y[0], x[0]] > image[y[1], x[1]]:
        c = c[::-1, ::-1]
    return np.ascontiguousarray(c)


def detect(image: np.ndarray, board: BoardSpec) -> np.ndarray | None:
    """Corners (ny, nx, 2) float64 px of one uint8 image (H, W), or None when the board is not found.

    findChessboardCornersSB, then cornerSubPix with a window of ~1/3 of the imaged square (this removes
    SB's ~0.02 px bias and halves its scatter on simulated boards: 0.11 px RMS at 2 DN noise).
    """
    ok, c = cv2.findChessboardCornersSB(image, (board.nx, board.ny), flags=SB_FLAGS)
    if not ok:
        return None
    c = c.reshape(board.ny, board.nx, 2)
    square = min(np.linalg.norm(np.diff(c, axis=0), axis=-1).min(), np.linalg.norm(np.diff(c, axis=1), axis=-1).min())
    half = int(np.clip(square / 3, 2, 10))
    c = cv2.cornerSubPix(image, c.reshape(-1, 1, 2), (half, half), (-1, -1), SUBPIX_CRITERIA)
    return canonical_order(image, c.reshape(board.ny, board.nx, 2).astype(np.float64))


def detect_stack(images, n: int, board: BoardSpec) -> np.ndarray:
    """Corners (n, ny, nx, 2) px of n grey images (H, W) from an iterable; NaN where the board is not found.

    Images other than uint8 (16-bit sensors) are scaled to 8 bits for the detector."""
    c = np.full((n, board.ny, board.nx, 2), np.nan)
    for i, img in enumerate(images):
        if img.dtype != np.uint8:
            img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        d = detect(img, board)
        if d is not None:
            c[i] = d
    return c


@dataclasses.dataclass
class Corners:
    """Detections of one take. corners: {camera: (N, ny, nx, 2) px, NaN where the board was not found}."""

    board: BoardSpec
    corners: dict[str, np.ndarray]
    imagersizes: dict[str, tuple[int, int]]  # (W, H)
    take_sha256: str

    def found(self, name: str) -> np.ndarray:
        """(N,) bool: views of camera `name` where the board was found."""
        return ~np.isnan(self.corners[name][:, 0, 0, 0])

    def missing(self) -> dict[str, list[int]]:
        """Views where the board was not found, per camera."""
        return {n: np.flatnonzero(~self.found(n)).tolist() for n in self.corners}


def detect_take(
    h5file, board: BoardSpec, take_sha256: str = "", cache: pathlib.Path | None = None, names=None
) -> Corners:
    """Detect the board in /calibration/<camera>/frames of an open h5py.File, for cameras `names` (default all).

    cache: an .npz path; reused when it was made from the same take (sha256) and board, else rewritten.
    """
    if "calibration" not in h5file:
        raise CalibError(f"{h5file.filename}: no /calibration group (no chessboard captures in this take)")
    g = h5file["calibration"]

    def frames_of(n):  # calib.simboard writes <camera>/frames; `firerig record --part calibration` <camera>
        item = g[n]
        return item["frames"] if isinstance(item, type(g)) and "frames" in item else item

    names = list(names or [n for n in g if isinstance(frames_of(n), h5py.Dataset) and frames_of(n).ndim == 3])
    if not names:
        raise CalibError(f"{h5file.filename}: /calibration holds no <camera>/frames")
    key = f"v{CACHE_VERSION} {take_sha256} {board.nx}x{board.ny}@{board.spacing}"
    if cache is not None and cache.exists():
        z = np.load(cache, allow_pickle=False)
        if str(z["key"]) == key and set(names) <= set(z["names"]):
            return Corners(
                board, {n: z[f"corners_{n}"] for n in names}, {n: tuple(z[f"size_{n}"]) for n in names}, take_sha256
            )
    out, sizes = {}, {}
    for n in names:
        frames = frames_of(n)
        if frames.ndim != 3:
            raise CalibError(f"/calibration/{n}/frames: expected (N, H, W) grey frames, got shape {frames.shape}")
        out[n], sizes[n] = (
            detect_stack((frames[i] for i in range(len(frames))), len(frames), board),
            (
                frames.shape[2],
                frames.shape[1],
            ),
        )
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {f"corners_{n}": out[n] for n in names} | {f"size_{n}": sizes[n] for n in names}
        np.savez_compressed(cache, key=key, names=names, **arrays)
    return Corners(board, out, sizes, take_sha256)
