"""The density-sequence file, both ways: DensityWriter (resumable, for `firerig process`) and DensityFile
(the one reader). The only code that spells the file's dataset paths.

    /density      [T, Z, Y, X] float32 rho (units "1"), or [T, Z, Y, X, C] for colour (attrs channels: the
                  C names), one timestep per chunk, Blosc-LZ4 unless compress=False
    /velocity     [T, Z, Y, X, 3] float32 m/s (x, y, z components), space-time reconstructions only
    /gains        [T, V] photometric gain per input view (attrs cameras), space-time reconstructions only
    /x /y /z      voxel-centre coordinates, m          /time   [T] s from the take's first frameset
    /done         [T] bool: timestep t is stored (set, and flushed, only after its data is)
    /blobs/centres [M, 3] (x, y, z) m   /blobs/sigma [M] m   /blobs/weight [M] or [M, C]   /blobs/offsets [T + 1]
    /quality/<figure> [T] per timestep (QUALITY; NaN until done)
    /             attrs: provenance (JSON: inputs, their sha256, parameters), software_version, complete,
                  layout "firerig-density", layout_version, take_id, take_sha256, calibration_sha256

Layout versions: 1 (no attribute; before 2026-12-18: grey only), 2 (a channel axis for colour, the take's
identity, Fletcher-32 checksums on every chunk). DensityFile reads 1..2 and refuses newer files in one line.

The writer works in SWMR mode, so a killed run leaves a consistent file whose stored timesteps are those
in /done (always a prefix: timesteps are stored in order). HDF5 cannot reopen a killed writer's file for
writing, so resuming copies the stored timesteps into a fresh file that then replaces it.
"""

from __future__ import annotations

import json
import os

import h5py
import hdf5plugin
import numpy as np

from capture.h5io import open_h5 as _open_h5
from capture.recording import CHECKSUM, check_version, software_version
from capture.recording import file_sha256 as sha256  # noqa: F401 (re-exported)
from recon.errors import InputError
from recon.geometry import Volume

QUALITY = (
    "seconds",
    "task_seconds",
    "input_rmse",
    "input_rmse_dn",
    "heldout_rel_rmse",
    "density_nrmse",
    "velocity_rel_rmse",
    "n_blobs",
)
FINGERPRINT = ("take_sha256", "camera_sha256", "parameters", "timesteps", "shape")  # must match to resume
BLOBS = ("centres", "sigma", "weight")
LAYOUT = "firerig-density"
LAYOUT_VERSION = 2
GREY = ["grey"]
RGB = ["red", "green", "blue"]
DENSITY_UNITS = (
    "rho, dimensionless: sigma_t * rho is the extinction coefficient in 1/m (thesis Eq. 5.2), with "
    "sigma_t (attribute, 1/m) the rig's [scene] value or 1 by default, when rho itself is in 1/m"
)


def open_h5(path, what: str = "HDF5 file") -> h5py.File:
    """Open any HDF5 file for reading, also one whose SWMR writer is running or was killed (capture.h5io:
    bounded time, InputError for a missing, truncated or damaged file)."""
    return _open_h5(path, what)


def is_density(f: h5py.File) -> bool:
    """Whether `f` is a density file (its layout present); InputError when it is one but malformed."""
    if not (all(k in f for k in ("density", "done", "blobs/offsets")) and "provenance" in f.attrs):
        return False
    check_density(f)
    return True


