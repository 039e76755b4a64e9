"""`firerig render`: views of a density sequence as PNG, GIF or MP4, ray-traced (recon.render) or, with
--method mlvr|ldi, the take's input images warped through it (recon.ibr, thesis §5.4).

--camera MODEL: one frame per timestep seen by that mrcal model. --turntable: a ring of pinhole cameras
around the volume, one frame per step of the ring, while the sequence plays once.
"""
from __future__ import annotations

import json
import pathlib
import shutil
import subprocess

import mrcal
import numpy as np

from capture.simrig import look_at_rt_cam_ref
from recon.render import render_image

from .cli import _timesteps
from .density import is_density, open_h5, volume_of
from .take import InputError

FORMATS = (".png", ".gif", ".mp4")


def turntable_cameras(volume, n: int, size=(320, 240), elevation_deg: float = 15.0) -> list[mrcal.cameramodel]:
    """n pinhole cameras on a ring around the box's centre, each framing the whole box."""
    lo, hi = np.asarray(volume.lo), np.asarray(volume.hi)
    centre, radius = (lo + hi) / 2, np.linalg.norm(hi - lo) / 2
    distance = 3.0 * radius
    W, H = size
    f = (min(W, H) / 2) / np.tan(1.1 * np.arcsin(radius / distance))
    el = np.radians(elevation_deg)
    out = []
    for az in np.linspace(0, 2 * np.pi, n, endpoint=False):
        pos = centre + distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        out.append(mrcal.cameramodel(intrinsics=("LENSMODEL_PINHOLE", np.array([f, f, (W - 1) / 2, (H - 1) / 2])),
                                     imagersize=np.array([W, H]), rt_cam_ref=look_at_rt_cam_ref(pos, centre)))
    return out


def to_rgb(image, I_inf: float) -> np.ndarray:
    """(H, W) intensity -> (H, W, 3) uint8 through the inferno colour map (0 black .. I_inf white-hot)."""
    from matplotlib import colormaps
    return (colormaps["inferno"](np.clip(image / I_inf, 0, 1))[..., :3] * 255).astype(np.uint8)


def write_frames(frames: list[np.ndarray], path, fps: float) -> None:
    """RGB frames to .png (the first), .gif (Pillow) or .mp4 (ffmpeg, H.264)."""
    from PIL import Image
    suffix = pathlib.Path(path).suffix.lower()
    if suffix == ".png":
        Image.fromarray(frames[0]).save(path)
    elif suffix == ".gif":
        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    else:
        ffmpeg = shutil.which("ffmpeg")
        if ffmpeg is None:
            raise RuntimeError("ffmpeg is not on PATH: write .gif or .png instead")
        H, W = frames[0].shape[:2]
        cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{W}x{H}",
               "-r", str(fps), "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264",
               "-pix_fmt", "yuv420p", str(path)]
        done = subprocess.run(cmd, input=b"".join(f.tobytes() for f in frames), capture_output=True)
        if done.returncode:
            raise RuntimeError(f"ffmpeg failed: {done.stderr.decode(errors='replace').strip()}")


def take_renderer(f, t: int, take_path=None, cameras_dir=None):
    """recon.ibr renderer of stored timestep t of the open density file f: it warps the reconstruction's own
    inputs, frameset timesteps[0] + t of the take (the provenance's, or take_path) seen by the provenance's
    input cameras, with their models from cameras_dir (default the provenance's) and the take's backgrounds."""
    from recon.ibr import ImageBasedRenderer, InputViews

    from .take import Take, load_camera_models

    prov = json.loads(f.attrs["provenance"])
    params = prov["parameters"]
    models = load_camera_models(cameras_dir or prov["cameras_dir"])
    missing = [n for n in prov["cameras"] if n not in models]
    if missing:
        raise InputError(f"{cameras_dir or prov['cameras_dir']}: no model of input camera {', '.join(missing)}")
    with Take(take_path or prov["take"]) as take:
        images = take.images(prov["timesteps"][0] + t, prov["cameras"])
        bgs = {n: take.background(n) for n in images}
    bg = {n: params.get("background", 0.0) if b is None else b for n, b in bgs.items()}
    views = InputViews(images, {n: models[n] for n in images}, bg, params.get("I_inf"), params.get("eps"))
    return ImageBasedRenderer(f["density"][t], volume_of(f), params.get("sigma_t", 1.0), views)


