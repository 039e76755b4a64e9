"""`--set KEY=VALUE` (and --k, --blobs-per-ray) -> checked recon.reconstruct options, and a memory bound.

The reconstruction options are recon.options.ReconOptions' to type and range (one validation, shared by the
API, the CLI and the density file's provenance); this module adds the scene keys (I_inf, background,
sigma_t, eps) that the CLI may also set. memory_bytes() is a lower bound of what one timestep's slice
systems allocate, refused before any worker starts when it exceeds the memory the machine has (psutil).
"""

from __future__ import annotations

import json
import math

from recon.errors import OptionError, ResourceError
from recon.options import SCENE_KEYS, ReconOptions
from recon.select import AUTO_GRID

AUTO_BLOBS_PER_RAY = AUTO_GRID["blobs_per_ray"]


def _scene_number(lo: float, hi: float, none: bool = False):
    def check(v):
        if v is None and none:
            return v
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"expected a number{' or null' if none else ''} in {lo:g}..{hi:g}")
        if not math.isfinite(v) or not lo <= v <= hi:
            raise ValueError(f"must be in {lo:g}..{hi:g}")
        return float(v)

    return check


SCENE_CHECKS = {
    "I_inf": _scene_number(1e-9, 1e9, none=True),
    "background": _scene_number(0, 1e9),
    "sigma_t": _scene_number(1e-9, 1e9),
    "eps": _scene_number(0, 1e9, none=True),
}
assert set(SCENE_CHECKS) == set(SCENE_KEYS)


def parse_set(pairs) -> dict:
    """KEY=VALUE strings (VALUE as JSON, else text; ReconOptions.parse_set) -> checked options and scene keys."""
    try:
        parsed = ReconOptions.parse_set(pairs, SCENE_KEYS)
    except OptionError as e:
        raise OptionError(str(e) if str(e).startswith("--set") else f"--set: {e}") from None
    return check_options(parsed, source="--set")


def check_options(options: dict, source: str = "option") -> dict:
    """Scene keys by SCENE_CHECKS, everything else by ReconOptions; OptionError naming the first bad one."""
    out = {}
    for key, value in options.items():
        if key in SCENE_CHECKS:
            try:
                out[key] = SCENE_CHECKS[key](value)
            except ValueError as e:
                raise OptionError(f"{source} {key}={json.dumps(value)}: {e}") from None
    fields = {k: v for k, v in options.items() if k not in SCENE_CHECKS}
    for key, value in fields.items():  # one at a time, so the message names the pair
        try:
            ReconOptions.from_dict({key: value})
        except OptionError as e:
            raise OptionError(f"{source} {key}={json.dumps(value)}: {e}") from None
    opts = ReconOptions.from_dict(fields)
    return {**out, **{k: getattr(opts, k) for k in fields}}


def memory_bytes(params: dict, image_sizes: list[tuple[int, int]], slice_area_m2: float) -> int:
    """Lower bound (bytes) of one slice system: ~W rays per camera and slice (q = sum W), r blobs
    (blobs_per_ray * q, or the slice area over a blob_spacing triangle cell), a dense q x r matrix and an
    r x r Gram matrix of float64 (recon.solve)."""
    q = sum(w for w, _ in image_sizes)
    if params.get("blob_spacing"):
        r = slice_area_m2 / (params["blob_spacing"] ** 2 * math.sqrt(3) / 2)
    else:
        bpr = params.get("blobs_per_ray", 0.25)
        r = (max(AUTO_BLOBS_PER_RAY) if bpr == "auto" else float(bpr)) * q
    r = max(r, 1.0)
    return int(8 * (q * r + r * r))


def check_memory(params: dict, image_sizes, slice_area_m2: float, workers: int = 1) -> int:
    """memory_bytes x workers, or ResourceError when it exceeds the machine's available memory."""
    import psutil

    need = memory_bytes(params, image_sizes, slice_area_m2) * max(1, workers)
    have = psutil.virtual_memory().available
    if need > have:
        raise ResourceError(
            f"these options need at least {need / 2**30:.1f} GiB per timestep "
            f"({max(1, workers)} worker{'s' * (workers > 1)}); the machine has "
            f"{have / 2**30:.1f} GiB available: lower blobs_per_ray or the image size"
        )
    return need