def check_density(f: h5py.File) -> None:
    """Shapes, dtypes and provenance of a density file (layout above); InputError naming what is wrong."""
    path = f.filename

    def bad(what):
        raise InputError(f"{path}: not a valid firerig density file: {what}")

    d = f["density"]
    if not isinstance(d, h5py.Dataset) or d.ndim not in (4, 5) or d.dtype != np.float32 or min(d.shape[1:]) < 1:
        bad(f"/density must be float32 [T, Z, Y, X(, C)], got {getattr(d, 'dtype', '?')} {getattr(d, 'shape', '?')}")
    T, nz, ny, nx = d.shape[:4]
    want = {"done": (T,), "blobs/offsets": (T + 1,), "x": (nx,), "y": (ny,), "z": (nz,), "time": (T,)}
    for key, shape in want.items():
        if key not in f or not isinstance(f[key], h5py.Dataset) or f[key].shape != shape:
            bad(
                f"/{key} must have shape {shape} (from /density {d.shape}), got "
                f"{f[key].shape if key in f and isinstance(f[key], h5py.Dataset) else 'nothing'}"
            )
    for key in "xyz":
        a = f[key][()]
        if not np.all(np.isfinite(a)) or len(a) > 1 and np.any(np.diff(a) <= 0):
            bad(f"/{key} must be finite and increasing")
    offsets = f["blobs/offsets"][()]
    done = f["done"][()].astype(bool)
    if (
        not np.issubdtype(offsets.dtype, np.integer)
        or np.any(np.diff(offsets[: int(done.sum()) + 1]) < 0)
        or offsets.min(initial=0) < 0
    ):
        bad("/blobs/offsets must be non-decreasing integers")
    for name in BLOBS:
        if f"blobs/{name}" not in f:
            bad(f"/blobs/{name} is missing")
    if "quality" in f and any(f["quality"][k].shape != (T,) for k in f["quality"]):
        bad(f"every /quality dataset must have shape ({T},)")
    try:
        prov = json.loads(f.attrs["provenance"])
        ts = prov["timesteps"]
        ok = isinstance(prov["parameters"], dict) and len(ts) == 2 and all(isinstance(v, int) for v in ts)
    except (ValueError, TypeError, KeyError):
        ok = False
    if not ok:
        bad("the provenance attribute is not the JSON that firerig process writes")


def volume_of(f: h5py.File) -> Volume:
    """The box and grid of a density file, from its voxel-centre axes."""
    axes = [f[a][()] for a in "xyz"]
    half = [(a[-1] - a[0]) / (len(a) - 1) / 2 if len(a) > 1 else None for a in axes]
    if None in half:
        raise InputError(f"{f.filename}: an axis has a single voxel; its extent is unknown")
    return Volume(
        tuple(a[0] - h for a, h in zip(axes, half)),
        tuple(a[-1] + h for a, h in zip(axes, half)),
        f["density"].shape[1:4],
    )


def read_figures(f: h5py.File) -> list[dict]:
    """The finite quality figures of every stored timestep, one dict each."""
    done = np.flatnonzero(f["done"][()])
    cols = {k: f["quality"][k][()] for k in f["quality"]}
    return [{k: float(v[t]) for k, v in cols.items() if np.isfinite(v[t])} for t in done]


