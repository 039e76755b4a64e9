"""The recording file: one HDF5 file per take, written in SWMR mode (layout in README.md).

    /                              attrs: rig (TOML text), software_version, started_at, complete, stopped,
                                   layout "firerig-take", layout_version (LAYOUT_VERSION; absent: 1), take_id
    /cameras/<name>/frames         [N, H, W] uint8/uint16, one frame per chunk
    /cameras/<name>/timestamp_ns   [N] int64 device clock    host_timestamp_ns [N] int64
    /cameras/<name>/frame_id [N] int64   exposure_us [N]   gain_db [N] float64   status [N] uint8
    /framesets/index               [T, C] int64 index into each camera's frames, -1 where missing
    /framesets/timestamp_ns        [T] int64   skew_ns [T] int64 (spread of the frames' timestamps, -1 unknown)
                                   (attrs cameras: the column order; clock: "host" or "device")
    /truth/density [T, Z, Y, X] float32, /truth/velocity [T, Z, Y, X, 3] m/s, /truth/cameras/<name> (mrcal
                                   model text): simulated takes only (attrs sigma_t, I_inf, background,
                                   preset, seed, colour: per-channel density weights of a colour flame)

Layout versions: 1 (no attribute; before 2026-12-18), 2 (layout_version, take_id: a UUID that names the take
for life, so a density file can name the take it came from even after parts are added; Fletcher-32
checksums on every frame chunk and column, which `firerig verify` reads). Readers accept versions 1..2 and
refuse newer ones in one line.

Further parts of a take (``part="background"``, ``"calibration"``...) may be added to a new or an existing
file, each by its own writer: frames at /<part>/<name> [N, H, W] (what Take reads as the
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
import uuid

import h5py
import hdf5plugin  # noqa: F401  (registers the filters of compressed takes)
import numpy as np

from recon.errors import InputError, OptionError, OutputError
from recon.geometry import Volume

from .base import STATUS_CODES, Frame
from .h5io import open_h5
from .rig import Rig, parse_rig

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
LAYOUT = "firerig-take"
LAYOUT_VERSION = 2
FRAME_DTYPES = (np.uint8, np.uint16)
CHECKSUM = {"fletcher32": True}  # h5py keyword: HDF5's Fletcher-32 filter on every chunk (layout version 2)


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

    if name == "lz4":
        return dict(hdf5plugin.Blosc(cname="lz4", clevel=1, shuffle=hdf5plugin.Blosc.SHUFFLE))
    if name == "zstd":
        return dict(hdf5plugin.Blosc(cname="zstd", clevel=1, shuffle=hdf5plugin.Blosc.BITSHUFFLE))
    raise OptionError(f"unknown compression {name!r} (known: {', '.join(COMPRESSORS)})")


def _growable(group, name, shape, dtype, **kw):
    return group.create_dataset(
        name,
        shape=(0, *shape),
        maxshape=(None, *shape),
        dtype=dtype,
        chunks=(1, *shape) if shape else (1024,),
        **CHECKSUM,
        **kw,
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
        # rdcc_nbytes=0: each frame goes to disk when appended (no chunk cache between it and the free-space guard)
        self.f = f = h5py.File(self.path, "a" if exists else "w", libver="latest", rdcc_nbytes=0)
        try:
            main = part == MAIN_PART
            if (f"{part}" in f) or (f"parts/{part}" in f):
                raise OutputError(f"{self.path} already holds part {part!r} (write it to another -o file)")
            if not exists:
                f.attrs.update(
                    rig=rig_text,
                    software_version=software_version(),
                    started_at=_now(),
                    layout=LAYOUT,
                    layout_version=LAYOUT_VERSION,
                    take_id=str(uuid.uuid4()),
                )
            else:
                check_version(f, self.path)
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
                "index", shape=(0, c), maxshape=(None, c), dtype=np.int64, chunks=(1024, c), **CHECKSUM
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
        ds[i] = img  # through HDF5's filters (checksum; write_direct_chunk would skip them)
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


# ------------------------------------------------------------------------------------------ versions
def layout_version(f: h5py.File, layout: str = LAYOUT) -> int:
    """The layout version a take (or, with layout=..., another firerig file) was written with: 1 when unmarked."""
    return int(f.attrs.get("layout_version", 1)) if f.attrs.get("layout", layout) == layout else 0


def check_version(f: h5py.File, path, layout: str = LAYOUT, newest: int = LAYOUT_VERSION) -> int:
    """layout_version(f), after refusing (InputError) a file of a newer layout than this software reads."""
    v = layout_version(f, layout)
    if v > newest:
        raise InputError(
            f"{path}: {layout} layout version {v} is newer than this firerig reads (1..{newest}); "
            f"update firerig (this is {software_version()})"
        )
    return v


# ------------------------------------------------------------------------------------- simulated truth
def create_truth(f: h5py.File, shape: tuple, attrs: dict, models: dict) -> None:
    """/truth of a simulated take, before SWMR starts: growable density (T, *shape) and velocity
    (T, *shape, 3) m/s, and the true models (name -> mrcal.cameramodel) as text."""
    import io

    g = f.create_group("truth")
    g.attrs.update(attrs)
    g.create_dataset("density", compression="gzip", compression_opts=1, **_growable_kw(shape, np.float32))
    fast = hdf5plugin.Blosc(cname="lz4", clevel=1, shuffle=hdf5plugin.Blosc.SHUFFLE)  # beside the frames
    v = g.create_dataset("velocity", **fast, **_growable_kw((*shape, 3), np.float32))
    v.attrs.update(units="m/s", components=["x", "y", "z"])
    for name, m in models.items():
        buf = io.StringIO()
        m.write(buf)
        g.create_dataset(f"cameras/{name}", data=buf.getvalue())


def _growable_kw(shape: tuple, dtype) -> dict:
    return {"shape": (0, *shape), "maxshape": (None, *shape), "dtype": dtype, "chunks": (1, *shape), **CHECKSUM}


def append_truth(f: h5py.File, i: int, density: np.ndarray, velocity: np.ndarray) -> None:
    """Store the truth of frameset i (density (Z, Y, X), velocity (Z, Y, X, 3) m/s)."""
    for key, value in (("density", density), ("velocity", velocity)):
        ds = f[f"truth/{key}"]
        ds.resize(i + 1, axis=0)
        ds[i] = value


# ---------------------------------------------------------------------------------------- the reader
def _check_take(f: h5py.File, path: str, names: list[str], index: np.ndarray, ts: np.ndarray) -> None:
    """Structure, shapes, dtypes and index ranges of a recording (layout above)."""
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


def _text(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


class Take:
    """An open recording. images(t) gives frameset t as name -> (H, W) or (H, W, 3) array (missing cameras absent).

    Checked when opened (InputError / RigError): the HDF5 file is whole (capture.h5io), its layout version
    is one this software reads, its rig parses, the framesets' shapes, dtypes and index ranges fit the
    frames. `complete` is False for a take whose recorder did not close it cleanly (killed, crashed) and
    for one still being written.
    """

    def __init__(self, path):
        self.path = str(path)
        self.f = open_h5(self.path, "HDF5 recording")
        try:
            self.version = check_version(self.f, self.path)
            try:
                self.rig: Rig = parse_rig(_text(self.f.attrs["rig"]), f"{path}:/rig")
                self.names = [_text(n) for n in self.f["framesets"].attrs["cameras"]]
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
            self.take_id = _text(self.f.attrs.get("take_id", ""))  # "" for layout version 1
            self.clock = _text(self.f["framesets"].attrs.get("clock", "device"))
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

    def frames(self, name: str) -> h5py.Dataset:
        """Camera `name`'s frames, [N, H, W] or [N, H, W, 3] uint8/uint16 (read rows as needed)."""
        return self.f[f"{MAIN_PART}/{name}/frames"]

    def frame_shape(self, name: str) -> tuple[int, ...]:
        """(H, W) or (H, W, 3) of camera `name`'s frames."""
        return tuple(self.frames(name).shape[1:])

    def channels(self) -> int:
        """Colour channels of the take's frames: 3 when any camera records RGB, else 1."""
        return 3 if any(len(self.frame_shape(n)) == 3 for n in self.names) else 1

    def column(self, name: str, key: str) -> np.ndarray:
        """Camera `name`'s per-frame column `key` (META: timestamp_ns, status, ...); empty when absent."""
        path = f"{MAIN_PART}/{name}/{key}"
        return self.f[path][()] if path in self.f else np.zeros(0, META.get(key, np.int64))

    def images(self, t: int, names=None) -> dict[str, np.ndarray]:
        if not 0 <= t < self.n_framesets:
            raise InputError(f"{self.path}: frameset {t} out of range (the take has {self.n_framesets})")
        out = {}
        for c, n in enumerate(self.names):
            i = self.index[t, c]
            if i >= 0 and (names is None or n in names):
                try:
                    out[n] = self.frames(n)[i]
                except OSError as e:  # a failed checksum or a damaged chunk
                    raise InputError(
                        f"{self.path}: camera {n} frame {i} (frameset {t}) cannot be read ({str(e)[:60]}); "
                        f"`firerig verify {self.path}` lists the damage"
                    ) from None
        return out

    def background(self, name: str):
        """Mean background image of camera `name` (float64), or None when the take has none."""
        key = f"background/{name}"
        return self.f[key][()].mean(axis=0) if key in self.f else None

    def frameset_skew_ns(self) -> np.ndarray:
        """(T,) int64 spread of each frameset's timestamps, ns (-1 unknown); empty for takes without it."""
        key = "framesets/skew_ns"
        return self.f[key][()] if key in self.f else np.zeros(0, np.int64)

    def background_frames(self, name: str) -> int:
        """How many empty-scene frames camera `name` has (0 when none)."""
        key = f"background/{name}"
        return int(self.f[key].shape[0]) if key in self.f else 0

    def volume(self, shape=None) -> Volume:
        sc = self.rig.scene or {}
        shape = shape or sc.get("shape", (64, 64, 64))
        return Volume(tuple(self.rig.volume_min), tuple(self.rig.volume_max), tuple(shape))

    @property
    def simulated(self) -> bool:
        """Whether the take holds a simulator's truth."""
        return "truth/density" in self.f

    def truth_density(self, t: int):
        """The simulator's density at frameset t, (Z, Y, X), or (Z, Y, X, C) for a colour flame (its weights
        per channel); None for real takes."""
        if not self.simulated:
            return None
        rho = self.f["truth/density"][t]
        weights = self.f["truth"].attrs.get("colour")
        return rho if weights is None else rho[..., None] * np.asarray(weights, np.float32)

    def truth_velocity(self, t: int):
        """The simulator's velocity (Z, Y, X, 3) m/s (x, y, z) at frameset t, or None (real or older takes)."""
        return self.f["truth/velocity"][t] if "truth/velocity" in self.f else None

    def truth_models(self) -> dict:
        """The simulator's true camera models (name -> mrcal.cameramodel); {} for real takes."""
        import io

        import mrcal

        g = self.f.get("truth/cameras")
        return {} if g is None else {n: mrcal.cameramodel(io.StringIO(_text(g[n][()]))) for n in g}

    def close(self):
        self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.close()


def has_part(path, part: str) -> bool:
    """Whether the take at `path` holds `part` (the main part "cameras", "background", ...)."""
    with open_h5(path, "take") as f:
        return part in f or f"parts/{part}" in f
