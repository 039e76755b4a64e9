"""The options of recon.reconstruct (thesis Algorithm 2 and the steps beyond it) as one validated, frozen type.

    opts = ReconOptions(blobs_per_ray=0.5, refine_iterations=0)     # ValueError naming a bad option
    opts = presets.BALANCED.replace(n_slices=24)                       # presets are named instances
    ReconOptions.from_dict(opts.to_dict()) == opts                     # the density file's provenance
    ReconOptions.parse_set(["n_slices=24", "solver=fista"])            # the CLI's --set KEY=VALUE

The options say *how* to reconstruct. The scene's physics (I_inf, sigma_t, eps, background: thesis §5.1)
and the validation cameras are separate keywords of recon.reconstruct, as they describe the data.
'auto' (blobs_per_ray, resample_steps, method) is resolved by recon.select's cross-validation and written
back with `replace`, so a result's options are always concrete.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
from typing import Any

from .errors import OptionError
from .resample import RESAMPLE_METHODS, VARIANCE_METHODS
from .solve import SOLVERS
from .twoview import METHODS as TWO_VIEW_METHODS

AUTO = "auto"
COLOUR_MODES = ("shared", "per-channel")
SATURATED_RULES = ("clamp", "drop")
METHODS = ("blobs", "voxels", *TWO_VIEW_METHODS)
SCENE_KEYS = ("I_inf", "sigma_t", "eps", "background")  # recon.reconstruct keywords that are not options


@dataclasses.dataclass(frozen=True)
class ReconOptions:
    """How recon.reconstruct reconstructs; the defaults are recon.presets.BALANCED.

    Parameters
    ----------
    k : float
        Neighbouring blobs are k sigma apart in the uniform tiling (thesis §5.3.2: 2). > 0.
    blob_spacing : float or None
        Tiling spacing (m); None derives it from `blobs_per_ray`. > 0.
    blobs_per_ray : float or 'auto'
        Blobs per slice as a fraction of the slice's rays (the thesis keeps r <= q). > 0.
    n_slices : int or None
        Slice planes evenly inside the box; None uses the volume's z voxel centres. >= 1.
    solver : str
        Non-negative least squares solver of recon.solve: 'nnls', 'nnls_ws' or 'fista'.
    resample_steps : int or 'auto'
        Resample-then-solve repetitions (Algorithm 2 steps 5-6; thesis: 1). >= 0.
    resample_by : str
        New blob positions drawn by local 'variance' or 'density' (§5.3.4).
    variance : str
        Blob sigmas after resampling: 'delaunay' (furthest Delaunay neighbour), 'nn' (nearest) or 'nn-min'
        (nearest, floored at half a pixel) (Table 5.1).
    smooth_slices : int
        d of the image smoothing over 2d+1 slices, weights [0.5, 1, 0.5] (Eqs. 5.10-5.11). >= 0.
    resample_neighbours : bool
        Draw new blobs from this slice and its two neighbours with equal probability (Table 5.2).
    colour : str
        'shared' (one blob set, weights per channel, §5.3.7) or 'per-channel' (independent).
    saturated : str
        'clamp' (recon.imaging's rule) or 'drop' (saturated samples left out of the system).
    seed : int
        Seed of the resampling's random draws.
    method : str
        'blobs' (Algorithm 2), 'voxels' (recon.spacetime: a voxel density fitted to the images inside the
        visual hull, with per-view gains, refined poses and, over a sequence, transport between timesteps),
        a §5.2.2 two-view solution ('multiplication', 'sheet-a', 'sheet-b'; exactly two cameras) or 'auto'
        (chosen among those that apply by held-out-camera validation).
    refine_iterations : int
        L-BFGS-B iterations of the exact-ray refinement (recon.refine, beyond the thesis); 0 keeps the
        slice solution. >= 0.
    hull : float
        > 0 keeps blob candidates inside the visual hull (recon.hull) of pixels above `hull` times each image's
        noise level (3 is a good value); 0 (off, the default) tiles the whole box. Off by default: on the
        independent scenes of `firerig bench independent` it neither helps nor hurts (about 1 % held-out either
        way), on ScalarFlow (`firerig bench real`) it helps at 135 x 240 and not at 270 x 480
        (docs/real-data.md).
    binning : int, str or dict
        f x f image binning before anything else (recon.resolution): 'auto:P' bins each camera so P binned
        pixels span a voxel at the box centre ('auto' = 'auto:2'), an integer >= 1 for every camera, or
        camera name -> integer. Balanced: 'auto:1'.
    smoothness : float
        'voxels': weight of the squared differences of neighbouring voxels (of sigma_t rho, 1/m). >= 0.
    transport : float
        'voxels' over a sequence: weight of |rho_t - advect(rho_t-1, u)|^2 (same units); 0 solves every
        timestep alone. >= 0.
    voxel_iterations : int
        'voxels': projected L-BFGS iterations per timestep (over three rounds of fit and gain). >= 1.
    gains : bool
        'voxels': estimate a photometric gain per input view (geometric mean 1) from the take.
    pose_rounds : int
        'voxels': rounds of camera-orientation refinement from the take's own images (0: off). >= 0.
    window : int
        'voxels' in `firerig process`: timesteps per independently solved window, about: a take of n is cut
        into ceil(n / window) windows that solve equal framesets with their warm-ups (process.window_sizes). >= 1.
    window_overlap : int
        'voxels' in `firerig process`: timesteps solved before each window (not stored) to warm it. >= 0.
    select : bool
        'voxels' in `firerig process`: pick `smoothness` per take by leave-one-input-out cross-validation
        (recon.spacetime.select_model) and record the table in the provenance.

    Raises
    ------
    OptionError (a ValueError)
        One line naming the first option of the wrong type, range or choice.
    """

    k: float = 2.0
    blob_spacing: float | None = None
    blobs_per_ray: float | str = 0.5
    n_slices: int | None = None
    solver: str = "nnls_ws"
    resample_steps: int | str = 1
    resample_by: str = "variance"
    variance: str = "delaunay"
    smooth_slices: int = 0
    resample_neighbours: bool = True
    colour: str = "shared"
    saturated: str = "clamp"
    seed: int = 0
    method: str = "blobs"
    refine_iterations: int = 15
    hull: float = 0.0
    binning: int | str | dict = "auto:1"
    smoothness: float = 1e-4
    transport: float = 1e-3
    voxel_iterations: int = 45
    gains: bool = True
    pose_rounds: int = 3
    window: int = 8
    window_overlap: int = 2
    select: bool = True

    def __post_init__(self) -> None:
        _number(self, "k", positive=True, maximum=10.0)
        _number(self, "blob_spacing", positive=True, optional=True)
        _number(self, "blobs_per_ray", positive=True, auto=True, maximum=4.0)
        _integer(self, "n_slices", minimum=1, optional=True, maximum=4096)
        _integer(self, "resample_steps", minimum=0, auto=True, maximum=10)
        _integer(self, "smooth_slices", minimum=0, maximum=16)
        _integer(self, "refine_iterations", minimum=0, maximum=10000)
        _number(self, "hull", maximum=1e3)
        _binning(self)
        _number(self, "smoothness", maximum=1e6)
        _number(self, "transport", maximum=1e6)
        for name in ("smoothness", "transport"):
            if getattr(self, name) < 0:
                raise OptionError(f"option {name} must be >= 0, got {getattr(self, name)!r}")
        _integer(self, "voxel_iterations", minimum=1, maximum=100000)
        _integer(self, "pose_rounds", minimum=0, maximum=20)
        _integer(self, "window", minimum=1, maximum=100000)
        _integer(self, "window_overlap", minimum=0, maximum=1000)
        if not isinstance(self.select, bool):
            raise OptionError(f"option select must be true or false, got {self.select!r}")
        if not isinstance(self.gains, bool):
            raise OptionError(f"option gains must be true or false, got {self.gains!r}")
        if self.hull < 0:
            raise OptionError(f"option hull must be >= 0 (0 is off), got {self.hull!r}")
        _integer(self, "seed", minimum=0, maximum=2**63 - 1)
        if not isinstance(self.resample_neighbours, bool):
            raise OptionError(f"option resample_neighbours must be true or false, got {self.resample_neighbours!r}")
        for name, allowed in (
            ("solver", tuple(SOLVERS)),
            ("resample_by", RESAMPLE_METHODS),
            ("variance", VARIANCE_METHODS),
            ("colour", COLOUR_MODES),
            ("saturated", SATURATED_RULES),
            ("method", (*METHODS, AUTO)),
        ):
            value = getattr(self, name)
            if value not in allowed:
                raise OptionError(f"unknown {name} {value!r}; choose from {', '.join(allowed)}")

    # ------------------------------------------------------------------------------------------ building
    @classmethod
    def build(cls, options: ReconOptions | dict | None = None, **overrides: Any) -> ReconOptions:
        """`options` (an instance, a dict of fields or None for the defaults) with `overrides` applied."""
        base = options if isinstance(options, ReconOptions) else cls.from_dict(dict(options or {}))
        return base.replace(**overrides) if overrides else base

    def replace(self, **changes: Any) -> ReconOptions:
        """A copy with `changes` (field names; ValueError for an unknown one), validated again."""
        unknown = [k for k in changes if k not in self.keys()]
        if unknown:
            raise OptionError(f"unknown option {unknown[0]!r}; choose from {', '.join(self.keys())}")
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, d: dict) -> ReconOptions:
        """The options of a dict of field values (e.g. to_dict()'s); ValueError for an unknown key."""
        return cls().replace(**d)

    def to_dict(self) -> dict[str, Any]:
        """Every field by name, JSON-ready (the density file's provenance 'parameters')."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The option names, in declaration order (also lets `**options` unpack an instance)."""
        return tuple(f.name for f in dataclasses.fields(cls))

    def __getitem__(self, name: str) -> Any:
        return getattr(self, name)

    @property
    def auto_keys(self) -> tuple[str, ...]:
        """The options still set to 'auto' (resolved by recon.select)."""
        return tuple(k for k in ("blobs_per_ray", "resample_steps", "method") if self[k] == AUTO)

    @classmethod
    def parse_set(cls, pairs, extra: tuple[str, ...] = SCENE_KEYS) -> dict[str, Any]:
        """KEY=VALUE strings (VALUE as JSON, else text) -> {key: value}, checked as options.

        Keys are option names or `extra` (recon.reconstruct's scene keywords). The option values are
        validated by building a ReconOptions from them.

        Raises
        ------
        OptionError (a ValueError)
            "--set 'PAIR': expected KEY=VALUE with KEY one of ..." for a malformed pair or unknown key, or
            the options' own one-line message for a bad value.
        """
        known = (*cls.keys(), *extra)
        out: dict[str, Any] = {}
        for pair in pairs or ():
            key, eq, text = pair.partition("=")
            if not eq or key not in known:
                raise OptionError(f"--set {pair!r}: expected KEY=VALUE with KEY one of {', '.join(known)}")
            try:
                out[key] = json.loads(text)
            except json.JSONDecodeError:
                out[key] = text
        cls.from_dict({k: v for k, v in out.items() if k not in extra})
        return out


def _number(
    o: ReconOptions,
    name: str,
    positive: bool = False,
    optional: bool = False,
    auto: bool = False,
    maximum: float = math.inf,
) -> None:
    v = getattr(o, name)
    if (optional and v is None) or (auto and v == AUTO):
        return
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or v != v:
        kinds = "a number" + (" or None" if optional else "") + (" or 'auto'" if auto else "")
        raise OptionError(f"option {name} must be {kinds}, got {v!r}")
    if positive and not float(v) > 0:
        raise OptionError(f"option {name} must be > 0, got {v!r}")
    if not float(v) <= maximum:
        raise OptionError(f"option {name} must be <= {maximum:g}, got {v!r}")
    object.__setattr__(o, name, float(v))


def _integer(
    o: ReconOptions, name: str, minimum: int, optional: bool = False, auto: bool = False, maximum: float = math.inf
) -> None:
    v = getattr(o, name)
    if (optional and v is None) or (auto and v == AUTO):
        return
    if isinstance(v, bool) or not (isinstance(v, numbers.Integral) or isinstance(v, float) and v.is_integer()):
        kinds = "an integer" + (" or None" if optional else "") + (" or 'auto'" if auto else "")
        raise OptionError(f"option {name} must be {kinds}, got {v!r}")
    if int(v) < minimum:
        raise OptionError(f"option {name} must be >= {minimum}, got {v!r}")
    if int(v) > maximum:
        raise OptionError(f"option {name} must be <= {maximum:g}, got {v!r}")
    object.__setattr__(o, name, int(v))


def _binning(o: ReconOptions) -> None:
    v = o.binning
    if isinstance(v, str):
        head, _, ppv = v.partition(":")
        try:
            ok = head == "auto" and (not ppv or 0 < float(ppv) <= 1e3)
        except ValueError:
            ok = False
        if not ok:
            raise OptionError(
                f"option binning must be 'auto', 'auto:P' (P > 0), an integer >= 1 or name -> integer, got {v!r}"
            )
        return
    values = v.values() if isinstance(v, dict) else [v]
    for f in values:
        if isinstance(f, bool) or not isinstance(f, numbers.Integral) or not 1 <= int(f) <= 4096:
            raise OptionError(
                f"option binning must be 'auto', 'auto:P', an integer 1..4096 or name -> integer, got {v!r}"
            )
