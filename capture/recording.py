"""The recording file: one HDF5 file per take, written in SWMR mode (layout in README.md).

    /                              attrs: rig (TOML text), software_version, started_at, complete
    /cameras/<name>/frames         [N, H, W] uint8/uint16, one frame per chunk
    /cameras/<name>/timestamp_ns   [N] int64 device clock    host_timestamp_ns [N] int64
    /cameras/<name>/frame_id [N] int64   exposure_us [N]   gain_db [N] float64   status [N] uint8
    /framesets/index               [T, C] int64 index into each camera's frames, -1 where missing
    /framesets/timestamp_ns        [T] int64        (attr cameras: the column order)
    /truth/...                     simulated takes only: density [T, Z, Y, X], true camera models

`complete` is False until the writer closes cleanly: a crashed take is readable (SWMR, flushed at
least once a second) but never looks finished.
"""
from __future__ import annotations

import datetime
import importlib.metadata
import time

import h5py
import numpy as np

from .base import STATUS_CODES, Frame

META = {"timestamp_ns": np.int64, "host_timestamp_ns": np.int64, "frame_id": np.int64,
        "exposure_us": np.float64, "gain_db": np.float64, "status": np.uint8}


def software_version() -> str:
    try:
        return importlib.metadata.version("firerig")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _growable(group, name, shape, dtype, **kw):
    return group.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype,
                                chunks=(1, *shape) if shape else (1024,), **kw)


class RecordingWriter:
    """Writes a take. cameras: name -> (frame shape (H, W) or (H, W, 3), dtype).

    extra: callback(h5py.File) that creates any further datasets (e.g. /truth) before SWMR starts,
    since SWMR forbids creating datasets afterwards.
    """

    def __init__(self, path, rig_text: str, cameras: dict, extra=None, flush_interval_s: float = 1.0):
        self.path = str(path)
        self.names = list(cameras)
        self.f = h5py.File(self.path, "w", libver="latest")
        f = self.f
        f.attrs.update(rig=rig_text, software_version=software_version(), complete=False,
                       started_at=datetime.datetime.now(datetime.timezone.utc).isoformat())
        self.n = {}
        for name, (shape, dtype) in cameras.items():
            g = f.create_group(f"cameras/{name}")
            _growable(g, "frames", tuple(shape), dtype)
            for key, dt in META.items():
                _growable(g, key, (), dt)
            self.n[name] = 0
        fs = f.create_group("framesets")
        fs.attrs["cameras"] = self.names
        fs.create_dataset("index", shape=(0, len(self.names)), maxshape=(None, len(self.names)),
                          dtype=np.int64, chunks=(1024, len(self.names)))
        _growable(fs, "timestamp_ns", (), np.int64)
        if extra is not None:
            extra(f)
        f.swmr_mode = True
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.n_framesets = 0

    def append(self, name: str, frame: Frame) -> int:
        """Store one frame of camera `name`; returns its index in /cameras/<name>."""
        g = self.f[f"cameras/{name}"]
        i = self.n[name]
        ds = g["frames"]
        if frame.image.shape != ds.shape[1:] or frame.image.dtype != ds.dtype:
            raise ValueError(f"camera {name}: frame {frame.image.shape} {frame.image.dtype} does not match "
                             f"the recording's {ds.shape[1:]} {ds.dtype}")
        values = {"timestamp_ns": frame.device_timestamp_ns, "host_timestamp_ns": frame.host_timestamp_ns,
                  "frame_id": frame.frame_id, "exposure_us": frame.exposure_us, "gain_db": frame.gain_db,
                  "status": STATUS_CODES[frame.status]}
        ds.resize(i + 1, axis=0)
        ds[i] = frame.image
        for key, v in values.items():
            g[key].resize(i + 1, axis=0)
            g[key][i] = v
        self.n[name] = i + 1
        self.maybe_flush()
        return i

    def add_frameset(self, indices: dict, timestamp_ns: int) -> None:
        """One synchronized frameset: camera name -> frame index (missing cameras get -1)."""
        row = np.array([indices.get(n, -1) for n in self.names], dtype=np.int64)
        fs = self.f["framesets"]
        t = self.n_framesets
        fs["index"].resize(t + 1, axis=0)
        fs["index"][t] = row
        fs["timestamp_ns"].resize(t + 1, axis=0)
        fs["timestamp_ns"][t] = timestamp_ns
        self.n_framesets = t + 1
        self.maybe_flush()

    def maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        self.f.flush()
        self._last_flush = time.monotonic()

    def close(self, complete: bool = True) -> None:
        if self.f.id.valid:
            self.f.attrs["complete"] = bool(complete)
            self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *_):
        self.close(complete=exc_type is None)
