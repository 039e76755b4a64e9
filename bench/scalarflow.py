"""The benches' ScalarFlow geometry: info.json's NeRF cameras as mrcal models and its reconstruction box, in
firerig's z-up world. Separate from the project's importer (pipeline.importing, which bench real and bench
hyfluid use) because `bench scale --baseline-tree` runs these benches against older recon packages."""

from __future__ import annotations

import numpy as np

NERF_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # y up -> z up


def scalarflow_model(camera: dict, size: tuple[int, int] | None = None):
    """Pinhole mrcal model of one info.json camera at image size (W, H) (default its camera_hw): NeRF
    camera-to-world (x right, y up, looking down -z; world y up) turned to mrcal's (x right, y down, z
    forward) in the z-up world."""
    import mrcal

    W, H = size or tuple(int(v) for v in camera["camera_hw"][::-1])
    c2w = np.asarray(camera["transform_matrix"], float)
    R = NERF_TO_WORLD @ c2w[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    t = NERF_TO_WORLD @ c2w[:3, 3]
    f = 0.5 * W / np.tan(0.5 * float(camera["camera_angle_x"]))
    return mrcal.cameramodel(
        intrinsics=("LENSMODEL_PINHOLE", np.array([f, f, (W - 1) / 2, (H - 1) / 2])),
        imagersize=np.array([W, H]),
        rt_cam_ref=mrcal.rt_from_Rt(np.vstack([R.T, -R.T @ t])),
    )


def scalarflow_models(info: dict, size: tuple[int, int] | None = None) -> dict:
    """name (the video's file name without extension) -> scalarflow_model of every camera of info.json."""
    return {
        cam["file_name"].rsplit(".", 1)[0]: scalarflow_model(cam, size)
        for cam in info["train_videos"] + info["test_videos"]
    }


def scalarflow_box(info: dict) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (3,) m of the reconstruction box, world z up: voxel_matrix (columns 0 and 2 swapped, as
    HyFluid's loader does) applied to the unit cube scaled by voxel_scale."""
    M = np.asarray(info["voxel_matrix"], float)
    R = M[:3, :3][:, [2, 1, 0]]
    s = np.broadcast_to(np.asarray(info["voxel_scale"], float), (3,))
    corners = np.array([R @ (np.array(u) * s) + M[:3, 3] for u in np.ndindex(2, 2, 2)]) @ NERF_TO_WORLD.T
    return corners.min(axis=0), corners.max(axis=0)


def scalarflow_volume(info: dict, shape: tuple[int, int, int]):
    """scalarflow_box as a recon Volume of `shape` (Z, Y, X)."""
    from recon.geometry import Volume

    lo, hi = scalarflow_box(info)
    return Volume((float(lo[0]), float(lo[1]), float(lo[2])), (float(hi[0]), float(hi[1]), float(hi[2])), shape)
