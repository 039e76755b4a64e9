"""Reading recordings (layout: capture.recording) and camera-model folders, with one-line errors."""
from __future__ import annotations

import pathlib

import h5py
import hdf5plugin  # noqa: F401  (registers the filters of compressed takes)
import mrcal
import numpy as np

from capture.rig import Rig, parse_rig
from recon.geometry import Volume


class InputError(ValueError):
    """Unusable input file or folder; the message names it and the problem in one line."""


class Take:
    """An open recording. images(t) gives frameset t as name -> (H, W) array (missing cameras absent)."""

    def __init__(self, path, swmr: bool = False):
        self.path = str(path)
        try:
            try:
                self.f = h5py.File(self.path, "r", swmr=swmr)
            except OSError as e:
                if swmr or "h5clear" not in str(e):
                    raise
                self.f = h5py.File(self.path, "r", swmr=True)  # a take whose recorder died mid-write
        except FileNotFoundError:
            raise InputError(f"{path}: no such file") from None
        except OSError as e:
            raise InputError(f"{path}: not a readable HDF5 recording ({e.__class__.__name__})") from None
        try:
            self.rig: Rig = parse_rig(self.f.attrs["rig"], f"{path}:/rig")
            self.names = [str(n) for n in self.f["framesets"].attrs["cameras"]]
            self.index = self.f["framesets/index"][()]
            self.frameset_ts = self.f["framesets/timestamp_ns"][()]
        except KeyError as e:
            raise InputError(f"{path}: not a firerig recording (missing {e.args[0]})") from None
        self.complete = bool(self.f.attrs.get("complete", False))
        for n in self.names:
            if f"cameras/{n}/frames" not in self.f:
                raise InputError(f"{path}: framesets name camera {n!r} but /cameras/{n}/frames is missing")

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
    return models
