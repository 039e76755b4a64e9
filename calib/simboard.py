"""Simulated chessboard takes: a board moved through the volume, rendered through the true camera models.

Each pixel is supersampled; every sample's ray (mrcal.unproject) meets the board plane, and the checker
colour there is averaged (antialiasing); then Gaussian blur and noise. The back of the board is plain grey,
so a camera behind the board never sees a (mirrored) pattern. View 0 is the reference pose that defines the
world frame: by default a levelled, vertical board at the volume's centre facing the cameras' mean
direction (see calib.config for how the rig file states it).
"""

from __future__ import annotations

import cv2
import mrcal
import numpy as np
import scipy.ndimage

from .config import BoardSpec, frame_from_axes

BLACK, WHITE, BACKGROUND, BACK_SIDE = 0.12, 0.88, 0.45, 0.30  # reflectances, x 255 DN


def _rot(axis, deg) -> np.ndarray:
    return mrcal.R_from_r(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg))


def reference_pose(models: dict[str, mrcal.cameramodel], board: BoardSpec, volume) -> np.ndarray:
    """Rt_world_board (4, 3): vertical levelled board centred in the volume, facing the cameras' mean direction."""
    centre = (np.asarray(volume[0], float) + volume[1]) / 2
    toward = np.mean([m.Rt_ref_cam()[3] - centre for m in models.values()], axis=0)
    az = np.arctan2(toward[1], toward[0])
    x_axis, y_axis = np.array([-np.sin(az), np.cos(az), 0.0]), np.array([0.0, 0.0, -1.0])
    half = np.array([(board.nx - 1) * board.spacing / 2, (board.ny - 1) * board.spacing / 2])
    return frame_from_axes(centre - half[0] * x_axis - half[1] * y_axis, x_axis, y_axis)


def board_poses(
    models,
    board: BoardSpec,
    n_views: int,
    seed: int,
    volume,
    reference=None,
    yaw_deg=30.0,
    pitch_deg=25.0,
    roll_deg=15.0,
) -> np.ndarray:
    """Rt_world_board (n_views, 4, 3): view 0 = reference, then random centres in the volume, random tilts."""
    rng = np.random.default_rng(seed)
    ref = reference_pose(models, board, volume) if reference is None else np.asarray(reference, float)
    lo, hi = (np.asarray(v, float) for v in volume)
    half = np.array([(board.nx - 1) * board.spacing / 2, (board.ny - 1) * board.spacing / 2, 0.0])
    poses = [ref]
    for _ in range(n_views - 1):
        R = (
            _rot([0, 0, 1], rng.uniform(-yaw_deg, yaw_deg))
            @ ref[:3]
            @ _rot([1, 0, 0], rng.uniform(-pitch_deg, pitch_deg))
            @ _rot([0, 0, 1], rng.uniform(-roll_deg, roll_deg))
        )
        centre = rng.uniform(lo + [0, 0, half[1]], hi - [0, 0, half[1]])  # keep the board in view
        poses.append(np.vstack([R, centre - R @ half]))
    return np.array(poses)


def _render(model: mrcal.cameramodel, rays_cam: np.ndarray, board: BoardSpec, Rt_world_board) -> np.ndarray:
    """Reflectance of each ray sample (..., S*S) float32, rays_cam (..., S*S, 3) in the camera frame."""
    Rt_board_cam = mrcal.compose_Rt(mrcal.invert_Rt(Rt_world_board), model.Rt_ref_cam()).astype(np.float32)
    o = Rt_board_cam[3]  # camera centre, board frame
    d = rays_cam @ Rt_board_cam[:3].T  # ray directions, board frame
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d[..., 2]
    u, v = o[0] + t * d[..., 0], o[1] + t * d[..., 1]
    s = board.spacing
    lo, hi = _board_extent(board)
    on_board = (t > 0) & (u > lo[0]) & (u < hi[0]) & (v > lo[1]) & (v < hi[1])
    in_pattern = (u > -s) & (u < board.nx * s) & (v > -s) & (v < board.ny * s)
    checker = np.where((np.floor(u / s) + np.floor(v / s)) % 2 == 0, BLACK, WHITE)
    front = np.where(in_pattern, checker, WHITE) if o[2] < 0 else BACK_SIDE
    return np.where(on_board, front, BACKGROUND).astype(np.float32)


def _board_extent(board: BoardSpec):
    """Board outline (min, max) in its own frame, m: the pattern plus a one-square white margin."""
    s = board.spacing
    return np.array([-2 * s, -2 * s]), np.array([(board.nx + 1) * s, (board.ny + 1) * s])


