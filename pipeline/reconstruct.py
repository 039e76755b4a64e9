"""`firerig reconstruct`: every frameset of a take -> a density sequence, with quality figures."""
from __future__ import annotations

import sys

import numpy as np

import recon
from recon.metrics import nrmse, relative_rmse

from .density import DensityWriter, reconstruction_blobs, sha256
from .take import InputError, Take, load_camera_models


def scene_parameters(take: Take) -> dict:
    """I_inf, sigma_t from the rig's [scene] table where present (simulated or declared by the user)."""
    sc = take.rig.scene or {}
    out = {}
    if "I_inf" in sc:
        out["I_inf"] = float(sc["I_inf"])
    if "sigma_t" in sc:
        out["sigma_t"] = float(sc["sigma_t"])
    return out


def check_models(take: Take, models: dict, folder) -> list[str]:
    """The input cameras to use; refuses models that do not match the take's cameras."""
    inputs = [n for n in take.input_cameras() if n in models]
    if not inputs:
        raise InputError(f"{folder}: none of the take's input cameras ({', '.join(take.input_cameras())}) "
                         "has a model here")
    for n in inputs + [h for h in take.holdout_cameras() if h in models]:
        H, W = take.f[f"cameras/{n}/frames"].shape[1:3]
        if tuple(models[n].imagersize()) != (W, H):
            raise InputError(f"{folder}/{n}.cameramodel is {tuple(models[n].imagersize())}, "
                             f"the take's {n} frames are {W}x{H}")
    return inputs


def evaluate(rec, take: Take, t: int, models: dict) -> tuple[dict, dict]:
    """Held-out relative RMSE (rendered vs recorded held-out views) and density NRMSE vs truth."""
    q, renders = {}, {}
    held = [h for h in take.holdout_cameras() if h in models]
    imgs = take.images(t, held)
    errs = []
    for h in held:
        if h in imgs:
            renders[h] = rec.render(models[h])
            errs.append(relative_rmse(renders[h], imgs[h]))
    if errs:
        q["heldout_rel_rmse"] = float(np.mean(errs))
    truth = take.truth_density(t)
    if truth is not None:
        q["density_nrmse"] = nrmse(rec.density(truth.shape), truth)
    return q, renders


def run(take_path, cameras_dir, out, timesteps=None, shape=None, progress=sys.stderr, **options) -> list[dict]:
    """Reconstruct frameset range `timesteps` (a slice, default all); returns per-timestep figures."""
    with Take(take_path) as take:
        models = load_camera_models(cameras_dir)
        inputs = check_models(take, models, cameras_dir)
        ts = range(take.n_framesets)[timesteps or slice(None)]
        if len(ts) == 0:
            raise InputError(f"{take_path}: no framesets in the requested range")
        volume = take.volume(shape)
        params = {**scene_parameters(take), **options}
        t0 = take.frameset_ts[0]
        provenance = {"take": str(take_path), "take_sha256": sha256(take_path), "cameras_dir": str(cameras_dir),
                      "cameras": inputs, "parameters": params, "timesteps": [ts.start, ts.stop]}
        writer = DensityWriter(out, volume, (take.frameset_ts[list(ts)] - t0) * 1e-9, provenance)
        figures = []
        try:
            for j, t in enumerate(ts):
                images = take.images(t, inputs)
                rec = recon.reconstruct(images, {n: models[n] for n in images}, volume, **params)
                q, _ = evaluate(rec, take, t, models)
                q.update(seconds=rec.seconds, input_rmse=float(np.sqrt(np.mean([s.residual_rms ** 2 for s in rec.slices]))))
                writer.write(j, rec.density(), reconstruction_blobs(rec), q)
                figures.append(q)
                print(f"\rreconstruct: {j + 1}/{len(ts)} timesteps, {rec.seconds:.1f} s each", end="",
                      file=progress, flush=True)
            print(file=progress)
        except BaseException:
            writer.f.close()  # left with complete=False: never looks finished
            raise
        writer.close()
    return figures
