"""Chessboard views from image folders or videos, one per camera, as labs record them with other software.

View i of every camera is the same board pose: the i-th image of each folder in natural name order
(left2.jpg before left10.jpg), or the i-th kept frame of each video. The world frame is the frame of the
first board view seen by the most cameras (z up out of the board); the volume written to the manifest is
the box the board swept (m).
"""

from __future__ import annotations

import pathlib
import re

import cv2
import mrcal
import numpy as np

from capture.rig import Rig, load_rig

from .config import BoardSpec, CalibConfig, CalibError
from .corners import Corners, detect_stack
from .solve import DEFAULT_LENSMODEL, Solution, lensmodel_name, solve, write_solution

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".pgm", ".ppm"}
VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".mpg", ".mpeg"}
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]*$")


def parse_board(text: str, square_m: float) -> BoardSpec:
    """'9x6' (inner corners, columns x rows) and the square size (m) -> BoardSpec."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text or "")
    if not m:
        raise CalibError(f"--board {text!r}: expected COLSxROWS inner corners, e.g. 9x6")
    if not (square_m is not None and np.isfinite(square_m) and square_m > 0):
        raise CalibError(f"--square {square_m}: the square size must be a positive number of metres")
    return BoardSpec(int(m[1]), int(m[2]), float(square_m))


def parse_sources(specs: list[str]) -> dict[str, pathlib.Path]:
    """['left=DIR', 'right=clip.mp4'] -> {camera: path}; names unique, paths existing."""
    out: dict[str, pathlib.Path] = {}
    for s in specs:
        name, sep, path = s.partition("=")
        if not sep or not _NAME.match(name) or not path:
            raise CalibError(f"--images {s!r}: expected NAME=DIR or NAME=VIDEO (NAME: letters, digits, _ . -)")
        if name in out:
            raise CalibError(f"--images: camera {name!r} given twice")
        p = pathlib.Path(path)
        if not p.exists():
            raise CalibError(f"--images {s}: {p} does not exist")
        out[name] = p
    if len(out) < 1:
        raise CalibError("--images needs at least one NAME=DIR")
    return out


def _natural_key(p: pathlib.Path):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


def _read_folder(d: pathlib.Path) -> tuple[list[str], list[np.ndarray]]:
    files = sorted((p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
    if not files:
        raise CalibError(f"{d}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    images = []
    for p in files:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH)
        if img is None:
            raise CalibError(f"{p}: not a readable image")
        images.append(img)
    return [p.name for p in files], images


def _read_video(p: pathlib.Path, every: int) -> tuple[list[str], list[np.ndarray]]:
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        raise CalibError(f"{p}: not a readable video")
    labels, images, i = [], [], 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if i % every == 0:
                labels.append(f"{p.name}#{i}")
                images.append(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame)
            i += 1
    finally:
        cap.release()
    if not images:
        raise CalibError(f"{p}: no frames could be decoded")
    return labels, images


def read_views(path: pathlib.Path, every: int = 1) -> tuple[list[str], list[np.ndarray]]:
    """Labels and grey images (H, W) of one camera's views: a folder of images, or every `every`-th video frame."""
    if path.is_dir():
        labels, images = _read_folder(path)
        labels, images = labels[::every], images[::every]
    elif path.suffix.lower() in VIDEO_SUFFIXES:
        labels, images = _read_video(path, every)
    else:
        raise CalibError(f"{path}: neither a folder of images nor a video ({', '.join(sorted(VIDEO_SUFFIXES))})")
    sizes = {im.shape for im in images}
    if len(sizes) > 1:
        raise CalibError(f"{path}: the images differ in size ({', '.join(f'{w}x{h}' for h, w in sorted(sizes))})")
    return labels, images


def detect_sources(sources: dict[str, pathlib.Path], board: BoardSpec, every: int = 1):
    """Corners of every camera's views, and the views' labels {camera: [file name or video#frame]}."""
    if every < 1:
        raise CalibError(f"--every {every}: must be at least 1")
    corners, sizes, labels = {}, {}, {}
    for name, path in sources.items():
        labels[name], images = read_views(path, every)
        corners[name] = detect_stack(images, len(images), board)
        sizes[name] = (images[0].shape[1], images[0].shape[0])
    counts = {n: len(v) for n, v in labels.items()}
    if len(set(counts.values())) > 1:
        raise CalibError(
            "the cameras have different numbers of views ("
            + ", ".join(f"{n} {k}" for n, k in counts.items())
            + "): view i of every camera must show the same board pose"
        )
    return Corners(board, corners, sizes, ""), labels


def board_volume(sol: Solution, board: BoardSpec) -> tuple[list[float], list[float]]:
    """(min, max) of the box the board's corners swept over all views, in the world frame (m), padded by a square."""
    oi = next(iter(sol.models.values())).optimization_inputs()
    P = mrcal.transform_point_rt(oi["rt_ref_frame"][:, None, None, :], board.points())
    P = mrcal.transform_point_Rt(sol.Rt_world_ref, P.reshape(-1, 3))
    return (P.min(axis=0) - board.spacing).tolist(), (P.max(axis=0) + board.spacing).tolist()


def calibrate_images(
    sources: dict[str, pathlib.Path],
    out_dir,
    board: BoardSpec,
    *,
    lensmodel: str = DEFAULT_LENSMODEL,
    every: int = 1,
    rig: Rig | str | None = None,
) -> dict:
    """Calibrate cameras from folders/videos of board images; write the models and manifest.json into out_dir.

    rig: optional Rig or rig file giving the rig's name, volume and camera roles (its cameras must include
    every NAME). Returns the manifest; its cameras carry 'images_not_found' (labels of views without the board).
    """
    lensmodel = lensmodel_name(lensmodel)
    if rig is not None and not isinstance(rig, Rig):
        rig = load_rig(rig)
    if rig is not None and (unknown := [n for n in sources if n not in {c.name for c in rig.cameras}]):
        raise CalibError(f"--images: camera(s) {', '.join(unknown)} are not in rig {rig.name!r}")
    corners, labels = detect_sources(sources, board, every)
    names = list(sources)
    found = np.stack([corners.found(n) for n in names])
    reference = int(np.argmax(found.sum(axis=0)))  # first view seen by the most cameras
    cfg = CalibConfig(board, found.shape[1], reference, None, None)
    sol = solve(corners, names, cfg, lensmodel)
    vol = (rig.volume_min.tolist(), rig.volume_max.tolist()) if rig is not None else board_volume(sol, board)
    for n in names:
        sol.stats[n]["images_not_found"] = [labels[n][i] for i in sol.stats[n]["views_not_found"]]
    roles = {n: rig.camera(n).role if rig is not None else "input" for n in names}
    source = {"source_images": {n: str(p.resolve()) for n, p in sources.items()}}
    return write_solution(
        sol,
        pathlib.Path(out_dir),
        board,
        cfg,
        rig_name=rig.name if rig else "images",
        volume=vol,
        roles=roles,
        source=source,
    )
