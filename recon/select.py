"""Model economy: choose the blob count and resampling by held-out-camera cross-validation (`auto`).

Each candidate is scored by the relative RMSE of the rendered image against cameras it did not see:
the validation cameras when given (a take's held-out cameras), otherwise each input camera in turn
(leave-one-camera-out, which needs at least three cameras). Scores use a coarse render grid and a
subset of slices, so selection costs about len(candidates) x len(folds) coarse reconstructions.
"""
from __future__ import annotations

import itertools

import numpy as np

from .geometry import Volume
from .metrics import relative_rmse

AUTO_GRID = {"blobs_per_ray": (0.25, 0.5, 0.8), "resample_steps": (0, 1)}


def candidate_grid(options: dict) -> list[dict]:
    """Every combination of AUTO_GRID values for the options set to 'auto'."""
    keys = [k for k in AUTO_GRID if isinstance(options.get(k), str) and options[k] == "auto"]
    if not keys:
        return []
    return [dict(zip(keys, values)) for values in itertools.product(*(AUTO_GRID[k] for k in keys))]


def cross_validate(fit, images: dict, cameras: dict, volume: Volume, candidates: list[dict],
                   validation: dict | None = None, score_shape=None) -> list[tuple[dict, float]]:
    """[(candidate, mean held-out relative RMSE)] for fit(images, cameras, **candidate) -> result with .render.

    validation: name -> (image, cameramodel) never fitted; without it, leave-one-camera-out.
    """
    names = sorted(images)
    if validation:
        folds = [(names, validation)]
    elif len(names) >= 3:
        folds = [([n for n in names if n != h], {h: (images[h], cameras[h])}) for h in names]
    else:
        raise ValueError("'auto' needs validation cameras or at least three input cameras to hold one out")
    score_shape = score_shape or tuple(max(8, s // 2) for s in volume.shape)
    table = []
    for cand in candidates:
        errs = []
        for train, held in folds:
            res = fit({n: images[n] for n in train}, {n: cameras[n] for n in train}, **cand)
            errs += [relative_rmse(res.render(model, score_shape), np.asarray(img, float)) for img, model in held.values()]
        table.append((cand, float(np.mean(errs))))
    return table
