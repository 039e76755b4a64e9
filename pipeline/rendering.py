"""`firerig render`: views of a density sequence as PNG, GIF or MP4, ray-traced (recon.render) or, with
--method mlvr|ldi, the take's input images warped through it (recon.ibr, thesis §5.4).

--camera MODEL: one frame per timestep seen by that mrcal model. --turntable: a ring of pinhole cameras
around the volume, one frame per step of the ring, while the sequence plays once. Frames carry a colour bar
in DN (the recording's scale), the timestep, its time, the camera or angle and the box (pipeline.pictures);
--grey gives the bare image with pixel value = DN.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import shutil
import subprocess
import tomllib
from typing import TYPE_CHECKING

import mrcal
import numpy as np

from capture.recording import Take
from capture.simrig import look_at_rt_cam_ref
from recon.errors import InputError, OptionError, ResourceError
from recon.render import render_image

from .density import DensityFile, check_identity
from .pictures import annotated_frame, box_edges_px, grey_frame
from .progress import progress
from .reconstruct import backgrounds_used

if TYPE_CHECKING:
    from recon.ibr import ImageBasedRenderer

FORMATS = (".png", ".gif", ".mp4")


def turntable_cameras(
    volume, n: int, size=(320, 240), elevation_deg: float = 15.0, zoom: float = 1.0
) -> list[mrcal.cameramodel]:
    """n pinhole cameras on a ring around the box's centre (azimuths 0, 360/n, ... degrees from +x), raised
    by elevation_deg, with one focal length chosen so that the box fills 92 % of the frame at every angle;
    zoom > 1 narrows the view (the box overflows), < 1 widens it."""
    lo, hi = np.asarray(volume.lo), np.asarray(volume.hi)
    centre, radius = (lo + hi) / 2, np.linalg.norm(hi - lo) / 2
    distance = 3.0 * radius
    W, H = size
    el = np.radians(elevation_deg)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    poses, reach = [], np.zeros(2)
    for az in np.linspace(0, 2 * np.pi, n, endpoint=False):
        pos = centre + distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        rt = look_at_rt_cam_ref(pos, centre)
        p = mrcal.transform_point_rt(rt, corners)
        reach = np.maximum(reach, np.abs(p[:, :2] / p[:, 2:]).max(axis=0))  # tan of the half-angles needed
        poses.append(rt)
    f = zoom * 0.92 * min((W / 2) / reach[0], (H / 2) / reach[1])
    return [
        mrcal.cameramodel(
            intrinsics=("LENSMODEL_PINHOLE", np.array([f, f, (W - 1) / 2, (H - 1) / 2])),
            imagersize=np.array([W, H]),
            rt_cam_ref=rt,
        )
        for rt in poses
    ]


def to_rgb(image, I_inf: float, cmap: str = "inferno") -> np.ndarray:
    """(H, W) intensity -> (H, W, 3) uint8 through a colour map (0 black .. I_inf white-hot for inferno);
    an (H, W, 3) colour image is scaled (0 .. I_inf -> 0 .. 255) instead."""
    from matplotlib import colormaps

    if np.ndim(image) == 3:
        return (np.clip(np.asarray(image) / I_inf, 0, 1) * 255).astype(np.uint8)
    return (colormaps[cmap](np.clip(image / I_inf, 0, 1))[..., :3] * 255).astype(np.uint8)


def write_frames(frames: list[np.ndarray], path, fps: float) -> None:
    """RGB frames to .png (the first), .gif (Pillow) or .mp4 (ffmpeg, H.264)."""
    from PIL import Image

    suffix = pathlib.Path(path).suffix.lower()
    if frames[0].ndim == 2 and suffix != ".png":  # grey frames: 8-bit ones as RGB video, 16-bit ones PNG only
        if frames[0].dtype != np.uint8:
            raise OptionError(f"{path}: 16-bit grey frames can only be written as .png")
        frames = [np.repeat(f[..., None], 3, axis=2) for f in frames]
    if suffix == ".png":
        Image.fromarray(frames[0]).save(path)
    elif suffix == ".gif":
        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    else:
        ffmpeg = shutil.which("ffmpeg")
        if ffmpeg is None:
            raise ResourceError("ffmpeg is not on PATH: write .gif or .png instead")
        H, W = frames[0].shape[:2]
        cmd = [
            ffmpeg,
            "-y",
            "-loglevel",
            "error",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-s",
            f"{W}x{H}",
            "-r",
            str(fps),
            "-i",
            "-",
            "-vf",
            "pad=ceil(iw/2)*2:ceil(ih/2)*2",
            "-c:v",
            "libx264",
            "-pix_fmt",
            "yuv420p",
            str(path),
        ]
        done = subprocess.run(cmd, input=b"".join(f.tobytes() for f in frames), capture_output=True)
        if done.returncode:
            raise ResourceError(f"ffmpeg failed: {done.stderr.decode(errors='replace').strip()}")


@dataclasses.dataclass(frozen=True)
class Look:
    """How frames are drawn. annotate: colour bar (DN), caption (timestep, time, camera or angle) and the
    box outline beside the image; grey: the bare image with pixel value = DN (like the recording);
    vmax: top of the colour scale in DN (default: the recording's full scale, I_inf - 1 DN)."""

    cmap: str = "inferno"
    grey: bool = False
    annotate: bool = True
    box: bool = True
    vmax: float | None = None


def _frame(image, model, volume, look: Look, full_scale: float, caption: str) -> np.ndarray:
    if look.grey:
        return grey_frame(image, full_scale)
    vmax = look.vmax or full_scale
    if not look.annotate:
        return to_rgb(image, vmax, look.cmap)
    edges = box_edges_px(model, volume) if look.box else None
    return annotated_frame(image, vmax, look.cmap, caption, edges, view=(model, volume))


def frameset_text(prov: dict, t: int, offset: int | None) -> str:
    """'frameset F' of stored timestep t (the take's frameset timesteps[0] + t) and, for an imported take
    (offset: source_offset), ', source frame S' (the frame of the videos or image folders it came from)."""
    f = int(prov["timesteps"][0]) + int(t)
    return f"frameset {f}" + ("" if offset is None else f", source frame {offset + f}")


def source_offset(prov: dict) -> int | None:
    """The source frame of frameset 0 of the provenance's take when it was imported (its rig's [import]
    first_frame) and is still there; None otherwise (a recorded take: its framesets are the frames)."""
    take = prov.get("take")
    if not take or not os.path.exists(take):
        return None
    try:
        with Take(take) as t:
            first = tomllib.loads(t.rig.text).get("import", {}).get("first_frame")
    except (InputError, tomllib.TOMLDecodeError):
        return None
    return first if isinstance(first, int) and not isinstance(first, bool) else None


def _background(prov: dict, name: str, scalar: float, model):
    """The background a camera named `name` was reconstructed over: its take's mean empty-scene image when
    the take (provenance) is still there and has one of the model's size, else the scalar."""
    take = prov.get("take")
    if take and os.path.exists(take) and isinstance(prov.get("background_used", {}).get(name), str):
        with Take(take) as t:
            b = backgrounds_used(t, [name], scalar)[name]
        if np.shape(b) == tuple(int(v) for v in model.imagersize()[::-1]):
            return b
    return scalar


def check_channel_method(d: DensityFile, channel, method: str) -> None:
    """Refuse the image-based methods on a colour density (recon.ibr warps grey views only)."""
    if method != "ray" and d.colour:
        raise OptionError(
            f"--method {method}: {d.path} is a colour density; recon.ibr warps grey views (use --method ray)"
        )
    d.channel_index(channel)


def take_renderer(d: DensityFile, t: int, take_path=None, cameras_dir=None) -> ImageBasedRenderer:
    """recon.ibr renderer of stored timestep t of the open density file d: it warps the reconstruction's own
    inputs, frameset timesteps[0] + t of the take (the provenance's, or take_path) seen by the provenance's
    input cameras, with their models from cameras_dir (default the provenance's) and the take's backgrounds."""
    from calib.formats import load_camera_models
    from capture.recording import Take
    from recon.ibr import ImageBasedRenderer, InputViews

    prov, params = d.provenance, d.parameters
    models = load_camera_models(cameras_dir or prov["cameras_dir"])
    missing = [n for n in prov["cameras"] if n not in models]
    if missing:
        raise InputError(f"{cameras_dir or prov['cameras_dir']}: no model of input camera {', '.join(missing)}")
    with Take(take_path or prov["take"]) as take:
        images = take.images(prov["timesteps"][0] + t, prov["cameras"])
        bgs = {n: take.background(n) for n in images}
    bg = {n: params.get("background", 0.0) if b is None else b for n, b in bgs.items()}
    views = InputViews(images, {n: models[n] for n in images}, bg, params.get("I_inf"), params.get("eps"))
    return ImageBasedRenderer(d.density(t), d.volume, params.get("sigma_t", 1.0), views)


def check_render_options(out, raw: bool, camera, zoom: float, look: Look, method: str, layers) -> None:
    """render's options, checked before any file is opened (OptionError naming the option)."""
    from recon.ibr import check_method

    check_method(method, layers)
    if raw and camera is None:
        raise OptionError("a folder output (raw 32-bit TIFFs) needs --camera")
    if not raw and pathlib.Path(out).suffix.lower() not in FORMATS:
        raise OptionError(f"{out}: the output must end in {', '.join(FORMATS)}")
    if zoom <= 0:
        raise OptionError(f"--zoom must be > 0, got {zoom}")
    if look.vmax is not None and look.vmax <= 0:
        raise OptionError(f"--vmax must be > 0 DN, got {look.vmax}")


def render(
    density_path,
    out,
    camera=None,
    turntable_frames=None,
    timesteps=None,
    size=(320, 240),
    fps: float = 10.0,
    *,
    look: Look = Look(),
    elevation_deg: float = 15.0,
    zoom: float = 1.0,
    method: str = "ray",
    layers=None,
    take=None,
    cameras=None,
    raw: bool = False,
    channel: str | None = None,
    force: bool = False,
) -> int:
    """Render and write `out`; returns the number of frames. Intensities are DN of the recording (Eq. 5.5
    with the reconstruction's I_inf, sigma_t and background), so a frame compares with a recorded image.
    method: ray tracing, or recon.ibr's 'mlvr' / 'ldi' (`layers`) warping the take's input images.
    raw: `out` is a folder that gets one 32-bit float TIFF per timestep (pixel = DN, the camera's size).
    A colour density renders colour images ((H, W, 3) DN); `channel` names one channel to render alone.
    mlvr/ldi warp the take's images: the take and models must be the density's own (check_identity; force:
    a warning instead)."""
    check_render_options(out, raw, camera, zoom, look, method, layers)
    with DensityFile(density_path) as d:
        check_channel_method(d, channel, method)
        if method != "ray":
            check_identity(d, take or d.provenance["take"], cameras or d.provenance["cameras_dir"], force)
        prov, params, volume, times = d.provenance, d.parameters, d.volume, d.times
        stored = d.stored[timesteps or slice(None)]
        if len(stored) == 0:
            raise InputError(f"{density_path}: no stored timesteps in the requested range")
        c = d.channel_index(channel)
        sigma_t, I_inf = params.get("sigma_t", 1.0), params.get("I_inf", 256.0)
        I_inf = I_inf if c is None or np.ndim(I_inf) == 0 else I_inf[c]
        background = params.get("background", 0.0)
        first_only = str(out).lower().endswith(".png") and not raw
        if camera is not None:
            shots, background = _camera_shots(camera, prov, background, stored, first_only)
            background = background[..., c] if c is not None and np.ndim(background) == 3 else background
        else:
            shots = _turntable_shots(volume, stored, turntable_frames, size, elevation_deg, zoom, first_only)
        full_scale = float(np.max(I_inf)) - 1.0  # the recording's I_max = I_inf - eps (eps = 1 DN, section 5.1)
        frames = []
        warp: dict[int, ImageBasedRenderer] = {}  # timestep -> its recon.ibr renderer, built once

        def draw(m, t):
            if method == "ray":
                return render_image(d.density(t, channel), volume, m, sigma_t, I_inf, background)
            if t not in warp:
                warp.clear()
                warp[t] = take_renderer(d, t, take, cameras)
            return warp[t].render(m, method, layers, background)

        offset = None if raw else source_offset(prov)
        for m, t, where in progress(shots, "render", "frame"):
            image = draw(m, t)
            if raw:
                frames.append(np.asarray(image, np.float32))
                continue
            what = f"  channel {channel}" if channel else ("  colour" if d.colour else "")
            caption = (
                f"{pathlib.Path(density_path).name}  timestep {t} ({frameset_text(prov, t, offset)})"
                f"  t = {times[t]:.3f} s"
                f"{'' if method == 'ray' else f'  ({method})'}{what}\n{where}"
            )
            frames.append(_frame(image, m, volume, look, full_scale, caption))
    if raw:
        write_tiffs(frames, [t for _, t, _ in shots], out)
    else:
        write_frames(frames, out, fps)
    return len(frames)


def write_tiffs(images: list[np.ndarray], timesteps, folder) -> None:
    """images (H, W) float32 DN as folder/timestep_NNNNN.tif (the folder is created; no compression)."""
    import tifffile

    os.makedirs(folder, exist_ok=True)
    for image, t in zip(images, timesteps):
        tifffile.imwrite(os.path.join(folder, f"timestep_{int(t):05d}.tif"), image, metadata={"unit": "DN"})


def _camera_shots(camera, prov: dict, background, stored, first_only: bool):
    """([(model, timestep, caption)] for every stored timestep (or the first), the camera's background)."""
    try:
        model = mrcal.cameramodel(str(camera))
    except Exception as e:  # mrcal raises several types for a malformed file
        raise InputError(f"{camera}: not a readable mrcal cameramodel ({str(e).splitlines()[0][:80]})") from None
    name = pathlib.Path(camera).stem
    n = 1 if first_only else len(stored)
    return [(model, stored[i], f"camera {name}") for i in range(n)], _background(prov, name, background, model)


def _turntable_shots(volume, stored, frames, size, elevation_deg: float, zoom: float, first_only: bool):
    """[(model, timestep, caption)] around the ring while the stored timesteps play once."""
    if not 1 <= frames <= 3600:
        raise OptionError(f"--frames must be 1..3600, got {frames}")
    ring = turntable_cameras(volume, frames, size, elevation_deg, zoom)
    shots = [
        (
            m,
            stored[i * len(stored) // len(ring)],
            f"azimuth {360 * i / len(ring):5.1f} deg, elevation {elevation_deg:.0f} deg",
        )
        for i, m in enumerate(ring)
    ]
    return shots[:1] if first_only else shots
