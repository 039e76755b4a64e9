"""The recording file: one HDF5 file per take, written in SWMR mode (layout in README.md).

    /                              attrs: rig (TOML text), software_version, started_at, complete, stopped
    /cameras/<name>/frames         [N, H, W] uint8/uint16, one frame per chunk
    /cameras/<name>/timestamp_ns   [N] int64 device clock    host_timestamp_ns [N] int64
    /cameras/<name>/frame_id [N] int64   exposure_us [N]   gain_db [N] float64   status [N] uint8
    /framesets/index               [T, C] int64 index into each camera's frames, -1 where missing
    /framesets/timestamp_ns        [T] int64   skew_ns [T] int64 (spread of the frames' timestamps, -1 unknown)
                                   (attrs cameras: the column order; clock: "host" or "device")
    /truth/...                     simulated takes only: density [T, Z, Y, X], true camera models

Further parts of a take (``part="background"``, ``"calibration"``...) may be added to a new or an existing
file, each by its own writer: frames at /<part>/<name> [N, H, W] (what pipeline.take reads as the
background), their per-frame columns at /parts/<part>/cameras/<name>/<column> and their framesets at
/parts/<part>/framesets/...; /parts/<part> carries the part's rig, started_at, complete and stopped attrs.

`complete` is False until the writer closes cleanly: a crashed take is readable (SWMR: open it with
``h5py.File(path, "r", swmr=True)``; a plain open refuses until h5clear) and holds every frame written
before the last flush (at least once a second), but never looks finished. `stopped` says why it ended.
"""

from __future__ import annotations

import datetime
import errno
import hashlib
import importlib.metadata
import os
import re
import time

import h5py
import numpy as np

from recon.errors import OptionError, OutputError

from .base import STATUS_CODES, Frame

META = {
    "timestamp_ns": np.int64,
    "host_timestamp_ns": np.int64,
    "frame_id": np.int64,
    "exposure_us": np.float64,
    "gain_db": np.float64,
    "status": np.uint8,
}
FRAMESET_COLUMNS = {"timestamp_ns": np.int64, "skew_ns": np.int64}
MAIN_PART = "cameras"
COMPRESSORS = ("none", "lz4", "zstd", "gzip")


class DiskFull(OSError):
    """The disk (nearly) ran out of space; the take was stopped before it did."""

    def __init__(self, msg):
        super().__init__(errno.ENOSPC, msg)


def is_disk_full(err: BaseException) -> bool:
    return isinstance(err, OSError) and (
        err.errno == errno.ENOSPC or "No space left" in str(err) or "errno = 28" in str(err)
    )


