"""`firerig export density.h5 --format vti|vdb|nrrd|tiff|zarr -o PATH`: the density in the formats volume
tools open (docs/export.md), each with the grid's spacing and origin in metres.

Every format stores the voxel values at voxel centres: origin = the first voxel's centre (x0, y0, z0),
spacing = (dx, dy, dz), both in metres, world frame (z up); the values are rho (dimensionless, see the
density file's `units`). Per-timestep formats write PATH/density_<timestep>.<ext> (timestep = index in
the density file); vti adds PATH/density.pvd (the time series ParaView opens); zarr writes one store
PATH with the (time, z, y, x) array, its coordinates and OME-Zarr 0.5 multiscales metadata.

The output is written beside PATH under a temporary name and renamed into place at the end, so an
interrupted export never leaves a PATH that looks complete.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import xml.etree.ElementTree as ET

import numpy as np

from recon.errors import OptionError, OutputError

from .io import Density, load_density
from .take import InputError

FORMATS = ("vti", "vdb", "nrrd", "tiff", "zarr")
NO_VDB = (
    "vdb: no OpenVDB Python binding installs into this Python (PyPI has no openvdb/pyopenvdb files for "
    "CPython 3.12; Debian's python3-openvdb is built for its Python 3.11): export --format vti (ParaView) "
    "or nrrd instead"
)


def _name(t: int, ext: str) -> str:
    return f"density_{t:05d}.{ext}"


def write_vti(d: Density, out: pathlib.Path) -> None:
    """VTK XML ImageData (.vti, zlib-compressed, point data 'density' at voxel centres) per timestep and
    density.pvd listing them with their times (s)."""
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkIOXML import vtkXMLImageDataWriter

    nz, ny, nx = d.density.shape[1:]
    collection = ET.Element("Collection")
    for t, time, rho in zip(d.timesteps, d.time, d.density):
        image = vtkImageData()
        image.SetDimensions(nx, ny, nz)
        image.SetSpacing(*d.spacing)
        image.SetOrigin(*d.origin)
        values = numpy_to_vtk(np.ascontiguousarray(rho, np.float32).ravel(), deep=True)  # x fastest: VTK order
        values.SetName("density")
        image.GetPointData().SetScalars(values)
        if d.velocity is not None:  # point data 'velocity' (m/s), 3 components x, y, z: ParaView's glyphs
            k = int(np.flatnonzero(d.timesteps == t)[0])
            vec = numpy_to_vtk(np.ascontiguousarray(d.velocity[k], np.float32).reshape(-1, 3), deep=True)
            vec.SetName("velocity")
            image.GetPointData().SetVectors(vec)
        writer = vtkXMLImageDataWriter()
        writer.SetFileName(str(out / _name(int(t), "vti")))
        writer.SetInputData(image)
        writer.SetCompressorTypeToZLib()
        if writer.Write() != 1:
            raise OutputError(f"{out / _name(int(t), 'vti')}: VTK could not write it")
        ET.SubElement(collection, "DataSet", timestep=repr(float(time)), part="0", file=_name(int(t), "vti"))
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    root.append(collection)
    ET.ElementTree(root).write(out / "density.pvd", xml_declaration=True, encoding="utf-8")


def write_nrrd(d: Density, out: pathlib.Path) -> None:
    """NRRD per timestep (pynrrd, gzip): axes x, y, z (x fastest), space directions = spacing, space origin =
    first voxel centre, space units m; a right-handed 3D space (3D Slicer reads it as such)."""
    import nrrd

    for t, time, rho in zip(d.timesteps, d.time, d.density):
        header = {
            "space dimension": 3,
            "space units": ["m", "m", "m"],
            "space origin": np.array(d.origin),
            "space directions": np.diag(d.spacing),
            "kinds": ["domain", "domain", "domain"],
            "labels": ["x", "y", "z"],
            "encoding": "gzip",
            "content": f"firerig density rho (dimensionless), timestep {int(t)}, time {float(time):.6f} s",
        }
        nrrd.write(str(out / _name(int(t), "nrrd")), np.ascontiguousarray(rho, np.float32), header, index_order="C")


def write_tiff(d: Density, out: pathlib.Path) -> None:
    """OME-TIFF (tifffile, zlib) per timestep: a Z stack of (Y, X) float32 planes; PhysicalSizeX/Y/Z in m
    and each plane's PositionX/Y/Z (its first voxel centre) in m."""
    import tifffile

    nz = d.density.shape[1]
    dx, dy, dz = d.spacing
    x0, y0, _ = d.origin
    for t, time, rho in zip(d.timesteps, d.time, d.density):
        meta = {
            "axes": "ZYX",
            "Name": f"firerig density, timestep {int(t)}, time {float(time):.6f} s",
            "PhysicalSizeX": dx,
            "PhysicalSizeXUnit": "m",
            "PhysicalSizeY": dy,
            "PhysicalSizeYUnit": "m",
            "PhysicalSizeZ": dz,
            "PhysicalSizeZUnit": "m",
            "Plane": {
                "PositionX": [x0] * nz,
                "PositionXUnit": ["m"] * nz,
                "PositionY": [y0] * nz,
                "PositionYUnit": ["m"] * nz,
                "PositionZ": [float(z) for z in d.z],
                "PositionZUnit": ["m"] * nz,
            },
        }
        tifffile.imwrite(
            out / _name(int(t), "ome.tif"),
            np.ascontiguousarray(rho, np.float32),
            ome=True,
            metadata=meta,
            compression="zlib",
        )


