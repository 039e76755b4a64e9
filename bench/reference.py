"""Deterministic reference errors of recon.reconstruct, the two-view methods, the peers and the slice systems.

`firerig bench reference [--out FILE]` reconstructs a coarse plume (24 x 32 x 32) with a fixed set of
option combinations (every stage and option path: resampling rules, smoothing, saturation, solvers, 'auto',
colour, two views) and prints (or writes) the held-out errors and sizes as JSON. A refactor that keeps
behaviour must give the same figures (times are not recorded; the options reports may gain keys): compare
the files of two checkouts.
"""

from __future__ import annotations

import json
import sys
import warnings

import numpy as np

from .harness import SIM_RIG, limit_blas_threads


def add_arguments(p) -> None:
    p.add_argument("--out", default=None, help="JSON file to write (default: standard output)")


CONFIGS: dict[str, dict] = {
    "default": {},
    "fast": dict(blobs_per_ray=0.15, refine_iterations=0),
    "r0": dict(resample_steps=0, refine_iterations=0),
    "smooth_drop": dict(smooth_slices=1, saturated="drop", refine_iterations=3),
    "density_nn": dict(
        resample_by="density", variance="nn", resample_neighbours=False, refine_iterations=0, resample_steps=2
    ),
    "nnmin_fista": dict(variance="nn-min", solver="fista", refine_iterations=0, n_slices=8),
    "spacing": dict(blob_spacing=0.02, refine_iterations=0, k=2.5),
    "auto": dict(blobs_per_ray="auto", refine_iterations=0, n_slices=8),
}


def reference() -> dict:
    """The reference figures as a JSON-ready dict."""
    from capture.rig import load_rig

    from . import recon as B

    rig = load_rig(SIM_RIG)
    az = B.all_azimuths((2, 5))
    scene = B.make_scene("plume", rig, az, shape=(24, 32, 32))
    proj = B.Projector(scene.volume, scene.models)
    out: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out.update(_blob_figures(scene, proj))
        out.update(_colour_figures(scene))
        out.update(_two_view_figures(scene))
        out.update(_peer_figures(scene, proj))
        sy = B.slice_systems(scene, 5, 0.25, [3, 10])
        out["slice_systems"] = [[A.shape, round(float(A.sum()), 8), round(float(b.sum()), 8)] for A, b in sy]
    return out


def _blob_figures(scene, proj) -> dict:
    """Each of CONFIGS on five views: held-out error, 3D NRMSE, blobs, residual and the resolved options."""
    import recon

    from . import recon as B

    out = {}
    for name, opts in CONFIGS.items():
        im, mo = scene.inputs(5)
        res = recon.reconstruct(im, mo, scene.volume, I_inf=scene.I_inf, sigma_t=scene.sigma_t, **opts)
        assert isinstance(res, recon.Reconstruction)
        s = B.score(scene, proj, res.density(), list(im))
        o = {k: v for k, v in res.options.items() if k not in ("auto",)}
        if "auto" in res.options:
            o["auto"] = [
                {k: (round(v, 10) if isinstance(v, float) else v) for k, v in d.items()} for d in res.options["auto"]
            ]
        out[name] = dict(
            heldout=round(s["heldout_rel_rmse"], 10),
            nrmse=round(s["nrmse_3d"], 10),
            n_blobs=res.n_blobs,
            resid=round(float(np.mean([x.residual_rms for x in res.slices])), 12),
            options=json.loads(json.dumps(o, default=str)),
        )
    return out


def _colour_figures(scene) -> dict:
    """Colour, shared and per-channel blobs, on the five views tinted into three channels."""
    import recon

    out = {}
    im, mo = scene.inputs(5)
    rgb = {n: np.stack([a, (a * 0.8).astype(np.uint8), (a * 0.5).astype(np.uint8)], -1) for n, a in im.items()}
    for col in ("shared", "per-channel"):
        res = recon.reconstruct(
            rgb, mo, scene.volume, I_inf=scene.I_inf, sigma_t=scene.sigma_t, colour=col, refine_iterations=2, n_slices=8
        )
        assert isinstance(res, recon.Reconstruction)
        d = res.density()
        out["rgb_" + col] = dict(
            sum=round(float(d.sum()), 6),
            n_blobs=res.n_blobs,
            I_inf=np.asarray(res.I_inf).tolist(),
            options=json.loads(json.dumps(res.options, default=str)),
        )
    return out


def _two_view_figures(scene) -> dict:
    """The two-view methods (thesis section 5.2.2) and their automatic choice, on two views."""
    import recon

    from . import recon as B

    out = {}
    im2, mo2 = scene.inputs(2)
    for m in ("multiplication", "sheet-a", "auto"):
        val = B.cam_name(45.0)
        res = recon.reconstruct(
            im2,
            mo2,
            scene.volume,
            I_inf=scene.I_inf,
            sigma_t=scene.sigma_t,
            method=m,
            n_slices=8,
            validation={val: (scene.images[val], scene.models[val])} if m == "auto" else None,
        )
        out["2v_" + m] = dict(sum=round(float(np.asarray(res.density()).sum()), 6))
    return out


def _peer_figures(scene, proj) -> dict:
    """The tomography peers' held-out error on the five views."""
    from . import peers
    from . import recon as B

    im, mo = scene.inputs(5)
    out = {}
    for m in ("sirt3d",) + (("astra_sart",) if peers.astra_available() else ()):
        rho = peers.peer_reconstruct(
            im, mo, scene.volume, method=m, I_inf=scene.I_inf, sigma_t=scene.sigma_t, iterations=20
        )
        out["peer_" + m] = round(B.score(scene, proj, rho, list(im))["heldout_rel_rmse"], 10)
    return out


def run(args) -> int:
    limit_blas_threads(1)
    text = json.dumps(reference(), indent=1, default=str)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    else:
        sys.stdout.write(text + "\n")
    return 0
