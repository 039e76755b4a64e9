"""Issue 20: one owner per file layout. Colour fire end to end (a simulated RGB8 flame), layout versions,
the identity of a density file's take and models, Fletcher-32 checksums and `firerig verify`, one
output-safety check for every writing command, and exports that other tools open as they are."""

import hashlib
import os
import pathlib
import re
import shutil
import warnings

import h5py
import numpy as np
import pytest

from pipeline.cli import main  # first: pins BLAS before numpy loads

ROOT = pathlib.Path(__file__).resolve().parents[1]
FAST_VOXELS = ["--set", "pose_rounds=0", "--set", "select=false", "--set", "voxel_iterations=25"]


def colour_rig(path: pathlib.Path) -> pathlib.Path:
    """rigs/sim-5cam.toml with RGB8 cameras: the simulator's colour flame (density weights 1, 0.55, 0.2)."""
    text = (ROOT / "rigs" / "sim-5cam.toml").read_text()
    assert 'pixel_format = "Mono8"' in text
    path.write_text(text.replace('pixel_format = "Mono8"', 'pixel_format = "RGB8"'))
    return path


@pytest.fixture(scope="module")
def colour(tmp_path_factory):
    """(take, cameras, space-time density of 2 timesteps) of a simulated colour flame."""
    d = tmp_path_factory.mktemp("colour")
    rig = colour_rig(d / "rig.toml")
    assert main(["record", str(rig), "--frames", "2", "-o", str(d / "take.h5")]) == 0
    assert main(["sim-models", str(rig), "-o", str(d / "cams")]) == 0
    out = d / "density.h5"
    argv = ["process", str(d / "take.h5"), "--cameras", str(d / "cams"), "-o", str(out), *FAST_VOXELS]
    assert main(argv) == 0
    return d / "take.h5", d / "cams", out


def one_error(capsys, needle: str) -> str:
    """The one error line on stderr (the process command's progress bar aside, whose rate reads timestep/s
    or s/timestep as the machine is quick or loaded), holding `needle`."""
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if not ln.lstrip().startswith("process:")]
    assert len(err) == 1 and err[0].startswith("firerig: error:") and needle in err[0], err
    return err[0]


def sha(path) -> str:
    return hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()


# ------------------------------------------------------------------------------------------ colour
def test_colour_take_reconstructs_its_channels(colour, capsys):
    take, cams, density = colour
    with h5py.File(take) as f:
        assert f["cameras/cam0/frames"].shape[1:] == (240, 320, 3) and f["truth"].attrs["colour"][2] == 0.2
    with h5py.File(density) as f:
        rho = f["density"][1]
        assert rho.shape == (96, 64, 64, 3) and list(f["density"].attrs["channels"]) == ["red", "green", "blue"]
        assert f["velocity"].shape == (2, 96, 64, 64, 3) and f.attrs["layout_version"] == 2
        heldout, nrmse = f["quality/heldout_rel_rmse"][1], f["quality/density_nrmse"][1]
    # the flame's channels differ in optical depth (weights 1 : 0.55 : 0.2): each channel is its own solve
    sums = rho.reshape(-1, 3).sum(axis=0)
    assert 2.5 < sums[0] / sums[2] < 8 and sums[0] > sums[1] > sums[2], sums
    # measured 0.10 held out and 0.27 in 3D (25 iterations); an empty or wrong-channel answer scores ~1
    assert heldout < 0.3 and nrmse < 0.5, (heldout, nrmse)
    capsys.readouterr()
    assert main(["inspect", str(density)]) == 0
    assert "channels red, green, blue" in capsys.readouterr().out


