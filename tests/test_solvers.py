"""recon.solve on realistic slice systems: the sim rig's rays (recon.slices) through recon.api's blob tiling.

Measured (2 shared cores, OPENBLAS_NUM_THREADS=1; all 96 coarse-pass slice systems of the plume frame,
5 cameras, q = 785 rays, cond(A^T A) ~ 3.5e10; scipy nnls on the dense A, converted before timing, vs
solve_many(..., "nnls_ws") from the sparse CSR A, warm-started, numba compile excluded; measured as
`firerig bench recon --only solvers --scene plume` measures them, rows nnls, nnls_ws_alone and nnls_ws):

    blobs_per_ray   r    scipy nnls          nnls_ws alone    solve_many (shared Gram)   objective gap max
    0.15           120   1.4-1.5 ms/slice    0.31-0.33 ms     0.137-0.143 ms  10.0-10.3x  +3.8e-16
    0.25           208   3.9-4.2 ms/slice    0.55-0.57 ms     0.24-0.30 ms    13-16x      +6.7e-16
    0.50           396   15-17 ms/slice      1.1 ms           0.63-0.67 ms    24-27x      +1.1e-15

nnls_ws alone (one system, its own working-set Gram matrix) spends its time passing over A (1-3 ns per
nonzero here, A being cold in memory): reading A into columns (~40 %), the working set's Gram matrix and
the KKT passes (~20 % each). solve_many avoids most of that: the coarse pass's systems are multiples of
one another, so it factors one Gram matrix, and per slice only checks A = s A_ref entry by entry while
forming A_ref^T b (~64 us at r = 120, memory-bound) and runs Lawson-Hanson from the extrapolated
neighbours (~60 us). FISTA is far slower (thousands of iterations at this conditioning).
"""

import numpy as np
import pytest
import scipy.sparse

from capture.rig import load_rig
from capture.simrig import sim_camera_models
from recon import blobs, slices, solve
from recon.geometry import Volume
from tests.conftest import SIM_RIG

VOL = Volume((-0.16, -0.16, 0.0), (0.16, 0.16, 0.48), (96, 64, 64))


@pytest.fixture(scope="module")
def rig_systems():
    """Builder of (A, b) for slices zs, as recon.api builds them, b = blob phantom + 2 % noise."""
    cams = {n: m for n, m in sim_camera_models(load_rig(SIM_RIG)).items() if n.startswith("cam")}
    angles = {n: slices.fan_angles(cams[n], VOL) for n in sorted(cams)}

    def build(zs, names=None, blobs_per_ray=0.5, seed=0):
        names = sorted(cams) if names is None else names
        rng = np.random.default_rng(seed)
        q = sum(len(angles[n]) for n in names)
        lo, hi = np.array(VOL.lo[:2]), np.array(VOL.hi[:2])
        sp = float(np.sqrt(np.prod(hi - lo) / (blobs_per_ray * q * np.sqrt(3) / 2)))
        c = blobs.triangular_tiling(lo, hi, sp)
        s = np.full(len(c), sp / 2)
        pc, ps = rng.uniform(-0.08, 0.08, (5, 2)), rng.uniform(0.02, 0.04, 5)  # the phantom's blobs
        out = []
        for z in zs:
            rows, rhs = [], []
            for n in names:
                r = slices.slice_rays(cams[n], VOL, z, angles[n])
                o = np.broadcast_to(r.origin, (r.valid.sum(), 2))
                rows.append(blobs.line_matrix(o, r.directions[r.valid], c, s, r.path_scale[r.valid]))
                truth = blobs.line_matrix(o, r.directions[r.valid], pc, ps, r.path_scale[r.valid]) @ np.full(5, 0.02)
                rhs.append(truth * (1 + 0.02 * rng.standard_normal(len(truth))))
            out.append((scipy.sparse.vstack(rows).tocsr(), np.concatenate(rhs)))
        return out

    return build


