"""Analytic blob line integrals (Eq. 5.8) against numerical integration; the tiling; the system matrix."""

import numpy as np
import pytest
import scipy.integrate
from scipy.spatial import cKDTree

from recon import blobs


@pytest.mark.parametrize("sigma", [1e-3, 0.02, 0.5])
@pytest.mark.parametrize("d_over_sigma", [0.0, 0.7, 2.5, 5.0])
def test_2d_line_integral_matches_quadrature(sigma, d_over_sigma):
    mu = np.array([0.3, -0.1])
    angle = 0.37
    u = np.array([np.cos(angle), np.sin(angle)])
    normal = np.array([-u[1], u[0]])
    p0 = mu + d_over_sigma * sigma * normal  # a point on the line at distance d from mu

    def G(s):
        p = p0 + s * u
        return np.exp(-np.sum((p - mu) ** 2) / (2 * sigma**2)) / (2 * np.pi * sigma**2)

    numeric, _ = scipy.integrate.quad(G, -20 * sigma, 20 * sigma, epsabs=0, epsrel=1e-12, limit=200)
    assert blobs.line_integral_2d(d_over_sigma * sigma, sigma) == pytest.approx(numeric, rel=1e-9, abs=1e-300)


def test_3d_line_integral_matches_quadrature():
    sigma, d = 0.05, 0.03

    def G(s):
        r2 = d**2 + s**2
        return np.exp(-r2 / (2 * sigma**2)) / (2 * np.pi * sigma**2) ** 1.5

    numeric, _ = scipy.integrate.quad(G, -1, 1, epsrel=1e-12)
    assert blobs.line_integral_3d(d, sigma) == pytest.approx(numeric, rel=1e-9)


def test_triangular_tiling_is_equilateral_and_inside():
    c = blobs.triangular_tiling((-0.1, 0.0), (0.2, 0.25), 0.02)
    d, _ = cKDTree(c).query(c, 7)
    np.testing.assert_allclose(d[:, 1], 0.02, rtol=1e-9)  # every nearest neighbour at the spacing
    interior = (c[:, 0] > -0.07) & (c[:, 0] < 0.17) & (c[:, 1] > 0.03) & (c[:, 1] < 0.22)
    np.testing.assert_allclose(d[interior, 1:7], 0.02, rtol=1e-9)  # six neighbours in the interior
    assert np.all(c >= (-0.1, 0.0)) and np.all(c <= (0.2, 0.25))


def test_line_matrix_matches_direct_formula_and_grid_evaluation():
    rng = np.random.default_rng(0)
    centres = rng.uniform(-1, 1, (30, 2))
    sigmas = rng.uniform(0.05, 0.2, 30)
    origins = rng.uniform(-1, 1, (50, 2))
    dirs = rng.normal(size=(50, 2))
    A = blobs.line_matrix(origins, dirs, centres, sigmas).toarray()
    u = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    rel = centres[None] - origins[:, None]
    d = np.abs(u[:, None, 0] * rel[..., 1] - u[:, None, 1] * rel[..., 0])
    full = blobs.line_integral_2d(d, sigmas[None])
    keep = d < blobs.TRUNCATE * sigmas[None]
    np.testing.assert_allclose(A, np.where(keep, full, 0.0), rtol=1e-12)
    # The density grid integrates each blob to its weight.
    xs = ys = np.linspace(-3, 3, 1201)
    w = rng.uniform(0, 1, 30)
    grid = blobs.evaluate_2d(centres, sigmas, w, xs, ys)
    assert grid.sum() * (xs[1] - xs[0]) ** 2 == pytest.approx(w.sum(), rel=1e-6)