def test_colour_evaluate_render_and_channel(colour, tmp_path, capsys):
    from PIL import Image

    take, cams, density = colour
    capsys.readouterr()
    png = tmp_path / "e.png"
    assert main(["evaluate", str(density), "--take", str(take), "--cameras", str(cams), "--png", str(png)]) == 0
    err = float(re.search(r"relative RMSE ([0-9.]+)", capsys.readouterr().out).group(1))
    assert err < 0.3 and png.stat().st_size > 10_000
    model = str(cams / "val0.cameramodel")
    assert main(["render", str(density), "--camera", model, "--grey", "-o", str(tmp_path / "c.png")]) == 0
    img = np.asarray(Image.open(tmp_path / "c.png"))
    smoke = img.sum(axis=2) > 30
    assert img.shape == (240, 320, 3) and smoke.sum() > 200
    assert img[smoke, 0].mean() > 1.5 * img[smoke, 2].mean()  # the flame is red-orange, not grey
    assert main(["render", str(density), "--camera", model, "--channel", "blue", "-o", str(tmp_path / "b") + "/"]) == 0
    import tifffile

    blue = tifffile.imread(next((tmp_path / "b").glob("*.tif")))
    assert blue.ndim == 2 and blue.dtype == np.float32
    assert main(["render", str(density), "--camera", model, "--channel", "uv", "-o", str(tmp_path / "u.png")]) == 2
    one_error(capsys, "no channel 'uv' (it holds red, green, blue)")


def test_colour_blob_modes_store_channels(colour, tmp_path):
    take, cams, _ = colour
    for mode in ("shared", "per-channel"):
        out = tmp_path / f"{mode}.h5"
        argv = ["process", str(take), "--cameras", str(cams), "-o", str(out), "--preset", "preview"]
        assert main([*argv, "--timesteps", "0:1", "--set", f"colour={mode}"]) == 0
        with h5py.File(out) as f:
            assert f["density"].shape == (1, 96, 64, 64, 3) and f["blobs/weight"].shape[1:] == (3,)
            assert np.isfinite(f["quality/heldout_rel_rmse"][0])


