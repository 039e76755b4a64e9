"""`firerig export density.h5 --format vti|xdmf|nrrd|tiff|zarr|vdb -o PATH`: the density in the formats volume
tools open as they are (docs/export.md), each with the grid's spacing and origin in metres.

Every format stores the voxel values at voxel centres: origin = the first voxel's centre (x0, y0, z0),
spacing = (dx, dy, dz), both in metres, world frame (z up); the values are rho (dimensionless; sigma_t * rho
is the extinction in 1/m), and every format carries the units, sigma_t and the box (METADATA). A colour
density has C channels: components of one array (vti, xdmf), a list axis (nrrd), a C axis (tiff), a channel
dimension (zarr).

- vti: PATH/density_<timestep>.vti per timestep, PATH/density.pvd (the time series ParaView opens) and
  PATH/rig.vtp (the box and each camera's centre, axis and view frustum, VTK polydata).
- xdmf: PATH/density.xmf and the uncompressed PATH/density.h5 it points into (ParaView's XDMF reader cannot
  decode the density file's Blosc chunks), plus rig.vtp.
- nrrd: PATH/density_<timestep>.nrrd (3D Slicer).
- tiff: PATH/density.ome.tif, one OME-TIFF of axes TZYX (TZCYX for colour), PhysicalSize and TimeIncrement.
- zarr: the store PATH: OME-Zarr 0.5 with three multiscale levels (2x box-filtered), consolidated metadata,
  dimension names and coordinate arrays (xarray opens it without warnings).

The output is written beside PATH under a temporary name and renamed into place at the end, so an
interrupted export never leaves a PATH that looks complete.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import warnings
import xml.etree.ElementTree as ET
from typing import Any

import numpy as np

from capture.safeio import check_replaced
from recon.errors import InputError, OptionError, OutputError

from .io import Density, load_density

FORMATS = ("vti", "xdmf", "nrrd", "tiff", "zarr", "vdb")
NO_VDB = (
    "vdb: no OpenVDB binding installs into this Python 3.12 (PyPI: bpy 5.2.3 has no cp312 wheel, pyopenvdb 0.1.4 "
    "no installable file, no openvdb package; Debian's python3-openvdb 10.0.1 is built for Python 3.11): "
    "export --format vti or xdmf (ParaView; Blender imports them through its VTK add-ons) or nrrd instead"
)
LEVELS = 3  # OME-Zarr multiscale levels: full, 1/2, 1/4 of the grid


def metadata(d: Density) -> dict:
    """What every export carries: units, sigma_t (1/m), the box (m), channels, description, provenance."""
    lo, hi = d.volume.lo, d.volume.hi
    return {
        "units": "1",
        "quantity": "fire density rho (dimensionless)",
        "sigma_t": float(d.attrs["sigma_t"]),
        "sigma_t_units": "1/m",
        "box_min_m": [float(v) for v in lo],
        "box_max_m": [float(v) for v in hi],
        "length_units": "m",
        "time_units": "s",
        "channels": list(d.channels),
        "description": str(d.attrs["description"]),
        "provenance": json.dumps(d.attrs["provenance"], sort_keys=True),
    }


def _name(t: int, ext: str) -> str:
    return f"density_{t:05d}.{ext}"


def _components(rho: np.ndarray) -> np.ndarray:
    """(Z, Y, X) -> (N,) or (Z, Y, X, C) -> (N, C), x fastest (VTK's point order)."""
    a = np.ascontiguousarray(rho, np.float32)
    return a.reshape(-1, a.shape[3]) if a.ndim == 4 else a.ravel()


def _field_data(image, meta: dict) -> None:
    """meta as VTK field data: one string array per key (ParaView shows them under Field Data)."""
    from vtkmodules.vtkCommonCore import vtkStringArray

    for key, value in meta.items():
        arr = vtkStringArray()
        arr.SetName(key)
        arr.InsertNextValue(value if isinstance(value, str) else json.dumps(value))
        image.GetFieldData().AddArray(arr)


def write_vti(d: Density, out: pathlib.Path) -> None:
    """VTK XML ImageData (.vti, zlib; point data 'density' at voxel centres, C components for colour;
    'velocity' vectors when stored; field data METADATA) per timestep, density.pvd and rig.vtp."""
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkIOXML import vtkXMLImageDataWriter

    nz, ny, nx = d.volume.shape
    collection = ET.Element("Collection")
    meta = metadata(d)
    for k, (t, time, rho) in enumerate(zip(d.timesteps, d.time, d.density)):
        image = vtkImageData()
        image.SetDimensions(nx, ny, nz)
        image.SetSpacing(*d.spacing)
        image.SetOrigin(*d.origin)
        values = numpy_to_vtk(_components(rho), deep=True)
        values.SetName("density")
        for c, name in enumerate(d.channels if rho.ndim == 4 else ()):
            values.SetComponentName(c, name)
        image.GetPointData().SetScalars(values)
        if d.velocity is not None:  # point data 'velocity' (m/s), 3 components x, y, z: ParaView's glyphs
            vec = numpy_to_vtk(np.ascontiguousarray(d.velocity[k], np.float32).reshape(-1, 3), deep=True)
            vec.SetName("velocity")
            image.GetPointData().SetVectors(vec)
        _field_data(image, {**meta, "time_s": float(time), "timestep": int(t)})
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
    write_rig(d, out / "rig.vtp")


def write_rig(d: Density, path: pathlib.Path) -> None:
    """VTK polydata of the box (12 edges) and, when the provenance's camera models are still there, each
    camera's centre, optical axis and view frustum (to the far corner of the box), cell data 'part'."""
    from vtkmodules.vtkCommonCore import vtkIntArray, vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

    points, lines, parts = vtkPoints(), vtkCellArray(), vtkIntArray()
    parts.SetName("part")  # 0 box, 1 + k camera k (in cameras' order)

    def segment(a, b, part: int) -> None:
        ids = [points.InsertNextPoint(*map(float, a)), points.InsertNextPoint(*map(float, b))]
        lines.InsertNextCell(2, ids)
        parts.InsertNextValue(part)

    lo, hi = np.asarray(d.volume.lo, float), np.asarray(d.volume.hi, float)
    corners = np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)])
    for i in range(8):
        for k in range(3):
            if not i >> k & 1:
                segment(corners[i], corners[i | 1 << k], 0)
    for k, (centre, rays) in enumerate(_camera_rays(d).values()):
        reach = float(np.max(np.linalg.norm(corners - centre, axis=1)))
        for r in rays:
            segment(centre, centre + reach * r, k + 1)
    poly = vtkPolyData()
    poly.SetPoints(points)
    poly.SetLines(lines)
    poly.GetCellData().AddArray(parts)
    _field_data(poly, {"units": "m", "cameras": list(_camera_rays(d))})
    writer = vtkXMLPolyDataWriter()
    writer.SetFileName(str(path))
    writer.SetInputData(poly)
    if writer.Write() != 1:
        raise OutputError(f"{path}: VTK could not write it")