def render(density_path, out, camera=None, turntable_frames=None, timesteps=None, size=(320, 240),
           fps: float = 10.0, method: str = "ray", layers=None, take=None, cameras=None) -> int:
    """Render and write `out` by ray tracing or recon.ibr's `method` (its inputs from the take); returns the
    number of frames."""
    from recon.ibr import check_method

    check_method(method, layers)
    if pathlib.Path(out).suffix.lower() not in FORMATS:
        raise ValueError(f"{out}: the output must end in {', '.join(FORMATS)}")
    with open_h5(density_path) as f:
        if not is_density(f):
            raise InputError(f"{density_path}: not a firerig density file")
        params = json.loads(f.attrs["provenance"])["parameters"]
        volume = volume_of(f)
        stored = np.flatnonzero(f["done"][()])[timesteps or slice(None)]
        if len(stored) == 0:
            raise InputError(f"{density_path}: no stored timesteps in the requested range")
        if camera is not None:
            try:
                models = [mrcal.cameramodel(str(camera))]
            except Exception as e:  # mrcal raises several types for a malformed file
                raise InputError(f"{camera}: not a readable mrcal cameramodel ({str(e).splitlines()[0][:80]})") from None
            n = 1 if str(out).lower().endswith(".png") else len(stored)
            shots = [(models[0], stored[i]) for i in range(n)]
        else:
            if turntable_frames < 1:
                raise ValueError(f"--frames must be >= 1, got {turntable_frames}")
            ring = turntable_cameras(volume, turntable_frames, size)
            shots = [(m, stored[i * len(stored) // len(ring)]) for i, m in enumerate(ring)]
        sigma_t, I_inf = params.get("sigma_t", 1.0), params.get("I_inf", 256.0)
        warp = {}  # timestep -> its recon.ibr renderer, built once

        def draw(m, t):
            if method == "ray":
                return render_image(f["density"][t], volume, m, sigma_t, I_inf)
            if t not in warp:
                warp.clear()
                warp[t] = take_renderer(f, t, take, cameras)
            return warp[t].render(m, method, layers, params.get("background", 0.0))
        frames = [to_rgb(draw(m, t), I_inf) for m, t in shots]
    write_frames(frames, out, fps)
    return len(frames)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        return w, h
    except ValueError:
        raise ValueError(f"--size must be WxH, not {text!r}") from None


def cmd_render(args) -> int:
    n = render(args.density, args.output, args.camera, args.frames if args.turntable else None, args.timesteps,
               _size(args.size), args.fps, args.method, args.layers, args.take, args.cameras)
    print(f"render: wrote {n} frame{'s' * (n > 1)} to {args.output}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("render", help="ray-trace a density sequence into an image or a video")
    p.add_argument("density")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--camera", metavar="MODEL", help="an mrcal .cameramodel to look through")
    g.add_argument("--turntable", action="store_true", help="circle the volume")
    p.add_argument("-o", "--output", required=True, help="out.png (first frame), out.gif or out.mp4")
    p.add_argument("--timesteps", type=_timesteps, default=None, help="A:B or N, of the stored timesteps")
    p.add_argument("--frames", type=int, default=36, help="turntable: frames in one turn")
    p.add_argument("--size", default="320x240", help="turntable: image size WxH")
    p.add_argument("--fps", type=float, default=10.0)
    add_method_arguments(p)
    p.add_argument("--take", default=None, help="mlvr/ldi: the take the density was made from (default: its provenance's)")
    p.add_argument("--cameras", default=None, help="mlvr/ldi: folder of the input cameras' models (default: provenance's)")
    p.set_defaults(func=cmd_render)


def add_method_arguments(p) -> None:
    """--method and --layers (recon.ibr), for render and evaluate."""
    p.add_argument("--method", choices=("ray", "mlvr", "ldi"), default="ray",
                   help="ray tracing (default), or warp the input images: mlvr, ldi (thesis 5.4)")
    p.add_argument("--layers", type=int, default=None, help="mlvr: planes per input view (default: the box's depth "
                                                            "in pixels); ldi: billboards per pixel (default 10)")
