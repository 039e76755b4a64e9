"""Small inputs for the reliability tests and tests/bad_inputs.py: a tiny simulated rig (two 48 x 36
cameras and a held-out one, a 16^3 scene), its take, its true camera models and a density file written by
pipeline.density.DensityWriter directly (no reconstruction), plus damaged copies made from them."""

from __future__ import annotations

import hashlib
import pathlib
import shutil

import numpy as np

TINY_RIG = """name = "tiny"
[sync]
mode = "software"
frame_rate_hz = 100.0
lost_after_s = 30.0
[volume]
min = [-0.16, -0.16, 0.0]
max = [0.16, 0.16, 0.48]
[scene]
preset = "plume"
seed = 1
shape = [16, 16, 16]
sigma_t = 12.0
I_inf = 240.0
background = 0.0
[camera_defaults]
backend = "sim"
distance_m = 1.2
height_m = 0.24
look_at = [0.0, 0.0, 0.24]
focal_px = 69.0
size = [48, 36]
lensmodel = "LENSMODEL_PINHOLE"
pixel_format = "Mono8"
[[cameras]]
name = "cam0"
azimuth_deg = 0.0
[[cameras]]
name = "cam1"
azimuth_deg = 60.0
[[cameras]]
name = "val0"
role = "holdout"
azimuth_deg = 30.0
"""


def sha(path) -> str:
    """Hash of a file, or of every file under a folder (names and bytes)."""
    p = pathlib.Path(path)
    h = hashlib.sha256()
    for f in sorted(p.rglob("*")) if p.is_dir() else [p]:
        if f.is_file():
            h.update(str(f.relative_to(p) if p.is_dir() else f.name).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def write_density(path, take_path, cameras_dir, T: int = 2, shape=(6, 6, 6)) -> None:
    """A complete density file of T timesteps of smooth random density (the layout firerig process writes)."""
    from pipeline.density import DensityWriter, sha256
    from recon.geometry import Volume

    vol = Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.48), shape)
    prov = {
        "take": str(take_path),
        "take_sha256": sha256(take_path),
        "cameras_dir": str(cameras_dir),
        "cameras": ["cam0", "cam1"],
        "camera_sha256": {},
        "parameters": {"sigma_t": 12.0, "I_inf": 240.0},
        "preset": "fast",
        "timesteps": [0, T],
        "shape": list(shape),
        "background_images": [],
    }
    w = DensityWriter(str(path), vol, np.arange(T) * 0.01, prov)
    rng = np.random.default_rng(0)
    for t in range(T):
        w.commit(
            t, rng.random(shape).astype(np.float32), (np.zeros((1, 3)), np.ones(1) * 0.01, np.ones(1)), {"seconds": 0.1}
        )
    assert w.close()


def make_inputs(d: pathlib.Path, main) -> dict[str, pathlib.Path]:
    """rig.toml, take.h5 (2 framesets), cameras/, density.h5 in folder d; `main` is pipeline.cli.main."""
    d.mkdir(parents=True, exist_ok=True)
    rig, take, cams, dens = d / "rig.toml", d / "take.h5", d / "cameras", d / "density.h5"
    rig.write_text(TINY_RIG)
    if not take.exists():
        assert main(["record", str(rig), "--frames", "2", "-o", str(take)]) == 0
    if not cams.exists():
        assert main(["sim-models", str(rig), "-o", str(cams)]) == 0
    if not dens.exists():
        write_density(dens, take, cams)
    return {"rig": rig, "take": take, "cameras": cams, "density": dens}


def truncated(src, dst, size: int | None = None, fraction: float | None = None) -> pathlib.Path:
    data = pathlib.Path(src).read_bytes()
    if size is not None:
        n = size
    else:
        assert fraction is not None, "truncated() needs size or fraction"
        n = int(len(data) * fraction)
    pathlib.Path(dst).write_bytes(data[:n])
    return pathlib.Path(dst)


def flipped(src, dst, at: float = 0.5, n: int = 4096) -> pathlib.Path:
    """A copy with n bytes inverted from fraction `at` of the file (the superblock intact)."""
    data = bytearray(pathlib.Path(src).read_bytes())
    i = max(512, int(len(data) * at))
    data[i : i + n] = bytes(255 - b for b in data[i : i + n])
    pathlib.Path(dst).write_bytes(bytes(data))
    return pathlib.Path(dst)


def edited_take(src, dst, edit) -> pathlib.Path:
    """A copy of a take with edit(h5py.File) applied (opened r+)."""
    import h5py

    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        edit(f)
    return pathlib.Path(dst)


def replace_dataset(f, key, data) -> None:
    attrs = dict(f[key].attrs)
    del f[key]
    f.create_dataset(key, data=data)
    f[key].attrs.update(attrs)


def model_folder(src_dir, dst_dir, edit=None, drop=()) -> pathlib.Path:
    """A copy of a camera-model folder without models `drop`; edit(mrcal.cameramodel) -> model, for cam0."""
    import mrcal

    dst = pathlib.Path(dst_dir)
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src_dir, dst)
    for n in drop:
        (dst / f"{n}.cameramodel").unlink()
    if edit is not None:
        m = mrcal.cameramodel(str(dst / "cam0.cameramodel"))
        edit(m).write(str(dst / "cam0.cameramodel"))
    return dst
