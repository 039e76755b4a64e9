"""The rig-file schema: every table and key a rig file may hold, its type and range (docs/errors.md).

``validate(doc, path)`` checks a parsed TOML document before anything else reads it (so before any
camera opens) and raises RigError naming the file, the key and what is wrong; unknown keys are named too.
Backend options beyond these belong in the backend's table here (a new key must be added to be accepted).
"""

from __future__ import annotations

import math

from recon.errors import FirerigError

SYNC_MODES = ("hardware", "software", "free-run", "action")
ROLES = ("input", "holdout")
BACKENDS = ("aravis", "v4l2", "libcamera", "sim", "import")  # import: frames from `firerig import`, no device
MAX_SIDE = 65535  # pixels, per image side
MAX_PIXELS = 1 << 27  # 134 Mpx per image: a 16k x 8k sensor
UINT32 = (1 << 32) - 1


class RigError(FirerigError, ValueError):
    """The rig file is invalid; the message is one line naming the file, the key and the problem."""


def _desc(v) -> str:
    return f"{v!r} ({type(v).__name__})"


def number(lo=None, hi=None, *, lo_open=False, integer=False):
    """A finite number (an integer where integer=True) in [lo, hi] (lo excluded with lo_open)."""
    what = "an integer" if integer else "a number"
    rng = (f" > {lo}" if lo_open else f" >= {lo}") if lo is not None else ""
    rng += f"{' and' if rng else ''} <= {hi}" if hi is not None else ""

    def check(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or integer and not isinstance(v, int):
            return f"must be {what}{rng}, got {_desc(v)}"
        if not math.isfinite(v) or lo is not None and (v <= lo if lo_open else v < lo) or hi is not None and v > hi:
            return f"must be {what}{rng}, got {v!r}"
        return None

    return check


def string(choices=None):
    def check(v):
        if not isinstance(v, str) or not v:
            return f"must be a non-empty string, got {_desc(v)}"
        if choices and v not in choices:
            return f"must be one of {', '.join(choices)}, got {v!r}"
        return None

    return check


def boolean(v):
    return None if isinstance(v, bool) else f"must be true or false, got {_desc(v)}"


def table(v):
    return None if isinstance(v, dict) else f"must be a table, got {_desc(v)}"


def vector(n, elem):
    def check(v):
        if not isinstance(v, list) or n is not None and len(v) != n:
            return f"must be a list of {n if n is not None else 'any number of'} values, got {_desc(v)}"
        for x in v:
            if (err := elem(x)) is not None:
                return f"element {x!r}: {err}"
        return None

    return check


def either(*checks, what):
    def check(v):
        return None if any(c(v) is None for c in checks) else f"must be {what}, got {_desc(v)}"

    return check


def lensmodel(v):
    """An mrcal lens model name (mrcal's own refusal is a long line naming its C source)."""
    if (err := string()(v)) is not None:
        return err
    import mrcal

    try:
        mrcal.lensmodel_num_params(v)
    except (RuntimeError, TypeError):
        return f"must be an mrcal lens model (e.g. LENSMODEL_PINHOLE, LENSMODEL_OPENCV4, LENSMODEL_OPENCV8), got {v!r}"
    return None


def image_size(v):
    if (err := vector(2, number(1, MAX_SIDE, integer=True))(v)) is not None:
        return f"[width, height] {err}"
    if v[0] * v[1] > MAX_PIXELS:
        return f"{v[0]} x {v[1]} is {v[0] * v[1]} pixels, more than {MAX_PIXELS}"
    return None


def roi(v):
    if not isinstance(v, list) or len(v) != 4 or any(isinstance(x, bool) or not isinstance(x, int) for x in v):
        return f"must be [x, y, width, height] integers, got {_desc(v)}"
    if min(v[:2]) < 0 or v[0] > MAX_SIDE or v[1] > MAX_SIDE:
        return f"x and y must be 0..{MAX_SIDE}, got {v[:2]}"
    return image_size(v[2:])


def scene_shape(v):
    if (err := vector(3, number(16, 4096, integer=True))(v)) is not None:  # capture.simflame needs 16
        return f"[Z, Y, X] {err}"
    if v[0] * v[1] * v[2] > MAX_PIXELS:
        return f"{v} is {v[0] * v[1] * v[2]} voxels, more than {MAX_PIXELS}"
    return None


POSITIVE = number(0, lo_open=True)
FINITE = number()
POS_INT = number(1, integer=True)
VEC3 = vector(3, FINITE)
ACTION_KEYS = ("action_device_key", "action_group_key", "action_group_mask", "action_lead_ms", "action_broadcast")

TOP = {
    "name": string(),
    "sync": table,
    "volume": table,
    "scene": table,
    "camera_defaults": table,
    "cameras": vector(None, table),
    "calibration": table,
    "import": table,
}
SYNC = {
    "mode": string(SYNC_MODES),
    "frame_rate_hz": number(0, 1e6, lo_open=True),
    "lost_after_s": POSITIVE,
    "match": string(("index", "timestamp")),
    "clock": string(("host", "device")),
    "window_ms": POSITIVE,
    "ptp": boolean,
    "action_device_key": number(0, UINT32, integer=True),
    "action_group_key": number(0, UINT32, integer=True),
    "action_group_mask": number(0, UINT32, integer=True),
    "action_lead_ms": POSITIVE,
    "action_broadcast": string(),
}
VOLUME = {"min": VEC3, "max": VEC3}
SCENE = {
    "preset": string(),
    "seed": number(0, integer=True),
    "shape": scene_shape,
    "sigma_t": POSITIVE,
    "I_inf": POSITIVE,
    "background": number(0),
    "colour": vector(3, POSITIVE),  # per-channel density weights of a simulated colour flame (RGB8 cameras)
}
CAMERA = {  # every backend (capture.backends.settings_from_spec)
    "name": string(),
    "backend": string(BACKENDS),
    "role": string(ROLES),
    "size": image_size,
    "roi": roi,
    "pixel_format": string(),
    "exposure_us": POSITIVE,
    "gain_db": FINITE,
    "frame_rate_hz": number(0, 1e6, lo_open=True),
    "trigger": string(("free-run", "software", "hardware", "action")),
    "trigger_line": string(),
    "trigger_activation": string(),
    "n_buffers": number(1, 4096, integer=True),
}
BACKEND_OPTIONS = {
    "sim": {
        "azimuth_deg": FINITE,
        "distance_m": POSITIVE,
        "height_m": FINITE,
        "look_at": VEC3,
        "focal_px": POSITIVE,
        "lensmodel": lensmodel,
        "distortion": vector(None, FINITE),
        "full_well_e": POSITIVE,
        "read_noise_dn": number(0),
    },
    "aravis": {
        "address": string(),
        "device_id": string(),
        "serial": string(),
        "packet_size": either(number(576, 65535, integer=True), string(("auto",)), what='576..65535 or "auto"'),
        "packet_delay_ns": number(0, integer=True),
        "socket_buffer": either(POS_INT, string(("auto",)), what='bytes > 0 or "auto"'),
        "packet_resend": boolean,
        "ptp": boolean,
        "features": table,
    },
    "v4l2": {"device": either(string(), number(0, integer=True), what="a device path or index")},
    "libcamera": {
        "camera": either(string(), number(0, integer=True), what="a camera id or index"),
        "stream_role": string(),
        "buffers": string(("allocator", "memfd")),
    },
    "import": {"source": string()},
}


def _check(tbl: dict, schema: dict, where: str, path: str) -> None:
    unknown = [k for k in tbl if k not in schema]
    if unknown:
        raise RigError(
            f"{path}: {where}: unknown key{'s' * (len(unknown) > 1)} {', '.join(map(repr, unknown))} "
            f"(known: {', '.join(schema)})"
        )
    for key, value in tbl.items():
        if (err := schema[key](value)) is not None:
            raise RigError(f"{path}: {where} {key}: {err}")


def validate(doc: dict, path: str) -> None:
    """Check a rig file's parsed TOML; RigError (file, key, problem) on the first thing wrong."""
    _check(doc, TOP, "top level", path)
    for table in ("sync", "volume", "cameras"):
        if table not in doc:
            raise RigError(
                f"{path}: the {'[[cameras]] tables are' if table == 'cameras' else f'[{table}] table is'} "
                "required" + (' (mode = "hardware", "software", "free-run" or "action")' if table == "sync" else "")
            )
    sync = doc["sync"]
    _check(sync, SYNC, "[sync]", path)
    if "mode" not in sync:
        raise RigError(f"{path}: [sync] mode is required ({', '.join(SYNC_MODES)})")
    if sync["mode"] != "action" and (extra := [k for k in ACTION_KEYS if k in sync]):
        raise RigError(f'{path}: [sync] {", ".join(extra)}: only valid with mode = "action"')
    vol = doc["volume"]
    _check(vol, VOLUME, "[volume]", path)
    if "min" not in vol or "max" not in vol:
        raise RigError(f"{path}: [volume] needs min = [x, y, z] and max = [x, y, z] (m)")
    if any(b <= a for a, b in zip(vol["min"], vol["max"])):
        raise RigError(f"{path}: [volume] max must exceed min in every axis, got min {vol['min']} max {vol['max']}")
    if "scene" in doc:
        _check(doc["scene"], SCENE, "[scene]", path)
    defaults = doc.get("camera_defaults", {})
    if not doc["cameras"]:
        raise RigError(f"{path}: [[cameras]] is empty: a rig needs at least one camera")
    for i, cam in enumerate(doc["cameras"]):
        merged = {**defaults, **cam}
        name = merged.get("name")
        where = f"[[cameras]] {name!r}" if isinstance(name, str) and name else f"[[cameras]] entry {i}"
        if not isinstance(name, str) or not name:
            raise RigError(f"{path}: {where}: name must be a non-empty string, got {name!r}")
        backend = merged.get("backend")
        if backend not in BACKENDS:
            raise RigError(f"{path}: {where} backend: must be one of {', '.join(BACKENDS)}, got {backend!r}")
        schema = {**CAMERA, **BACKEND_OPTIONS[backend]}
        # a key or value this camera takes from [camera_defaults] is reported there, where it is written
        _check({k: v for k, v in defaults.items() if k not in cam}, schema, f"[camera_defaults] (for {where})", path)
        _check(merged, schema, where, path)
        if backend == "sim":
            if "scene" not in doc:
                raise RigError(f"{path}: {where}: simulated cameras need a [scene] table")
            missing = [k for k in ("azimuth_deg", "distance_m", "height_m", "focal_px", "size") if k not in merged]
            if missing:
                raise RigError(f"{path}: {where}: a simulated camera needs {', '.join(missing)}")
