"""Two-camera analytic solutions (thesis §5.2.2): multiplication and sheet solutions, orthogonal and general views.

Tolerances of the general-view checks. The warp to (alpha, beta) is exact in the continuum: on analytic
line integrals the two 1D images' totals agree to ~3e-8 (the quadrature of the fans). What is left is the
box's voxel grid: cloud-in-cell splatting and the renderer's trilinear sampling blur the density by about
a voxel (6.7 mm here, ~2.5 image pixels), measured at <= 0.8 % relative error of a slice's samples for
cam0 + cam4 and 4.1 % for the sheet seen obliquely by cam2 (1 % on a 96 x 96 grid). The tests allow
1.5 % and 6 %. The scene is constant in z in the checked slices so the slice model (rays tilted out of
the plane, recon.slices) is exact; for z-varying scenes the two views disagree by a few % per slice
(SliceMarginals.imbalance), which no two-view solution can reconcile.
"""

import dataclasses

import numpy as np
import pytest

from capture.rig import load_rig
from capture.simrig import sim_camera_model, sim_camera_models
from recon import imaging
from recon.geometry import Volume
from recon.metrics import relative_rmse
from recon.render import render_image
from recon.twoview import METHODS, multiplication_solution, reconstruct_two_view, sheet_solution, slice_line_integrals

RIG = load_rig("rigs/sim-5cam.toml")
MODELS = sim_camera_models(RIG)
VOL = Volume(tuple(RIG.volume_min), tuple(RIG.volume_max), (32, 48, 48))
SIG, IINF = 12.0, 240.0
SOLVE = {
    "multiplication": multiplication_solution,
    "sheet-a": lambda X, Y: sheet_solution(X, Y, "a"),
    "sheet-b": lambda X, Y: sheet_solution(X, Y, "b"),
}


def algorithm_1(X, Y):
    """Algorithm 1 of the thesis, literally (the reference for the vectorized sheet_solution)."""
    X, Y, M = np.array(X, float), np.array(Y, float), np.zeros((len(X), len(Y)))
    i = j = 0
    while i < len(X) and j < len(Y):
        if X[i] <= Y[j]:
            M[i, j], Y[j], i = X[i], Y[j] - X[i], i + 1
        else:
            M[i, j], X[i], j = Y[j], X[i] - Y[j], j + 1
    return M


def random_densities():
    rng = np.random.default_rng(5)
    for n in (1, 2, 5, 17, 64):
        D = rng.exponential(size=(n, n)) * (rng.random((n, n)) < 0.7)  # with zero rows/columns at times
        yield D


@pytest.mark.parametrize("method", METHODS)
def test_orthogonal_solutions_reproduce_both_images_and_are_non_negative(method):
    for D in random_densities():
        X, Y = D.sum(axis=1), D.sum(axis=0)
        S = SOLVE[method](X, Y)
        assert S.shape == D.shape and S.min() >= 0
        np.testing.assert_allclose(S.sum(axis=1), X, rtol=0, atol=1e-12 * X.sum())
        np.testing.assert_allclose(S.sum(axis=0), Y, rtol=0, atol=1e-12 * X.sum())


@pytest.mark.parametrize("orientation,sign", [("a", 1), ("b", -1)])
def test_sheet_solutions_are_monotone_staircases(orientation, sign):
    for D in random_densities():
        n = len(D)
        S = sheet_solution(D.sum(axis=1), D.sum(axis=0), orientation)
        i, j = np.nonzero(S > 0)
        order = np.lexsort((sign * j, i))  # walk the path: i non-decreasing, then j along the orientation
        assert len(i) <= 2 * n - 1
        assert np.all(np.diff(i[order]) >= 0) and np.all(np.diff(sign * j[order]) >= 0)
        if orientation == "a":
            np.testing.assert_allclose(S, algorithm_1(D.sum(axis=1), D.sum(axis=0)), atol=1e-12 * D.sum())
    # and they differ from each other and from the multiplication solution (the two-camera ambiguity)
    X, Y = D.sum(axis=1), D.sum(axis=0)
    a, b, m = sheet_solution(X, Y, "a"), sheet_solution(X, Y, "b"), multiplication_solution(X, Y)
    assert min(np.abs(a - b).sum(), np.abs(a - m).sum()) > 0.1 * X.sum()


def test_multiplication_recovers_a_rank_one_density():
    rng = np.random.default_rng(2)
    D = np.outer(rng.random(30), rng.random(30) * (rng.random(30) < 0.8))
    np.testing.assert_allclose(multiplication_solution(D.sum(axis=1), D.sum(axis=0)), D, rtol=1e-12, atol=1e-15)