def file_sha256(path) -> str:
    """Hex SHA-256 of a file's bytes (provenance of takes, models and calibrations)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def software_version() -> str:
    try:
        return importlib.metadata.version("firerig")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def compression_options(name: str | None) -> dict:
    """h5py create_dataset keywords for a --compress choice (COMPRESSORS); fast settings."""
    if name in (None, "none"):
        return {}
    if name == "gzip":
        return {"compression": "gzip", "compression_opts": 1}
    import hdf5plugin

    if name == "lz4":
        return dict(hdf5plugin.Blosc(cname="lz4", clevel=1, shuffle=hdf5plugin.Blosc.SHUFFLE))
    if name == "zstd":
        return dict(hdf5plugin.Blosc(cname="zstd", clevel=1, shuffle=hdf5plugin.Blosc.BITSHUFFLE))
    raise OptionError(f"unknown compression {name!r} (known: {', '.join(COMPRESSORS)})")


def _growable(group, name, shape, dtype, **kw):
    return group.create_dataset(
        name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype, chunks=(1, *shape) if shape else (1024,), **kw
    )


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat()


class RecordingWriter:
    """Writes one part of a take. cameras: name -> (frame shape (H, W) or (H, W, 3), dtype).

    extra: callback(h5py.File) that creates any further datasets (e.g. /truth) before SWMR starts,
    since SWMR forbids creating datasets afterwards. part: "cameras" (the main part) or another name;
    a missing file is created, an existing one gets the part added (an error if it holds it already).
    compression: one of COMPRESSORS. reserve_bytes: stop with DiskFull while less is free (None: 16 frames'
    worth and at least 512 KiB; 0: no guard). Per-frame columns and framesets are buffered and written at
    each flush (every flush_interval_s), so a flush makes whole frames durable together.
    """

    def __init__(
        self,
        path,
        rig_text: str,
        cameras: dict,
        extra=None,
        flush_interval_s: float = 1.0,
        part: str = MAIN_PART,
        compression: str | None = None,
        reserve_bytes: int | None = None,
        clock: str = "device",
    ):
        if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_-]*", part) or part in ("framesets", "parts", "truth"):
            raise OptionError(f"part name {part!r} must be a word (letters, digits, _ -), not framesets/parts/truth")
        self.path, self.part, self.names = str(path), part, list(cameras)
        exists = os.path.exists(self.path)
        self.f = f = h5py.File(self.path, "a" if exists else "w", libver="latest")
        try:
            main = part == MAIN_PART
            if (f"{part}" in f) or (f"parts/{part}" in f):
                raise OutputError(f"{self.path} already holds part {part!r} (write it to another -o file)")
            if not exists:
                f.attrs.update(rig=rig_text, software_version=software_version(), started_at=_now())
            f.attrs.update(complete=False, stopped="recording")
            self.attrs = f.attrs if main else f.require_group(f"parts/{part}").attrs
            if not main:
                self.attrs.update(rig=rig_text, software_version=software_version(), started_at=_now())
            self.attrs.update(complete=False, stopped="recording")
            comp = compression_options(compression)
            self.frames, self.meta = {}, {}
            for name, (shape, dtype) in cameras.items():
                if main:
                    g = f.create_group(f"cameras/{name}")
                    self.frames[name] = _growable(g, "frames", tuple(shape), dtype, **comp)
                else:
                    self.frames[name] = _growable(f.require_group(part), name, tuple(shape), dtype, **comp)
                    g = f.create_group(f"parts/{part}/cameras/{name}")
                self.meta[name] = {key: _growable(g, key, (), dt) for key, dt in META.items()}
            fs = f.require_group("framesets") if main else f.create_group(f"parts/{part}/framesets")
            fs.attrs.update(cameras=self.names, clock=clock)
            c = len(self.names)
            self.fs_index = fs.create_dataset(
                "index", shape=(0, c), maxshape=(None, c), dtype=np.int64, chunks=(1024, c)
            )
            self.fs_cols = {key: _growable(fs, key, (), dt) for key, dt in FRAMESET_COLUMNS.items()}
            if extra is not None:
                extra(f)
            f.swmr_mode = True
        except BaseException:
            f.close()
            raise
        self.n = dict.fromkeys(self.names, 0)
        self.n_framesets = 0
        self._meta_rows: dict[str, list[tuple]] = {name: [] for name in self.names}
        self._fs_rows: list[tuple] = []
        self._direct = not compression or compression == "none"
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.bytes_written = 0
        self.flushed = dict(self.n)  # frames per camera as of the last flush
        biggest = max((int(np.prod(s)) * np.dtype(d).itemsize for s, d in cameras.values()), default=0)
        self.reserve_bytes = max(512 << 10, 16 * biggest) if reserve_bytes is None else int(reserve_bytes)
        self._dir = os.path.dirname(os.path.abspath(self.path))

    def free_bytes(self) -> int:
        st = os.statvfs(self._dir)
        return st.f_bavail * st.f_frsize

    def append(self, name: str, frame: Frame) -> int:
        """Store one frame of camera `name`; returns its index in the part."""
        ds, i = self.frames[name], self.n[name]
        img = frame.image
        if img.shape != ds.shape[1:] or img.dtype != ds.dtype:
            raise ValueError(
                f"camera {name}: frame {img.shape} {img.dtype} does not match the recording's {ds.shape[1:]} {ds.dtype}"
            )
        if self.reserve_bytes and self.free_bytes() < self.reserve_bytes:
            raise DiskFull(f"disk full: less than {self.reserve_bytes / 1e6:.1f} MB free beside {self.path}")
        ds.resize(i + 1, axis=0)
        if self._direct:
            ds.id.write_direct_chunk((i,) + (0,) * img.ndim, np.ascontiguousarray(img).tobytes())
        else:
            ds[i] = img
        self._meta_rows[name].append(
            (
                frame.device_timestamp_ns,
                frame.host_timestamp_ns,
                frame.frame_id,
                frame.exposure_us,
                frame.gain_db,
                STATUS_CODES[frame.status],
            )
        )
        self.n[name] = i + 1
        self.bytes_written += img.nbytes
        self.maybe_flush()
        return i

    def add_frameset(self, indices: dict, timestamp_ns: int, skew_ns: int = -1) -> None:
        """One synchronized frameset: camera name -> frame index (missing cameras get -1)."""
        self._fs_rows.append(([indices.get(n, -1) for n in self.names], timestamp_ns, skew_ns))
        self.n_framesets += 1
        self.maybe_flush()

    def maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    @staticmethod
    def _extend(ds, values):
        n = ds.shape[0]
        ds.resize(n + len(values), axis=0)
        ds[n:] = values

    def flush(self) -> None:
        """Write the buffered columns and framesets, then flush the file (SWMR readers see it all)."""
        for name, rows in self._meta_rows.items():
            if rows:
                for key, column in zip(META, zip(*rows)):
                    self._extend(self.meta[name][key], np.asarray(column, dtype=META[key]))
                rows.clear()
        if self._fs_rows:
            index, *cols = zip(*self._fs_rows)
            self._extend(self.fs_index, np.asarray(index, dtype=np.int64))
            for key, column in zip(FRAMESET_COLUMNS, cols):
                self._extend(self.fs_cols[key], np.asarray(column, dtype=np.int64))
            self._fs_rows.clear()
        self.f.flush()
        self.flushed = dict(self.n)
        self._last_flush = time.monotonic()

    def close(self, complete: bool = True, stopped: str = "done") -> None:
        """Flush and close; `complete` marks a clean end, `stopped` says how it ended."""
        if not self.f.id.valid:
            return
        try:
            self.flush()
            for attrs in {id(self.attrs): self.attrs, id(self.f.attrs): self.f.attrs}.values():
                attrs.update(complete=bool(complete), stopped=stopped)
        finally:
            self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *_):
        self.close(complete=exc_type is None, stopped="done" if exc_type is None else "error")
