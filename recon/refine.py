"""Exact-ray refinement of Algorithm 2's blob weights over the whole volume (beyond the thesis).

The slice model (thesis §5.3, the 'hybrid' fan of recon.slices) treats each ray as lying in its slice.
A camera's rays above or below its own height tilt through many slices (up to 13 degrees on the sim
rig: a ray crossing the 0.32 m box rises by 14 of its 96 slices), so each slice's data also carries
density from its neighbours. On the sim rig that model error, not the image noise, bounds the slice
solution's held-out error (reconstructing from noise-free images changes it by < 1 %).

This step keeps every slice's blobs (centres and sigmas from Algorithm 2) and re-fits all their weights
jointly against every pixel's exact ray:

    minimize 1/2 || P E w - b ||^2  subject to  w >= 0

with P the cameras' stacked recon.render.ray_matrix (midpoint rule, trilinear voxels: the operator that
renders a reconstruction), E the blob-to-voxel operator of Reconstruction.density (each slice's 2D
Gaussians on its voxel plane, linear between slice planes), b every pixel's optical depth (Eqs. 5.4 /
5.6, the same saturation rule as the slices) and w all blobs' weights (sigma_t * rho units). Solved by
L-BFGS-B (scipy.optimize) warm-started from the slice weights, for a fixed number of iterations: each
costs about one projection and one back-projection of every camera.
"""
from __future__ import annotations

import numba
import numpy as np
import scipy.optimize
import scipy.sparse

from . import blobs, render
from .geometry import Volume


def blob_voxel_matrix(slices, volume: Volume) -> scipy.sparse.csr_matrix:
    """E (Z * Y * X, sum of blob counts) float32: E @ w is the (Z, Y, X) sigma_t * rho of blob weights w.

    slices: recon.api.SliceSolution list in z order (centres (r, 2) m, sigmas (r,) m, z m); w stacks
    their weights in the same order. Matches Reconstruction.density: 2D Gaussians (recon.blobs) at the
    voxel centres, each truncated at blobs.TRUNCATE sigmas, planes linear in z between slices and held
    constant beyond the first and last (recon.slices.interpolate_planes).
    """
    Z, Y, X = volume.shape
    xs, ys, zs = volume.axis("x"), volume.axis("y"), volume.axis("z")
    plane_z = np.array([s.z for s in slices])
    # interpolate_planes' weights: voxel plane k = (1 - f) slice i + f slice i + 1
    if len(slices) == 1:
        i, f = np.zeros(Z, int), np.zeros(Z)
    else:
        i = np.clip(np.searchsorted(plane_z, zs) - 1, 0, len(slices) - 2)
        f = np.clip((zs - plane_z[i]) / (plane_z[i + 1] - plane_z[i]), 0.0, 1.0)
    rows, cols, vals = [], [], []
    offset = 0
    for s, sl in enumerate(slices):
        c, sig = np.asarray(sl.centres, float).reshape(-1, 2), np.asarray(sl.sigmas, float)
        pix, blob, val = _plane_entries(c, sig, xs, ys, blobs.TRUNCATE)
        planes = [(k, 1 - f[k]) for k in np.flatnonzero(i == s)] + [(k, f[k]) for k in np.flatnonzero(i + 1 == s)]
        for k, wk in planes:
            if wk > 0 and len(val):
                rows.append(k * Y * X + pix)
                cols.append(blob + offset)
                vals.append(np.float32(wk) * val)
        offset += len(c)
    if not rows:
        return scipy.sparse.csr_matrix((Z * Y * X, offset), dtype=np.float32)
    return scipy.sparse.csr_matrix((np.concatenate(vals).astype(np.float32),
                                    (np.concatenate(rows), np.concatenate(cols))), shape=(Z * Y * X, offset))


