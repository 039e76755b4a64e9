"""Per-process caches of what stays the same from one timestep to the next (issue 12's throughput).

A recording's timesteps share cameras, box and slice heights, so each camera's slice rays (recon.slices'
fans: fan_angles and one mrcal.project per slice) and the coarse pass's slice matrices (one uniform blob
tiling for every timestep, Eq. 5.9) are the same every time: computed once here and reused. The exact
rays' operators have their own cache (recon.render.ray_operator). Keys hash the inputs' bytes, so a
changed camera, box or blob set is never served a stale entry.
"""

from __future__ import annotations

import hashlib

import mrcal
import numpy as np

from . import blobs
from .cache import Cache
from .geometry import Volume

CACHE_ENTRIES = 4096  # slice matrices kept (about 0.3 MB each on the sim rig; LRU)
_rays = Cache(64)  # per camera, box and slice heights
_matrices = Cache(CACHE_ENTRIES)


def _digest(*arrays) -> bytes:
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype, a.shape)).encode())
        h.update(a.tobytes())
    return h.digest()


def _model_digest(model: mrcal.cameramodel) -> bytes:
    lensmodel, intrinsics = model.intrinsics()
    return _digest(
        np.frombuffer(lensmodel.encode(), np.uint8),
        np.asarray(intrinsics, float),
        np.asarray(model.rt_cam_ref(), float),
        np.asarray(model.imagersize(), np.int64),
    )


def slice_rays(model: mrcal.cameramodel, volume: Volume, zs, make):
    """make() (recon.slices' rays of `model` at heights `zs` in `volume`), computed once per camera, box and
    heights."""
    key = (_model_digest(model), volume.lo, volume.hi, volume.shape, _digest(np.asarray(zs, float)))
    return _rays.get(key, make)


def line_matrix(system, centres, sigmas):
    """blobs.line_matrix of a slice system's rays (recon.slices.SliceSystem) and a blob set, cached."""
    key = _digest(system.origins, system.directions, system.scale, centres, sigmas)
    return _matrices.get(
        key, lambda: blobs.line_matrix(system.origins, system.directions, centres, sigmas, system.scale)
    )
