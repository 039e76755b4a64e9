"""The density-sequence file written by `firerig reconstruct` (layout in README.md).

    /density      [T, Z, Y, X] float32, one timestep per chunk, compressed; NXdata (signal, axes)
    /x /y /z      voxel-centre coordinates, m          /time   [T] s from the take's first frameset
    /blobs/centres [M, 3] (x, y, z) m   /blobs/sigma [M] m   /blobs/weight [M]   /blobs/offsets [T + 1]
    /quality/<figure> [T] per timestep (seconds, input_rmse, heldout_rel_rmse, density_nrmse, ...)
    /             attrs: provenance (inputs, their sha256, parameters, software version), complete
"""
from __future__ import annotations

import hashlib
import json

import h5py
import hdf5plugin
import numpy as np

from capture.recording import software_version
from recon.geometry import Volume


def sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class DensityWriter:
    """Creates the file for T timesteps; write(t, ...) fills timestep t; close() marks it complete."""

    QUALITY = ("seconds", "input_rmse", "heldout_rel_rmse", "density_nrmse")

    def __init__(self, path, volume: Volume, times_s, provenance: dict):
        self.path = str(path)
        self.f = f = h5py.File(self.path, "w")
        T = len(times_s)
        nz, ny, nx = volume.shape
        f.attrs.update(software_version=software_version(), complete=False,
                       provenance=json.dumps(provenance, sort_keys=True))
        d = f.create_dataset("density", shape=(T, nz, ny, nx), dtype=np.float32, chunks=(1, nz, ny, nx),
                             fillvalue=np.nan, **hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE))
        d.attrs.update(units="density (sigma_t * rho / sigma_t)", long_name="fire density")
        f.attrs.update(NX_class="NXdata", signal="density", axes=["time", "z", "y", "x"])  # NeXus: root is the plot
        for name, values, unit in (("x", volume.axis("x"), "m"), ("y", volume.axis("y"), "m"),
                                   ("z", volume.axis("z"), "m"), ("time", np.asarray(times_s, float), "s")):
            f.create_dataset(name, data=values).attrs["units"] = unit
        q = f.create_group("quality")
        for key in self.QUALITY:
            q.create_dataset(key, shape=(T,), dtype=np.float64, fillvalue=np.nan)
        self.blobs = []

    def write(self, t: int, density, blobs_xyz_sigma_weight, quality: dict) -> None:
        self.f["density"][t] = density
        for key, v in quality.items():
            self.f["quality"][key][t] = v
        self.blobs.append((t, blobs_xyz_sigma_weight))

    def close(self) -> None:
        g = self.f.create_group("blobs")
        parts = [b for _, b in sorted(self.blobs, key=lambda x: x[0])]
        sizes = [len(p[1]) for p in parts]
        g["offsets"] = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        g["centres"] = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, 3))
        g["sigma"] = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0)
        g["weight"] = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0)
        self.f.attrs["complete"] = True
        self.f.close()


def reconstruction_blobs(rec):
    """All blobs of a recon.Reconstruction as (centres (M, 3), sigma (M,), weight (M,))."""
    c = np.concatenate([np.column_stack([s.centres, np.full(len(s.centres), s.z)]) for s in rec.slices])
    return c, np.concatenate([s.sigmas for s in rec.slices]), np.concatenate([s.weights for s in rec.slices])