@numba.njit(cache=True)
def _plane_entries(centres, sigmas, xs, ys, truncate):
    """COO entries of one slice plane: flat pixel j * len(xs) + i (int64), blob (int64), value (float32)
    of each blob's normalized 2D Gaussian at the voxel centres within `truncate` sigmas in x and y."""
    nx, ny = len(xs), len(ys)
    dx, dy = xs[1] - xs[0] if nx > 1 else 1.0, ys[1] - ys[0] if ny > 1 else 1.0
    lo_x, lo_y, hi_x, hi_y = np.empty(len(sigmas), np.int64), np.empty(len(sigmas), np.int64), \
        np.empty(len(sigmas), np.int64), np.empty(len(sigmas), np.int64)
    total = 0
    for b in range(len(sigmas)):
        r = truncate * sigmas[b]
        lo_x[b] = max(int(np.ceil((centres[b, 0] - r - xs[0]) / dx)), 0)
        hi_x[b] = min(int(np.floor((centres[b, 0] + r - xs[0]) / dx)), nx - 1)
        lo_y[b] = max(int(np.ceil((centres[b, 1] - r - ys[0]) / dy)), 0)
        hi_y[b] = min(int(np.floor((centres[b, 1] + r - ys[0]) / dy)), ny - 1)
        total += max(hi_x[b] - lo_x[b] + 1, 0) * max(hi_y[b] - lo_y[b] + 1, 0)
    pix, blob, val = np.empty(total, np.int64), np.empty(total, np.int64), np.empty(total, np.float32)
    k = 0
    for b in range(len(sigmas)):
        norm = 1.0 / (2.0 * np.pi * sigmas[b] ** 2)
        for j in range(lo_y[b], hi_y[b] + 1):
            gy = np.exp(-0.5 * ((ys[j] - centres[b, 1]) / sigmas[b]) ** 2)
            for i in range(lo_x[b], hi_x[b] + 1):
                pix[k] = j * nx + i
                blob[k] = b
                val[k] = norm * gy * np.exp(-0.5 * ((xs[i] - centres[b, 0]) / sigmas[b]) ** 2)
                k += 1
    return pix, blob, val


def refine_weights(slices, depth: dict, cameras: dict, volume: Volume, iterations: int,
                   dropped: dict | None = None) -> dict:
    """Re-fit the weights of `slices` in place against every pixel's exact ray (module docstring).

    slices: recon.api.SliceSolution list (weights (r, C)); depth: name -> (H, W, C) optical depth
    (sigma_t * integral of rho, the right-hand side); cameras: name -> mrcal.cameramodel; dropped:
    name -> (H, W) bool pixels to leave out (saturated='drop'), or None. Returns the exact-ray residual
    RMS (optical depth) over the pixels that see the box, before and after, per channel.
    """
    names = sorted(depth)
    Ps = [render.ray_matrix(volume, cameras[n]) for n in names]
    seen = [np.diff(P.indptr) > 0 for P in Ps]  # rays that cross the box
    if dropped is not None:
        seen = [m & ~np.asarray(dropped[n]).ravel() for m, n in zip(seen, names)]
    E = blob_voxel_matrix(slices, volume)
    sizes = np.cumsum([0] + [len(s.sigmas) for s in slices])
    W0 = np.concatenate([s.weights for s in slices])  # (r_total, C)
    n_seen = max(sum(int(m.sum()) for m in seen), 1)
    before, after = [], []
    for c in range(W0.shape[1]):
        bs = [np.where(m, np.asarray(depth[n])[..., c].ravel(), 0.0).astype(np.float32) for m, n in zip(seen, names)]

        def cost(w, bs=bs):
            v = E @ w.astype(np.float32)
            res = [np.where(m, P @ v - b, 0.0).astype(np.float32) for P, m, b in zip(Ps, seen, bs)]
            g = E.T @ sum(P.T @ r for P, r in zip(Ps, res))
            return 0.5 * float(sum(r.astype(float) @ r for r in res)), g.astype(np.float64)
        w0 = np.maximum(W0[:, c], 0.0)
        before.append(np.sqrt(2 * cost(w0)[0] / n_seen))
        if iterations > 0 and len(w0):
            out = scipy.optimize.minimize(cost, w0, jac=True, method="L-BFGS-B",
                                          bounds=scipy.optimize.Bounds(0.0, np.inf),
                                          options=dict(maxiter=int(iterations)))
            W0[:, c] = np.maximum(out.x, 0.0)
        after.append(np.sqrt(2 * cost(W0[:, c])[0] / n_seen))
    for s, a, b in zip(slices, sizes[:-1], sizes[1:]):
        s.weights = W0[a:b].copy()
    return dict(exact_rms_before=[float(v) for v in before], exact_rms_after=[float(v) for v in after])