def write_zarr(d: Density, out: pathlib.Path) -> None:
    """Zarr v3 store: /density (time, z, y, x) float32, one timestep per chunk, with dimension_names (xarray
    opens the store with its coordinates /x /y /z /time), and OME-Zarr 0.5 multiscales on the root
    (napari-ome-zarr): axes t (s), z, y, x (m), scale (dt, dz, dy, dx), translation (t0, z0, y0, x0)."""
    import zarr

    T, nz, ny, nx = d.density.shape
    root = zarr.open_group(str(out), mode="w", zarr_format=3)
    a = root.create_array(
        "density",
        shape=d.density.shape,
        dtype="float32",
        chunks=(1, nz, ny, nx),
        dimension_names=("time", "z", "y", "x"),
    )
    a[...] = d.density
    a.attrs.update(
        units="1",
        long_name="fire density rho (dimensionless)",
        sigma_t=float(d.attrs["sigma_t"]),
        sigma_t_units="1/m",
        description=str(d.attrs["description"]),
    )
    for name, values, unit in (("x", d.x, "m"), ("y", d.y, "m"), ("z", d.z, "m"), ("time", d.time, "s")):
        c = root.create_array(name, shape=values.shape, dtype="float64", dimension_names=(name,))
        c[...] = values
        c.attrs["units"] = unit
    if d.velocity is not None:
        v = root.create_array(
            "velocity",
            shape=d.velocity.shape,
            dtype="float32",
            chunks=(1, nz, ny, nx, 3),
            dimension_names=("time", "z", "y", "x", "component"),
        )
        v[...] = d.velocity
        v.attrs.update(units="m/s", components=["x", "y", "z"], long_name="velocity of the density")
    ts = root.create_array("timestep", shape=(T,), dtype="int64", dimension_names=("time",))
    ts[...] = d.timesteps
    dt = float(np.median(np.diff(d.time))) if T > 1 else 1.0
    (dx, dy, dz), (x0, y0, z0) = d.spacing, d.origin
    root.attrs.update(
        {
            "ome": {
                "version": "0.5",
                "multiscales": [
                    {
                        "name": "density",
                        "axes": [{"name": "t", "type": "time", "unit": "second"}]
                        + [{"name": n, "type": "space", "unit": "meter"} for n in "zyx"],
                        "datasets": [
                            {
                                "path": "density",
                                "coordinateTransformations": [
                                    {"type": "scale", "scale": [dt or 1.0, dz, dy, dx]},
                                    {"type": "translation", "translation": [float(d.time[0]), z0, y0, x0]},
                                ],
                            }
                        ],
                    }
                ],
            },
            "provenance": json.dumps(d.attrs["provenance"], sort_keys=True),
        }
    )


WRITERS = {"vti": write_vti, "nrrd": write_nrrd, "tiff": write_tiff, "zarr": write_zarr}


def export(density_path, fmt: str, out, timesteps: slice | None = None, force: bool = False) -> list[str]:
    """Export the stored timesteps (or `timesteps` of them) of a density file; returns the files written."""
    if fmt not in FORMATS:
        raise OptionError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if fmt == "vdb":
        raise OptionError(NO_VDB)
    out = pathlib.Path(out)
    if out.exists() and out.resolve() == pathlib.Path(density_path).resolve():
        raise InputError(f"{out}: the output is the input")
    if out.exists() and not force:
        raise InputError(f"{out}: exists (rerun with --force to replace it)")
    d = load_density(density_path, timesteps)
    tmp = out.with_name(f".{out.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        WRITERS[fmt](d, tmp)
        if out.exists():
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return sorted(str(p) for p in out.rglob("*") if p.is_file() and fmt != "zarr") or [str(out)]


def cmd_export(args) -> int:
    files = export(args.density, args.format, args.output, args.timesteps, args.force)
    what = "one Zarr store" if args.format == "zarr" else f"{len(files)} file{'s' * (len(files) > 1)}"
    print(f"export: wrote {args.format} to {args.output} ({what})")
    return 0


def register(sub) -> None:
    from .cli import _timesteps

    p = sub.add_parser("export", help="export a density file to VTK (.vti/.pvd), NRRD, OME-TIFF or Zarr")
    p.add_argument("density")
    p.add_argument(
        "--format",
        required=True,
        choices=FORMATS,
        help="vti (ParaView), nrrd (3D Slicer), tiff (OME-TIFF: Fiji, napari), zarr (napari, xarray); "
        "vdb (Blender, Houdini) needs an OpenVDB binding, absent here",
    )
    p.add_argument(
        "-o", "--output", required=True, help="folder of per-timestep files (vti, nrrd, tiff) or the .zarr store"
    )
    p.add_argument("--timesteps", type=_timesteps, default=None, help="A:B or N, of the stored timesteps")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p.set_defaults(func=cmd_export)
