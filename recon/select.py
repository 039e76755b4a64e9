"""Model economy: choose the blob count and resampling by held-out-camera cross-validation (`auto`).

Each candidate is scored by the relative RMSE of the rendered image against cameras it did not see:
the validation cameras when given (a take's held-out cameras), otherwise each input camera in turn
(leave-one-camera-out, which needs at least three cameras). Scores use a coarse render grid and a
subset of slices, so selection costs about len(candidates) x len(folds) coarse reconstructions.
"""

from __future__ import annotations

import itertools

import numpy as np

from .errors import OptionError
from .geometry import Volume
from .metrics import relative_rmse
from .twoview import METHODS as TWO_VIEW_METHODS

AUTO_GRID = {"blobs_per_ray": (0.25, 0.5, 0.8), "resample_steps": (0, 1)}


def candidate_grid(options: dict, n_cameras: int) -> list[dict]:
    """Every combination of AUTO_GRID values for the blob options set to 'auto'; with method='auto' and
    exactly two cameras, also each two-view solution of recon.twoview (which has no blob options)."""

    def is_auto(key):
        return isinstance(options.get(key), str) and options[key] == "auto"

    keys = [k for k in AUTO_GRID if is_auto(k)]
    blob = [dict(zip(keys, values)) for values in itertools.product(*(AUTO_GRID[k] for k in keys))]
    if not is_auto("method"):
        return blob if keys else []
    fixed = {k: AUTO_GRID[k][0] for k in keys}  # placeholders the two-view path ignores
    two_view = [{"method": m, **fixed} for m in TWO_VIEW_METHODS] if n_cameras == 2 else []
    return [{"method": "blobs", **c} for c in blob] + two_view


def cross_validate(
    fit,
    images: dict,
    cameras: dict,
    volume: Volume,
    candidates: list[dict],
    validation: dict | None = None,
    score_shape=None,
) -> list[tuple[dict, float]]:
    """[(candidate, mean held-out relative RMSE)] for fit(images, cameras, **candidate) -> result with .render.

    validation: name -> (image, cameramodel) never fitted; without it, leave-one-camera-out.
    """
    names = sorted(images)
    if validation:
        folds = [(names, validation)]
    elif len(names) >= 3:
        folds = [([n for n in names if n != h], {h: (images[h], cameras[h])}) for h in names]
    else:
        raise OptionError("'auto' needs validation cameras or at least three input cameras to hold one out")
    score_shape = score_shape or tuple(max(8, s // 2) for s in volume.shape)
    table = []
    for cand in candidates:
        errs = []
        for train, held in folds:
            res = fit({n: images[n] for n in train}, {n: cameras[n] for n in train}, **cand)
            errs += [
                relative_rmse(res.render(model, score_shape), np.asarray(img, float)) for img, model in held.values()
            ]
        table.append((cand, float(np.mean(errs))))
    return table