def _camera_rays(d: Density) -> dict:
    """name -> (centre (3,) m, unit rays (5, 3): the optical axis and the four image corners) of the
    provenance's camera models that still exist; {} when none."""
    import mrcal

    prov = d.attrs["provenance"]
    folder = pathlib.Path(str(prov.get("cameras_dir", "")))
    out = {}
    for name in prov.get("camera_sha256", {}):
        p = folder / f"{name}.cameramodel"
        if not p.is_file():
            continue
        m = mrcal.cameramodel(str(p))
        W, H = (int(v) for v in m.imagersize())
        px = np.array([[(W - 1) / 2, (H - 1) / 2], [0, 0], [W - 1, 0], [W - 1, H - 1], [0, H - 1]], float)
        v_cam = mrcal.unproject(px, *m.intrinsics(), normalize=True)
        rt = mrcal.invert_rt(m.rt_cam_ref())
        out[name] = (rt[3:], mrcal.rotate_point_r(rt[:3], v_cam))
    return out


def write_xdmf(d: Density, out: pathlib.Path) -> None:
    """XDMF 3 (density.xmf) over an uncompressed HDF5 file (density.h5: /density_<timestep> (Z, Y, X(, C))
    float32, /velocity_<timestep>): a temporal collection of 3DCoRectMesh grids that ParaView opens, plus
    rig.vtp."""
    import h5py

    nz, ny, nx = d.volume.shape
    dx, dy, dz = d.spacing
    x0, y0, z0 = d.origin
    xdmf = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(xdmf, "Domain")
    series = ET.SubElement(domain, "Grid", Name="density", GridType="Collection", CollectionType="Temporal")
    meta = metadata(d)
    with h5py.File(out / "density.h5", "w") as f:
        f.attrs.update({k: json.dumps(v) if not isinstance(v, (str, float)) else v for k, v in meta.items()})
        for k, (t, time, rho) in enumerate(zip(d.timesteps, d.time, d.density)):
            grid = ET.SubElement(series, "Grid", Name=f"timestep {int(t)}", GridType="Uniform")
            ET.SubElement(grid, "Time", Value=repr(float(time)))
            ET.SubElement(grid, "Topology", TopologyType="3DCoRectMesh", Dimensions=f"{nz} {ny} {nx}")
            geo = ET.SubElement(grid, "Geometry", GeometryType="ORIGIN_DXDYDZ")
            ET.SubElement(geo, "DataItem", Format="XML", Dimensions="3").text = f"{z0!r} {y0!r} {x0!r}"
            ET.SubElement(geo, "DataItem", Format="XML", Dimensions="3").text = f"{dz!r} {dy!r} {dx!r}"
            fields = [("density", rho)] + ([("velocity", d.velocity[k])] if d.velocity is not None else [])
            for name, values in fields:
                key = f"{name}_{int(t):05d}"
                f.create_dataset(key, data=np.ascontiguousarray(values, np.float32))
                kind = "Scalar" if values.ndim == 3 else ("Vector" if values.shape[3] == 3 else "Matrix")
                attr = ET.SubElement(grid, "Attribute", Name=name, AttributeType=kind, Center="Node")
                dims = " ".join(str(n) for n in values.shape)
                item = ET.SubElement(attr, "DataItem", Format="HDF", NumberType="Float", Precision="4", Dimensions=dims)
                item.text = f"density.h5:/{key}"
    info = ET.SubElement(domain, "Information", Name="firerig", Value=json.dumps({**meta, "provenance": None}))
    info.text = None
    ET.ElementTree(xdmf).write(out / "density.xmf", xml_declaration=True, encoding="utf-8")
    write_rig(d, out / "rig.vtp")


