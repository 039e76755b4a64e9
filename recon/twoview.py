"""Two-camera analytic reconstructions (thesis §5.2.2): the multiplication and the two sheet solutions.

Orthogonal parallel views (§5.2.1): an n x m density S seen by two orthographic cameras gives the row
sums X = S 1 (n,) and the column sums Y = S^T 1 (m,). Every non-negative S with those sums reproduces
both images; two extremes of that (n-1)(m-1)-dimensional space are
- the multiplication solution S = X Y^T / (1^T X) (Theorem 5.2.3: maximum entropy, rank one), and
- the sheet solutions (Theorem 5.2.4, Algorithm 1): mass on a monotone staircase of <= n + m - 1 cells,
  one per diagonal orientation (locally minimum entropy).

General views (perspective cameras A, B, one slice z = const at a time, the fans of recon.slices): a point
p of the slice is named by the pair of rays through it, (alpha, beta) = (angle of p about A's foot point,
angle about B's) -- "a known and invertible 2D warp" to the orthogonal case (§5.2.1). With r_A, r_B the
in-plane distances of p from A and B, gamma the angle between the two rays at p, theta_A(alpha) and
theta_B(beta) the angles the rays make with the baseline AB (law of sines: r_B / r_A = sin theta_A /
sin theta_B), the in-plane line integrals of rho are
    L_A(alpha) = ∫ rho dr_A = sin theta_A(alpha) ∫ f dbeta,   L_B(beta) = sin theta_B(beta) ∫ f dalpha,
    with  f(alpha, beta) = rho |AB| / sin^2 gamma,
because along ray alpha, dr_A = (r_B / sin gamma) dbeta. So the 1D images X(alpha) = L_A / sin theta_A and
Y(beta) = L_B / sin theta_B are exactly the two marginals of f: the §5.2.2 solutions apply to them
unchanged, and rho = f sin^2 gamma / |AB| maps any of them back. On the sampled grid, cell (i, j) of
angular size dalpha x dbeta holds f-mass F_ij; with the Jacobian |d(x, y)/d(alpha, beta)| = r_A r_B /
sin gamma its x-y mass is F_ij * r_A r_B sin gamma / |AB|, which we splat (cloud-in-cell, s x s
sub-samples per cell) onto the box's voxel centres. The warp is singular where gamma -> 0 or pi: views
that are nearly collinear at any point of the box (or a baseline through the box) are refused.
"""

from __future__ import annotations

import dataclasses
import time

import mrcal
import numpy as np
import scipy.sparse

from . import imaging, render, slices
from .errors import InputError, OptionError
from .geometry import Volume, camera_center
from .imaging import default_eps, default_I_inf

METHODS = ("multiplication", "sheet-a", "sheet-b")
MIN_ANGLE_DEG = 5.0  # the smallest angle between the two rays through any point of the box


def _check_images(X, Y, rtol=1e-6):
    X, Y = np.asarray(X, float), np.asarray(Y, float)
    if X.ndim != 1 or Y.ndim != 1 or not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise InputError("images must be finite 1D arrays")
    if X.min(initial=0) < 0 or Y.min(initial=0) < 0:
        raise InputError("images must be non-negative")
    if abs(X.sum() - Y.sum()) > rtol * max(X.sum(), Y.sum()):
        raise InputError(f"the two images must have the same sum (got {X.sum():g} and {Y.sum():g})")
    return X, Y


def multiplication_solution(X, Y) -> np.ndarray:
    """Theorem 5.2.3: S = X Y^T / (1^T X), (n, m), for row sums X (n,) and column sums Y (m,) of equal total.

    The maximum-entropy, minimum-rank density reproducing both images; exact for a rank-one density.
    """
    X, Y = _check_images(X, Y)
    total = X.sum()
    return np.outer(X, Y) / total if total > 0 else np.zeros((len(X), len(Y)))


def sheet_solution(X, Y, orientation: str = "a") -> np.ndarray:
    """Theorem 5.2.4 / Algorithm 1: the sheet solution (n, m) for row sums X (n,), column sums Y (m,).

    orientation "a": Algorithm 1 as printed, a staircase with i and j both non-decreasing (greedy
    matching of X(1..) with Y(1..)); "b": the other diagonal (X(1..) matched with Y(m..)). Vectorized form
    of the greedy loop: cell (i, j) receives the overlap of the cumulative-mass intervals
    [cX_{i-1}, cX_i] and [cY_{j-1}, cY_j], so the support has at most n + m - 1 cells.
    """
    X, Y = _check_images(X, Y)
    if orientation == "b":
        return sheet_solution(X, Y[::-1], "a")[:, ::-1]
    if orientation != "a":
        raise OptionError(f"sheet orientation must be 'a' or 'b', not {orientation!r}")
    cx, cy = np.cumsum(X), np.cumsum(Y)
    cy[-1] = cx[-1]  # the same total, so every breakpoint falls inside both ranges
    b = np.unique(np.concatenate([[0.0], cx, cy]))
    length, mid = np.diff(b), 0.5 * (b[1:] + b[:-1])
    i = np.minimum(np.searchsorted(cx, mid, side="right"), len(X) - 1)
    j = np.minimum(np.searchsorted(cy, mid, side="right"), len(Y) - 1)
    S = np.zeros((len(X), len(Y)))
    np.add.at(S, (i, j), length)
    return S


