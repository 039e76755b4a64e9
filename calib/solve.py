"""Joint mrcal calibration of every camera of a take, placed in the world frame; models + manifest on disk.

Stages (after mrcal-calibrate-cameras): seed_stereographic; geometry only; + the stereographic core; the
requested lens model with outlier rejection; finally + board warp. The reference frame is camera 0's; the
world frame comes from the optimized pose of the reference board view (calib.config).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import h5py
import mrcal
import numpy as np

from capture.h5io import open_h5
from capture.recording import file_sha256
from capture.rig import Rig, load_rig, parse_rig

from .config import BoardSpec, CalibConfig, CalibError, calib_config, frame_from_axes
from .corners import Corners, detect_take

MANIFEST = "manifest.json"
DEFAULT_LENSMODEL = "LENSMODEL_OPENCV8"
MIN_VIEWS = 3  # per camera


@dataclasses.dataclass
class Solution:
    models: dict[str, mrcal.cameramodel]  # world frame; each carries the solve's optimization_inputs
    stats: dict[str, dict]  # per camera: views_used, views_not_found, rms_px, worst_px, outliers
    rms_px: float  # residuals are the 2D distances of the inlier corners, px
    Rt_world_ref: np.ndarray  # (4, 3)
    reference_seen_by: list[str]
    calobject_warp: np.ndarray
    seconds: float


def lensmodel_name(name: str) -> str:
    """'OPENCV8' or 'LENSMODEL_OPENCV8' -> 'LENSMODEL_OPENCV8', checked by mrcal."""
    name = name if name.startswith("LENSMODEL_") else "LENSMODEL_" + name
    try:
        mrcal.lensmodel_num_params(name)
    except Exception:
        raise CalibError(
            f"unknown mrcal lens model {name!r} (e.g. LENSMODEL_OPENCV8, "
            "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg=60)"
        ) from None
    return name


def _observations(corners: Corners, names: list[str], reference_view: int):
    """mrcal inputs: observations (Nobs, ny, nx, 3), indices_frame_camera (Nobs, 2) int32, the views kept."""
    found = np.stack([corners.found(n) for n in names])  # (Ncam, N)
    board = corners.board
    if not found.any():
        raise CalibError(
            f"the {board.nx}x{board.ny} board was not found in any frame of any camera: "
            "check the board size in the rig's [calibration] table"
        )
    for n, f in zip(names, found):
        if f.sum() < MIN_VIEWS:
            raise CalibError(f"camera {n!r} saw the board in {f.sum()} of {f.size} views (at least {MIN_VIEWS} needed)")
    if not 0 <= reference_view < found.shape[1] or not found[:, reference_view].any():
        raise CalibError(
            f"the reference board view {reference_view} (it defines the world frame) was not found by any camera"
        )
    # cameras must be linked through shared views
    linked, frontier = {0}, [0]
    while frontier:
        c = frontier.pop()
        for d in np.flatnonzero((found[:, found[c]]).any(axis=1)):
            if d not in linked:
                linked.add(int(d))
                frontier.append(int(d))
    if len(linked) < len(names):
        raise CalibError(
            f"cameras {', '.join(names[i] for i in range(len(names)) if i not in linked)} share "
            f"no board view with {names[0]!r}: they cannot be placed in one frame"
        )
    views = np.flatnonzero(found.any(axis=0))
    obs, idx = [], []
    for iframe, v in enumerate(views):
        for icam, n in enumerate(names):
            if found[icam, v]:
                obs.append(np.concatenate([corners.corners[n][v], np.ones((board.ny, board.nx, 1))], axis=-1))
                idx.append((iframe, icam))
    return np.array(obs), np.array(idx, dtype=np.int32), views


def _expand_intrinsics(lensmodel: str, intrinsics: np.ndarray, rng) -> np.ndarray:
    """Stereographic core (Ncam, 4) -> seed for lensmodel: tiny distortions, rational terms near 0."""
    extra = (rng.random((len(intrinsics), mrcal.lensmodel_num_params(lensmodel) - 4)) - 0.5) * 2e-6
    if lensmodel.startswith("LENSMODEL_OPENCV") and extra.shape[1] >= 8:
        extra[:, 5:8] *= 1e-3
    return np.hstack([intrinsics, extra])


def solve(
    corners: Corners,
    names: list[str],
    cfg: CalibConfig,
    lensmodel: str = DEFAULT_LENSMODEL,
    focal_estimate_px=None,
    warp: bool = True,
) -> Solution:
    """Calibrate cameras `names` jointly from their corners; models in the world frame.

    focal_estimate_px: scalar or per-camera seed focal lengths (px), default cfg's, else the image width.
    """
    t0 = time.perf_counter()
    lensmodel = lensmodel_name(lensmodel)
    obs, idx, views = _observations(corners, names, cfg.reference_view)
    imagersizes = np.array([corners.imagersizes[n] for n in names], dtype=np.int32)
    focal = focal_estimate_px or cfg.focal_estimate_px or [float(w) for w, _ in imagersizes]
    oi = _seeded_inputs(obs, idx, imagersizes, focal, corners.board.spacing)
    result = _optimize(oi, lensmodel, warp)
    iframe_ref = int(np.searchsorted(views, cfg.reference_view))
    Rt_world_ref = _world_from_reference(oi, cfg, iframe_ref)
    models, stats = _world_models(oi, result, corners, names, idx, mrcal.invert_Rt(Rt_world_ref))
    seen = [names[c] for f, c in idx if f == iframe_ref]
    rms = float(np.sqrt(np.mean(np.sum(mrcal.measurements_board(oi, x=result["x"]) ** 2, axis=-1))))
    return Solution(
        models,
        stats,
        rms,
        Rt_world_ref,
        seen,
        np.array(oi["calobject_warp"] if warp else np.zeros(2)),
        time.perf_counter() - t0,
    )


def _seeded_inputs(obs, idx, imagersizes, focal, spacing) -> dict:
    """mrcal's optimization inputs seeded by seed_stereographic (geometry only, nothing optimized yet)."""
    try:
        intrinsics, rt_cam_ref, rt_ref_frame = mrcal.seed_stereographic(
            imagersizes=imagersizes,
            focal_estimate=focal,
            indices_frame_camera=idx,
            observations=obs,
            object_spacing=spacing,
        )
    except Exception as e:  # mrcal raises bare Exceptions on degenerate geometry
        raise CalibError(f"mrcal could not seed the calibration: {str(e).splitlines()[0]}") from None
    return dict(
        intrinsics=intrinsics,
        rt_cam_ref=rt_cam_ref,
        rt_ref_frame=rt_ref_frame,
        points=None,
        observations_board=obs,
        indices_frame_camintrinsics_camextrinsics=np.hstack([idx, idx[:, 1:] - 1]),
        observations_point=None,
        indices_point_camintrinsics_camextrinsics=None,
        lensmodel="LENSMODEL_STEREOGRAPHIC",
        imagersizes=imagersizes,
        calobject_warp=None,
        do_optimize_intrinsics_core=False,
        do_optimize_intrinsics_distortions=False,
        do_optimize_extrinsics=True,
        do_optimize_frames=True,
        do_optimize_calobject_warp=False,
        calibration_object_spacing=spacing,
        do_apply_outlier_rejection=False,
        do_apply_regularization=False,
        verbose=False,
    )


