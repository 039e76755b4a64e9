"""Reading recordings (layout: capture.recording) and camera-model folders, with one-line errors."""

from __future__ import annotations

import pathlib

import h5py
import hdf5plugin  # noqa: F401  (registers the filters of compressed takes)
import mrcal
import numpy as np

from capture.h5io import open_h5
from capture.rig import Rig, parse_rig
from recon.errors import InputError  # noqa: F401 (re-exported: pipeline code raises it)
from recon.geometry import Volume

FRAME_DTYPES = (np.uint8, np.uint16)


def _check_take(f: h5py.File, path: str, names: list[str], index: np.ndarray, ts: np.ndarray) -> None:
    """Structure, shapes, dtypes and index ranges of a recording (layout: capture.recording)."""
    if len(set(names)) != len(names) or not names:
        raise InputError(f"{path}: /framesets attribute cameras must name each camera once, got {names}")
    if index.ndim != 2 or index.shape[1] != len(names) or not np.issubdtype(index.dtype, np.integer):
        raise InputError(
            f"{path}: /framesets/index must be an integer [T, {len(names)}] array, got {index.dtype} {index.shape}"
        )
    if ts.shape != (len(index),) or not np.issubdtype(ts.dtype, np.integer):
        raise InputError(f"{path}: /framesets/timestamp_ns must be integer [{len(index)}], got {ts.dtype} {ts.shape}")
    for c, n in enumerate(names):
        key = f"cameras/{n}/frames"
        if key not in f or not isinstance(f[key], h5py.Dataset):
            raise InputError(f"{path}: framesets name camera {n!r} but /{key} is missing")
        ds = f[key]
        if (
            ds.ndim not in (3, 4)
            or ds.ndim == 4
            and ds.shape[3] != 3
            or ds.dtype not in FRAME_DTYPES
            or min(ds.shape[1:3], default=0) < 1
        ):
            raise InputError(
                f"{path}: /{key} must be [N, H, W] or [N, H, W, 3] uint8/uint16, got {ds.dtype} {ds.shape}"
            )
        col = index[:, c] if len(index) else np.zeros(0, int)
        if len(col) and (col.min() < -1 or col.max() >= ds.shape[0]):
            raise InputError(
                f"{path}: /framesets/index column {n!r} holds {col.min()}..{col.max()}, "
                f"outside -1..{ds.shape[0] - 1} (the camera's frames)"
            )


class Take:
    """An open recording. images(t) gives frameset t as name -> (H, W) array (missing cameras absent).

    Checked when opened (InputError / RigError): the HDF5 file is whole (capture.h5io), its rig parses,
    the framesets' shapes, dtypes and index ranges fit the frames. `complete` is False for a take whose
    recorder did not close it cleanly (killed, crashed) and for one still being written.
    """

    def __init__(self, path, swmr: bool = False):  # swmr: kept for callers; capture.h5io decides
        self.path = str(path)
        self.f = open_h5(self.path, "HDF5 recording")
        try:
            try:
                text = self.f.attrs["rig"]
                self.rig: Rig = parse_rig(text.decode() if isinstance(text, bytes) else str(text), f"{path}:/rig")
                self.names = [
                    n.decode() if isinstance(n, bytes) else str(n) for n in self.f["framesets"].attrs["cameras"]
                ]
                self.index = self.f["framesets/index"][()]
                self.frameset_ts = self.f["framesets/timestamp_ns"][()]
            except KeyError as e:
                raise InputError(f"{path}: not a firerig recording (missing {e.args[0]})") from None
            except (TypeError, AttributeError, OSError) as e:
                raise InputError(f"{path}: not a firerig recording ({str(e).splitlines()[0][:100]})") from None
            _check_take(self.f, self.path, self.names, self.index, self.frameset_ts)
            for n in self.names:
                self.rig.camera(n)  # RigError when the take's framesets name a camera its rig lacks
            self.complete = bool(self.f.attrs.get("complete", False)) and not self.f.swmr_mode
        except BaseException:
            self.f.close()
            raise

    @property
    def n_framesets(self) -> int:
        return len(self.index)

    def role(self, name: str) -> str:
        return self.rig.camera(name).role

    def input_cameras(self) -> list[str]:
        return [n for n in self.names if self.role(n) == "input"]

    def holdout_cameras(self) -> list[str]:
        return [n for n in self.names if self.role(n) == "holdout"]

    def images(self, t: int, names=None) -> dict[str, np.ndarray]:
        if not 0 <= t < self.n_framesets:
            raise InputError(f"{self.path}: frameset {t} out of range (the take has {self.n_framesets})")
        out = {}
        for c, n in enumerate(self.names):
            i = self.index[t, c]
            if i >= 0 and (names is None or n in names):
                out[n] = self.f[f"cameras/{n}/frames"][i]
        return out

    def background(self, name: str):
        """Mean background image of camera `name` (float64), or None when the take has none."""
        key = f"background/{name}"
        return self.f[key][()].mean(axis=0) if key in self.f else None

    def volume(self, shape=None) -> Volume:
        sc = self.rig.scene or {}
        shape = shape or sc.get("shape", (64, 64, 64))
        return Volume(tuple(self.rig.volume_min), tuple(self.rig.volume_max), tuple(shape))

    def truth_density(self, t: int):
        """The simulator's density (Z, Y, X) at frameset t, or None for real takes."""
        return self.f["truth/density"][t] if "truth/density" in self.f else None

    def truth_velocity(self, t: int):
        """The simulator's velocity (Z, Y, X, 3) m/s (x, y, z) at frameset t, or None (real or older takes)."""
        return self.f["truth/velocity"][t] if "truth/velocity" in self.f else None

    def close(self):
        self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.close()


def load_camera_models(folder) -> dict[str, mrcal.cameramodel]:
    """Every DIR/<name>.cameramodel, by name."""
    d = pathlib.Path(folder)
    if not d.is_dir():
        raise InputError(f"{folder}: no such camera-model folder")
    models = {}
    for p in sorted(d.glob("*.cameramodel")):
        try:
            models[p.stem] = mrcal.cameramodel(str(p))
        except Exception as e:  # mrcal raises several types for a malformed file
            raise InputError(f"{p}: not a readable mrcal cameramodel ({str(e).splitlines()[0][:100]})") from None
    if not models:
        raise InputError(f"{folder}: holds no .cameramodel files")
    for name, m in models.items():
        check_model(m, f"{d / name}.cameramodel")
    return models


def check_model(m: mrcal.cameramodel, where: str) -> None:
    """A usable model: positive image size, finite intrinsics with positive focal lengths, finite pose."""
    intr = np.asarray(m.intrinsics()[1], float)
    size = np.asarray(m.imagersize())
    if size.shape != (2,) or np.any(size < 1):
        raise InputError(f"{where}: image size {size.tolist()} is not positive")
    if not np.all(np.isfinite(intr)) or len(intr) < 2 or np.any(intr[:2] <= 0):
        raise InputError(f"{where}: focal lengths must be finite and > 0, got {intr[:2].tolist()}")
    if not np.all(np.isfinite(m.extrinsics_rt_fromref())):
        raise InputError(f"{where}: the pose (rt_cam_ref) is not finite")
