"""Named option sets for recon.reconstruct, chosen from the measured time-vs-held-out-error Pareto front.

    recon.reconstruct(images, cameras, volume, presets.FAST, I_inf=240.0)
    recon.reconstruct(images, cameras, volume, **presets.options("fast", I_inf=240.0))

Chosen from `firerig bench recon` (full run, both scenes, 5 cameras on the sim rig's 90-degree arc,
held-out relative RMSE over 4 held-out cameras, single-threaded BLAS on 2 shared cores; study 'pareto' of
out/bench-recon/results.csv), among the points reachable by options alone (image binning is not a
reconstruct option then, and n_slices depends on the grid). Seconds are one run's; errors are deterministic.
The first landed version's table (balanced has since been re-picked: see below):

  preset    options                                   plume s / held-out   torch s / held-out
  fast      blobs_per_ray 0.15, 1 resample from        0.60 / 0.1325        0.54 / 0.2537
            this and the adjacent slices (the thesis's method alone)
  balanced  blobs_per_ray 0.25, 1 resample as fast,    4.38 / 0.0892        4.25 / 0.1715
            15 iterations of exact-ray refinement (recon.refine)
  accurate  blobs_per_ray 0.5, 1 resample, 30          6.80 / 0.0802        6.72 / 0.1478
            iterations of exact-ray refinement
  (non-negative SART, bench.peers astra_sart 100       7.28 / 0.1179        6.86 / 0.1793)
  (exact-ray SIRT, bench.peers sirt3d 100              10.53 / 0.0856       8.55 / 0.1568)

Balanced was 0.757 x SART's held-out error on the plume at 0.60 x its time (same run). The refinement is
the largest gain on the front: the thesis's method alone reaches 0.1170 at best (blobs_per_ray 0.5, 1.6 s).
Two or three resamples, image smoothing and refinement without a resample are dominated (Figures 5.11,
Table 5.2; 0.1463 at 2.85 s).

Issue 12 (image binning as an option, `binning`; recon.resolution) re-picked balanced from `firerig bench
scale --presets` (the sim plume, 5 cameras at 320x240, 4 held out, one thread, each configuration run three
times and the later runs' median taken: the caches a recording warms once are warm; 2 heavily shared
cores, so read the ratios, not the seconds):

  configuration                                      s / timestep   held-out   3D NRMSE
  balanced before (bpr 0.25, 1 resample + nb, ref 15)   21.89        0.0892     0.3574
  bpr 0.5, 1 resample + nb, ref 15, binning 2            8.44        0.0873     0.3434   <- balanced
  bpr 0.5, 1 resample + nb, ref 5, binning 2             5.25        0.0939     0.3571
  bpr 0.25, 1 resample + nb, ref 15, binning 2           7.75        0.1132     0.3735
  fast (bpr 0.15, 1 resample)                            2.26        0.1325     0.3861   <- fast, unchanged
  bpr 0.25, 1 resample, binning 2                        1.47        0.1429     0.3914
  bpr 0.5, no resample, binning 2                        0.32        0.1679     0.4154
  preview at 80x60 inputs                                0.023       0.2510     0.5472

So balanced now bins to one pixel a voxel ('auto:1': 2x2 on the sim rig's 320x240 cameras) with twice the
blobs: a lower held-out and 3D error at 0.39 x the time.

Issue 22 set speed targets on the sim rig (5 cameras at 320x240, 96x64x64): balanced <= 1.5 s per timestep,
fast <= 0.25 s, preview >= 30 timesteps per second at 80x60. `firerig bench scale --presets` (each candidate
5 times, the median of the last 4; one thread; an idle 2-core machine; its presets.png draws the front)
after this round's kernel work:

  configuration                                      s / timestep   held-out   3D NRMSE
  balanced (bpr 0.5, 1 resample + nb, ref 15, auto:1)    1.243        0.0873     0.3434   target 1.5: PASS
  bpr 0.5, ref 10, binning 2                             0.938        0.0891     0.3474
  fast before (bpr 0.15, 1 resample, auto)               0.292        0.1325     0.3861   target 0.25: missed
  bpr 0.35, 1 resample, binning 2                        0.252        0.1289     0.3822   (at the target)
  fast (bpr 0.25, 1 resample, auto:1)                    0.204        0.1429     0.3914   target 0.25: PASS
  bpr 0.15, 1 resample, binning 2                        0.180        0.1689     0.4242
  preview at 80x60 inputs                                0.008        0.2510     0.5472   132.8/s: PASS

So fast is now the best held-out error measured safely inside its budget: balanced's binning, a quarter
of a blob per ray, no refinement (8 % more held-out error than the old fast, at 0.70x its time); bpr 0.35
sits on the 0.25 s line and run-to-run noise (+-15 % here) would put it over.
"""

from __future__ import annotations

from .errors import OptionError
from .options import ReconOptions

BALANCED = ReconOptions()  # the defaults: blobs_per_ray 0.5, 1 resample with neighbours, 15 refinement, binning auto:1
FAST = BALANCED.replace(blobs_per_ray=0.25, refine_iterations=0)  # binned as balanced (auto:1), no refinement
ACCURATE = BALANCED.replace(blobs_per_ray=0.5, refine_iterations=30, binning="auto")
# live use: the thesis's coarse pass alone on 16 slices, for images of ~80x60 pixels
PREVIEW = BALANCED.replace(blobs_per_ray=0.5, resample_steps=0, refine_iterations=0, n_slices=16, binning="auto")
# `firerig process`'s default (issue 19, recon.spacetime): voxels inside the visual hull, per-view gains, poses
# refined from the take, transport between timesteps; measured by `firerig bench real --protocol hyfluid`
SPACETIME = BALANCED.replace(method="voxels")
PRESETS: dict[str, ReconOptions] = {
    "fast": FAST,
    "balanced": BALANCED,
    "accurate": ACCURATE,
    "preview": PREVIEW,
    "spacetime": SPACETIME,
}
BLOB_PRESETS = {k: v for k, v in PRESETS.items() if v.method == "blobs"}  # Algorithm 2 and refinement


def options(preset: str, **overrides) -> dict:
    """recon.reconstruct keywords of `preset` (a PRESETS name): every option's value, updated by `overrides`.

    Raises
    ------
    OptionError (a ValueError, recon.errors)
        For an unknown preset name (or, through ReconOptions, a bad option override).
    """
    if preset not in PRESETS:
        raise OptionError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    opts = {k: v for k, v in overrides.items() if k in ReconOptions.keys()}
    return {**PRESETS[preset].replace(**opts).to_dict(), **overrides}