class DensityFile:
    """A density file open for reading (layout above, versions 1..LAYOUT_VERSION): the one reader.

    Refuses (InputError, one line) a file that is not a density file, one of a newer layout, and with
    complete=True one whose writer has not finished. Attributes: path, version, provenance (dict),
    parameters (dict), channels (names; ["grey"] for one), n_timesteps T, stored (indices of the stored
    timesteps), times (T,) s, volume (recon.Volume), sigma_t (1/m), complete.
    """

    def __init__(self, path, complete: bool = False):
        self.path = str(path)
        self.f = f = open_h5(self.path, "density file")
        try:
            if not is_density(f):
                raise InputError(f"{path}: not a firerig density file")
            self.version = check_version(f, path, LAYOUT, LAYOUT_VERSION)
            self.complete = bool(f.attrs.get("complete", False))
            if complete and not self.complete:
                raise InputError(f"{path}: not a complete firerig density file (its process run did not finish)")
            self.provenance = json.loads(f.attrs["provenance"])
            self.parameters = self.provenance["parameters"]
            d = f["density"]
            self.channels = [str(c) for c in d.attrs.get("channels", GREY)] if d.ndim == 5 else list(GREY)
            self.n_timesteps = int(d.shape[0])
            self.stored = np.flatnonzero(f["done"][()])
            self.times = f["time"][()]
            self.volume = volume_of(f)
            self.sigma_t = float(d.attrs.get("sigma_t", self.parameters.get("sigma_t", 1.0)))
        except BaseException:
            f.close()
            raise

    @property
    def colour(self) -> bool:
        return len(self.channels) > 1

    def channel_index(self, name: str | None) -> int | None:
        """The index of channel `name` (None: all channels); InputError naming the file's channels."""
        if name is None:
            return None
        if name not in self.channels:
            raise InputError(f"{self.path}: no channel {name!r} (it holds {', '.join(self.channels)})")
        return self.channels.index(name)

    def density(self, t: int, channel: str | None = None) -> np.ndarray:
        """rho of timestep t: (Z, Y, X) float32, or (Z, Y, X, C) for colour unless one `channel` is named."""
        if not 0 <= t < self.n_timesteps:
            raise InputError(f"{self.path}: timestep {t} out of range (the file has {self.n_timesteps})")
        rho = self.f["density"][t]
        c = self.channel_index(channel)
        return rho if c is None or rho.ndim == 3 else rho[..., c]

    @property
    def has_velocity(self) -> bool:
        return "velocity" in self.f

    def velocity(self, t: int) -> np.ndarray | None:
        """(Z, Y, X, 3) m/s (x, y, z) of timestep t, or None for a file without velocity."""
        return self.f["velocity"][t] if self.has_velocity else None

    def gains(self) -> tuple[list[str], np.ndarray] | None:
        """(input camera names, (T, V) gains) of a space-time file, or None."""
        if "gains" not in self.f:
            return None
        g = self.f["gains"]
        return [str(n) for n in g.attrs["cameras"]], g[()]

    def quality(self) -> dict[str, np.ndarray]:
        """figure name -> (T,) values, NaN where not stored."""
        done = self.f["done"][()].astype(bool)
        return {k: np.where(done, v[()], np.nan) for k, v in self.f["quality"].items()}

    def figures(self) -> list[dict]:
        """The finite quality figures of every stored timestep, one dict each."""
        return read_figures(self.f)

    def blobs(self, t: int) -> tuple[np.ndarray, ...]:
        """(centres (M, 3) m, sigma (M,) m, weight (M,) or (M, C)) of timestep t; M = 0 for voxel methods."""
        o = self.f["blobs/offsets"]
        rows = slice(int(o[t]), int(o[t + 1]))
        return tuple(self.f["blobs"][b][rows] for b in BLOBS)

    def density_attrs(self) -> dict:
        """The /density attributes (units, long_name, sigma_t, description, channels)."""
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in self.f["density"].attrs.items()}
        attrs.setdefault("description", DENSITY_UNITS)
        attrs.setdefault("sigma_t", self.sigma_t)
        return attrs

    def identity(self) -> dict:
        """What the file was made from: take_id ("" before layout 2), take_sha256, camera_sha256 (name -> hex)."""
        p = self.provenance
        return {
            "take_id": p.get("take_id", ""),
            "take_sha256": p.get("take_sha256", ""),
            "camera_sha256": p.get("camera_sha256", {}),
        }

    def close(self) -> None:
        self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.close()


def reconstruction_blobs(rec):
    """All blobs of a recon.Reconstruction as (centres (M, 3), sigma (M,), weight (M,))."""
    c = np.concatenate([np.column_stack([s.centres, np.full(len(s.centres), s.z)]) for s in rec.slices])
    return c, np.concatenate([s.sigmas for s in rec.slices]), np.concatenate([s.weights for s in rec.slices])