def _check(A, b, x, ref_obj, rel=1e-3):
    assert x.shape == (A.shape[1],) and np.all(np.isfinite(x)) and x.min() >= 0
    assert solve.objective(A, b, x) <= ref_obj * (1 + rel) + 1e-14


def test_nnls_ws_matches_exact_nnls_on_rig_slices(rig_systems):
    systems = rig_systems([0.20, 0.205, 0.21])
    exact = [solve.nnls(A, b) for A, b in systems]
    fast = solve.solve_many([A for A, _ in systems], [b for _, b in systems], "nnls_ws")
    for (A, b), xe, xf in zip(systems, exact, fast):
        assert A.shape[1] > 300 and solve.objective(A, b, xe) > 0  # realistic size, inconsistent data
        _check(A, b, xf, solve.objective(A, b, xe), rel=1e-9)  # exact, not just within 0.1 %
        assert solve.kkt_violation(A, b, xf) < 1e-8
        assert solve.kkt_violation(A, b, np.zeros_like(xf)) > 1e-3  # the KKT figure has teeth
    cold = solve.nnls_ws(*systems[1])
    assert solve.objective(*systems[1], cold) == pytest.approx(solve.objective(*systems[1], fast[1]), rel=1e-9)


def test_fista_within_a_tenth_of_a_percent_with_a_certified_gap(rig_systems):
    ((A, b),) = rig_systems([0.24], blobs_per_ray=0.05)  # coarse tiling: FISTA converges in affordable time
    xe = solve.nnls(A, b)
    x = solve.fista(A, b, gap=2e-4)
    Ad = A.toarray()
    assert solve.duality_gap(Ad, b, x) <= 2e-4
    _check(A, b, x, solve.objective(A, b, xe), rel=1e-3)
    # the gap is an upper bound on the true relative gap, and near 0 at the optimum
    x_bad = 0.5 * xe
    true_gap = 1 - solve.objective(A, b, xe) / solve.objective(A, b, x_bad)
    assert solve.duality_gap(Ad, b, x_bad) >= true_gap > 0.01
    assert solve.duality_gap(Ad, b, xe) < 1e-6


@pytest.mark.parametrize("name", sorted(solve.SOLVERS))
def test_all_zero_b_gives_zeros(name, rig_systems):
    ((A, _),) = rig_systems([0.24], blobs_per_ray=0.15)
    x = solve.SOLVERS[name](A, np.zeros(A.shape[0]), x0=np.ones(A.shape[1]))
    assert np.array_equal(x, np.zeros(A.shape[1]))


@pytest.mark.parametrize("name", sorted(solve.SOLVERS))
def test_degenerate_systems_give_finite_nonnegative_weights(name, rig_systems):
    ((A1, b1),) = rig_systems([0.24], names=["cam2"], blobs_per_ray=0.05)  # one camera
    ((A, b),) = rig_systems([0.24], blobs_per_ray=0.05)  # coarse, so that FISTA converges quickly
    A = A.toarray()
    A_empty = np.hstack([A, np.zeros((A.shape[0], 3))])  # blobs no ray sees
    A_dup, b_dup = np.vstack([A, A[:50]]), np.concatenate([b, b[:50]])  # duplicated rows
    for M, v in [
        (A1, b1),
        (A_empty, b),
        (A_dup, b_dup),
        (A[:, :1], b),
        (np.zeros((5, 4)), np.ones(5)),
        (A, -np.abs(b)),
    ]:
        x = solve.SOLVERS[name](M, v)
        ref = solve.objective(M, v, solve.nnls(M, v))
        _check(M, v, x, ref, rel=1e-3)
    x = solve.SOLVERS[name](A_empty, b, x0=np.ones(A_empty.shape[1]))
    assert np.all(x[-3:] == 0)


def test_solve_many_rejects_mismatched_stacks_and_unknown_solvers(rig_systems):
    ((A, b),) = rig_systems([0.24], blobs_per_ray=0.15)
    with pytest.raises(ValueError):
        solve.solve_many([A, A], [b])
    with pytest.raises(KeyError):
        solve.solve_many([A], [b], "lsqlin")