def _optimize(oi: dict, lensmodel: str, warp: bool) -> dict:
    """The staged solve, updating `oi` in place: geometry, then the core, then `lensmodel` with outlier
    rejection and regularization, then the board's warp; returns mrcal.optimize's last result."""
    mrcal.optimize(**oi)  # geometry only
    mrcal.optimize(**{**oi, "do_optimize_intrinsics_core": True})
    oi.update(
        lensmodel=lensmodel,
        intrinsics=_expand_intrinsics(lensmodel, oi["intrinsics"], np.random.default_rng(0)),
        do_optimize_intrinsics_core=not lensmodel.startswith("LENSMODEL_SPLINED"),
        do_optimize_intrinsics_distortions=True,
        do_apply_outlier_rejection=True,
        do_apply_regularization=True,
    )
    mrcal.optimize(**oi)
    if warp:
        oi.update(calobject_warp=np.zeros(2), do_optimize_calobject_warp=True)
    return mrcal.optimize(**oi)


def _world_from_reference(oi: dict, cfg: CalibConfig, iframe_ref: int) -> np.ndarray:
    """Rt_world_ref: the world frame from the reference board view (cfg.Rt_world_board, default x along the
    board's x, z up out of its face)."""
    Rt_world_board = (
        cfg.Rt_world_board if cfg.Rt_world_board is not None else frame_from_axes([0, 0, 0], [1, 0, 0], [0, 0, -1])
    )
    Rt_ref_board = mrcal.Rt_from_rt(oi["rt_ref_frame"][iframe_ref])
    return mrcal.compose_Rt(Rt_world_board, mrcal.invert_Rt(Rt_ref_board))


