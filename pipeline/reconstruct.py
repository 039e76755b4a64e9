"""One timestep of a take -> density, blobs and quality figures: the work a `firerig process` worker does.

A Task carries paths and indices, never data: the worker opens the take and the camera models itself
(once per process) and reads only the frameset it reconstructs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from typing import Any

import numpy as np

import recon
import recon.cache
import recon.render
import recon.spacetime
from calib.formats import load_camera_models
from capture.recording import Take
from recon.cache import Cache
from recon.errors import InputError
from recon.geometry import Volume
from recon.metrics import nrmse, relative_rmse

from .density import reconstruction_blobs


def scene_parameters(take: Take) -> dict:
    """I_inf, sigma_t, background from the rig's [scene] table where present (simulated or declared)."""
    sc = take.rig.scene or {}
    return {k: float(sc[k]) for k in ("I_inf", "sigma_t", "background") if k in sc}


def check_models(take: Take, models: dict, folder) -> list[str]:
    """The input cameras to use; refuses models that do not match the take's cameras."""
    inputs = [n for n in take.input_cameras() if n in models]
    if not inputs:
        raise InputError(
            f"{folder}: none of the take's input cameras ({', '.join(take.input_cameras())}) has a model here"
        )
    if missing := [n for n in take.input_cameras() if n not in models]:
        raise InputError(
            f"{folder}: no model for the take's input camera{'s' * (len(missing) > 1)} "
            f"{', '.join(missing)} ({', '.join(f'{n}.cameramodel' for n in missing)})"
        )
    for n in inputs + [h for h in take.holdout_cameras() if h in models]:
        H, W = take.frame_shape(n)[:2]
        w, h = (int(v) for v in models[n].imagersize())
        if (w, h) != (W, H):
            raise InputError(f"{folder}/{n}.cameramodel is {w}x{h}, the take's {n} frames are {W}x{H}")
    return inputs


@dataclasses.dataclass(frozen=True)
class Task:
    """Timestep `index` of the output = frameset `frameset` of the take, with recon.reconstruct options."""

    take: str
    take_sha256: str  # identifies the file version, so a worker never reuses a stale open take
    cameras: str
    frameset: int
    index: int
    inputs: tuple
    volume: Volume
    options: dict
    window: tuple = ()  # method voxels: the framesets solved in sequence (the first `warmup` not stored)
    warmup: int = 0
    poses: tuple = ()  # method voxels: (name, rt_cam_ref (6,)) of the refined input cameras
    geometry: str = ""  # a folder of camera geometry the parent built for the workers (recon.cache.shared_folder)


_open = Cache(1, on_evict=lambda entry: entry[0].close())  # per worker: the last take, its models, backgrounds


def _inputs(task: Task):
    """(Take, models, backgrounds) of the task's take (recon.cache: one kept open per worker process)."""

    def make():
        take = Take(task.take)
        return take, load_camera_models(task.cameras), {n: take.background(n) for n in take.names}

    return _open.get((task.take, task.take_sha256, task.cameras), make)


def backgrounds_used(take: Take, names, scalar=0.0) -> dict:
    """name -> the background each camera is reconstructed and rendered over (Eq. 5.6): the mean of the
    take's /background/<name> frames (H, W) where it has them, else the scalar `scalar` (DN)."""
    out = {}
    for n in names:
        b = take.background(n)
        out[n] = scalar if b is None else b
    return out


def heldout_renders(
    rho, volume: Volume, models: dict, images: dict, backgrounds: dict, sigma_t: float, I_inf: float, renderer=None
) -> dict:
    """name -> (rendered (H, W) DN, relative RMSE against images[name]) for every camera of `images`:
    the one held-out figure of `process` (quality/heldout_rel_rmse) and `evaluate`. Each camera keeps its ray
    matrix (render_image(matrix=True): on the realistic take's 320 x 240 view 63 MB, built once in 1.5 s, then
    12 ms a render against 94 ms for the kernels on one thread). renderer(model, background) -> image replaces
    ray tracing (e.g. recon.ibr's warps)."""
    out = {}
    for h, recorded in images.items():
        bg = backgrounds.get(h, 0.0)
        rendered = (
            recon.render.render_image(rho, volume, models[h], sigma_t, I_inf, bg, matrix=True)
            if renderer is None
            else renderer(models[h], bg)
        )
        out[h] = (rendered, relative_rmse(rendered, recorded))
    return out


def evaluate(rec, rho, take: Take, t: int, models: dict, backgrounds: dict) -> dict:
    """Held-out relative RMSE (rendered over `backgrounds[h]` vs recorded) and density NRMSE vs truth."""
    q = {}
    held = [h for h in take.holdout_cameras() if h in models]
    renders = heldout_renders(rho, rec.volume, models, take.images(t, held), backgrounds, rec.sigma_t, rec.I_inf)
    if renders:
        q["heldout_rel_rmse"] = float(np.mean([err for _, err in renders.values()]))
    truth = take.truth_density(t)
    if truth is not None:
        q["density_nrmse"] = nrmse(rho if truth.shape == rho.shape else rec.density(truth.shape), truth)
    return q


