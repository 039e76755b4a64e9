"""`firerig export` and the Python helpers (pipeline.io): each format read back with its own library
(VTK, pynrrd, tifffile, zarr, xarray) gives the same values, spacing (m) and origin (m); the snippet of
docs/export.md runs; uncompressed density files open without hdf5plugin."""

import pathlib
import re
import subprocess
import sys
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from pipeline.cli import main
from pipeline.density import DensityWriter
from recon.geometry import Volume

ROOT = pathlib.Path(__file__).resolve().parents[1]
VOLUME = Volume((-0.16, -0.12, 0.0), (0.16, 0.12, 0.48), (12, 6, 8))  # (Z, Y, X): dx 0.04, dy 0.04, dz 0.04
SPACING = (0.04, 0.04, 0.04)
ORIGIN = (-0.14, -0.10, 0.02)  # the first voxel centres


def filters(ds) -> list[int]:
    """The HDF5 filter ids of a dataset (Fletcher-32 is built into HDF5: every reader decodes it)."""
    plist = ds.id.get_create_plist()
    return [plist.get_filter(i)[0] for i in range(plist.get_nfilters())]


def write_density(path, T=3, compress=True):
    """A density file from the real writer holding distinct, known values: rho[t, k, j, i] = t + i/10 + j/100 +
    k/1000 (every voxel's position and timestep recoverable from its value)."""
    t, k, j, i = np.indices((T, *VOLUME.shape))
    rho = (t + i / 10 + j / 100 + k / 1000).astype(np.float32)
    prov = {"parameters": {"sigma_t": 12.0}, "take": "none", "timesteps": [0, T]}
    w = DensityWriter(path, VOLUME, np.arange(T) * 0.01, prov, compress=compress)
    for n in range(T):
        w.commit(n, rho[n], [np.zeros((0, 3)), np.zeros(0), np.zeros(0)], {"seconds": 1.0})
    assert w.close()
    return rho


