"""Python helpers for takes and density files (documented in docs/export.md).

images, cameras, volume = load_frameset("take.h5", "cameras/", t=0)
result = recon.reconstruct(images, cameras, volume, **scene_options("take.h5"))

rho = open_density("density.h5")          # xarray.DataArray (time, z, y, x), coordinates in m and s
d = load_density("density.h5")            # the same as plain numpy arrays (Density)
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np

from calib.formats import load_camera_models
from capture.recording import Take
from recon.errors import InputError
from recon.geometry import Volume

from .density import DensityFile
from .reconstruct import backgrounds_used, check_models, scene_parameters


def load_frameset(take_path, cameras_dir, t: int = 0, holdout: bool = False) -> tuple[dict, dict, Volume]:
    """Frameset t of a take as (images, cameras, volume), ready for recon.reconstruct.

    images: name -> (H, W) array as recorded (uint8/uint16), the input cameras present in frameset t
    (and the held-out ones too when holdout=True); cameras: the same names -> mrcal.cameramodel from
    `cameras_dir` (world frame, metres, z up); volume: the take's reconstruction box (recon.Volume).
    """
    models = load_camera_models(cameras_dir)
    with Take(take_path) as take:
        names = check_models(take, models, cameras_dir)
        if holdout:
            names = names + [h for h in take.holdout_cameras() if h in models]
        images = take.images(t, names)
        return images, {n: models[n] for n in images}, take.volume()


def scene_options(take_path, names=None) -> dict:
    """The recon.reconstruct keywords `firerig process` derives from a take: I_inf, sigma_t (the rig's
    [scene] table, where present) and background (the mean of the take's empty-scene frames per camera
    where it has them, Eq. 5.6; else the [scene] scalar). names: the cameras (default: the inputs)."""
    with Take(take_path) as take:
        opts = scene_parameters(take)
        names = list(names) if names is not None else take.input_cameras()
        if any(take.background(n) is not None for n in names):
            opts["background"] = backgrounds_used(take, names, opts.get("background", 0.0))
        return opts


@dataclasses.dataclass
class Density:
    """A density sequence as arrays. density: (T, Z, Y, X) float32, (T, Z, Y, X, C) for colour (rho,
    dimensionless; see `units`);
    x, y, z: voxel-centre coordinates (m); time: (T,) s from the take's first frameset; timesteps: the
    indices of these T timesteps in the file; spacing, origin: (dx, dy, dz) and the first voxel centre
    (x0, y0, z0), m; volume: the box; attrs: units, sigma_t and the provenance (dict)."""

    density: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    time: np.ndarray
    timesteps: np.ndarray
    volume: Volume
    attrs: dict
    velocity: np.ndarray | None = None  # (T, Z, Y, X, 3) m/s, components x, y, z; None when not stored
    channels: list = dataclasses.field(default_factory=lambda: ["grey"])  # density (T, Z, Y, X, C) when > 1

    @property
    def spacing(self) -> tuple[float, float, float]:
        dx, dy, dz = (float((a[-1] - a[0]) / (len(a) - 1)) for a in (self.x, self.y, self.z))
        return dx, dy, dz

    @property
    def origin(self) -> tuple[float, float, float]:
        return (float(self.x[0]), float(self.y[0]), float(self.z[0]))


def load_density(path, timesteps: slice | None = None) -> Density:
    """The stored timesteps (optionally a slice of them) of a firerig density file, as arrays."""
    with DensityFile(path) as f:
        stored = f.stored[timesteps or slice(None)]
        if len(stored) == 0:
            raise InputError(f"{path}: no stored timesteps in the requested range")
        attrs: dict[str, Any] = f.density_attrs()
        attrs["provenance"] = f.provenance
        velocity = np.stack([f.velocity(int(t)) for t in stored]) if f.has_velocity else None
        return Density(
            np.stack([f.density(int(t)) for t in stored]),
            f.volume.axis("x"),
            f.volume.axis("y"),
            f.volume.axis("z"),
            f.times[stored],
            stored,
            f.volume,
            attrs,
            velocity,
            f.channels,
        )


def open_density(path, timesteps: slice | None = None):
    """The density as an xarray.DataArray named 'density', dims (time, z, y, x) (and channel for colour),
    coordinates x, y, z (m, voxel centres), time (s), timestep (index in the file) and channel (names);
    attrs: units, sigma_t, description and provenance (JSON text)."""
    import xarray as xr

    d = load_density(path, timesteps)
    attrs = {k: v for k, v in d.attrs.items() if k not in ("provenance", "channels")}
    attrs["provenance"] = json.dumps(d.attrs["provenance"], sort_keys=True)
    coords: dict[str, tuple] = {
        "time": ("time", d.time, {"units": "s"}),
        "timestep": ("time", d.timesteps),
        "z": ("z", d.z, {"units": "m"}),
        "y": ("y", d.y, {"units": "m"}),
        "x": ("x", d.x, {"units": "m"}),
    }
    dims: tuple[str, ...] = ("time", "z", "y", "x")
    if d.density.ndim == 5:
        dims, coords["channel"] = dims + ("channel",), ("channel", list(d.channels))
    return xr.DataArray(d.density, dims=dims, coords=coords, name="density", attrs=attrs)
