"""Classical voxel tomography on the same per-slice rays as recon's blobs: the peers for the benchmark.

Each slice z is an n_y x n_x pixel grid over the box's x-y cross-section (the volume's voxel centres). The
slice's rays are exactly recon.slices.slice_rays' (origin, directions, path scales), the data exactly
recon.slices.build_slice_systems' b (optical depths, Eq. 5.4), built by the same function. Methods (PEER_METHODS):

  "astra_sart", "astra_sirt"  ASTRA toolbox 2.5 CPU SART / SIRT with MinConstraint 0 (non-negative)
  "astra_cgls"                ASTRA CGLS (unconstrained; an all-zero sinogram returns 0, not ASTRA's NaN)
  "skimage_sart"              scikit-image iradon_sart, clip (0, inf)      } parallel-beam approximation,
  "fbp"                       scikit-image iradon (filtered back-projection) } see below
  "sirt3d"                    SIRT with non-negativity on every pixel's exact ray through the voxel grid
                              (recon.render.ray_matrix), not the slice rays: the classical peer of
                              recon.refine's exact-ray refinement (ASTRA's 3D algorithms need a GPU)

ASTRA runs on our own ray-pixel system matrix `ray_matrix` (line integrals by sampling at half a pixel
with bilinear interpolation, times the ray's path scale) through its 'sparse_matrix' projector, one
"angle" per camera, so its geometry is ours bit for bit. scikit-image only knows parallel beams on a
centred square grid: each camera's fan (half-angle ~8 deg on the sim rig) is treated as parallel at its
mean direction, each ray's in-plane optical depth b / path_scale is put at its signed distance from
the box centre and linearly resampled onto the detector bins (pixel pitch). Its output is zero outside
the inscribed circle. That approximation is part of what the benchmark measures for those two methods.

astra is imported lazily; `astra_available()` says whether it is installed.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

from recon import imaging, render, slices
from recon.geometry import Volume
from recon.imaging import default_I_inf

PEER_METHODS = ("astra_sart", "astra_sirt", "astra_cgls", "skimage_sart", "fbp", "sirt3d")


def astra_available() -> bool:
    try:
        import astra  # noqa: F401
    except ImportError:
        return False
    return True


def ray_matrix(origins, directions, scales, xs, ys, step: float = 0.5) -> scipy.sparse.csr_matrix:
    """Sparse (q, len(ys) * len(xs)) matrix W: (W @ img.ravel())[l] = scale_l * integral of img along ray l.

    origins: (q, 2) or (2,) a point on each line, m; directions: (q, 2); scales: (q,) path-length factor;
    xs, ys: pixel-centre coordinates (uniform), m; img is (len(ys), len(xs)), bilinear between centres
    and 0 beyond the outer centres. Midpoint rule at `step` pixels along each line's chord of the grid.
    """
    u = np.asarray(directions, float)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    o = np.broadcast_to(np.asarray(origins, float), u.shape)
    s = np.asarray(scales, float)
    dx, dy = xs[1] - xs[0], ys[1] - ys[0]
    lo, hi = np.array([xs[0], ys[0]]), np.array([xs[-1], ys[-1]])
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (lo - o) / u, (hi - o) / u
    t0 = np.nan_to_num(np.minimum(ta, tb), nan=-np.inf).max(axis=1)
    t1 = np.nan_to_num(np.maximum(ta, tb), nan=np.inf).min(axis=1)
    h = step * min(dx, dy)
    n = np.where(t1 > t0, np.ceil((t1 - t0) / h), 0).astype(int)
    ray = np.repeat(np.arange(len(u)), n)
    k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    seg = np.where(n > 0, (t1 - t0) / np.maximum(n, 1), 0.0)
    t = t0[ray] + (k + 0.5) * seg[ray]
    p = o[ray] + t[:, None] * u[ray]
    fx, fy = (p[:, 0] - xs[0]) / dx, (p[:, 1] - ys[0]) / dy
    ix, iy = np.clip(np.floor(fx).astype(int), 0, len(xs) - 2), np.clip(np.floor(fy).astype(int), 0, len(ys) - 2)
    ax, ay = fx - ix, fy - iy
    w = seg[ray] * s[ray]
    rows = np.tile(ray, 4)
    cols = np.concatenate(
        [iy * len(xs) + ix, iy * len(xs) + ix + 1, (iy + 1) * len(xs) + ix, (iy + 1) * len(xs) + ix + 1]
    )
    vals = np.concatenate([w * (1 - ax) * (1 - ay), w * ax * (1 - ay), w * (1 - ax) * ay, w * ax * ay])
    return scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(len(u), len(xs) * len(ys)))


def _astra(method, W_blocks, b_blocks, shape, iterations):
    """ASTRA CPU SART/SIRT/CGLS on the stacked per-camera blocks through a 'sparse_matrix' projector."""
    import astra

    det = max(Wb.shape[0] for Wb in W_blocks)
    pad = [scipy.sparse.vstack([Wb, scipy.sparse.csr_matrix((det - Wb.shape[0], Wb.shape[1]))]) for Wb in W_blocks]
    W = scipy.sparse.vstack(pad).tocsr().astype(np.float32)
    sino = np.stack([np.pad(bb, (0, det - len(bb))) for bb in b_blocks]).astype(np.float32)
    if not np.any(sino):
        return np.zeros(shape)  # ASTRA's CGLS divides 0 by 0 on an all-zero sinogram and returns NaN
    mid = astra.matrix.create(W)
    vol_geom = astra.create_vol_geom(*shape)
    proj_geom = astra.create_proj_geom("sparse_matrix", 1.0, det, np.zeros(len(W_blocks)), mid)
    pid = astra.create_projector("sparse_matrix", proj_geom, vol_geom)
    sid = astra.data2d.create("-sino", proj_geom, sino)
    rid = astra.data2d.create("-vol", vol_geom, 0.0)
    cfg = astra.astra_dict(method)
    cfg.update(ProjectorId=pid, ProjectionDataId=sid, ReconstructionDataId=rid)
    if method in ("SART", "SIRT"):
        cfg["option"] = {"MinConstraint": 0.0}
    aid = astra.algorithm.create(cfg)
    try:
        astra.algorithm.run(aid, iterations * (len(W_blocks) if method == "SART" else 1))
        out = astra.data2d.get(rid).astype(np.float64)
    finally:
        astra.algorithm.delete(aid)
        astra.data2d.delete([sid, rid])
        astra.projector.delete(pid)
        astra.matrix.delete(mid)
    return np.nan_to_num(out, nan=0.0)


def _parallel_sinogram(rays, b_blocks, xs, ys):
    """Each camera's fan as one parallel projection: (n, n_cams) sinogram and skimage angles (deg)."""
    n = len(xs)
    pitch = xs[1] - xs[0]
    centre = np.array([0.5 * (xs[0] + xs[-1]), 0.5 * (ys[0] + ys[-1])])
    det = np.arange(n) - n // 2  # skimage's detector bins, in pixels from the centre
    sino, theta = np.zeros((n, len(rays))), np.zeros(len(rays))
    for j, (r, bb) in enumerate(zip(rays, b_blocks)):
        u = r.directions.mean(axis=0)
        th = np.arctan2(u[0], u[1])  # skimage: a projection at theta runs along (x, y) = (sin, cos)
        normal = np.array([np.cos(th), -np.sin(th)])
        d = r.directions  # signed distance of each ray from the centre along `normal`, in pixels
        foot = r.origin + ((centre - r.origin) @ d.T)[:, None] * d
        off = ((foot - centre) @ normal) / pitch
        order = np.argsort(off)
        sino[:, j] = np.interp(det, off[order], (bb / r.path_scale)[order], left=0.0, right=0.0)
        theta[j] = np.degrees(th)
    return sino, theta


