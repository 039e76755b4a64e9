"""Named option sets for recon.reconstruct, chosen from the measured time-vs-held-out-error Pareto front.

    recon.reconstruct(images, cameras, volume, **presets.options("fast", I_inf=240.0))

Chosen from `firerig bench recon` (full run, both scenes, 5 cameras on the sim rig's 90-degree arc,
held-out relative RMSE over 4 held-out cameras, single-threaded BLAS on 2 shared cores; study 'pareto' of
out/bench-recon/results.csv), among the points reachable by options alone (image binning is not a
reconstruct option, and n_slices depends on the grid). Seconds are one run's; errors are deterministic:

  preset    options                                 plume s / held-out   torch s / held-out
  fast      blobs_per_ray 0.15, 1 resample          0.75 / 0.1350        0.73 / 0.2400
  balanced  blobs_per_ray 0.25, 1 resample from     1.33 / 0.1217        1.55 / 0.1906
            this and the adjacent slices
  accurate  balanced + 1 defect-correction pass      4.72 / 0.1064        (quick run: plume only)
            (refine_steps 1: exact ray tracing
            corrects the slice model; beyond thesis)
  (was: blobs_per_ray 0.5, 1 resample from          5.33 / 0.1170        5.08 / 0.1803)
            this and the adjacent slices
  (reconstruct's defaults: blobs_per_ray 0.5,       1.24 / 0.1321        1.19 / 0.2234: dominated by balanced)
  (non-negative SART, recon.peers astra_sart 100    6.47 / 0.1179        6.71 / 0.1793)

The accurate row is from `firerig bench recon --quick` after refine_steps was added: 0.902 x non-negative
SART's held-out error (0.859 x against clean renders) at 0.725 x its time, in the same run.
Resampling once is the cheapest gain in the sweep (Figure 5.11's single resample); more blobs without it
(0.8: 3.4 s / 0.1224, 2.7 s / 0.1913) and image smoothing (smooth_slices 1: +-1 %) are dominated.
"""
from __future__ import annotations

PRESETS: dict[str, dict] = {
    "fast": {"blobs_per_ray": 0.15, "resample_steps": 1, "refine_iterations": 0},
    "balanced": {"blobs_per_ray": 0.25, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": 15},
    "accurate": {"blobs_per_ray": 0.5, "resample_steps": 1, "resample_neighbours": True, "refine_iterations": 30},
}


def options(preset: str, **overrides) -> dict:
    """recon.reconstruct keyword options of `preset` (a PRESETS name), updated by `overrides`.

    Raises ValueError for an unknown preset name. The returned dict is a fresh copy.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    return {**PRESETS[preset], **overrides}