def scene_of(options: dict, images: dict, backgrounds: dict) -> dict:
    """I_inf, sigma_t and background (scalar, or name -> the take's empty-scene frames) of a reconstruction."""
    first = next(iter(images.values()))
    I_inf = options.get("I_inf")
    scalar = options.get("background", 0.0)
    bg = {n: scalar if backgrounds.get(n) is None else backgrounds[n] for n in images}
    return {
        "I_inf": float(recon.api.default_I_inf(first) if I_inf is None else I_inf),
        "sigma_t": float(options.get("sigma_t", 1.0)),
        "background": bg if any(backgrounds.get(n) is not None for n in images) else scalar,
    }


def take_estimates(take: Take, models: dict, inputs, framesets, params: dict) -> dict:
    """What method voxels estimates once per take from the input cameras' own images (never a held-out
    camera): 'poses', name -> {'rt_cam_ref': [6], 'shift_px': [dx, dy]} (recon.spacetime.refine_poses on up
    to three framesets spread over `framesets`, when pose_rounds > 0), and 'model_selection', the
    leave-one-input-out table of recon.spacetime.select_model on the middle frameset with its choice (when
    select). Returns {'poses': ..., 'model_selection': ... or None, 'smoothness': chosen or given}."""
    opts = recon.ReconOptions.from_dict({k: v for k, v in params.items() if k in recon.ReconOptions.keys()})
    picks = sorted({framesets[int(round(k))] for k in np.linspace(0, len(framesets) - 1, min(3, len(framesets)))})
    frames = [f for f in (take.images(f, inputs) for f in picks) if f]
    cams = {n: models[n] for n in inputs}
    out: dict = {"poses": {}, "model_selection": None, "smoothness": opts.smoothness}
    if not frames:
        return out
    scene = scene_of(params, frames[0], {n: take.background(n) for n in inputs})
    if opts.pose_rounds > 0 and len(inputs) > 1:
        cams, shifts = recon.spacetime.refine_poses(frames, cams, take.volume(), opts, **scene)
        out["poses"] = {
            n: {"rt_cam_ref": [float(v) for v in cams[n].rt_cam_ref()], "shift_px": shifts[n]} for n in shifts
        }
    if opts.select and len(inputs) >= 3:
        middle = take.images(framesets[len(framesets) // 2], inputs) or frames[0]
        chosen, table = recon.spacetime.select_model([middle], cams, take.volume(), opts, **scene)
        out["smoothness"] = chosen.smoothness
        out["model_selection"] = {
            "option": "smoothness",
            "chosen": chosen.smoothness,
            "table": table,
            "rule": "leave one input out; the best error (ties within 0.5 %: the strongest smoothing)",
        }
    return out


def window_cameras(task: Task, models: dict) -> dict:
    """name -> model of the task's input cameras, with the refined poses of a window task."""
    import mrcal

    cams = {n: models[n] for n in task.inputs}
    for n, rt in task.poses:
        cams[n] = mrcal.cameramodel(cams[n])
        cams[n].rt_cam_ref(np.asarray(rt, float))
    return cams


def share_window_geometry(task: Task, folder) -> None:
    """Save in `folder` (recon.cache.shared_folder) the camera geometry every window task of this take needs,
    so that each worker loads it instead of building it (load_window_geometry). Run in the parent, whose plan
    has built most of it already."""
    _window_geometry(task, folder, save=True)
    _open.clear()  # the parent keeps no take open


def load_window_geometry(task: Task) -> None:
    """A worker's start-up for window tasks (pipeline.workers.ready): open the task's take and load the
    geometry that share_window_geometry saved in task.geometry into this process's caches, so that the first
    timestep pays for neither (0.08-0.2 s of the demo's first). Nothing where that folder is not visible;
    a take or model that cannot be read is left to the task itself to report (InputError, OSError)."""
    if task.window and task.geometry and os.path.isdir(task.geometry):
        with contextlib.suppress(OSError, ValueError):
            _window_geometry(task, task.geometry, save=False)


def _window_geometry(task: Task, folder, save: bool) -> None:
    """The refined inputs' fit operators and hull pixels (recon.spacetime.fit_geometry) and the held-out
    cameras' render operators, through the caches of recon.cache.shared_folder(folder, save)."""
    take, models, _ = _inputs(task)
    opts = recon.ReconOptions.from_dict({k: v for k, v in task.options.items() if k in recon.ReconOptions.keys()})
    held = [h for h in take.holdout_cameras() if h in models]
    with recon.cache.shared_folder(folder, save=save):
        recon.spacetime.fit_geometry(window_cameras(task, models), task.volume, opts)
        for h in held:
            recon.render.render_operator(task.volume, models[h], matrix=True)


def reconstruct_window(task: Task) -> list[dict]:
    """Reconstruct a window of timesteps in sequence (method voxels, in a worker): index, density, velocity,
    gains, empty blobs and quality figures for each stored timestep (task_seconds: the window's whole wall
    time, warm-up, velocity and evaluation included, shared equally over its stored timesteps)."""
    t_start = time.perf_counter()
    take, models, backgrounds = _inputs(task)
    cams = window_cameras(task, models)
    frames = [take.images(f, task.inputs) for f in task.window]
    if not all(frames):
        empty = [f for f, im in zip(task.window, frames) if not im]
        raise InputError(f"{task.take}: framesets {empty} hold no image of an input camera")
    options = dict(task.options)
    scene = scene_of(options, frames[0], backgrounds)
    opts = recon.ReconOptions.from_dict({k: v for k, v in options.items() if k in recon.ReconOptions.keys()})
    times = (take.frameset_ts[list(task.window)] - take.frameset_ts[task.window[0]]) * 1e-9
    try:
        results = recon.spacetime.solve_window(frames, cams, task.volume, opts, times, scene)
    except ValueError as e:
        raise InputError(
            f"{task.take}: framesets {task.window[0]}..{task.window[-1]}: {' '.join(str(e).split())}"
        ) from None
    out: list[dict[str, Any]] = []
    bg = backgrounds_used(take, take.names, options.get("background", 0.0))
    no_blobs = [np.zeros((0, 3)), np.zeros(0), np.zeros(0)]
    for k, res in enumerate(results[task.warmup :]):
        frameset = task.window[task.warmup + k]
        q = voxel_quality(res, take, frameset, models, bg)
        q.update(seconds=res.seconds, n_blobs=0, input_rmse_dn=res.figures["input_rmse"])
        out.append(
            {
                "index": task.index + k,
                "density": res.rho,
                "velocity": res.velocity,
                "gains": res.gains,
                "blobs": no_blobs,
                "quality": q,
            }
        )
    share = (time.perf_counter() - t_start) / max(len(out), 1)
    for r in out:
        r["quality"]["task_seconds"] = share
    return out


def voxel_quality(res, take: Take, t: int, models: dict, backgrounds: dict) -> dict:
    """Held-out relative RMSE (the held-out cameras' own, unrefined models) and density NRMSE vs truth."""
    q = {}
    held = [h for h in take.holdout_cameras() if h in models]
    renders = heldout_renders(res.rho, res.volume, models, take.images(t, held), backgrounds, res.sigma_t, res.I_inf)
    if renders:
        q["heldout_rel_rmse"] = float(np.mean([err for _, err in renders.values()]))
    truth = take.truth_density(t)
    if truth is not None:
        q["density_nrmse"] = nrmse(res.density(truth.shape), truth)
    v_true = take.truth_velocity(t)
    if v_true is not None and res.velocity is not None and v_true.shape == res.velocity.shape and truth is not None:
        q["velocity_rel_rmse"] = velocity_error(res.velocity, v_true, truth)
    return q


def velocity_error(v, v_true, rho_true) -> float:
    """|v - v_true| / |v_true| (RMS over the voxels whose true density is above 10 % of its peak)."""
    smoke = rho_true > 0.1 * max(float(rho_true.max()), 1e-30)
    if not smoke.any():
        return float("nan")
    d, r = (v - v_true)[smoke], v_true[smoke]
    return float(np.sqrt((d**2).sum() / max(float((r**2).sum()), 1e-30)))


def run_task(task: Task) -> list[dict]:
    """A worker's entry: a window (method voxels) or one timestep, as a list of results."""
    with recon.cache.shared_folder(task.geometry or None):
        return reconstruct_window(task) if task.window else [reconstruct_timestep(task)]


def reconstruct_timestep(task: Task) -> dict:
    """Reconstruct one timestep (in a worker); returns index, density, blobs and quality figures."""
    t_start = time.perf_counter()
    take, models, backgrounds = _inputs(task)
    images = take.images(task.frameset, task.inputs)
    options = dict(task.options)
    scalar = options.get("background", 0.0)
    bg = {n: scalar if b is None else b for n, b in backgrounds.items()}
    if any(backgrounds[n] is not None for n in images):  # the take's empty-scene frames (Eq. 5.6)
        options["background"] = {n: bg[n] for n in images}
    try:
        rec = recon.reconstruct(images, {n: models[n] for n in images}, task.volume, **options)
    except ValueError as e:  # recon.errors InputError / OptionError (ValueErrors): the images, models or options
        raise InputError(f"{task.take}: frameset {task.frameset}: {' '.join(str(e).split())}") from None
    # n_blobs, residual_rms and the stored blobs exist only for the blob method; a two-view method set by
    # --option method=... would fail here (it used to fail below with AttributeError).
    assert isinstance(rec, recon.Reconstruction), "firerig process stores blobs: the two-view methods make none"
    rho = rec.density()
    q = evaluate(rec, rho, take, task.frameset, models, bg)
    q.update(
        seconds=rec.seconds,
        n_blobs=rec.n_blobs,
        input_rmse=float(np.sqrt(np.mean([s.residual_rms**2 for s in rec.slices]))),
        task_seconds=time.perf_counter() - t_start,
    )
    return {"index": task.index, "density": rho, "blobs": reconstruction_blobs(rec), "quality": q}
