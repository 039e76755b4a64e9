"""Compile every numba kernel into its on-disk cache ahead of use: `python -m pipeline.precompile`.

scripts/setup.sh runs it, so that a fresh install's first timestep does not wait for numba (issue 22: 24 to 38
s before). The kernels (recon/_kernels: nnls, rays, blobs, splats, fit, flow, grid) are `cache=True`: numba
writes them beside their modules (recon/_kernels/__pycache__, or NUMBA_CACHE_DIR when that is set) and every
process that imports the same files loads them from there in a fraction of a second (local workers, Dask
workers that see the same tree). The work is a small scene through every entry that reaches a kernel with the
argument types a take gives them: each preset (blob slices, the Lawson-Hanson solver, exact-ray refinement,
voxels), the space-time window (poses, velocity) and the image-based renderers. compiled_signatures() counts
what is compiled, for the test that a take needs no more.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from .blas import pin_blas_threads

SHAPE = (24, 32, 32)  # a coarse grid and the sim rig's cameras binned BIN x BIN: the kernels' types do not
BIN = 4  # depend on sizes


def kernel_modules() -> list:
    """The modules that hold numba kernels (recon._kernels; their callers only import them)."""
    from recon._kernels import blobs, fit, flow, grid, nnls, rays, splats

    return [blobs, fit, flow, grid, nnls, rays, splats]


def compiled_signatures() -> dict[str, int]:
    """'recon._kernels.module.kernel' -> how many type signatures numba holds for it in this process."""
    from numba.core.registry import CPUDispatcher

    out = {}
    for mod in kernel_modules():
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher):
                out[f"{mod.__name__}.{name}"] = len(obj.signatures)
    return out


def _scene():
    """(images name -> (H, W) uint8, input models, held-out models, Volume, scene keywords) of a blob."""
    from capture.rig import load_rig
    from capture.simrig import sim_camera_models
    from recon.geometry import Volume
    from recon.render import render_image
    from recon.resolution import binned_model

    from .reconstruct import scene_parameters  # noqa: F401  (the same import chain as a worker)

    rig = load_rig(__import__("pathlib").Path(__file__).resolve().parents[1] / "rigs" / "sim-5cam.toml")
    models = {n: binned_model(m, BIN) for n, m in sim_camera_models(rig).items()}
    inputs = {c.name: models[c.name] for c in rig.cameras if c.name in models and c.role == "input"}
    held = {n: m for n, m in models.items() if n not in inputs}
    vol = Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.48), SHAPE)
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, s) for s in SHAPE), indexing="ij")
    rho = (4.0 * np.exp(-(x**2 + y**2) / 0.15 - (z + 0.3) ** 2 / 0.3)).astype(np.float32)
    scene = {"I_inf": 240.0, "sigma_t": 1.0, "background": 10.0}
    images = {
        n: np.clip(render_image(rho, vol, m, 1.0, 240.0, 10.0), 0, 255).astype(np.uint8) for n, m in inputs.items()
    }
    return images, inputs, held, vol, scene


def warm() -> dict[str, int]:
    """Run the small scene through every kernel; returns compiled_signatures()."""
    import recon
    from recon import ibr, presets, spacetime
    from recon.render import ray_operator

    images, cams, held, vol, scene = _scene()
    recs = {}
    for name in presets.PRESETS:
        recs[name] = recon.reconstruct(images, cams, vol, **presets.options(name, **scene))
    opts = presets.SPACETIME.replace(pose_rounds=1, voxel_iterations=6)
    frames = [images, images]
    bg = {n: np.full(im.shape, 10.0) for n, im in images.items()}  # a take's empty-scene frames
    spacetime.reconstruct_sequence(frames, cams, vol, opts, I_inf=240.0, sigma_t=1.0, background=bg)
    model = next(iter(held.values()), next(iter(cams.values())))
    op = ray_operator(vol, model, max_matrix_bytes=0)  # large images: the kernels recompute the samples
    for dtype in (np.float32, np.float64):
        op.backproject(op.project(np.ones(vol.shape, dtype), matrix_free=True), matrix_free=True)
    for method in ibr.METHODS:
        ibr.render_reconstruction(recs["balanced"], model, method)
    return compiled_signatures()


def main() -> int:
    pin_blas_threads(1)
    t0 = time.perf_counter()
    sigs = warm()
    print(
        f"precompile: {len(sigs)} numba kernels ready ({sum(v > 0 for v in sigs.values())} entry points compiled "
        f"or loaded from their cache) in {time.perf_counter() - t0:.1f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
