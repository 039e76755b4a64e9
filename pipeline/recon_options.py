"""`--set KEY=VALUE` (and --k, --blobs-per-ray) -> checked recon.reconstruct options, in one function.

check_options() is the one place that types and ranges every option a user may set from the command line
(issue 14's recon.options.ReconOptions may take this over: route parse_set through it). memory_bytes()
is a lower bound of what one timestep's slice systems allocate, refused before any worker starts when it
exceeds the memory the machine has available (psutil).
"""
from __future__ import annotations

import inspect
import json
import math

import recon
from recon import resample, solve, twoview
from recon.select import AUTO_GRID
from recon.api import COLOUR_MODES
from recon.errors import OptionError, ResourceError


AUTO_BLOBS_PER_RAY = AUTO_GRID["blobs_per_ray"]


def _num(lo, hi, integer=False, none=False, auto=False):
    def check(v):
        if v is None and none or v == "auto" and auto:
            return v
        if isinstance(v, bool) or not isinstance(v, (int, float)) or integer and not float(v).is_integer():
            raise ValueError(f"expected {'an integer' if integer else 'a number'}"
                             f"{' or auto' if auto else ''}{' or null' if none else ''} in {lo}..{hi}")
        if not math.isfinite(v) or not lo <= v <= hi:
            raise ValueError(f"must be in {lo}..{hi}")
        return int(v) if integer else float(v)
    return check


def _choice(*names):
    def check(v):
        if v not in names:
            raise ValueError(f"must be one of {', '.join(map(str, names))}")
        return v
    return check


def _bool(v):
    if not isinstance(v, bool):
        raise ValueError("must be true or false")
    return v


CHECKS = {
    "I_inf": _num(1e-9, 1e9, none=True), "background": _num(0, 1e9), "sigma_t": _num(1e-9, 1e9),
    "eps": _num(0, 1e9, none=True), "k": _num(0.1, 10), "blob_spacing": _num(1e-9, 1e3, none=True),
    "blobs_per_ray": _num(1e-4, 4.0, auto=True), "n_slices": _num(1, 4096, integer=True, none=True),
    "solver": _choice(*solve.SOLVERS), "resample_steps": _num(0, 10, integer=True, auto=True),
    "resample_by": _choice(*resample.RESAMPLE_METHODS), "variance": _choice(*resample.VARIANCE_METHODS),
    "smooth_slices": _num(0, 16, integer=True), "resample_neighbours": _bool, "colour": _choice(*COLOUR_MODES),
    "saturated": _choice("clamp", "drop"), "seed": _num(0, 2 ** 63 - 1, integer=True),
    "method": _choice("blobs", "auto", *twoview.METHODS), "refine_iterations": _num(0, 10000, integer=True),
}


def keyword_options() -> list[str]:
    return [n for n, p in inspect.signature(recon.reconstruct).parameters.items() if p.kind == p.KEYWORD_ONLY]


def parse_set(pairs) -> dict:
    """KEY=VALUE strings (VALUE as JSON, else text) -> checked recon.reconstruct options (check_options)."""
    known = [k for k in keyword_options() if k in CHECKS]
    out = {}
    for pair in pairs or ():
        key, eq, text = pair.partition("=")
        if not eq or key not in known:
            raise OptionError(f"--set {pair!r}: expected KEY=VALUE with KEY one of {', '.join(known)}")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    return check_options(out, source="--set")


def check_options(options: dict, source: str = "option") -> dict:
    """Type and range of every option (CHECKS); OptionError naming the first bad one."""
    out = {}
    for key, value in options.items():
        if key not in CHECKS:
            raise OptionError(f"{source} {key}: not an option that can be set here (known: {', '.join(CHECKS)})")
        try:
            out[key] = CHECKS[key](value)
        except ValueError as e:
            raise OptionError(f"{source} {key}={json.dumps(value)}: {e}") from None
    return out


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
        raise ResourceError(f"these options need at least {need / 2**30:.1f} GiB per timestep "
                            f"({max(1, workers)} worker{'s' * (workers > 1)}); the machine has "
                            f"{have / 2**30:.1f} GiB available: lower blobs_per_ray or the image size")
    return need