def test_colour_exports_carry_the_channels(colour, tmp_path):
    import tifffile
    import xarray as xr
    from vtkmodules.vtkIOXML import vtkXMLImageDataReader

    _, _, density = colour
    for fmt in ("vti", "xdmf", "nrrd", "tiff", "zarr"):
        assert main(["export", str(density), "--format", fmt, "-o", str(tmp_path / fmt)]) == 0
    r = vtkXMLImageDataReader()
    r.SetFileName(str(next((tmp_path / "vti").glob("*.vti"))))
    r.Update()
    arr = r.GetOutput().GetPointData().GetArray("density")
    assert arr.GetNumberOfComponents() == 3 and arr.GetComponentName(2) == "blue"
    with tifffile.TiffFile(tmp_path / "tiff" / "density.ome.tif") as tif:
        assert tif.series[0].axes == "TZCYX" and tif.series[0].shape == (2, 96, 3, 64, 64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = xr.open_zarr(tmp_path / "zarr", chunks=None)
    assert ds["density"].dims == ("time", "z", "y", "x", "channel") and list(ds["channel"].values) == [
        "red",
        "green",
        "blue",
    ]
    import nrrd

    data, header = nrrd.read(str(next((tmp_path / "nrrd").glob("*.nrrd"))), index_order="C")
    assert data.shape == (96, 64, 64, 3) and header["kinds"][0] == "list"


# ------------------------------------------------------------------------- files other tools open
def test_xdmf_opens_in_vtks_reader_and_zarr_is_consolidated_ome(sim_take, tmp_path):
    import xarray as xr
    import zarr
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline as SDDP
    from vtkmodules.vtkIOXdmf2 import vtkXdmfReader
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    take, cams = sim_take
    density = tmp_path / "d.h5"
    assert main(["process", str(take), "--cameras", str(cams), "-o", str(density), "--preset", "preview"]) == 0
    with h5py.File(density) as f:
        rho = f["density"][()]
    assert main(["export", str(density), "--format", "xdmf", "-o", str(tmp_path / "x")]) == 0
    r = vtkXdmfReader()
    r.SetFileName(str(tmp_path / "x" / "density.xmf"))
    r.UpdateInformation()
    times = r.GetOutputInformation(0).Get(SDDP.TIME_STEPS())
    assert len(times) == 2 and times[1] > times[0]
    r.UpdateTimeStep(times[1])
    image = r.GetOutputDataObject(0)
    assert image.GetDimensions() == (64, 64, 96)
    values = np.array([image.GetPointData().GetArray("density").GetValue(i) for i in range(0, 64 * 64 * 96, 997)])
    assert np.allclose(values, rho[1].ravel()[::997])  # x fastest, the second timestep
    poly = vtkXMLPolyDataReader()
    poly.SetFileName(str(tmp_path / "x" / "rig.vtp"))
    poly.Update()
    assert poly.GetOutput().GetNumberOfCells() == 12 + 6 * 5  # the box's edges; axis and 4 corner rays a camera
    assert main(["export", str(density), "--format", "zarr", "-o", str(tmp_path / "z.zarr")]) == 0
    g = zarr.open_consolidated(str(tmp_path / "z.zarr"), mode="r")
    datasets = g.attrs["ome"]["multiscales"][0]["datasets"]
    assert [d["path"] for d in datasets] == ["density", "density_1", "density_2"]
    assert g["density_1"].shape == (2, 48, 32, 32)
    assert np.allclose(g["density_1"][0, 0, 0, 0], rho[0, :2, :2, :2].mean(), rtol=1e-5)
    assert datasets[1]["coordinateTransformations"][0]["scale"][1] == pytest.approx(2 * (0.48 / 96))
    assert g.attrs["sigma_t"] > 0 and g.attrs["box_max_m"][2] == pytest.approx(0.48)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        xr.open_zarr(tmp_path / "z.zarr", chunks=None)  # consolidated: no warning


# ----------------------------------------------------------------------------------- versions
def test_layout_versions_old_files_read_newer_refused(sim_take, tmp_path, capsys):
    take, cams = sim_take
    old_take, new_take = tmp_path / "v1.h5", tmp_path / "v9.h5"
    shutil.copy(take, old_take)
    shutil.copy(take, new_take)
    with h5py.File(old_take, "r+") as f:  # what takes before layout versions looked like
        for key in ("layout", "layout_version", "take_id"):
            del f.attrs[key]
    with h5py.File(new_take, "r+") as f:
        f.attrs["layout_version"] = 9
    capsys.readouterr()
    assert main(["inspect", str(old_take)]) == 0 and "layout 1" in capsys.readouterr().out
    assert main(["inspect", str(new_take)]) == 2
    one_error(capsys, "firerig-take layout version 9 is newer than this firerig reads (1..2)")
    density = tmp_path / "d.h5"
    assert main(["process", str(old_take), "--cameras", str(cams), "-o", str(density), "--preset", "preview"]) == 0
    with h5py.File(density, "r+") as f:
        assert f.attrs["take_id"] == "" and f["density"].ndim == 4
        del f.attrs["layout_version"]  # a layout-1 density file
    assert main(["export", str(density), "--format", "nrrd", "-o", str(tmp_path / "n")]) == 0
    with h5py.File(density, "r+") as f:
        f.attrs["layout_version"] = 3
    before = sha(density)
    capsys.readouterr()
    assert main(["inspect", str(density)]) == 2
    one_error(capsys, "firerig-density layout version 3 is newer than this firerig reads (1..2)")
    assert sha(density) == before


# ----------------------------------------------------------------------------------- identity
def test_evaluate_refuses_another_take_unless_forced(colour, sim_take, tmp_path, capsys):
    take, cams, density = colour
    grey_take, grey_cams = sim_take
    png = tmp_path / "e.png"
    capsys.readouterr()
    assert main(["evaluate", str(density), "--take", str(grey_take), "--cameras", str(cams), "--png", str(png)]) == 2
    one_error(capsys, f"{grey_take} is not the take {density} was made from")
    assert not png.exists()
    argv = ["evaluate", str(density), "--take", str(grey_take), "--cameras", str(cams), "--png", str(png), "--force"]
    with pytest.warns(UserWarning, match="--force: .* is not the take .* used anyway"):
        assert main(argv) == 2  # forced past the identity, the channels still differ: one line, not a traceback
    one_error(capsys, "records grey images but")
    other = tmp_path / "cams"
    shutil.copytree(cams, other)
    with open(other / "val0.cameramodel", "a") as fh:
        fh.write("\n")
    assert main(["evaluate", str(density), "--take", str(take), "--cameras", str(other), "--png", str(png)]) == 2
    one_error(capsys, "the models of val0 in")
    assert main(["report", str(grey_take), str(density), "-o", str(tmp_path / "r.html")]) == 2
    one_error(capsys, "is not the take")


# --------------------------------------------------------------------------------- integrity
def flip_byte(path, dataset: str, chunk: int, at: int = 1000) -> None:
    with h5py.File(path) as f:
        offset = f[dataset].id.get_chunk_info(chunk).byte_offset
    with open(path, "r+b") as fh:
        fh.seek(offset + at)
        b = fh.read(1)
        fh.seek(offset + at)
        fh.write(bytes([b[0] ^ 0xFF]))


def test_verify_finds_flipped_bytes_by_camera_and_frame(sim_take, tmp_path, capsys):
    take, cams = sim_take
    bad = tmp_path / "bad.h5"
    shutil.copy(take, bad)
    capsys.readouterr()
    assert main(["verify", str(bad)]) == 0 and "no damage found" in capsys.readouterr().out
    flip_byte(bad, "cameras/cam3/frames", 1)
    before = sha(bad)
    assert main(["verify", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "1 DAMAGED" in out and "DAMAGED camera cam3, frame 1 (frameset 1)" in out, out
    assert main(["process", str(bad), "--cameras", str(cams), "-o", str(tmp_path / "d.h5"), "--preset", "preview"]) == 2
    one_error(capsys, "camera cam3 frame 1 (frameset 1) cannot be read")
    assert sha(bad) == before
    density = tmp_path / "ok.h5"
    assert main(["process", str(take), "--cameras", str(cams), "-o", str(density), "--preset", "preview"]) == 0
    flip_byte(density, "density", 1, at=200)
    assert main(["verify", str(density)]) == 1
    assert "DAMAGED density of timestep 1" in capsys.readouterr().out


def test_verify_says_what_an_old_file_cannot_prove(tmp_path, capsys):
    old = tmp_path / "old.h5"
    with h5py.File(old, "w") as f:  # layout 1: chunks without checksums
        f.create_dataset("cameras/a/frames", data=np.zeros((3, 4, 5), np.uint8), chunks=(1, 4, 5))
        f.create_dataset("framesets/index", data=np.zeros((3, 1), np.int64))
    capsys.readouterr()
    assert main(["verify", str(old)]) == 0
    out = capsys.readouterr().out
    assert "0 chunks read and checksum-verified" in out and "not verifiable (no checksums): 2 datasets" in out
    assert main(["verify", str(tmp_path / "none.h5")]) == 2
    one_error(capsys, "no such file")


# ------------------------------------------------------------------------------ output safety
def test_no_writing_command_overwrites_a_hard_or_symbolic_link_to_an_input(colour, tmp_path, capsys):
    take, cams, density = colour
    model = str(cams / "val0.cameramodel")
    kept = {p: sha(p) for p in (take, density, cams / "val0.cameramodel")}
    for kind, link in (("hard", os.link), ("symbolic", os.symlink)):
        d = tmp_path / kind
        d.mkdir()
        link(take, d / "take.png")
        link(take, d / "take.h5")
        link(density, d / "density.png")
        link(density, d / "density.h5")
        inside = d / "folder"
        inside.mkdir()
        link(density, inside / "timestep_00000.tif")
        cases = [
            ["export", str(density), "--format", "vti", "-o", str(d / "density.h5"), "--force"],
            ["export", str(density), "--format", "nrrd", "-o", str(inside), "--force"],
            ["report", str(take), str(density), "-o", str(d / "take.png")],
            ["render", str(density), "--camera", model, "-o", str(d / "density.png"), "--force"],
            ["render", str(density), "--camera", model, "-o", str(inside) + "/", "--force"],
            ["evaluate", str(density), "--take", str(take), "--cameras", str(cams), "--png", str(d / "take.png")],
            ["inspect", str(density), "--plot", str(d / "density.png"), "--force"],
            ["process", str(take), "--cameras", str(cams), "-o", str(d / "take.h5"), "--force"],
        ]
        for argv in cases:
            capsys.readouterr()
            assert main(argv) == 2, argv
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and "is the input" in err[0], (argv, err)
    assert {p: sha(p) for p in kept} == kept