def peer_reconstruct_slice(method: str, rays, b_blocks, xs, ys, *, iterations: int = 100) -> np.ndarray:
    """One slice by a classical method: (len(ys), len(xs)) of sigma_t * rho (1/m), >= 0 except CGLS/FBP.

    rays: per camera, a recon.slices.SliceRays (only its valid rays are used); b_blocks: per camera,
    the valid rays' optical depths (q_j,), the same b as recon.reconstruct's (recon.slices.build_slice_systems);
    xs, ys: the grid's pixel centres, m.
    iterations: SIRT/CGLS iterations, or SART sweeps over all cameras (skimage_sart: sweeps too).
    """
    if method not in PEER_METHODS:
        raise ValueError(f"unknown peer method {method!r}; choose from {', '.join(PEER_METHODS)}")
    shape = (len(ys), len(xs))
    rays = [_valid(r) for r in rays]
    b_blocks = [np.asarray(bb, float) for bb in b_blocks]
    if method.startswith("astra_"):
        W = [ray_matrix(r.origin, r.directions, r.path_scale, xs, ys) for r in rays]
        return _astra(method[6:].upper(), W, b_blocks, shape, iterations)
    import skimage.transform

    if shape[0] != shape[1]:
        raise ValueError(f"{method} needs a square grid, got {shape}")
    if not any(np.any(bb) for bb in b_blocks):
        return np.zeros(shape)
    sino, theta = _parallel_sinogram(rays, b_blocks, xs, ys)
    pitch = xs[1] - xs[0]
    if method == "fbp":
        img = skimage.transform.iradon(sino, theta, output_size=shape[0], filter_name="ramp", circle=True)
    else:
        img = None
        for _ in range(iterations):
            img = skimage.transform.iradon_sart(sino, theta, image=img, clip=(0.0, np.inf))
    return img / pitch  # skimage's unit pixel -> per metre


