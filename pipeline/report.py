"""Figures and pictures people look at: summaries of quality, held-out comparisons as PNG."""

from __future__ import annotations

import json
import pathlib

import h5py
import numpy as np

import recon

from .density import is_density, open_h5, volume_of
from .reconstruct import backgrounds_used, heldout_renders
from .take import InputError, Take, load_camera_models


def summary_lines(figures: list[dict]) -> list[str]:
    lines = []
    for key, label in (
        ("heldout_rel_rmse", "held-out relative RMSE"),
        ("density_nrmse", "3D density NRMSE"),
        ("velocity_rel_rmse", "velocity relative RMSE (in the smoke)"),
        ("input_rmse", "input residual RMS (optical depth)"),
        ("input_rmse_dn", "input residual RMS (DN, fitted pixels)"),
        ("seconds", "seconds per timestep"),
    ):
        vals = np.array([f[key] for f in figures if key in f], float)
        if len(vals):
            lines.append(f"  {label:36s} mean {vals.mean():.4f}  min {vals.min():.4f}  max {vals.max():.4f}")
    return lines


def open_density(path) -> h5py.File:
    """A complete density file, open for reading (one-line InputError otherwise)."""
    f = open_h5(path)
    if not is_density(f) or not f.attrs.get("complete", False):
        f.close()
        raise InputError(f"{path}: not a complete firerig density file")
    return f


def compare_heldout(
    density_path, take_path, cameras_dir, png, t: int = 0, method: str = "ray", layers=None
) -> list[str]:
    """Render timestep t of the density into each held-out camera beside the recorded image; write PNG.

    The error is pipeline.reconstruct.heldout_renders over the backgrounds the reconstruction used, the
    function `process` stores as quality/heldout_rel_rmse, so the two print the same number.
    `png`: a path or a binary file object. method: ray tracing, or recon.ibr's 'mlvr' / 'ldi' (`layers`),
    warping the take's input images of that frameset.
    """
    from recon.ibr import check_method

    from .render_cmd import take_renderer

    check_method(method, layers)
    models = load_camera_models(cameras_dir)
    with open_density(density_path) as f, Take(take_path) as take:
        prov = json.loads(f.attrs["provenance"])
        held = [h for h in take.holdout_cameras() if h in models]
        if not held:
            raise InputError(f"{take_path}: no held-out camera with a model in {cameras_dir}")
        if not 0 <= t < f["density"].shape[0]:
            raise InputError(f"{density_path}: timestep {t} out of range")
        volume = volume_of(f)
        params = prov["parameters"]
        frameset = prov["timesteps"][0] + t
        rho = f["density"][t]
        imgs = take.images(frameset, held)
        sigma_t = params.get("sigma_t", 1.0)
        I_inf = params.get("I_inf", recon.api.default_I_inf(next(iter(imgs.values()))))
        warp = None if method == "ray" else take_renderer(f, t, take_path, cameras_dir)
        renderer = None if warp is None else (lambda m, bg: warp.render(m, method, layers, bg))
        renders = heldout_renders(
            rho,
            volume,
            models,
            imgs,
            backgrounds_used(take, imgs, params.get("background", 0.0)),
            sigma_t,
            I_inf,
            renderer,
        )
        velocity_lines = velocity_score_lines(f, take, t, frameset)
    title = (
        f"{pathlib.Path(density_path).name}: timestep {t} (frameset {frameset}); recorded and rendered "
        "on the same scale, DN"
    )
    lines = _heldout_figure(renders, imgs, frameset, method, layers, png, title)
    lines += velocity_lines
    if isinstance(png, (str, bytes)) or hasattr(png, "__fspath__"):
        lines.append(f"  comparison image: {png}")
    return lines


