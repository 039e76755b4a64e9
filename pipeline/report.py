"""Figures and pictures people look at: summaries of quality, held-out comparisons as PNG."""

from __future__ import annotations

import pathlib

import numpy as np

import recon
from calib.formats import load_camera_models
from capture.recording import Take
from recon.errors import InputError

from .density import DensityFile, check_identity
from .reconstruct import backgrounds_used, heldout_renders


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


def compare_heldout(
    density_path, take_path, cameras_dir, png, t: int = 0, method: str = "ray", layers=None, force: bool = False
) -> list[str]:
    """Render timestep t of the density into each held-out camera beside the recorded image; write PNG.

    The error is pipeline.reconstruct.heldout_renders over the backgrounds the reconstruction used, the
    function `process` stores as quality/heldout_rel_rmse, so the two print the same number.
    `png`: a path or a binary file object. method: ray tracing, or recon.ibr's 'mlvr' / 'ldi' (`layers`),
    warping the take's input images of that frameset. The take and models must be those the density was
    made from (pipeline.density.check_identity; force: warn instead). Colour densities are scored over
    all channels and drawn in colour.
    """
    from recon.ibr import check_method

    from .rendering import frameset_text, source_offset, take_renderer

    check_method(method, layers)
    models = load_camera_models(cameras_dir)
    with DensityFile(density_path, complete=True) as d, Take(take_path) as take:
        check_identity(d, take_path, cameras_dir, force)
        check_channels(d, take)
        prov = d.provenance
        held = [h for h in take.holdout_cameras() if h in models]
        if not held:
            raise InputError(f"{take_path}: no held-out camera with a model in {cameras_dir}")
        volume, params = d.volume, d.parameters
        frameset = prov["timesteps"][0] + t
        rho = d.density(t)
        imgs = take.images(frameset, held)
        sigma_t = params.get("sigma_t", 1.0)
        I_inf = params.get("I_inf", recon.api.default_I_inf(next(iter(imgs.values()))))
        if method != "ray" and d.colour:
            raise InputError(f"--method {method}: {density_path} is a colour density (recon.ibr warps grey views)")
        warp = None if method == "ray" else take_renderer(d, t, take_path, cameras_dir)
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
        velocity_lines = velocity_score_lines(d, take, t, frameset)
    title = (
        f"{pathlib.Path(density_path).name}: timestep {t} "
        f"({frameset_text(prov, t, source_offset({**prov, 'take': str(take_path)}))}); recorded and rendered "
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
        diff = np.asarray(rendered - imgs[h], float)
        diff = diff.mean(axis=2) if diff.ndim == 3 else diff  # colour: the channels' mean difference
        clipped = float(np.mean(np.abs(diff) > vmax / 4))
        for ax, im, label in (
            (row[0], imgs[h], f"{h}: recorded"),
            (row[1], rendered, f"{h}: reconstruction ({method})"),
            (
                row[2],
                diff,
                f"difference (rel. RMSE {err:.3f})\nscale +/-{vmax / 4:.0f} DN, {100 * clipped:.1f} % beyond",
            ),
        ):
            if np.ndim(im) == 3:  # colour: the channels on one scale
                ax.imshow(np.clip(np.asarray(im, float) / vmax, 0, 1))
                art = plt.cm.ScalarMappable(plt.Normalize(0, vmax), "gray")
            else:
                kw = (
                    dict(cmap="inferno", vmin=0, vmax=vmax)
                    if "difference" not in label
                    else dict(cmap="coolwarm", vmin=-vmax / 4, vmax=vmax / 4)
                )
                art = ax.imshow(im, **kw)
            ax.set_title(label, fontsize=9)
            ax.axis("off")
            fig.colorbar(art, ax=ax, fraction=0.035).set_label("intensity (DN)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return lines


def check_channels(d: DensityFile, take: Take) -> None:
    """Refuse a take whose images have other channels than the density (a grey density, an RGB take)."""
    if (take.channels() == 3) != d.colour:
        raise InputError(
            f"{take.path} records {'RGB' if take.channels() == 3 else 'grey'} images but {d.path} holds "
            f"{', '.join(d.channels)} density: not the take it was made from"
        )


def velocity_score_lines(d: DensityFile, take: Take, t: int, frameset: int) -> list[str]:
    """The stored velocity of timestep t against a simulated take's true velocity (pipeline.reconstruct's
    velocity_error), or nothing when either is missing."""
    from .reconstruct import velocity_error

    v_true, rho_true, v = take.truth_velocity(frameset), take.truth_density(frameset), d.velocity(t)
    if v is None or v_true is None or rho_true is None or v_true.shape != v.shape:
        return []
    rho_true = rho_true.sum(axis=-1) if rho_true.ndim == 4 else rho_true
    err = velocity_error(v, v_true, rho_true)
    speed = float(np.sqrt((v_true[rho_true > 0.1 * rho_true.max()] ** 2).sum(axis=-1).mean()))
    return [
        f"  velocity against the simulator's: relative RMSE {err:.4f} in the smoke (true RMS speed {speed:.3f} m/s)"
    ]


def predict_lines(density_path, take_path, cameras_dir, k: int, force: bool = False) -> list[str]:
    """`evaluate --predict K`: each stored timestep t's density advected K timesteps forward by its stored
    velocity (recon.spacetime.advect), rendered into the held-out cameras and scored (relative RMSE) against
    their recorded frameset t + K, beside persistence (the unmoved density at t); means over t."""
    from recon.spacetime import advect

    def advect_channels(rho, v, volume, dt):
        if rho.ndim == 3:
            return advect(rho, v, volume, dt)
        return np.stack([advect(rho[..., c], v, volume, dt) for c in range(rho.shape[-1])], axis=-1)

    if not 1 <= k <= 1000:
        raise InputError(f"--predict must be 1..1000 timesteps, got {k}")
    models = load_camera_models(cameras_dir)
    with DensityFile(density_path, complete=True) as d, Take(take_path) as take:
        check_identity(d, take_path, cameras_dir, force)
        check_channels(d, take)
        if not d.has_velocity:
            raise InputError(f"{density_path}: holds no velocity (made by a per-timestep method)")
        prov = d.provenance
        held = [h for h in take.holdout_cameras() if h in models]
        if not held:
            raise InputError(f"{take_path}: no held-out camera with a model in {cameras_dir}")
        T, volume, times = d.n_timesteps, d.volume, d.times
        if T <= k:
            raise InputError(f"{density_path}: {T} timesteps, too few to predict {k} ahead")
        params = prov["parameters"]
        sigma_t = params.get("sigma_t", 1.0)
        errors: dict[str, list[float]] = {"prediction": [], "persistence": []}
        for t in range(T - k):
            rho, v = d.density(t), d.velocity(t)
            dt = float(times[t + k] - times[t]) / k
            moved = rho
            for _ in range(k):
                moved = advect_channels(moved, v, volume, dt)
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
