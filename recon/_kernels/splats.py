"""Image-based rendering kernels of recon.ibr: volumetric LDI billboards, made and splatted.

What they compute: `_ldi_runs` cuts each input ray's density samples into runs of equal mass (the
billboards' depths and shares); `_to_camera` moves world points into a camera's frame; `_splat_billboards`
adds each billboard's line integral into the novel view's pixels, spread by `_deposit`'s unit-sum tent kernel
(bilinear at least).

Arrays: w (K, P) float64 per-ray sample weights (columns sum to 1), depths (K,) float64 m; pos, p_cam (M, 3)
float64 m; R (3, 3), t (3,) float64 world -> camera; q (M, 2) float64 pixel coordinates; area (M,) float64
m^2; a (M, C) float64 line-integral shares; omega (H, W) float64 the novel pixels' solid angles (sr); out
(H, W, C) float64, added into.

All are numba-compiled with cache=True (compiled once into recon/_kernels/__pycache__, or NUMBA_CACHE_DIR,
and loaded from there by every later process; pipeline.precompile fills it at set-up); one thread each.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _ldi_runs(w, depths, n):
    """Per column p of w (K, P) (sums 1): `n` runs of equal mass along k; returns the runs' mass-weighted
    mean depth (P, n) and mass share (P, n) (0 for an empty run). Sample k joins the run holding the
    middle of its cumulative mass."""
    K, P = w.shape
    dep = np.zeros((P, n))
    share = np.zeros((P, n))
    for p in range(P):
        c = 0.0
        for k in range(K):
            wk = w[k, p]
            if wk <= 0.0:
                continue
            j = int((c + 0.5 * wk) * n)
            if j >= n:
                j = n - 1
            share[p, j] += wk
            dep[p, j] += wk * depths[k]
            c += wk
        for j in range(n):
            if share[p, j] > 0.0:
                dep[p, j] /= share[p, j]
    return dep, share


@numba.njit(cache=True)
def _to_camera(pos, R, t):
    """World points (M, 3) -> camera frame, (M, 3) contiguous."""
    out = np.empty_like(pos)
    for i in range(len(pos)):
        for r in range(3):
            out[i, r] = R[r, 0] * pos[i, 0] + R[r, 1] * pos[i, 1] + R[r, 2] * pos[i, 2] + t[r]
    return out


@numba.njit(cache=True)
def _deposit(out, x, y, r, val, scale):
    """Add scale * val (C,) around (x, y) into out (H, W, C) with a unit-sum tent kernel of half-width
    max(r, 1) pixels (bilinear at 1); mass falling outside the image is lost."""
    H, W, C = out.shape
    if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(r)) or x < -r - 1 or y < -r - 1 or x > W + r or y > H + r:
        return
    if r <= 1.0:
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        for dy in range(2):
            yy = y0 + dy
            if yy < 0 or yy >= H:
                continue
            wy = fy if dy else 1.0 - fy
            for dx in range(2):
                xx = x0 + dx
                if xx < 0 or xx >= W:
                    continue
                wgt = wy * (fx if dx else 1.0 - fx) * scale
                if wgt > 0.0:
                    for c in range(C):
                        out[yy, xx, c] += wgt * val[c]
        return
    xa, xb = int(np.ceil(x - r)), int(np.floor(x + r))
    ya, yb = int(np.ceil(y - r)), int(np.floor(y + r))
    sx = 0.0
    for xx in range(xa, xb + 1):
        sx += max(1.0 - abs(xx - x) / r, 0.0)
    sy = 0.0
    for yy in range(ya, yb + 1):
        sy += max(1.0 - abs(yy - y) / r, 0.0)
    if sx <= 0.0 or sy <= 0.0:
        return
    for yy in range(max(ya, 0), min(yb, H - 1) + 1):
        wy = max(1.0 - abs(yy - y) / r, 0.0) / sy
        for xx in range(max(xa, 0), min(xb, W - 1) + 1):
            wgt = wy * max(1.0 - abs(xx - x) / r, 0.0) / sx * scale
            if wgt > 0.0:
                for c in range(C):
                    out[yy, xx, c] += wgt * val[c]


@numba.njit(cache=True)
def _splat_billboards(p_cam, q, area, a, omega, max_half, out):
    """Splat billboards (camera-frame positions p_cam (M, 3) m, their pixels q (M, 2), plate areas (M,) m^2,
    line-integral shares a (M, C)) into out (H, W, C): each adds a * J, J = area / (r^2 Ω(q)) its footprint
    in pixels (Ω (H, W) the pixel solid angles, bilinear), over a tent of half-width sqrt(J)."""
    H, W = omega.shape
    for i in range(len(q)):
        if p_cam[i, 2] <= 0.0:
            continue
        x, y = q[i, 0], q[i, 1]
        if (
            not (np.isfinite(x) and np.isfinite(y))
            or x < -max_half - 1
            or y < -max_half - 1
            or x > W + max_half
            or y > H + max_half
        ):
            continue
        cx, cy = min(max(x, 0.0), W - 1.0), min(max(y, 0.0), H - 1.0)
        x0, y0 = min(int(cx), max(W - 2, 0)), min(int(cy), max(H - 2, 0))
        fx, fy = cx - x0, cy - y0
        x1, y1 = min(x0 + 1, W - 1), min(y0 + 1, H - 1)
        om = (1 - fy) * ((1 - fx) * omega[y0, x0] + fx * omega[y0, x1]) + fy * (
            (1 - fx) * omega[y1, x0] + fx * omega[y1, x1]
        )
        r2 = p_cam[i, 0] ** 2 + p_cam[i, 1] ** 2 + p_cam[i, 2] ** 2
        J = area[i] / (r2 * om)
        _deposit(out, x, y, min(np.sqrt(J), max_half), a[i], J)
