"""Reconstruction presets: the one place that maps `--preset NAME` to recon.reconstruct options.

Each preset is a dict of recon.reconstruct keyword options. A value may be a callable of the take's
recon.geometry.Volume (for options that scale with the grid); `resolve` evaluates it. To be retuned
from measurements (`firerig bench pipeline`, held-out errors in /quality).
"""
from __future__ import annotations

PRESETS = {
    "fast": {"blobs_per_ray": 0.25, "n_slices": lambda volume: max(volume.shape[0] // 2, 1)},
    "balanced": {},  # recon's defaults
    "accurate": {"blobs_per_ray": 0.8},
}


def resolve(name: str, volume) -> dict:
    """The options of preset `name` for `volume`, with every callable evaluated."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")
    return {k: v(volume) if callable(v) else v for k, v in PRESETS[name].items()}