def _world_models(oi: dict, result: dict, corners: Corners, names, idx, Rt_ref_world) -> tuple[dict, dict]:
    """name -> mrcal.cameramodel in the world frame, and name -> residual statistics (px)."""
    models, stats = {}, {}
    w = oi["observations_board"][..., 2]
    for icam, n in enumerate(names):
        m = mrcal.cameramodel(optimization_inputs=oi, icam_intrinsics=icam)
        m.Rt_cam_ref(mrcal.compose_Rt(m.Rt_cam_ref(), Rt_ref_world))
        models[n] = m
        r = np.linalg.norm(mrcal.measurements_board(oi, icam_intrinsics=icam, x=result["x"]), axis=-1)
        mine = idx[:, 1] == icam
        stats[n] = dict(
            views_used=int(mine.sum()),
            views_not_found=corners.missing()[n],
            rms_px=float(np.sqrt(np.mean(r**2))),
            worst_px=float(r.max()),
            outliers=int((w[mine] < 0).sum()),
        )
    return models, stats


def _rig_of_take(f: h5py.File, rig) -> Rig:
    if rig is not None:
        return rig if isinstance(rig, Rig) else load_rig(rig)
    if "rig" not in f.attrs:
        raise CalibError(f"{f.filename}: no root attribute 'rig' (give the rig file with --rig)")
    text = f.attrs["rig"]
    return parse_rig(text.decode() if isinstance(text, bytes) else str(text), f"{f.filename}:/@rig")


def _board_of(cfg: CalibConfig, f: h5py.File, override: BoardSpec | None) -> BoardSpec:
    """The board: override, else the rig's, else the one recorded in /calibration attrs; they must agree."""
    a = f["calibration"].attrs if "calibration" in f else {}
    recorded = (
        BoardSpec.from_dict(
            {"corners": list(a["board_corners"]), "spacing_m": float(a["board_spacing_m"])},
            f"{f.filename}:/calibration attrs",
        )
        if "board_corners" in a
        else None
    )
    board = override or cfg.board or recorded
    if board is None:
        raise CalibError(
            "no board given: add board = { corners = [nx, ny], spacing_m = ... } to the rig's [calibration]"
        )
    if recorded is not None and recorded != board:
        raise CalibError(
            f"the take records a {recorded.nx}x{recorded.ny} board with {recorded.spacing} m squares, "
            f"but the rig says {board.nx}x{board.ny} with {board.spacing} m"
        )
    return board


def calibrate_take(
    path,
    out_dir,
    *,
    rig=None,
    lensmodel: str = DEFAULT_LENSMODEL,
    board: BoardSpec | None = None,
    use_cache: bool = True,
) -> dict:
    """Calibrate the rig from a take's /calibration frames; write <camera>.cameramodel files and the manifest.

    rig: a Rig or rig-file path overriding the take's root attr 'rig'. board: overrides the rig's.
    Corners are cached in out_dir/corners.npz. Returns the manifest (dict).
    """
    path, out, lensmodel = pathlib.Path(path), pathlib.Path(out_dir), lensmodel_name(lensmodel)
    f = open_h5(path, "chessboard take")  # capture.h5io: bounded time, InputError when truncated or damaged
    with f:
        rig = _rig_of_take(f, rig)
        cfg = calib_config(rig)
        board = _board_of(cfg, f, board)
        names = [c.name for c in rig.cameras]
        have = set(f["calibration"]) if "calibration" in f else set()
        if absent := [n for n in names if n not in have]:
            raise CalibError(f"{path}: no /calibration frames for camera(s) {', '.join(absent)}")
        sha = file_sha256(path)
        corners = detect_take(f, board, sha, out / "corners.npz" if use_cache else None, names)
    focal = [float(rig.camera(n).options.get("focal_px", corners.imagersizes[n][0])) for n in names]
    sol = solve(corners, names, cfg, lensmodel, cfg.focal_estimate_px or focal)
    vol = (rig.volume_min.tolist(), rig.volume_max.tolist())
    roles = {c.name: c.role for c in rig.cameras}
    source = {"source_take": {"path": str(path.resolve()), "sha256": sha}}
    return write_solution(sol, out, board, cfg, rig_name=rig.name, volume=vol, roles=roles, source=source)