def write_nrrd(d: Density, out: pathlib.Path) -> None:
    """NRRD per timestep (pynrrd, gzip): axes x, y, z (x fastest; a leading 'list' axis of channels for
    colour), space directions = spacing, space origin = first voxel centre, space units m; units, sigma_t
    and the box as key/value pairs (3D Slicer reads it as a right-handed 3D space)."""
    import nrrd

    meta = metadata(d)
    for t, time, rho in zip(d.timesteps, d.time, d.density):
        colour = rho.ndim == 4
        directions = np.diag(d.spacing)
        header = {
            "space dimension": 3,
            "space units": ["m", "m", "m"],
            "space origin": np.array(d.origin),
            "space directions": np.vstack([np.full(3, np.nan), directions]) if colour else directions,
            "kinds": (["list"] if colour else []) + ["domain", "domain", "domain"],
            "labels": (["channel"] if colour else []) + ["x", "y", "z"],
            "encoding": "gzip",
            "content": f"firerig density rho (dimensionless), timestep {int(t)}, time {float(time):.6f} s",
        }
        header.update({k: v if isinstance(v, str) else json.dumps(v) for k, v in meta.items() if k != "provenance"})
        header["time_s"] = repr(float(time))
        nrrd.write(str(out / _name(int(t), "nrrd")), np.ascontiguousarray(rho, np.float32), header, index_order="C")


def write_tiff(d: Density, out: pathlib.Path) -> None:
    """One OME-TIFF (tifffile, zlib), axes TZYX (TZCYX for colour) float32: PhysicalSizeX/Y/Z in m,
    TimeIncrement in s, the channels' names, and units, sigma_t and the box in the description."""
    import tifffile

    dx, dy, dz = d.spacing
    data = np.ascontiguousarray(d.density, np.float32)
    colour = data.ndim == 5
    if colour:
        data = np.ascontiguousarray(np.moveaxis(data, 4, 2))  # (T, Z, C, Y, X)
    dt = float(np.median(np.diff(d.time))) if len(d.time) > 1 else 0.0
    meta: dict[str, Any] = {
        "axes": "TZCYX" if colour else "TZYX",
        "Name": "firerig density rho (dimensionless); "
        + json.dumps({k: v for k, v in metadata(d).items() if k != "provenance"}),
        "PhysicalSizeX": dx,
        "PhysicalSizeXUnit": "m",
        "PhysicalSizeY": dy,
        "PhysicalSizeYUnit": "m",
        "PhysicalSizeZ": dz,
        "PhysicalSizeZUnit": "m",
        "TimeIncrement": dt,
        "TimeIncrementUnit": "s",
    }
    if colour:
        meta["Channel"] = {"Name": list(d.channels)}
    tifffile.imwrite(out / "density.ome.tif", data, ome=True, metadata=meta, compression="zlib")


def _downsampled(a: np.ndarray, level: int) -> np.ndarray:
    """(T, Z, Y, X, ...) box-filtered by 2**level along Z, Y and X (sizes cut to multiples)."""
    f = 2**level
    if f == 1:
        return a
    T, nz, ny, nx = a.shape[:4]
    z, y, x = nz // f, ny // f, nx // f
    b = a[:, : z * f, : y * f, : x * f].reshape(T, z, f, y, f, x, f, *a.shape[4:])
    return b.mean(axis=(2, 4, 6)).astype(np.float32)