@pytest.fixture(scope="module")
def density(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "density.h5"
    return path, write_density(path)


def export(density, fmt, out, *extra):
    assert main(["export", str(density), "--format", fmt, "-o", str(out), *extra]) == 0


def test_axes_are_the_ones_the_tests_assume():
    assert np.allclose([VOLUME.axis(a)[0] for a in "xyz"], ORIGIN)
    assert np.allclose([np.diff(VOLUME.axis(a))[0] for a in "xyz"], SPACING)


def test_vti_and_pvd_read_back_with_vtk(density, tmp_path):
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLImageDataReader

    path, rho = density
    out = tmp_path / "vti"
    export(path, "vti", out, "--timesteps", "1:3")
    pvd = ET.parse(out / "density.pvd").getroot()
    sets = pvd.find("Collection").findall("DataSet")
    assert [float(s.get("timestep")) for s in sets] == pytest.approx([0.01, 0.02])
    for s, t in zip(sets, (1, 2)):
        r = vtkXMLImageDataReader()
        r.SetFileName(str(out / s.get("file")))
        r.Update()
        img = r.GetOutput()
        assert img.GetDimensions() == (8, 6, 12)
        assert img.GetSpacing() == pytest.approx(SPACING) and img.GetOrigin() == pytest.approx(ORIGIN)
        values = vtk_to_numpy(img.GetPointData().GetArray("density")).reshape(12, 6, 8)
        assert np.array_equal(values, rho[t])
        # VTK's own world position of voxel (i, j, k) = (2, 3, 5) holds that voxel's value
        p = img.FindPoint(ORIGIN[0] + 2 * 0.04, ORIGIN[1] + 3 * 0.04, ORIGIN[2] + 5 * 0.04)
        assert img.GetPointData().GetArray("density").GetValue(p) == pytest.approx(t + 0.2 + 0.03 + 0.005)


def test_nrrd_reads_back_with_pynrrd(density, tmp_path):
    import nrrd

    path, rho = density
    export(path, "nrrd", tmp_path / "n")
    files = sorted((tmp_path / "n").glob("*.nrrd"))
    assert [f.name for f in files] == ["density_00000.nrrd", "density_00001.nrrd", "density_00002.nrrd"]
    data, header = nrrd.read(str(files[2]), index_order="C")
    assert np.array_equal(data, rho[2])
    fdata, _ = nrrd.read(str(files[2]))  # Fortran order: data[x, y, z]
    assert fdata[2, 3, 5] == pytest.approx(2 + 0.2 + 0.03 + 0.005)
    assert np.allclose(header["space directions"], np.diag(SPACING))
    assert np.allclose(header["space origin"], ORIGIN) and list(header["space units"]) == ["m", "m", "m"]


def test_ome_tiff_reads_back_with_tifffile(density, tmp_path):
    import tifffile

    path, rho = density
    export(path, "tiff", tmp_path / "t", "--timesteps", "1:3")
    (f,) = (tmp_path / "t").glob("*.ome.tif")
    with tifffile.TiffFile(f) as tif:
        assert tif.is_ome and tif.series[0].axes == "TZYX"  # one file, a time axis
        assert np.array_equal(tif.asarray(), rho[1:3])
        ome = ET.fromstring(tif.ome_metadata)
    ns = {"o": ome.tag.split("}")[0][1:]}
    pixels = ome.find("o:Image/o:Pixels", ns)
    assert [float(pixels.get(f"PhysicalSize{a}")) for a in "XYZ"] == pytest.approx(SPACING)
    assert {pixels.get(f"PhysicalSize{a}Unit") for a in "XYZ"} == {"m"}
    assert float(pixels.get("TimeIncrement")) == pytest.approx(0.01) and pixels.get("TimeIncrementUnit") == "s"
    assert int(pixels.get("SizeT")) == 2 and int(pixels.get("SizeZ")) == 12
    name = ome.find("o:Image", ns).get("Name")
    assert '"sigma_t": 12.0' in name and '"box_min_m"' in name  # units, sigma_t and the box travel with it


def test_zarr_reads_back_with_zarr_and_xarray(density, tmp_path):
    import xarray as xr
    import zarr

    path, rho = density
    out = tmp_path / "d.zarr"
    export(path, "zarr", out)
    g = zarr.open_group(str(out), mode="r")
    assert np.array_equal(g["density"][...], rho)
    ms = g.attrs["ome"]["multiscales"][0]
    assert [a["name"] for a in ms["axes"]] == ["t", "z", "y", "x"]
    scale, shift = ms["datasets"][0]["coordinateTransformations"]
    assert ms["datasets"][0]["path"] == "density"
    assert scale["scale"] == pytest.approx([0.01, *SPACING[::-1]])
    assert shift["translation"] == pytest.approx([0.0, *ORIGIN[::-1]])
    ds = xr.open_zarr(str(out), consolidated=False, chunks=None)  # numpy: no dask scheduler involved
    assert ds["density"].dims == ("time", "z", "y", "x")
    assert float(
        ds["density"].sel(time=0.02, x=ORIGIN[0] + 0.08, y=ORIGIN[1] + 0.12, z=ORIGIN[2] + 0.2, method="nearest")
    ) == pytest.approx(2.235)
    assert ds["x"].attrs["units"] == "m" and ds["density"].attrs["units"] == "1"


def test_bad_requests_fail_in_one_line(density, tmp_path, capsys):
    path, _ = density
    cases = [
        (["--format", "vdb", "-o", str(tmp_path / "v")], "no OpenVDB binding"),
        (["--format", "vti", "-o", str(path)], "is the input"),
        (["--format", "nrrd", "-o", str(tmp_path), "--timesteps", "7:9"], "exists"),
        (["--format", "nrrd", "-o", str(tmp_path / "x"), "--timesteps", "7:9"], "no stored timesteps"),
    ]
    for argv, needle in cases:
        assert main(["export", str(path), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "x").exists() and not (tmp_path / "v").exists()
    assert not list(tmp_path.glob(".*partial"))


def test_io_helpers_and_units(density):
    from pipeline.io import load_density, open_density

    path, rho = density
    da = open_density(path, slice(1, 3))
    assert da.dims == ("time", "z", "y", "x") and list(da["timestep"].values) == [1, 2]
    assert np.array_equal(da.values, rho[1:3]) and da.attrs["units"] == "1" and da.attrs["sigma_t"] == 12.0
    assert float(da.sel(x=ORIGIN[0], y=ORIGIN[1], z=ORIGIN[2], method="nearest").isel(time=0)) == pytest.approx(1.0)
    d = load_density(path)
    assert d.spacing == pytest.approx(SPACING) and d.origin == pytest.approx(ORIGIN)
    assert "extinction coefficient in 1/m" in d.attrs["description"]


def test_uncompressed_density_opens_without_hdf5plugin(tmp_path):
    path = tmp_path / "plain.h5"
    rho = write_density(path, T=1, compress=False)
    code = (
        "import sys, h5py; f = h5py.File(sys.argv[1]); assert 'hdf5plugin' not in sys.modules; "
        "print(float(f['density'][0, 5, 3, 2]))"
    )
    done = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True)
    assert float(done.stdout) == pytest.approx(float(rho[0, 5, 3, 2]))
    with h5py.File(path) as f:
        assert filters(f["density"]) == [h5py.h5z.FILTER_FLETCHER32]


def test_docs_snippet_runs(sim_take, tmp_path):
    """The first python block of docs/export.md's Python helpers, run as written on a simulated take."""
    take, cams = sim_take
    text = (ROOT / "docs" / "export.md").read_text()
    code = re.search(r"```python\n(.*?)```", text.split("## Python helpers")[1], re.DOTALL).group(1)
    code = code.replace('"take.h5"', repr(str(take))).replace('"cameras/"', repr(str(cams)))
    code = code.replace('"density.h5"', repr(str(tmp_path / "snippet.h5")))
    write_density(tmp_path / "snippet.h5", T=1)
    ns = {}
    exec(compile(code, "docs/export.md", "exec"), ns)
    assert set(ns["images"]) == {"cam0", "cam1", "cam2", "cam3", "cam4"}
    assert ns["result"].density().shape == ns["volume"].shape and ns["rho"].max() > 0
    assert ns["profile"].dims == ("z",) and len(ns["profile"]) == VOLUME.shape[0]