def write_solution(
    sol: Solution, out: pathlib.Path, board: BoardSpec, cfg: CalibConfig, *, rig_name: str, volume, roles, source
) -> dict:
    """Write the models and manifest.json into `out`; returns the manifest.

    volume: (min, max) 3-vectors (m); roles: camera -> role; source: manifest entries naming the input
    ({"source_take": {path, sha256}} or {"source_images": {camera: path}})."""
    out.mkdir(parents=True, exist_ok=True)
    ref = f"the reference board (view {cfg.reference_view:d})"
    world = (
        f"{ref} at the pose given by the rig's [calibration.world_from_board]"
        if cfg.Rt_world_board is not None
        else f"{ref}'s frame turned z up: origin at its corner 0, x along its rows, z = -y"
    )
    vol = {"min": list(volume[0]), "max": list(volume[1])}
    manifest = {
        "format": "firerig-cameras/1",
        "rig": rig_name,
        "lensmodel": next(iter(sol.models.values())).intrinsics()[0],
        "board": board.as_dict(),
        "volume": vol,
        "world_frame": {
            "description": f"metres, z up; {world}",
            "reference_view": cfg.reference_view,
            "reference_seen_by": sol.reference_seen_by,
            "Rt_world_ref": sol.Rt_world_ref.tolist(),
        },
        **source,
        "rms_px": sol.rms_px,
        "calobject_warp_m": sol.calobject_warp.tolist(),
        "solve_seconds": sol.seconds,
        "cameras": {n: {"file": f"{n}.cameramodel", "role": roles[n], **sol.stats[n]} for n in sol.models},
    }
    for n, m in sol.models.items():
        m.write(
            str(out / f"{n}.cameramodel"),
            note=f"firerig calib: {n} of rig {rig_name}, world frame metres z up; "
            f"volume min {vol['min']} max {vol['max']}",
        )
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1))
    return manifest


def load_manifest(directory) -> dict:
    """The manifest of a calibration directory; 'volume' min/max become (3,) arrays (m)."""
    p = pathlib.Path(directory) / MANIFEST
    try:
        manifest = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CalibError(f"{p}: not a calibration manifest ({e})") from None
    try:  # structure: cameras name their model files, the volume is two finite 3-vectors with max > min
        cams, vol = manifest["cameras"], {k: np.array(manifest["volume"][k], float) for k in ("min", "max")}
        ok = bool(
            isinstance(cams, dict)
            and cams
            and all(isinstance(c, dict) and isinstance(c.get("file"), str) for c in cams.values())
        )
        ok = bool(
            ok
            and all(v.shape == (3,) and np.all(np.isfinite(v)) for v in vol.values())
            and np.all(vol["max"] > vol["min"])
        )
    except (KeyError, TypeError, ValueError, AttributeError):
        ok = False
    if not ok:
        raise CalibError(f"{p}: not a valid calibration manifest (needs cameras with files and a volume min < max)")
    manifest["volume"] = vol
    return manifest


def load_models(directory) -> dict[str, mrcal.cameramodel]:
    """{camera: mrcal.cameramodel} (world frame) from a calibration directory, in the manifest's order."""
    d = pathlib.Path(directory)
    return {n: mrcal.cameramodel(str(d / c["file"])) for n, c in load_manifest(d)["cameras"].items()}