def _valid(r):
    """The SliceRays restricted to its valid rays."""
    v = r.valid
    return slices.SliceRays(r.origin, r.directions[v], r.pixels[v], r.path_scale[v], np.ones(v.sum(), bool))


def peer_reconstruct(
    images: dict,
    cameras: dict,
    volume: Volume,
    *,
    method: str = "astra_sart",
    I_inf: float | None = None,
    background=0.0,
    sigma_t: float = 1.0,
    eps: float = 1.0,
    iterations: int = 100,
) -> np.ndarray:
    """Full volume by a classical method from the same inputs as recon.reconstruct: (Z, Y, X) float32 rho.

    Same steps as recon.reconstruct: Eq. 5.4/5.6 optical depths and recon.slices.build_slice_systems' rays of
    each slice z at the volume's z voxel centres; each slice is reconstructed on the volume's x-y voxel
    grid and divided by sigma_t (1/m) to give density.
    """
    if method not in PEER_METHODS:
        raise ValueError(f"unknown peer method {method!r}; choose from {', '.join(PEER_METHODS)}")
    names = sorted(images)
    I_inf = default_I_inf(images[names[0]]) if I_inf is None else float(I_inf)
    depth = {}
    for n in names:
        bg = background[n] if isinstance(background, dict) else background
        depth[n] = imaging.to_line_integral(np.asarray(images[n]), I_inf, bg, eps)[0]
    if method == "sirt3d":
        Ps = [render.ray_matrix(volume, cameras[n]) for n in names]
        return sirt_3d(Ps, [depth[n].ravel() for n in names], iterations).reshape(volume.shape) / sigma_t
    xs, ys = volume.axis("x"), volume.axis("y")
    out = np.zeros(volume.shape, np.float32)
    systems = slices.build_slice_systems(depth, cameras, volume, volume.axis("z"))
    for k, system in enumerate(systems):
        blocks = [system.camera_rays(ci) for ci in range(len(names)) if np.any(system.camera == ci)]
        if blocks:
            out[k] = (
                peer_reconstruct_slice(
                    method, [r for r, _ in blocks], [b[:, 0] for _, b in blocks], xs, ys, iterations=iterations
                )
                / sigma_t
            )
    return out


def sirt_3d(Ps, bs, iterations: int) -> np.ndarray:
    """Non-negative SIRT x <- max(0, x + C P^T R (b - P x)) over all cameras at once: (N,) float32.

    Ps: per camera (n_pixels, N) ray matrices; bs: their (n_pixels,) optical depths; R and C are the
    inverse row and column sums of the stacked system (0 where a sum is 0), x starts at 0.
    """
    bs = [np.asarray(b, np.float32) for b in bs]
    R = [
        np.where(rs > 0, 1.0 / np.maximum(rs, 1e-30), 0.0).astype(np.float32)
        for rs in (np.asarray(P.sum(axis=1)).ravel() for P in Ps)
    ]
    cs = sum(np.asarray(P.sum(axis=0)).ravel() for P in Ps)
    C = np.where(cs > 0, 1.0 / np.maximum(cs, 1e-30), 0.0).astype(np.float32)
    x = np.zeros(Ps[0].shape[1], np.float32)
    for _ in range(iterations):
        x = np.maximum(x + C * sum(P.T @ (r * (b - P @ x)) for P, r, b in zip(Ps, R, bs)), 0.0)
    return x