def _bbox(model: mrcal.cameramodel, board: BoardSpec, Rt_world_board, margin=3):
    """Pixel bounding box (x0, y0, x1, y1) of the board outline in the image, clipped; None if not in view."""
    (u0, v0), (u1, v1) = _board_extent(board)
    e = np.linspace(0, 1, 16)[:, None]
    outline = np.vstack(
        [np.hstack([u0 + (u1 - u0) * e, np.full_like(e, v)]) for v in (v0, v1)]
        + [np.hstack([np.full_like(e, u), v0 + (v1 - v0) * e]) for u in (u0, u1)]
    )
    p = mrcal.transform_point_Rt(
        mrcal.compose_Rt(model.Rt_cam_ref(), Rt_world_board), np.hstack([outline, np.zeros((len(outline), 1))])
    )
    W, H = model.imagersize()
    if np.any(p[:, 2] <= 0):
        return 0, 0, W, H
    q = mrcal.project(p, *model.intrinsics())
    x0, y0 = np.maximum(np.floor(q.min(axis=0)).astype(int) - margin, 0)
    x1, y1 = np.minimum(np.ceil(q.max(axis=0)).astype(int) + margin, [W, H])
    return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None


def _sample_rays(model: mrcal.cameramodel, offs: np.ndarray) -> np.ndarray:
    """Rays (H, W, S*S, 3) float32 through the S x S sub-pixel offsets (px) of every pixel.

    mrcal.unproject (iterative for OPENCV lenses) runs on the pixel grid only; sub-pixel rays are bilinear in
    the normalized image plane, exact to ~1e-6 px for a smooth lens.
    """
    W, H = model.imagersize()
    grid = np.stack(np.meshgrid(np.arange(-1, W + 1), np.arange(-1, H + 1)), axis=-1).astype(float)
    v = mrcal.unproject(grid, *model.intrinsics())
    xy = v[..., :2] / v[..., 2:]
    dx, dy = (a.ravel() for a in np.meshgrid(offs, offs))
    cx = np.arange(W)[None, :, None] + 1 + dx
    cy = np.arange(H)[:, None, None] + 1 + dy
    cx, cy = np.broadcast_arrays(cx, cy)
    rays = np.stack(
        [scipy.ndimage.map_coordinates(xy[..., k], [cy, cx], order=1) for k in range(2)] + [np.ones(cx.shape)], axis=-1
    )
    return rays.astype(np.float32)


def render_board_views(
    models: dict[str, mrcal.cameramodel],
    board: BoardSpec,
    n_views: int,
    seed: int,
    *,
    volume,
    reference=None,
    supersample=3,
    blur_px=0.5,
    noise_dn=2.0,
):
    """Render the board in n_views poses through every model (world = the models' reference frame).

    volume: (min, max) 3-vectors (m) where the board centres are drawn. reference: Rt_world_board (4, 3) of
    view 0 (default reference_pose()). blur_px: Gaussian sigma (px); noise_dn: Gaussian noise sigma (DN).
    Returns (images {name: uint8 (n_views, H, W)}, poses Rt_world_board (n_views, 4, 3)).
    """
    poses = board_poses(models, board, n_views, seed, volume, reference)
    rng = np.random.default_rng(seed + 1)
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    images = {}
    for name, m in models.items():
        W, H = m.imagersize()
        rays = _sample_rays(m, offs)
        out = np.empty((n_views, H, W), np.uint8)
        for i, Rt in enumerate(poses):
            img = np.full((H, W), 255.0 * BACKGROUND, np.float32)
            box = _bbox(m, board, Rt)
            if box is not None:
                x0, y0, x1, y1 = box
                img[y0:y1, x0:x1] = 255.0 * _render(m, rays[y0:y1, x0:x1], board, Rt).mean(axis=-1)
            if blur_px > 0:
                img = cv2.GaussianBlur(img, (0, 0), blur_px)
            out[i] = np.clip(np.rint(img + rng.normal(0, noise_dn, img.shape)), 0, 255)
        images[name] = out
    return images, poses


def write_board_views(h5file, images: dict[str, np.ndarray], board: BoardSpec, poses=None) -> None:
    """Write /calibration/<camera>/frames (N, H, W) uint8, one frame per chunk, into an open h5py.File.

    The /calibration group gets attrs board_corners [nx, ny] and board_spacing_m; true poses (simulation
    only) go to /calibration/true_Rt_world_board (N, 4, 3).
    """
    g = h5file.require_group("calibration")
    g.attrs["board_corners"] = [board.nx, board.ny]
    g.attrs["board_spacing_m"] = board.spacing
    for name, frames in images.items():
        g.create_dataset(f"{name}/frames", data=frames, chunks=(1, *frames.shape[1:]))
    if poses is not None:
        g.create_dataset("true_Rt_world_board", data=np.asarray(poses))


def write_take(path, rig, models: dict[str, mrcal.cameramodel], n_views: int | None = None, seed: int = 0) -> None:
    """A simulated chessboard take at `path`: root attr 'rig' (TOML text) and /calibration as above.

    rig: capture.rig.Rig whose [calibration] gives the board, the number of views and the reference pose;
    models: the true models of its cameras (capture.simrig.sim_camera_models).
    """
    import h5py

    from .config import CalibError, calib_config

    cfg = calib_config(rig)
    if cfg.board is None:
        raise CalibError(f"{rig.path}: [calibration] has no board")
    images, poses = render_board_views(
        models,
        cfg.board,
        n_views or cfg.views,
        seed,
        volume=(rig.volume_min, rig.volume_max),
        reference=cfg.Rt_world_board,
    )
    with h5py.File(path, "w") as f:
        f.attrs["rig"] = rig.text
        write_board_views(f, images, cfg.board, poses)