class DensityWriter:
    """The file of len(times_s) timesteps at `path`, created or resumed (same FINGERPRINT, unless force).

    `todo` lists the timesteps still to compute; commit() takes results in any order and stores them in
    order; close() marks the file complete once every timestep is stored.
    """

    def __init__(self, path, volume: Volume, times_s, provenance: dict, force: bool = False, compress: bool = True):
        self.path, self.compress = str(path), compress
        self.provenance = json.loads(json.dumps(provenance, sort_keys=True))
        T = len(times_s)
        self.times = list(times_s)
        old = None if force or not os.path.exists(self.path) else self._resumable()
        self.f: h5py.File | None = None
        self.todo: list[int] = []
        self._pending: dict[int, tuple] = {}
        if old is not None and old.attrs.get("complete", False):
            old.close()
            self.resumed = T  # nothing left to do
            return
        target = self.path + ".resume" if old is not None else self.path
        self.f = self._create(target, volume, times_s)
        # what _store writes, looked up once: h5py's lookup costs 0.1-0.2 ms, and a timestep writes 18 datasets
        names = ["density", "done", "blobs/offsets", "velocity", "gains"] + [f"quality/{k}" for k in QUALITY]
        self._datasets: dict[str, h5py.Dataset] = {n: self.f[n] for n in names if n in self.f}
        self.resumed = 0
        if old is not None:
            with old:
                self.resumed = self._copy_stored(old)
            os.replace(target, self.path)
        self.f.swmr_mode = True
        self.todo = list(range(self.resumed, T))

    def _resumable(self) -> h5py.File:
        """The existing file, open, if it can be resumed; refuses one made from other inputs."""
        hint = "; rerun with --force to start over"
        try:
            old = open_h5(self.path)
        except InputError:
            raise InputError(f"{self.path}: exists and is not a readable HDF5 file{hint}") from None
        if not is_density(old):
            old.close()
            raise InputError(f"{self.path}: exists and is not a resumable firerig density file{hint}")
        prev = json.loads(old.attrs["provenance"])
        changed = [k for k in FINGERPRINT if prev.get(k) != self.provenance.get(k)]
        if changed:
            old.close()
            raise InputError(f"{self.path}: was made with different {', '.join(changed)}{hint}")
        return old

    def _create(self, path, volume: Volume, times_s) -> h5py.File:
        f = h5py.File(path, "w", libver="latest")
        T, (nz, ny, nx) = len(times_s), volume.shape
        prov = self.provenance
        channels = list(prov.get("channels", GREY))
        f.attrs.update(
            software_version=software_version(),
            complete=False,
            provenance=json.dumps(prov, sort_keys=True),
            layout=LAYOUT,
            layout_version=LAYOUT_VERSION,
            take_id=str(prov.get("take_id", "")),
            take_sha256=str(prov.get("take_sha256", "")),
            calibration_sha256=json.dumps(prov.get("camera_sha256", {}), sort_keys=True),
            NX_class="NXdata",
            signal="density",
            axes=["time", "z", "y", "x"] + (["channel"] if len(channels) > 1 else []),
        )  # NeXus: root is the plot
        blosc: dict = hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE) if self.compress else {}
        space = (nz, ny, nx) + ((len(channels),) if len(channels) > 1 else ())
        d = f.create_dataset(
            "density", shape=(T, *space), dtype=np.float32, chunks=(1, *space), fillvalue=np.nan, **blosc, **CHECKSUM
        )
        d.attrs["channels"] = channels
        sigma_t = float(self.provenance.get("parameters", {}).get("sigma_t", 1.0))
        d.attrs.update(
            units="1",
            long_name="fire density rho (dimensionless)",
            sigma_t=sigma_t,
            sigma_t_units="1/m",
            description=DENSITY_UNITS,
        )
        for name, values, unit in (
            ("x", volume.axis("x"), "m"),
            ("y", volume.axis("y"), "m"),
            ("z", volume.axis("z"), "m"),
            ("time", np.asarray(times_s, float), "s"),
        ):
            f.create_dataset(name, data=values).attrs["units"] = unit
        if self.provenance.get("velocity"):
            v = f.create_dataset(
                "velocity",
                shape=(T, nz, ny, nx, 3),
                dtype=np.float32,
                chunks=(1, nz, ny, nx, 3),
                fillvalue=np.nan,
                **blosc,
                **CHECKSUM,
            )
            v.attrs.update(units="m/s", components=["x", "y", "z"], long_name="velocity of the density (transport)")
        cameras = list(self.provenance.get("cameras", []))
        if self.provenance.get("velocity") and cameras:
            g = f.create_dataset("gains", shape=(T, len(cameras)), dtype=np.float64, fillvalue=np.nan, **CHECKSUM)
            g.attrs.update(cameras=cameras, units="1", long_name="photometric gain per input view (geometric mean 1)")
        f.create_dataset("done", shape=(T,), dtype=bool, chunks=(min(T, 4096),), **CHECKSUM)
        for key in QUALITY:
            f.create_dataset(
                f"quality/{key}", shape=(T,), dtype=np.float64, fillvalue=np.nan, chunks=(min(T, 4096),), **CHECKSUM
            )
        f.create_dataset("blobs/offsets", shape=(T + 1,), dtype=np.int64, chunks=(min(T + 1, 4096),), **CHECKSUM)
        for name, shape in zip(BLOBS, ((3,), (), () if len(channels) == 1 else (len(channels),))):
            f.create_dataset(
                f"blobs/{name}",
                shape=(0, *shape),
                maxshape=(None, *shape),
                dtype=np.float64,
                chunks=(65536, *shape),
                **hdf5plugin.Blosc(cname="lz4", clevel=5),
                **CHECKSUM,
            )
        return f

    def _copy_stored(self, old: h5py.File) -> int:
        """Store the old file's stored timesteps (a prefix of /done) again; returns their count."""
        done = old["done"][()]
        n = len(done) if done.all() else int(np.argmin(done))
        offsets = old["blobs/offsets"][()]
        cameras = list(self.provenance.get("cameras", []))
        for t in range(n):
            rows = slice(offsets[t], offsets[t + 1])
            extra = {}
            if "velocity" in old:
                extra["velocity"] = old["velocity"][t]
            if "gains" in old:
                extra["gains"] = dict(zip(cameras, old["gains"][t]))
            self._store(
                t,
                old["density"][t],
                [old["blobs"][b][rows] for b in BLOBS],
                {k: old["quality"][k][t] for k in QUALITY if k in old["quality"]},
                **extra,
            )
        return n

    def _store(self, t: int, density, blobs, quality: dict, velocity=None, gains: dict | None = None) -> None:
        f, ds = self.f, self._datasets
        assert f is not None  # only called between _create and close
        ds["density"][t] = density
        if velocity is not None and "velocity" in ds:
            ds["velocity"][t] = velocity
        if gains and "gains" in ds:
            ds["gains"][t] = [gains.get(n, np.nan) for n in ds["gains"].attrs["cameras"]]
        for key in QUALITY:
            ds[f"quality/{key}"][t] = quality.get(key, np.nan)
        a = int(ds["blobs/offsets"][t])
        b = a + len(blobs[0])
        for name, values in zip(BLOBS, blobs if b > a else ()):  # voxel methods: no blobs
            blob = f["blobs"][name]
            blob.resize(b, axis=0)
            blob[a:b] = values
        ds["blobs/offsets"][t + 1] = b
        f.flush()  # the data first, then the flag that says it is there
        ds["done"][t] = True
        f.flush()

    def commit(self, t: int, density, blobs, quality: dict, **extra) -> list[tuple[int, dict]]:
        """Accept timestep t's result (extra: velocity (Z, Y, X, 3) m/s, gains name -> float); store every
        result now in order; returns (t, quality) stored."""
        self._pending[t] = (density, blobs, quality, extra)
        stored = []
        while self.todo and self.todo[0] in self._pending:
            t0 = self.todo.pop(0)
            d, b, q, x = self._pending.pop(t0)
            self._store(t0, d, b, q, **x)
            stored.append((t0, q))
        return stored

    def close(self) -> bool:
        """Close; marks the file complete when every timestep is stored. Returns whether it is."""
        if self.f is None:
            return True
        complete = not self.todo
        self.f.close()
        self.f = None
        if complete:
            with h5py.File(self.path, "r+") as f:
                f.attrs["complete"] = True
        return complete


