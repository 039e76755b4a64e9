"""Simulated scenes for the reconstruction benches: flames, their cameras and images, and how they are scored.

Scenes: capture.simflame's 'plume' (thick, turbulent) and 'torch' (thin sheet) densities on the sim rig's
volume (rigs/sim-5cam.toml), rendered through the true camera models (recon.render.render_image) with
capture.sim's sensor noise (add_noise). Cameras are copies of the rig's cam0 at other azimuths on its
90-degree arc (CAMERA_SETS inputs, HELDOUT_AZ held out, in no input set).
"""

from __future__ import annotations

import dataclasses
import zlib

import numpy as np

from recon.geometry import Volume
from recon.resolution import bin_image, binned_model  # re-exported: the benches' binning

SCENES = ("plume", "torch")
HELDOUT_AZ = (11.25, 33.75, 56.25, 78.75)
CAMERA_SETS = {
    2: (0.0, 90.0),
    3: (0.0, 45.0, 90.0),
    5: (0.0, 22.5, 45.0, 67.5, 90.0),
    10: tuple(float(a) for a in np.linspace(0.0, 90.0, 10)),
}


def cam_name(az: float) -> str:
    return f"az{az:06.2f}"


# ----------------------------------------------------------------------------------------------- scenes


@dataclasses.dataclass
class Scene:
    """A simulated flame and its noisy images from every camera the bench uses (name -> uint8 (H, W))."""

    name: str
    volume: Volume
    truth: np.ndarray
    sigma_t: float
    I_inf: float
    background: float
    models: dict
    images: dict
    clean: dict  # the noise-free renders of the truth, name -> float (H, W)

    def inputs(self, n_cameras: int, resolution: int = 1) -> tuple[dict, dict]:
        """(images, models) of the n_cameras input set, binned `resolution` x `resolution` if > 1."""
        names = [cam_name(a) for a in CAMERA_SETS[n_cameras]]
        images = {n: self.images[n] for n in names}
        models = {n: self.models[n] for n in names}
        if resolution > 1:
            images = {n: bin_image(im, resolution) for n, im in images.items()}
            models = {n: binned_model(m, resolution) for n, m in models.items()}
        return images, models


def camera_models(rig, azimuths) -> dict:
    """True models of copies of the rig's cam0 at the given azimuths (deg), by cam_name."""
    from capture.rig import CameraSpec
    from capture.simrig import sim_camera_model

    base = rig.camera("cam0")
    return {
        cam_name(a): sim_camera_model(
            CameraSpec(cam_name(a), base.backend, "input", {**base.options, "azimuth_deg": float(a)})
        )
        for a in azimuths
    }


def all_azimuths(camera_counts) -> list[float]:
    return sorted({a for n in camera_counts for a in CAMERA_SETS[n]} | set(HELDOUT_AZ))


def make_scene(preset: str, rig, azimuths, seed: int | None = None, models: dict | None = None, shape=None) -> Scene:
    """The flame `preset` (capture.simflame, the rig's [scene] seed and shape unless given) seen by cameras at
    `azimuths` (models: their camera_models, if already made)."""
    from capture.sim import add_noise
    from capture.simflame import FlameSimulation
    from recon.geometry import Volume
    from recon.render import render_image

    sc = rig.scene
    seed = int(sc.get("seed", 0)) if seed is None else seed
    volume = Volume(tuple(rig.volume_min), tuple(rig.volume_max), tuple(shape or sc.get("shape", (96, 64, 64))))
    truth = FlameSimulation(preset, volume.shape, seed).density
    sigma_t, I_inf, bg = float(sc.get("sigma_t", 10.0)), float(sc.get("I_inf", 240.0)), float(sc.get("background", 0.0))
    models = models if models is not None else camera_models(rig, azimuths)
    o = rig.camera("cam0").options
    images, clean = {}, {}
    for n in (cam_name(a) for a in azimuths):
        clean[n] = render_image(truth, volume, models[n], sigma_t, I_inf, bg)
        rng = np.random.default_rng([seed, zlib.crc32(f"{preset}/{n}".encode())])
        images[n] = add_noise(
            clean[n], np.uint8, float(o.get("full_well_e", 6000.0)), float(o.get("read_noise_dn", 1.0)), rng
        )
    return Scene(preset, volume, truth, sigma_t, I_inf, bg, {n: models[n] for n in images}, images, clean)


# -------------------------------------------------------------------------------------------- scoring


class Projector:
    """Renders through per-camera exact-ray operators (recon.render.ray_operator: ray_matrix's rows, matrix-free
    for large cameras; its own per-process cache builds each camera's once)."""

    def __init__(self, volume, models: dict):
        self.volume, self.models = volume, models

    def matrix(self, name: str):
        from recon.render import ray_operator

        return ray_operator(self.volume, self.models[name])

    def line_integrals(self, rho, name: str) -> np.ndarray:
        return self.matrix(name).image(np.asarray(rho, np.float32))

    def render(self, rho, name: str, sigma_t: float, I_inf: float, background: float = 0.0) -> np.ndarray:
        from recon.imaging import forward

        return forward(sigma_t * self.line_integrals(rho, name), I_inf, background)


def score(scene: Scene, projector: Projector, rho, input_names) -> dict:
    """The thesis's error figures of density `rho` (Z, Y, X): see the module docstring."""
    from recon.metrics import mse, nrmse, relative_rmse

    def render(n):
        return projector.render(rho, n, scene.sigma_t, scene.I_inf, scene.background)

    held = [cam_name(a) for a in HELDOUT_AZ]
    e_in = [mse(render(n), scene.images[n]) for n in input_names]
    r_held = {n: render(n) for n in held}
    e_held = [mse(r_held[n], scene.images[n]) for n in held]
    return dict(
        mse_input=float(np.mean(e_in)),
        mse_heldout=float(np.mean(e_held)),
        mse_all=float(np.mean(e_in + e_held)),
        heldout_rel_rmse=float(np.mean([relative_rmse(r_held[n], scene.images[n]) for n in held])),
        heldout_clean_rel_rmse=float(np.mean([relative_rmse(r_held[n], scene.clean[n]) for n in held])),
        nrmse_3d=nrmse(rho, scene.truth),
    )


def reference_row(scene: Scene, projector: Projector) -> dict:
    """The 'reference' study's row: the truth itself scored (the floor of the image errors)."""
    return {
        "scene": scene.name,
        "study": "reference",
        "label": "truth",
        "method": "truth",
        "cameras": 5,
        "seconds": 0.0,
        **score(scene, projector, scene.truth, list(scene.inputs(5)[0])),
    }