def _heldout_figure(renders: dict, imgs: dict, frameset: int, method: str, layers, png, title: str) -> list[str]:
    """recorded | rendered | difference per held-out camera (one DN scale a row) written to `png`; returns the
    per-camera error lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(renders), 3, figsize=(11, 3.4 * len(renders)), squeeze=False)
    lines = []
    for row, (h, (rendered, err)) in zip(axes, renders.items()):
        lines.append(
            f"  held-out camera {h}, frameset {frameset}: relative RMSE {err:.4f}"
            + ("" if method == "ray" else f" ({method}{'' if layers is None else f', {layers} layers'})")
        )
        vmax = max(float(imgs[h].max()), 1.0)
        for ax, im, title in (
            (row[0], imgs[h], f"{h}: recorded"),
            (row[1], rendered, f"{h}: reconstruction"),
            (row[2], rendered - imgs[h], f"difference (rel. RMSE {err:.3f})"),
        ):
            kw = (
                dict(cmap="inferno", vmin=0, vmax=vmax)
                if "difference" not in title
                else dict(cmap="coolwarm", vmin=-vmax / 4, vmax=vmax / 4)
            )
            art = ax.imshow(im, **kw)
            ax.set_title(title)
            ax.axis("off")
            fig.colorbar(art, ax=ax, fraction=0.035).set_label("intensity (DN)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return lines


def velocity_score_lines(f, take: Take, t: int, frameset: int) -> list[str]:
    """The stored velocity of timestep t against a simulated take's true velocity (pipeline.reconstruct's
    velocity_error), or nothing when either is missing."""
    from .reconstruct import velocity_error

    v_true, rho_true = take.truth_velocity(frameset), take.truth_density(frameset)
    if "velocity" not in f or v_true is None or rho_true is None or v_true.shape != f["velocity"].shape[1:]:
        return []
    err = velocity_error(f["velocity"][t], v_true, rho_true)
    speed = float(np.sqrt((v_true[rho_true > 0.1 * rho_true.max()] ** 2).sum(axis=-1).mean()))
    return [
        f"  velocity against the simulator's: relative RMSE {err:.4f} in the smoke (true RMS speed {speed:.3f} m/s)"
    ]


def predict_lines(density_path, take_path, cameras_dir, k: int) -> list[str]:
    """`evaluate --predict K`: each stored timestep t's density advected K timesteps forward by its stored
    velocity (recon.spacetime.advect), rendered into the held-out cameras and scored (relative RMSE) against
    their recorded frameset t + K, beside persistence (the unmoved density at t); means over t."""
    from recon.spacetime import advect

    if not 1 <= k <= 1000:
        raise InputError(f"--predict must be 1..1000 timesteps, got {k}")
    models = load_camera_models(cameras_dir)
    with open_density(density_path) as f, Take(take_path) as take:
        if "velocity" not in f:
            raise InputError(f"{density_path}: holds no velocity (made by a per-timestep method)")
        prov = json.loads(f.attrs["provenance"])
        held = [h for h in take.holdout_cameras() if h in models]
        if not held:
            raise InputError(f"{take_path}: no held-out camera with a model in {cameras_dir}")
        T, volume, times = f["density"].shape[0], volume_of(f), f["time"][()]
        if T <= k:
            raise InputError(f"{density_path}: {T} timesteps, too few to predict {k} ahead")
        params = prov["parameters"]
        sigma_t = params.get("sigma_t", 1.0)
        errors: dict[str, list[float]] = {"prediction": [], "persistence": []}
        for t in range(T - k):
            rho, v = f["density"][t], f["velocity"][t]
            dt = float(times[t + k] - times[t]) / k
            moved = rho
            for _ in range(k):
                moved = advect(moved, v, volume, dt)
            imgs = take.images(prov["timesteps"][0] + t + k, held)
            I_inf = params.get("I_inf", recon.api.default_I_inf(next(iter(imgs.values()))))
            bg = backgrounds_used(take, imgs, params.get("background", 0.0))
            for label, r in (("prediction", moved), ("persistence", rho)):
                renders = heldout_renders(r, volume, models, imgs, bg, sigma_t, I_inf)
                errors[label].append(float(np.mean([e for _, e in renders.values()])))
    pred, pers = np.mean(errors["prediction"]), np.mean(errors["persistence"])
    return [
        f"  predict {k} timestep{'s' * (k > 1)} ahead over {T - k} timesteps, held out {', '.join(held)}: "
        f"relative RMSE {pred:.4f} advected by the stored velocity, {pers:.4f} unmoved (persistence); "
        f"ratio {pred / max(pers, 1e-12):.3f}"
    ]