def test_inconsistent_1d_images_are_refused():
    with pytest.raises(ValueError, match="same sum"):
        sheet_solution([1.0, 2.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="non-negative"):
        multiplication_solution([2.0, -1.0], [0.5, 0.5])


def scene(z_invariant: bool) -> np.ndarray:
    """Two Gaussian blobs (m): columns constant in z, or at two heights (sigma_z = 8 cm)."""
    z, y, x = np.meshgrid(*(VOL.axis(a) for a in "zyx"), indexing="ij")
    blobs = [((0.03, -0.02, 0.18), 0.03, 1.0), ((-0.04, 0.04, 0.30), 0.025, 0.8)]
    return sum(
        a
        * np.exp(
            -((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s) - (0.0 if z_invariant else (z - cz) ** 2 / (2 * 0.08**2))
        )
        for (cx, cy, cz), s, a in blobs
    )


@pytest.fixture(scope="module")
def columns():
    rho = scene(z_invariant=True)
    return {n: render_image(rho, VOL, MODELS[n], SIG, IINF) for n in ("cam0", "cam2", "cam4")}


@pytest.mark.parametrize(
    "pair,method,tol", [(("cam0", "cam4"), m, 0.015) for m in METHODS] + [(("cam0", "cam2"), "sheet-a", 0.06)]
)
def test_general_views_reproduce_both_cameras_slice_samples(columns, pair, method, tol):
    r = reconstruct_two_view({n: columns[n] for n in pair}, MODELS, VOL, method, I_inf=IINF, sigma_t=SIG)
    d = r.density()
    assert d.shape == VOL.shape and d.dtype == np.float32 and d.min() >= 0
    for name, angles in zip(pair, (r.warp.alpha, r.warp.beta)):
        L_in = imaging.to_line_integral(columns[name], IINF)[0]
        L_out = imaging.to_line_integral(r.render(MODELS[name]), IINF)[0]
        for s in r.slices:
            if abs(s.z - 0.24) < 0.09:  # rays tilted out of the slice stay inside the z-invariant part
                assert s.imbalance < 1e-3 and s.outside < 1e-3
                a = slice_line_integrals(L_in, MODELS[name], VOL, s.z, angles)
                b = slice_line_integrals(L_out, MODELS[name], VOL, s.z, angles)
                assert np.linalg.norm(b - a) <= tol * np.linalg.norm(a), (name, s.z)


def test_general_views_render_a_held_out_view():
    """cam0 + cam2 (45 degrees apart), val0 between cam0 and cam1. All three reproduce the inputs; seen from
    val0 they differ (§5.2.2): sheet-b is seen nearly edge-on there, as in the thesis's Fig. 5.6."""
    rho = scene(z_invariant=False)
    imgs = {n: render_image(rho, VOL, MODELS[n], SIG, IINF) for n in ("cam0", "cam2", "val0")}
    err = {}
    for method in METHODS:
        r = reconstruct_two_view({n: imgs[n] for n in ("cam0", "cam2")}, MODELS, VOL, method, I_inf=IINF, sigma_t=SIG)
        img = r.render(MODELS["val0"])
        assert img.shape == imgs["val0"].shape and np.all(np.isfinite(img))
        err[method] = relative_rmse(img, imgs["val0"])
    # measured 0.05, 0.18, 0.63; a black image scores 1.0
    assert err["sheet-a"] < 0.1 and err["multiplication"] < 0.25 and err["sheet-b"] > 0.4, err


def camera_at(azimuth_deg):
    spec = RIG.camera("cam0")
    return sim_camera_model(dataclasses.replace(spec, options={**spec.options, "azimuth_deg": azimuth_deg}))


def test_refuses_other_than_two_cameras_and_collinear_views():
    img = np.zeros((240, 320))
    for names in (["cam0"], ["cam0", "cam2", "cam4"]):
        with pytest.raises(ValueError, match="exactly two cameras"):
            reconstruct_two_view({n: img for n in names}, MODELS, VOL, I_inf=IINF)
    for az in (3.0, 180.0, 183.0):
        with pytest.raises(ValueError, match="nearly collinear"):
            reconstruct_two_view({"cam0": img, "x": img}, {"cam0": MODELS["cam0"], "x": camera_at(az)}, VOL, I_inf=IINF)
    with pytest.raises(ValueError, match="unknown two-view method"):
        reconstruct_two_view({n: img for n in ("cam0", "cam2")}, MODELS, VOL, "sheet", I_inf=IINF)
    r = reconstruct_two_view({n: img for n in ("cam0", "cam1")}, MODELS, VOL, I_inf=IINF)  # 22.5 deg: fine
    assert not r.density().any()
