"""`firerig import`: per-camera videos or image sequences plus a calibration -> a take and camera models.

    firerig import FRAMES_DIR --calibration transforms.json -o take.h5 --cameras-out cams/ [--downscale 4]

FRAMES_DIR holds, per camera of the calibration, a video ``<name>.mp4`` (any container OpenCV decodes:
.mp4 .avi .mov .mkv .webm) or a folder ``<name>/`` of images (.png .jpg .tif .bmp, sorted by name).
Calibrations: see calib.formats (NeRF transforms JSON, OpenCV YAML/JSON, mrcal .cameramodel), converted to
firerig's world (metres, z up). The take is a recording (capture.recording, written by its RecordingWriter):
frameset t holds frame (first + t) of every camera; its rig text names the cameras (backend "import", role
input or holdout) and holds the volume box ([volume] min/max, z-up metres) and the grid ([scene] shape),
which is where `firerig process` reads the volume of a take. Frames whose three channels are identical
(within 2 DN) are stored grey; others keep RGB. The take is written to a temporary file and renamed when
complete, so a failed import leaves no file that looks finished.
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import sys

import numpy as np

from calib import formats
from capture.base import Frame
from capture.recording import RecordingWriter
from capture.safeio import check_output
from recon.errors import InputError
from recon.resolution import bin_image, binned_model

from .progress import progress

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm")
GREY_TOLERANCE_DN = 2


class ImportInputError(InputError):
    """Unusable import input; one line naming it."""


def find_sources(folder, names) -> dict[str, pathlib.Path]:
    """name -> its video file or image folder in `folder` (cameras without one are left out)."""
    d = pathlib.Path(folder)
    if not d.is_dir():
        raise ImportInputError(f"{folder}: no such folder of videos or image sequences")
    out = {}
    for n in names:
        if (d / n).is_dir():
            out[n] = d / n
            continue
        hits = [p for p in sorted(d.glob(f"{n}.*")) if p.suffix.lower() in VIDEO_SUFFIXES]
        if hits:
            out[n] = hits[0]
    return out


def _grey(img: np.ndarray, source) -> np.ndarray:
    """(H, W) from identical channels, (H, W, 3) RGB otherwise."""
    if img.ndim == 2:
        return img
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ImportInputError(f"{source}: unsupported image shape {img.shape}")
    bgr = img[..., :3]
    spread = int(np.max(np.abs(bgr.astype(np.int32) - bgr[..., 1:2].astype(np.int32))))
    if spread <= GREY_TOLERANCE_DN:
        return np.ascontiguousarray(bgr[..., 1])
    return np.ascontiguousarray(bgr[..., ::-1])


@contextlib.contextmanager
def quiet_decoder():
    """Drop what OpenCV, FFmpeg and libpng write to file descriptor 2 themselves inside (e.g. "moov atom not
    found", "Unexpected list type" for a damaged video): the one error line that follows stands alone."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def read_frames(source: pathlib.Path, first: int, stop: int | None, factor: int):
    """Yield (source frame number, image) for frames first..stop-1 of a video or image folder."""
    import cv2

    if source.is_dir():
        files = [p for p in sorted(source.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES]
        if not files:
            raise ImportInputError(f"{source}: holds no images ({' '.join(IMAGE_SUFFIXES)})")
        for i, p in enumerate(files[first:stop], start=first):
            with quiet_decoder():
                img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise ImportInputError(f"{p}: not a readable image")
            yield i, bin_image(_grey(img, p), factor)
        return
    with quiet_decoder():
        cap = cv2.VideoCapture(str(source))
    if not cap.isOpened():
        raise ImportInputError(f"{source}: not a video OpenCV can decode")
    try:
        i = 0
        while stop is None or i < stop:
            with quiet_decoder():
                ok, img = cap.read()
            if not ok:
                if i == 0:
                    raise ImportInputError(f"{source}: not a video OpenCV can decode (no frames)")
                break
            if i >= first:
                yield i, bin_image(_grey(img, source), factor)
            i += 1
    finally:
        cap.release()


def _toml(value) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(float(value)) if isinstance(value, (float, np.floating)) else str(int(value))


def default_grid(lo, hi, longest: int = 96) -> tuple[int, int, int]:
    """(Z, Y, X) voxels of near-cubic size with `longest` along the box's longest side."""
    ext = np.asarray(hi, float) - np.asarray(lo, float)
    voxel = ext.max() / longest
    nx, ny, nz = (max(1, int(round(e / voxel))) for e in ext)
    return nz, ny, nx


def rig_text(name: str, cameras: dict, lo, hi, grid, fps: float, provenance: dict, scene: dict) -> str:
    """The take's rig (TOML): import provenance, sync, volume (z-up metres), scene and the cameras."""
    lines = [
        "# Imported by `firerig import`; world frame: metres, z up (calib.formats).",
        f"name = {_toml(name)}",
        "",
        "[sync]",
        'mode = "free-run"',
        f"frame_rate_hz = {_toml(float(fps))}",
        "",
        "[volume]",
        f"min = {_toml([float(v) for v in lo])}",
        f"max = {_toml([float(v) for v in hi])}",
        "",
        "[scene]",
        f"shape = {_toml(list(grid))}",
    ]
    lines += [f"{k} = {_toml(v)}" for k, v in scene.items()]
    lines += ["", "[import]"] + [f"{k} = {_toml(v)}" for k, v in provenance.items()]
    for n, (role, source) in cameras.items():
        lines += [
            "",
            "[[cameras]]",
            f"name = {_toml(n)}",
            'backend = "import"',
            f"role = {_toml(role)}",
            f"source = {_toml(str(source))}",
        ]
    return "\n".join(lines) + "\n"


def _checked_scene(models, extras, calibration, holdout, box, grid, fps):
    """(held-out names, box lo, hi (3,) m, grid (Z, Y, X), fps) from the options or the calibration, checked."""
    held = list(extras["holdout"] if holdout is None else holdout)
    unknown = [h for h in held if h not in models]
    if unknown:
        raise ImportInputError(f"--holdout {', '.join(unknown)}: not a camera of {calibration}")
    if box is None:
        if extras["box"] is None:
            raise ImportInputError(
                f"{calibration}: holds no volume box; give --box xmin,ymin,zmin,xmax,ymax,zmax (metres, z-up world)"
            )
        box = extras["box"]
    lo, hi = (np.asarray(b, float) for b in box)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(hi > lo):
        raise ImportInputError(f"volume box needs min < max in x, y and z, got {lo} {hi}")
    grid = tuple(grid) if grid is not None else default_grid(lo, hi)
    if len(grid) != 3 or min(grid) < 1:
        raise ImportInputError(f"--grid must be three positive sizes Z,Y,X, got {grid}")
    fps = float(fps or extras["frame_rate"] or 30.0)
    if not fps > 0:
        raise ImportInputError(f"--fps must be > 0, got {fps}")
    return held, lo, hi, grid, fps


def _write_take(out: pathlib.Path, text: str, names, sources, scaled, first, stop, downscale, period_ns):
    """Stream every camera's frames into a take at `out` (written beside it, renamed when complete); returns
    (frames per camera, framesets)."""
    # First frames size the datasets; then each camera's frames stream into the writer in turn.
    firsts = {}
    for n in names:
        it = read_frames(sources[n], first, stop, downscale)
        try:
            firsts[n] = (next(it), it)
        except StopIteration:
            raise ImportInputError(f"{sources[n]}: has no frame {first}") from None
    for n in names:
        img = firsts[n][0][1]
        W, H = (int(v) for v in scaled[n].imagersize())
        if img.shape[:2] != (H, W):
            raise ImportInputError(
                f"{sources[n]}: frames are {img.shape[1]}x{img.shape[0]} after --downscale "
                f"{downscale}, the calibration's {n} is {W}x{H}"
            )
    tmp = out.with_name(f".{out.name}.importing")
    if tmp.exists():
        tmp.unlink()
    counts = {}
    try:
        writer = RecordingWriter(
            tmp, text, {n: (firsts[n][0][1].shape, firsts[n][0][1].dtype) for n in names}, clock="device"
        )
        with writer, progress(desc="import", unit="frame") as bar:
            for n in names:
                (i0, img0), rest = firsts[n]
                k = 0
                for i, img in _chain((i0, img0), rest):
                    if img.shape != img0.shape:
                        raise ImportInputError(f"{sources[n]}: frame {i} is {img.shape}, the first {img0.shape}")
                    ts = int(round((i - first) * period_ns))
                    writer.append(n, Frame(img, ts, ts, i))
                    k += 1
                    bar.update()
                counts[n] = k
            T = max(counts.values())
            if stop is not None and first + T < stop:  # refused before the take is renamed into place
                raise ImportInputError(
                    f"--frames {first}:{stop}: the longest source ends at frame {first + T - 1} "
                    f"({first + T} frames); give --frames {first}:{first + T} or leave --frames out"
                )
            for t in range(T):
                writer.add_frameset({n: t for n in names if t < counts[n]}, int(round(t * period_ns)), 0)
        os.replace(tmp, out)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise
    return counts, T


def import_take(
    frames_dir,
    calibration,
    output,
    cameras_out,
    *,
    fmt: str | None = None,
    up: str | None = None,
    downscale: int = 1,
    first: int = 0,
    stop: int | None = None,
    holdout=None,
    box=None,
    grid=None,
    fps: float | None = None,
    scene: dict | None = None,
    log=print,
) -> dict:
    """Import a capture; returns a summary (framesets, cameras, box, grid, image size per camera)."""
    if downscale < 1:
        raise ImportInputError(f"--downscale must be an integer >= 1, got {downscale}")
    if first < 0 or (stop is not None and stop <= first):
        raise ImportInputError(f"--frames must be A:B with 0 <= A < B, got {first}:{stop}")
    out, models_dir = pathlib.Path(output), pathlib.Path(cameras_out)
    check_output(out, [calibration, frames_dir, *pathlib.Path(frames_dir).rglob("*")])  # capture.safeio
    models, extras = formats.read_calibration(calibration, fmt, up)
    sources = find_sources(frames_dir, models)
    if not sources:
        raise ImportInputError(
            f"{frames_dir}: no video or image folder named after any camera of {calibration} ({', '.join(models)})"
        )
    missing = [n for n in models if n not in sources]
    if missing:
        log(f"import: no frames for {', '.join(missing)}: left out")
    held, lo, hi, grid, fps = _checked_scene(models, extras, calibration, holdout, box, grid, fps)
    names = [n for n in models if n in sources]
    scaled = {n: binned_model(models[n], downscale) for n in names}
    roles = {n: ("holdout" if n in held else "input", sources[n].resolve()) for n in names}
    if all(r == "holdout" for r, _ in roles.values()):
        raise ImportInputError("every camera is a hold-out: at least one must be an input")
    provenance = {
        "calibration": str(pathlib.Path(calibration).resolve()),
        "format": extras["format"],
        "source_up": extras["up"],
        "frames_dir": str(pathlib.Path(frames_dir).resolve()),
        "downscale": downscale,
        "first_frame": first,
    }
    text = rig_text(out.stem, roles, lo, hi, grid, fps, provenance, scene or {})
    period_ns = 1e9 / fps

    counts, T = _write_take(out, text, names, sources, scaled, first, stop, downscale, period_ns)
    models_dir.mkdir(parents=True, exist_ok=True)
    for n in names:
        part = models_dir / f".{n}.cameramodel.tmp"
        scaled[n].write(str(part))
        os.replace(part, models_dir / f"{n}.cameramodel")
    short = [n for n in names if counts[n] < T]
    if short:
        log(f"import: {', '.join(short)} have fewer frames than the others: their framesets are marked missing")
    return {
        "framesets": T,
        "cameras": {n: roles[n][0] for n in names},
        "box": (lo.tolist(), hi.tolist()),
        "grid": grid,
        "sizes": {n: tuple(int(v) for v in scaled[n].imagersize()) for n in names},
        "frames": counts,
    }


def _chain(head, rest):
    yield head
    yield from rest