def test_working_set_solver_handles_more_blobs_than_rays():
    """Underdetermined slices (r > q): at most q columns are independent, the rest stay out of the passive
    set; the result is still optimal, cold and from a warm start on every column."""
    rng = np.random.default_rng(5)
    A = rng.uniform(0, 1, (30, 400)) * (rng.uniform(size=(30, 400)) < 0.1)
    b = rng.uniform(0, 1, 30)
    ref = solve.objective(A, b, solve.nnls(A, b))
    for x0 in (None, np.ones(400)):
        x = solve.nnls_ws(scipy.sparse.csr_matrix(A), b, x0=x0)
        assert x.min() >= 0 and solve.kkt_violation(A, b, x) < 1e-8
        assert solve.objective(A, b, x) == pytest.approx(ref, rel=1e-9, abs=1e-14)


def test_nnls_ws_exact_from_far_warm_starts(rig_systems):
    """A warm start far from the solution (every blob on, an unrelated slice's weights, the right support
    scaled up 1000x) only costs time: the optimum is the same, as are dense and sparse A."""
    ((A, b),) = rig_systems([0.22])
    ((A_far, b_far),) = rig_systems([0.30], blobs_per_ray=0.5, seed=3)  # same tiling, other phantom and slice
    xe = solve.nnls(A, b)
    ref = solve.objective(A, b, xe)
    for x0 in (np.ones(A.shape[1]), solve.nnls(A_far, b_far), 1e3 * xe, np.where(xe > 0, 0.0, 1.0)):
        x = solve.nnls_ws(A, b, x0=x0)
        _check(A, b, x, ref, rel=1e-9)
        assert solve.kkt_violation(A, b, x) < 1e-8
    assert np.allclose(solve.nnls_ws(A.toarray(), b), solve.nnls_ws(A, b), rtol=1e-9, atol=1e-12)


def test_nnls_ws_duplicated_columns_do_not_break_the_factor(rig_systems):
    """Exactly duplicated blobs make G singular: the copy is numerically dependent and stays at 0 (or shares
    the weight), and the objective is still the optimum."""
    ((A, b),) = rig_systems([0.24], blobs_per_ray=0.15)
    A2 = scipy.sparse.hstack([A, A[:, :20]], format="csr")
    ref = solve.objective(A, b, solve.nnls(A, b))
    for x0 in (None, np.ones(A2.shape[1])):
        x = solve.nnls_ws(A2, b, x0=x0)
        assert np.all(np.isfinite(x)) and x.min() >= 0
        assert solve.objective(A2, b, x) == pytest.approx(ref, rel=1e-9)
        assert solve.kkt_violation(A2, b, x) < 1e-8
    with pytest.raises(ValueError):
        solve.nnls_ws(A, b, x0=np.ones(3))


def test_solve_many_shares_the_gram_matrix_of_proportional_slices(rig_systems):
    """The coarse pass's slices are multiples of one another (same fan, same blobs, another tilt factor):
    solve_many solves them on one Gram matrix, exactly; a system that is not a multiple is solved alone."""
    systems = rig_systems([0.12, 0.13, 0.14, 0.15, 0.16], blobs_per_ray=0.25)
    As, bs = [A for A, _ in systems], [b for _, b in systems]
    scales = [solve.proportional_to(A, As[0]) for A in As[1:]]
    assert all(s is not None and s > 0 for s in scales) and len(set(scales)) > 1
    bent = As[2].copy()
    bent.data[7] *= 1 + 1e-9  # one entry off by a billionth: no longer a multiple
    assert solve.proportional_to(bent, As[0]) is None
    assert solve.proportional_to(As[1][:, :-1].tocsr(), As[0][:, :-1].tocsr()) is not None
    for stack in (As, As[:2] + [bent] + As[3:]):
        xs = solve.solve_many(stack, bs, "nnls_ws")
        for A, b, x in zip(stack, bs, xs):
            _check(A, b, x, solve.objective(A, b, solve.nnls(A, b)), rel=1e-9)
            assert solve.kkt_violation(A, b, x) < 1e-8
    warm, cold = solve.solve_many(As, bs, "nnls_ws"), solve.solve_many(As, bs, "nnls_ws", warm=False)
    assert all(
        solve.objective(A, b, x) == pytest.approx(solve.objective(A, b, y), rel=1e-9)
        for A, b, x, y in zip(As, bs, cold, warm)
    )