def check_identity(d: DensityFile, take_path=None, cameras_dir=None, force: bool = False) -> None:
    """Refuse (InputError) a take or camera-model folder that is not the one density file `d` was made from:
    the take by its take_id (layout 2 takes) or else its sha256, the models by their sha256. With force, a
    warning says what was skipped instead."""
    import warnings

    from capture.recording import Take

    problems = []
    want = d.identity()
    if take_path is not None:
        with Take(take_path) as take:
            take_id = take.take_id
        if want["take_id"] and take_id:
            same = want["take_id"] == take_id
        else:
            same = sha256(take_path) == want["take_sha256"]
        if not same:
            problems.append(f"{take_path} is not the take {d.path} was made from ({d.provenance.get('take')})")
    if cameras_dir is not None:
        changed = [
            n
            for n, h in want["camera_sha256"].items()
            if not os.path.exists(p := os.path.join(cameras_dir, f"{n}.cameramodel")) or sha256(p) != h
        ]
        if changed:
            problems.append(f"the models of {', '.join(changed)} in {cameras_dir} are not those {d.path} was made with")
    if problems and not force:
        raise InputError("; ".join(problems) + " (--force uses them anyway)")
    for p in problems:
        warnings.warn(f"--force: {p}; used anyway", stacklevel=2)
