"""Named option sets for recon.reconstruct, chosen from the measured time-vs-held-out-error Pareto front.

    recon.reconstruct(images, cameras, volume, **presets.options("fast", I_inf=240.0))

Chosen from `firerig bench recon` (full run, both scenes, 5 cameras on the sim rig's 90-degree arc,
held-out relative RMSE over 4 held-out cameras, single-threaded BLAS on 2 shared cores; study 'pareto' of
out/bench-recon/results.csv), among the points reachable by options alone (image binning is not a
reconstruct option, and n_slices depends on the grid). Seconds are one run's; errors are deterministic:

  preset    options                                   plume s / held-out   torch s / held-out
  fast      blobs_per_ray 0.15, 1 resample from        0.60 / 0.1325        0.54 / 0.2537
            this and the adjacent slices (the thesis's method alone)
  balanced  blobs_per_ray 0.25, 1 resample as fast,    4.38 / 0.0892        4.25 / 0.1715
            15 iterations of exact-ray refinement (recon.refine)
  accurate  blobs_per_ray 0.5, 1 resample, 30          6.80 / 0.0802        6.72 / 0.1478
            iterations of exact-ray refinement
  (non-negative SART, recon.peers astra_sart 100       7.28 / 0.1179        6.86 / 0.1793)
  (exact-ray SIRT, recon.peers sirt3d 100              10.53 / 0.0856       8.55 / 0.1568)

Balanced is 0.757 x SART's held-out error on the plume at 0.60 x its time (same run). The refinement is the
largest gain on the front: the thesis's method alone reaches 0.1170 at best (blobs_per_ray 0.5, 1.6 s).
blobs_per_ray 0.5 with 5 refinement iterations ties balanced (4.50 s / 0.0877) but its 3D NRMSE is
worse (0.444 against 0.357), so balanced keeps 0.25 and 15. Two or three resamples, image smoothing and
refinement without a resample are dominated (Figures 5.11, Table 5.2; 0.1463 at 2.85 s).
"""
from __future__ import annotations

PRESETS: dict[str, dict] = {
    "fast": {"blobs_per_ray": 0.15, "resample_steps": 1, "refine_iterations": 0},
    "balanced": {"blobs_per_ray": 0.25, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": 15},
    "accurate": {"blobs_per_ray": 0.5, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": 30},
    # live use (pipeline.live): the thesis's coarse pass alone on 16 slices, for images of ~80x60 pixels
    "preview": {"blobs_per_ray": 0.5, "resample_steps": 0, "refine_iterations": 0, "n_slices": 16},
}


def options(preset: str, **overrides) -> dict:
    """recon.reconstruct keyword options of `preset` (a PRESETS name), updated by `overrides`.

    Raises ValueError for an unknown preset name. The returned dict is a fresh copy.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    return {**PRESETS[preset], **overrides}