@pytest.mark.parametrize("n, m, iterations", [(40, 200, 500), (3000, 2000, 15)])
def test_minimize_nonneg_matches_scipy_lbfgsb_bit_for_bit(n, m, iterations):
    """recon.lbfgsb's driver (vectorised bounds) returns exactly scipy.optimize.minimize's L-BFGS-B iterate
    with Bounds(0, inf), both when it converges and when maxiter stops it, and never leaves x >= 0."""
    import scipy.optimize

    from recon.lbfgsb import minimize_nonneg

    A = scipy.sparse.random(m, n, density=0.05, random_state=1, format="csr")
    b = np.random.default_rng(0).random(m) - 0.3  # some components want to go negative

    def f(x):
        r = A @ x - b
        return float(r @ r), 2 * (A.T @ r)

    x0 = np.full(n, 0.1)
    ref = scipy.optimize.minimize(
        f, x0, jac=True, method="L-BFGS-B", bounds=scipy.optimize.Bounds(0.0, np.inf), options={"maxiter": iterations}
    )
    x, info = minimize_nonneg(f, x0, iterations)
    assert np.array_equal(x, ref.x)
    assert (info["nit"], info["nfev"], info["status"]) == (ref.nit, ref.nfev, ref.status)
    assert x.min() >= 0 and (x == 0).any()


@pytest.mark.parametrize("n, m", [(40, 200), (3000, 2000)])
def test_projected_lbfgs_reaches_the_nonnegative_least_squares_minimum(n, m):
    """recon.lbfgsb.projected_lbfgs on min |A x - b|^2, x >= 0: the minimum scipy's NNLS finds (to 1e-6), with
    some bounds active; its iterates (maxiter k = the k-th) never raise f, and maxiter stops it with status 1."""
    import scipy.optimize

    from recon.lbfgsb import projected_lbfgs

    A = scipy.sparse.random(m, n, density=0.05, random_state=1, format="csr")
    b = np.random.default_rng(0).random(m) - 0.3  # some components want to go negative

    def value(x):
        r = A @ x - b
        return float(r @ r)

    def f(x):
        return value(x), 2 * (A.T @ (A @ x - b))

    x0 = np.full(n, 0.1)
    x, info = projected_lbfgs(f, x0, 5000)
    exact = scipy.optimize.nnls(A.toarray(), b, maxiter=50 * n)[0]
    assert info["status"] == 0 and x.min() >= 0 and (x == 0).any()
    assert value(x) == pytest.approx(value(exact), rel=1e-6)
    path = [value(x0)]
    for k in range(1, 8):
        xk, info_k = projected_lbfgs(f, x0, k)
        assert (info_k["nit"], info_k["status"]) == (k, 1) and xk.min() >= 0
        path.append(value(xk))
    assert all(b <= a for a, b in zip(path, path[1:])) and path[-1] < path[0]
    assert value(x) <= path[-1]
    memory: list = []  # two calls of 4 iterations, the second from the first's corrections: the same 8 iterations
    x4, _ = projected_lbfgs(f, x0, 4, memory=memory)
    assert len(memory) == 4 and all(len(p) == 3 for p in memory)
    x8, _ = projected_lbfgs(f, x4, 4, memory=memory)
    assert np.array_equal(x8, projected_lbfgs(f, x0, 8)[0])
    assert not np.array_equal(projected_lbfgs(f, x4, 4)[0], x8)  # afresh, it takes other steps
