"""Exact-ray refinement of Algorithm 2's blob weights over the whole volume (beyond the thesis).

The slice model (thesis §5.3, the 'hybrid' fan of recon.slices) treats each ray as lying in its slice.
A camera's rays above or below its own height tilt through many slices (up to 13 degrees on the sim
rig: a ray crossing the 0.32 m box rises by 14 of its 96 slices), so each slice's data also carries
density from its neighbours. On the sim rig that model error, not the image noise, bounds the slice
solution's held-out error (reconstructing from noise-free images changes it by < 1 %).

This step keeps every slice's blobs (centres and sigmas from Algorithm 2) and re-fits all their weights
jointly against every pixel's exact ray:

    minimize 1/2 || P E w - b ||^2  subject to  w >= 0

with P the cameras' stacked exact-ray operators (recon.render.ray_operator: ray_matrix's midpoint-rule
trilinear rows, as a sparse matrix for cameras of matched size, recomputed ray by ray for large ones, so
memory stays bounded; the operator that renders a reconstruction), E the blob-to-voxel operator of
Reconstruction.density (each slice's 2D Gaussians on its voxel plane, linear between slice planes), b every
pixel's optical depth (Eqs. 5.4 / 5.6, the same saturation rule as the slices) and w all blobs' weights
(sigma_t * rho units). Solved by L-BFGS-B (recon.lbfgsb: scipy's) warm-started from the slice weights, for a fixed
number of iterations: each costs about one projection and one back-projection of every camera.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

from . import blobs, render
from ._kernels.blobs import _blob_factors, _blob_gather, _blob_planes, _plane_entries
from .geometry import Volume
from .lbfgsb import minimize_nonneg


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
    return scipy.sparse.csr_matrix(
        (np.concatenate(vals).astype(np.float32), (np.concatenate(rows), np.concatenate(cols))),
        shape=(Z * Y * X, offset),
    )


def _plane_weights(slices, volume: Volume):
    """interpolate_planes' weights: voxel plane k = (1 - f[k]) slice i[k] + f[k] slice i[k] + 1."""
    Z = volume.shape[0]
    zs = volume.axis("z")
    plane_z = np.array([s.z for s in slices])
    if len(slices) == 1:
        return np.zeros(Z, np.int64), np.zeros(Z)
    i = np.clip(np.searchsorted(plane_z, zs) - 1, 0, len(slices) - 2)
    return i.astype(np.int64), np.clip((zs - plane_z[i]) / (plane_z[i + 1] - plane_z[i]), 0.0, 1.0)


class BlobVoxelOperator:
    """blob_voxel_matrix's E (Z * Y * X, r) without the matrix: E @ w and E^T g by numba kernels that
    evaluate each blob's truncated Gaussian from its separable 1D factors (x and y), parallel over slices
    (recon/_kernels/blobs.py).

    The matrix holds ~20-60 entries per voxel (1 GB for a 96x64x64 grid after a Delaunay resample), more
    than the matched-resolution cameras' ray operators together; this keeps two short factors per blob.
    Results do not depend on the thread count (each slice's plane is summed by one thread, blob by blob).
    """

    def __init__(self, slices, volume: Volume, dtype=np.float32):
        self.volume, self.dtype = volume, np.dtype(dtype)
        xs, ys = volume.axis("x"), volume.axis("y")
        self.i, self.f = _plane_weights(slices, volume)
        counts = np.array([len(s.sigmas) for s in slices], np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(counts)])
        c = (
            np.concatenate([np.asarray(s.centres, float).reshape(-1, 2) for s in slices])
            if counts.sum()
            else np.zeros((0, 2))
        )
        sig = np.concatenate([np.asarray(s.sigmas, float) for s in slices]) if counts.sum() else np.zeros(0)
        self.box, self.gx, self.gy, self.px, self.py = _blob_factors(c, sig, xs, ys, blobs.TRUNCATE)
        self.n_slices, self.r = len(slices), int(counts.sum())

    def apply(self, w) -> np.ndarray:
        """E @ w: (Z * Y * X,) sigma_t * rho of blob weights w (r,)."""
        Z, Y, X = self.volume.shape
        planes = np.zeros((self.n_slices, Y, X), self.dtype)
        _blob_planes(self.offsets, self.box, self.gx, self.gy, self.px, self.py, np.asarray(w, self.dtype), planes)
        if self.n_slices == 1:
            out = np.repeat(planes, Z, axis=0)
        else:
            f = self.f.astype(self.dtype)[:, None, None]
            out = (1 - f) * planes[self.i] + f * planes[self.i + 1]
        return out.reshape(-1)

    def adjoint(self, g) -> np.ndarray:
        """E^T g: (r,) for g (Z * Y * X,) on the voxels."""
        Z, Y, X = self.volume.shape
        g = np.asarray(g, self.dtype).reshape(Z, Y, X)
        planes = np.zeros((self.n_slices, Y, X), self.dtype)
        if self.n_slices == 1:
            planes[0] = g.sum(axis=0)
        else:
            for k, (i, f) in enumerate(zip(self.i, self.f.astype(self.dtype))):
                if f < 1:
                    planes[i] += (1 - f) * g[k]
                if f > 0:
                    planes[i + 1] += f * g[k]
        out = np.zeros(self.r, self.dtype)
        _blob_gather(self.offsets, self.box, self.gx, self.gy, self.px, self.py, planes, out)
        return out


