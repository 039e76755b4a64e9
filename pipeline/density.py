"""The density-sequence file written by `firerig process` (layout in README.md) and its resumable writer.

    /density      [T, Z, Y, X] float32 rho (units "1"), one timestep per chunk, Blosc-LZ4 unless compress=False
    /x /y /z      voxel-centre coordinates, m          /time   [T] s from the take's first frameset
    /done         [T] bool: timestep t is stored (set, and flushed, only after its data is)
    /blobs/centres [M, 3] (x, y, z) m   /blobs/sigma [M] m   /blobs/weight [M]   /blobs/offsets [T + 1]
    /quality/<figure> [T] per timestep (QUALITY; NaN until done)
    /             attrs: provenance (JSON: inputs, their sha256, parameters), software_version, complete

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
from capture.recording import file_sha256 as sha256  # noqa: F401 (re-exported)
from capture.recording import software_version
from recon.geometry import Volume

from .take import InputError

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
    if not isinstance(d, h5py.Dataset) or d.ndim != 4 or d.dtype != np.float32 or min(d.shape[1:]) < 1:
        bad(f"/density must be float32 [T, Z, Y, X], got {getattr(d, 'dtype', '?')} {getattr(d, 'shape', '?')}")
    T, nz, ny, nx = d.shape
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
        f["density"].shape[1:],
    )


def read_figures(f: h5py.File) -> list[dict]:
    """The finite quality figures of every stored timestep, one dict each."""
    done = np.flatnonzero(f["done"][()])
    cols = {k: f["quality"][k][()] for k in f["quality"]}
    return [{k: float(v[t]) for k, v in cols.items() if np.isfinite(v[t])} for t in done]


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
        f.attrs.update(
            software_version=software_version(),
            complete=False,
            provenance=json.dumps(self.provenance, sort_keys=True),
            NX_class="NXdata",
            signal="density",
            axes=["time", "z", "y", "x"],
        )  # NeXus: root is the plot
        d = f.create_dataset(
            "density",
            shape=(T, nz, ny, nx),
            dtype=np.float32,
            chunks=(1, nz, ny, nx),
            fillvalue=np.nan,
            **(hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE) if self.compress else {}),
        )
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
                **(hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE) if self.compress else {}),
            )
            v.attrs.update(units="m/s", components=["x", "y", "z"], long_name="velocity of the density (transport)")
        cameras = list(self.provenance.get("cameras", []))
        if self.provenance.get("velocity") and cameras:
            g = f.create_dataset("gains", shape=(T, len(cameras)), dtype=np.float64, fillvalue=np.nan)
            g.attrs.update(cameras=cameras, units="1", long_name="photometric gain per input view (geometric mean 1)")
        f.create_dataset("done", shape=(T,), dtype=bool, chunks=(min(T, 4096),))
        for key in QUALITY:
            f.create_dataset(f"quality/{key}", shape=(T,), dtype=np.float64, fillvalue=np.nan, chunks=(min(T, 4096),))
        f.create_dataset("blobs/offsets", shape=(T + 1,), dtype=np.int64, chunks=(min(T + 1, 4096),))
        for name, shape in zip(BLOBS, ((3,), (), ())):
            f.create_dataset(
                f"blobs/{name}",
                shape=(0, *shape),
                maxshape=(None, *shape),
                dtype=np.float64,
                chunks=(65536, *shape),
                **hdf5plugin.Blosc(cname="lz4", clevel=5),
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
        f = self.f
        assert f is not None  # only called between _create and close
        f["density"][t] = density
        if velocity is not None and "velocity" in f:
            f["velocity"][t] = velocity
        if gains and "gains" in f:
            f["gains"][t] = [gains.get(n, np.nan) for n in f["gains"].attrs["cameras"]]
        for key in QUALITY:
            f["quality"][key][t] = quality.get(key, np.nan)
        a = int(f["blobs/offsets"][t])
        b = a + len(blobs[0])
        for name, values in zip(BLOBS, blobs):
            ds = f["blobs"][name]
            ds.resize(b, axis=0)
            ds[a:b] = values
        f["blobs/offsets"][t + 1] = b
        f.flush()  # the data first, then the flag that says it is there
        f["done"][t] = True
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