SOLUTIONS = {
    "multiplication": multiplication_solution,
    "sheet-a": lambda X, Y: sheet_solution(X, Y, "a"),
    "sheet-b": lambda X, Y: sheet_solution(X, Y, "b"),
}


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


@dataclasses.dataclass
class FanWarp:
    """The (alpha, beta) grid of two cameras' fans in a slice, and its warp to the slice plane (x, y).

    a, b: (2,) the fans' apexes (camera foot points), m. alpha (qa,), beta (qb,): the fans' sample angles,
    rad (recon.slices.fan_angles, uniformly spaced; cell widths d_alpha, d_beta). The geometry is the same
    for every slice: it depends on x, y only.
    """

    a: np.ndarray
    b: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray

    @classmethod
    def from_cameras(
        cls,
        model_a: mrcal.cameramodel,
        model_b: mrcal.cameramodel,
        volume: Volume,
        min_angle_deg: float = MIN_ANGLE_DEG,
    ) -> FanWarp:
        warp = cls(
            camera_center(model_a)[:2],
            camera_center(model_b)[:2],
            slices.fan_angles(model_a, volume),
            slices.fan_angles(model_b, volume),
        )
        xs, ys = (np.linspace(volume.lo[k], volume.hi[k], 65) for k in (0, 1))
        p = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        va, vb = warp.a - p, warp.b - p
        s = _cross(va, vb) / (np.linalg.norm(va, axis=1) * np.linalg.norm(vb, axis=1) + 1e-300)
        if not (np.all(s > 0) or np.all(s < 0)) or np.abs(s).min() < np.sin(np.radians(min_angle_deg)):
            raise InputError(
                f"the two views are nearly collinear (their rays meet at under {min_angle_deg:g} "
                "degrees somewhere in the box): the two-view warp is singular"
            )
        return warp

    @property
    def d_alpha(self) -> float:
        return float(np.mean(np.diff(self.alpha))) if len(self.alpha) > 1 else 1.0

    @property
    def d_beta(self) -> float:
        return float(np.mean(np.diff(self.beta))) if len(self.beta) > 1 else 1.0

    def sin_theta(self):
        """(sin theta_A(alpha) (qa,), sin theta_B(beta) (qb,)): each ray's angle with the baseline."""
        ab = (self.b - self.a) / np.linalg.norm(self.b - self.a)
        ua = np.stack([np.cos(self.alpha), np.sin(self.alpha)], 1)
        ub = np.stack([np.cos(self.beta), np.sin(self.beta)], 1)
        return np.abs(_cross(ua, ab)), np.abs(_cross(ub, ab))

    def to_marginals(self, L_a, L_b):
        """In-plane line integrals L_A (qa,), L_B (qb,) -> f-masses per angle cell X (qa,), Y (qb,)."""
        sa, sb = self.sin_theta()
        return np.asarray(L_a, float) * self.d_alpha / sa, np.asarray(L_b, float) * self.d_beta / sb

    def points(self, alpha, beta):
        """Intersections p (..., 2), m, of rays alpha (...) from a and beta (...) from b, and the x-y mass
        per unit f-mass-density r_A r_B sin(gamma) / |AB| (...); NaN / 0 where the rays do not meet ahead."""
        ua = np.stack([np.cos(alpha), np.sin(alpha)], -1)
        ub = np.stack([np.cos(beta), np.sin(beta)], -1)
        den = _cross(ua, ub)
        with np.errstate(divide="ignore", invalid="ignore"):
            ra, rb = _cross(self.b - self.a, ub) / den, _cross(self.b - self.a, ua) / den
        ok = (ra > 0) & (rb > 0) & np.isfinite(ra) & np.isfinite(rb)
        w = np.where(ok, ra * rb * np.abs(den) / np.linalg.norm(self.b - self.a), 0.0)
        p = np.where(ok[..., None], self.a + np.where(ok, ra, 0.0)[..., None] * ua, np.nan)
        return p, w

    def subsamples(self, volume: Volume) -> int:
        """Sub-samples per cell side for splatting, 2..8: enough that they land <= a third of a voxel apart
        inside the box (a sheet one cell wide would otherwise alias into a dotted line)."""
        p = self.points(self.alpha[:, None], self.beta[None, :])[0]
        inside = np.all((p >= np.asarray(volume.lo[:2])) & (p <= np.asarray(volume.hi[:2])), axis=-1)
        d0 = np.linalg.norm(p[1:] - p[:-1], axis=-1)[inside[1:] & inside[:-1]]
        d1 = np.linalg.norm(p[:, 1:] - p[:, :-1], axis=-1)[inside[:, 1:] & inside[:, :-1]]
        step = max(d0.max(initial=0.0), d1.max(initial=0.0))
        return int(np.clip(np.ceil(3 * step / volume.voxel[:2].min()), 2, 8))

    def splat_matrix(self, volume: Volume, sub: int | None = None):
        """Sparse (Y*X, qa*qb) matrix taking cell f-masses F (qa, qb).ravel() to the slice's density on the
        volume's x-y voxel centres (density units x (1/m^2) per f-mass unit); each cell is split into
        sub x sub points (default: subsamples()) splatted by cloud-in-cell, so x-y mass is conserved.
        Also returns each cell's kept fraction (qa*qb,) and full x-y mass per unit F (qa*qb,): mass that
        lands beyond the outermost voxel centres (or where the rays do not meet) is dropped."""
        sub = self.subsamples(volume) if sub is None else int(sub)
        qa, qb = len(self.alpha), len(self.beta)
        off = (np.arange(sub) + 0.5) / sub - 0.5
        al = (self.alpha[:, None] + off * self.d_alpha).ravel()
        be = (self.beta[:, None] + off * self.d_beta).ravel()
        p, w = self.points(al[:, None], be[None, :])  # (qa*s, qb*s, 2), (qa*s, qb*s)
        w = w / sub**2
        cell = (np.arange(qa * sub)[:, None] // sub) * qb + np.arange(qb * sub)[None, :] // sub
        xs, ys = volume.axis("x"), volume.axis("y")
        dx, dy = volume.voxel[:2]
        fx, fy = (np.nan_to_num(p[..., 0], nan=-9.0) - xs[0]) / dx, (np.nan_to_num(p[..., 1], nan=-9.0) - ys[0]) / dy
        ix, iy = np.floor(fx).astype(int), np.floor(fy).astype(int)
        tx, ty = fx - ix, fy - iy
        row_parts, col_parts, val_parts = [], [], []
        for ox, oy, wt in ((0, 0, (1 - tx) * (1 - ty)), (1, 0, tx * (1 - ty)), (0, 1, (1 - tx) * ty), (1, 1, tx * ty)):
            jx, jy = ix + ox, iy + oy
            ok = (jx >= 0) & (jx < len(xs)) & (jy >= 0) & (jy < len(ys)) & (w > 0)
            row_parts.append((jy * len(xs) + jx)[ok])
            col_parts.append(cell[ok])
            val_parts.append((w * wt)[ok])
        rows, cols, vals = (np.concatenate(v) for v in (row_parts, col_parts, val_parts))
        M = scipy.sparse.csr_matrix((vals / (dx * dy), (rows, cols)), shape=(len(ys) * len(xs), qa * qb))
        full = np.bincount(cell.ravel(), w.ravel(), qa * qb)
        kept = np.bincount(cols, vals, qa * qb)
        return M, np.divide(kept, full, out=np.zeros_like(full), where=full > 0), full


@dataclasses.dataclass
class SliceMarginals:
    """One slice z (m): the balanced 1D images X (qa,), Y (qb,) (f-mass per angle cell, of sigma_t rho),
    their relative imbalance |sum X - sum Y| / mean before balancing, and the fraction of the solution's
    x-y mass that fell outside the box's voxel grid."""

    z: float
    X: np.ndarray
    Y: np.ndarray
    imbalance: float
    outside: float = 0.0


@dataclasses.dataclass
class TwoViewReconstruction:
    """A §5.2.2 two-view solution per slice, with recon.api.Reconstruction's density() and render()."""

    volume: Volume
    warp: FanWarp
    method: str
    slices: list[SliceMarginals]
    sigma_t: float
    I_inf: float
    background: float
    seconds: float
    cameras: tuple[str, str]
    sub: int | None = None  # splatting sub-samples per cell side (None: FanWarp.subsamples)
    options: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        self.options = {"method": self.method, "cameras": list(self.cameras), **self.options}

    def solution(self, k: int) -> np.ndarray:
        """Cell f-masses F (qa, qb) of slice k on the (alpha, beta) grid."""
        s = self.slices[k]
        return SOLUTIONS[self.method](s.X, s.Y)

    def density(self, shape=None) -> np.ndarray:
        """rho on the box's voxel-centre grid (Z, Y, X), float32; linear between slice planes."""
        vol = self.volume if shape is None else self.volume.with_shape(shape)
        M = self.warp.splat_matrix(vol, self.sub)[0]
        nz, ny, nx = vol.shape
        planes = np.stack([(M @ self.solution(k).ravel()).reshape(ny, nx) for k in range(len(self.slices))])
        out = slices.interpolate_planes(planes, [s.z for s in self.slices], vol.axis("z"))
        return (out / self.sigma_t).astype(np.float32)

    def render(self, model: mrcal.cameramodel, shape=None, background=None) -> np.ndarray:
        """Ray-traced image (H, W) of the reconstruction in `model` (recon.render), intensity units."""
        bg = self.background if background is None else background
        vol = self.volume if shape is None else self.volume.with_shape(shape)
        return render.render_image(self.density(vol.shape), vol, model, self.sigma_t, self.I_inf, bg)


def slice_line_integrals(depth, model: mrcal.cameramodel, volume: Volume, z: float, angles) -> np.ndarray:
    """In-plane line integrals (q,) of sigma_t rho along a camera's fan in slice z: the optical depth image
    (H, W) sampled bilinearly at the fan's pixels, divided by the rays' 3D path-length factor; 0 off-image."""
    rays = slices.slice_rays(model, volume, z, angles)
    L = slices.sample_image(depth, np.where(rays.valid[:, None], rays.pixels, 0.0)) / rays.path_scale
    return np.where(rays.valid, L, 0.0)


def reconstruct_two_view(
    images: dict,
    cameras: dict,
    volume: Volume,
    method: str = "multiplication",
    *,
    I_inf: float | None = None,
    background=0.0,
    sigma_t: float = 1.0,
    eps: float | None = None,
) -> TwoViewReconstruction:
    """Reconstruct from exactly two synchronized images by a §5.2.2 solution in every slice z of the box.

    images: name -> (H, W) intensities; cameras: name -> mrcal.cameramodel (world frame, m, z up);
    method: "multiplication", "sheet-a" (Algorithm 1: the two fans matched in the same angular order) or
    "sheet-b" (opposite order). I_inf, background (scalar or name -> (H, W)), sigma_t (1/m) and eps as in
    recon.reconstruct. Each slice's two 1D images are rescaled to their mean total before solving (they
    differ by noise and discretization; SliceMarginals.imbalance records by how much).
    """
    t0 = time.perf_counter()
    names = sorted(images)
    if len(names) != 2:
        raise InputError(f"two-view reconstruction needs exactly two cameras, got {len(names)}")
    if method not in SOLUTIONS:
        raise OptionError(f"unknown two-view method {method!r}; choose from {', '.join(METHODS)}")
    missing = [n for n in names if n not in cameras]
    if missing:
        raise InputError(f"no camera model for {', '.join(missing)}")
    I_inf = default_I_inf(images[names[0]]) if I_inf is None else float(I_inf)
    eps = default_eps(images[names[0]], I_inf) if eps is None else eps
    warp = FanWarp.from_cameras(cameras[names[0]], cameras[names[1]], volume)
    depth = {}
    for n in names:
        img = np.asarray(images[n])
        W, H = (int(v) for v in cameras[n].imagersize())
        if img.shape[:2] != (H, W):
            raise InputError(f"camera {n}: image is {img.shape[1]}x{img.shape[0]}, its model {W}x{H}")
        bg = background[n] if isinstance(background, dict) else background
        depth[n] = imaging.to_line_integral(img, I_inf, bg, eps)[0]
    _, kept, full = warp.splat_matrix(volume)
    out = []
    for z in volume.axis("z"):
        X, Y = warp.to_marginals(
            slice_line_integrals(depth[names[0]], cameras[names[0]], volume, z, warp.alpha),
            slice_line_integrals(depth[names[1]], cameras[names[1]], volume, z, warp.beta),
        )
        tx, ty = X.sum(), Y.sum()
        if tx <= 0 or ty <= 0:  # one view sees nothing: no non-negative density explains the other
            out.append(SliceMarginals(float(z), 0 * X, 0 * Y, 0.0 if tx == ty else 2.0))
            continue
        T = 0.5 * (tx + ty)
        s = SliceMarginals(float(z), X * (T / tx), Y * (T / ty), abs(tx - ty) / T)
        F = SOLUTIONS[method](s.X, s.Y).ravel()
        s.outside = float(1 - (F @ (kept * full)) / max(F @ full, 1e-300))
        out.append(s)
    bg_scalar = 0.0 if isinstance(background, dict) else float(background)
    return TwoViewReconstruction(
        volume, warp, method, out, float(sigma_t), I_inf, bg_scalar, time.perf_counter() - t0, (names[0], names[1])
    )