def refine_weights(
    slices, depth: dict, cameras: dict, volume: Volume, iterations: int, dropped: dict | None = None, dtype=np.float32
) -> dict:
    """Re-fit the weights of `slices` in place against every pixel's exact ray (module docstring).

    slices: recon.api.SliceSolution list (weights (r, C)); depth: name -> (H, W, C) optical depth
    (sigma_t * integral of rho, the right-hand side); cameras: name -> mrcal.cameramodel (any image size:
    the operators are matrix-free beyond recon.render.RAY_OPERATOR_MATRIX_BYTES); dropped: name -> (H, W)
    bool pixels to leave out (saturated='drop'), or None. dtype: of the projections (float32: within
    1e-4 relative of float64, tests/test_resolution.py). Returns the exact-ray residual RMS (optical
    depth) over the pixels that see the box, before and after, per channel.
    """
    names = sorted(depth)
    ops = [render.ray_operator(volume, cameras[n]) for n in names]
    keep = [
        np.ones(len(op.rays), bool) if dropped is None else ~np.asarray(dropped[n]).ravel()[op.rays]
        for op, n in zip(ops, names)
    ]  # of each operator's rays (those that cross the box)
    E = BlobVoxelOperator(slices, volume, dtype)
    sizes = np.cumsum([0] + [len(s.sigmas) for s in slices])
    W0 = np.concatenate([s.weights for s in slices])  # (r_total, C)
    n_seen = max(sum(int(k.sum()) for k in keep), 1)
    before, after = [], []
    for c in range(W0.shape[1]):
        bs = [
            np.where(k, np.asarray(depth[n])[..., c].ravel()[op.rays], 0.0).astype(dtype)
            for op, k, n in zip(ops, keep, names)
        ]

        def cost(w, bs=bs):
            v = E.apply(w)
            res = [np.where(k, op.project(v) - b, 0.0).astype(dtype) for op, k, b in zip(ops, keep, bs)]
            g = E.adjoint(sum(op.backproject(r) for op, r in zip(ops, res)))
            return 0.5 * float(sum(r.astype(float) @ r for r in res)), g.astype(np.float64)

        w0 = np.maximum(W0[:, c], 0.0)
        before.append(np.sqrt(2 * cost(w0)[0] / n_seen))
        if iterations > 0 and len(w0):
            x, _ = minimize_nonneg(cost, w0, int(iterations))
            W0[:, c] = np.maximum(x, 0.0)
        after.append(np.sqrt(2 * cost(W0[:, c])[0] / n_seen))
    for s, a, b in zip(slices, sizes[:-1], sizes[1:]):
        s.weights = W0[a:b].copy()
    return dict(exact_rms_before=[float(v) for v in before], exact_rms_after=[float(v) for v in after])