def write_zarr(d: Density, out: pathlib.Path) -> None:
    """Zarr v3 store, OME-Zarr 0.5: /density (time, z, y, x(, channel)) float32 one timestep per chunk, levels
    /density_1, /density_2 at 1/2 and 1/4 of the grid (the multiscales' datasets, their own dimension names),
    coordinates /x /y /z /time /timestep (/channel), velocity when stored; metadata consolidated."""
    import zarr

    root = zarr.open_group(str(out), mode="w", zarr_format=3)
    colour = d.density.ndim == 5
    tail = ("channel",) if colour else ()
    datasets = []
    dt = float(np.median(np.diff(d.time))) if len(d.time) > 1 else 1.0
    (dx, dy, dz), (x0, y0, z0) = d.spacing, d.origin
    for level in range(LEVELS):
        a = _downsampled(d.density, level)
        name, suffix, f = ("density", "", 1) if level == 0 else (f"density_{level}", f"_{level}", 2**level)
        arr = root.create_array(
            name,
            shape=a.shape,
            dtype="float32",
            chunks=(1, *a.shape[1:]),
            dimension_names=("time", f"z{suffix}", f"y{suffix}", f"x{suffix}", *tail),
        )
        arr[...] = a
        arr.attrs.update({k: v for k, v in metadata(d).items() if k != "provenance"})
        half = (f - 1) / 2  # a level's first voxel centre moves by half its extra width
        datasets.append(
            {
                "path": name,
                "coordinateTransformations": [
                    {"type": "scale", "scale": [dt or 1.0, dz * f, dy * f, dx * f] + [1.0] * colour},
                    {
                        "type": "translation",
                        "translation": [float(d.time[0]), z0 + half * dz, y0 + half * dy, x0 + half * dx]
                        + [0.0] * colour,
                    },
                ],
            }
        )
        if level:
            for axis, step, first in (("z", dz, z0), ("y", dy, y0), ("x", dx, x0)):
                n = a.shape[{"z": 1, "y": 2, "x": 3}[axis]]
                c = root.create_array(
                    f"{axis}{suffix}", shape=(n,), dtype="float64", dimension_names=(f"{axis}{suffix}",)
                )
                c[...] = first + half * step + f * step * np.arange(n)
                c.attrs["units"] = "m"
    for name, values, unit in (("x", d.x, "m"), ("y", d.y, "m"), ("z", d.z, "m"), ("time", d.time, "s")):
        c = root.create_array(name, shape=values.shape, dtype="float64", dimension_names=(name,))
        c[...] = values
        c.attrs["units"] = unit
    if colour:
        ch = root.create_array("channel", shape=(len(d.channels),), dtype=str, dimension_names=("channel",))
        ch[...] = np.array(d.channels)
    if d.velocity is not None:
        nz, ny, nx = d.volume.shape
        v = root.create_array(
            "velocity",
            shape=d.velocity.shape,
            dtype="float32",
            chunks=(1, nz, ny, nx, 3),
            dimension_names=("time", "z", "y", "x", "component"),
        )
        v[...] = d.velocity
        v.attrs.update(units="m/s", components=["x", "y", "z"], long_name="velocity of the density")
    ts = root.create_array("timestep", shape=(len(d.timesteps),), dtype="int64", dimension_names=("time",))
    ts[...] = d.timesteps
    axes = [{"name": "t", "type": "time", "unit": "second"}] + [
        {"name": n, "type": "space", "unit": "meter"} for n in "zyx"
    ]
    axes += [{"name": "c", "type": "channel"}] * colour
    attrs: dict[str, Any] = {"ome": {"version": "0.5", "multiscales": [{"name": "density", "axes": axes}]}}
    attrs["ome"]["multiscales"][0]["datasets"] = datasets
    root.attrs.update({**attrs, **metadata(d)})
    with warnings.catch_warnings():  # zarr: "consolidated metadata is not part of the v3 spec" (xarray reads it)
        warnings.filterwarnings("ignore", "Consolidated metadata", UserWarning)
        zarr.consolidate_metadata(str(out))


WRITERS = {"vti": write_vti, "xdmf": write_xdmf, "nrrd": write_nrrd, "tiff": write_tiff, "zarr": write_zarr}


def export(density_path, fmt: str, out, timesteps: slice | None = None, force: bool = False) -> list[str]:
    """Export the stored timesteps (or `timesteps` of them) of a density file; returns the files written."""
    if fmt not in FORMATS:
        raise OptionError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if fmt == "vdb":
        raise OptionError(NO_VDB)
    out = check_replaced(out, [density_path])  # capture.safeio: device and inode, inside a folder too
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
