"""The simulated flame: contract, determinism, time variation, confinement to the box, preset character."""

import numpy as np
import pytest

from capture.simflame import PRESETS, FlameSimulation, flame_density

SMALL = (64, 48, 48)  # (Z, Y, X), a third of the default's voxels
N_FRAMES = 4


@pytest.fixture(scope="module", params=PRESETS)
def run(request):
    """(preset, the simulation, its first N_FRAMES densities), developed with the default warm-up."""
    sim = FlameSimulation(request.param, SMALL, seed=0)
    frames = [sim.density]
    for _ in range(N_FRAMES - 1):
        sim.step()
        frames.append(sim.density)
    return request.param, sim, frames


def lateral_variances(d):
    """Density-weighted variance (voxels^2) of the x and of the y coordinate."""
    m = d.sum()
    x, y = np.arange(d.shape[2]), np.arange(d.shape[1])
    px, py = d.sum((0, 1)) / m, d.sum((0, 2)) / m
    return ((x - px @ x) ** 2) @ px, ((y - py @ y) ** 2) @ py


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="preset"):
        FlameSimulation("candle", SMALL)
    for shape in [(64, 48), (64, 48, 8), (64, 48, 48, 2)]:
        with pytest.raises(ValueError, match="shape"):
            FlameSimulation("plume", shape)


def test_output_contract(run):
    preset, sim, frames = run
    assert sim.time_index == N_FRAMES - 1
    for d in frames:
        assert d.shape == SMALL and d.dtype == np.float32
        assert np.isfinite(d).all() and d.min() >= 0
        assert 0.4 < d.max() < 1.5  # normalised: the source injects up to 1
    d = sim.density
    d[...] = -1  # a copy: the caller cannot damage the state
    assert sim.density.min() >= 0


def test_deterministic_and_seeded(run):
    preset, _, frames = run
    if preset == "plume":  # one full separate run (a few seconds) is enough
        np.testing.assert_array_equal(flame_density(preset, SMALL, 0, 2), frames[2])
    a, b, c = (FlameSimulation(preset, SMALL, seed=s, warmup_steps=8).density for s in (1, 1, 2))
    np.testing.assert_array_equal(a, b)
    assert np.linalg.norm(a - c) > 0.01 * np.linalg.norm(a)


def test_time_varying(run):
    _, _, frames = run
    for a, b in zip(frames, frames[1:]):
        assert 0.02 < np.linalg.norm(b - a) / np.linalg.norm(a) < 0.2


def test_inside_box_and_damped_at_boundaries(run):
    preset, _, frames = run
    d = frames[-1]
    Z, Y, X = d.shape
    m = d.sum()
    central = d[:, round(0.15 * Y) : round(0.85 * Y), round(0.15 * X) : round(0.85 * X)]
    assert central.sum() > 0.99 * m
    assert d[round(0.9 * Z) :].sum() < 0.01 * m  # the top sponge: nothing wraps to the bottom
    edge = max(d[:, :4].max(), d[:, -4:].max(), d[:, :, :4].max(), d[:, :, -4:].max())
    assert edge < 1e-3 * d.max()
    # a developed flame: visible density over at least half of the box height
    assert np.nonzero(d.max(axis=(1, 2)) > 0.05)[0].max() > 0.5 * Z
    # the source is at the bottom centre
    k, j, i = np.unravel_index(np.argmax(d), d.shape)
    assert k < 0.25 * Z and abs(j - (Y - 1) / 2) < 0.2 * Y and abs(i - (X - 1) / 2) < 0.2 * X


def test_preset_character(run):
    preset, _, frames = run
    for d in frames:
        vx, vy = lateral_variances(d)
        if preset == "torch":
            assert vx / vy < 0.3  # a thin vertical sheet in the y-z plane
        else:
            assert vx / vy > 0.5  # round
    if preset == "torch":  # thin in x at most heights: rms width in x per height, in voxels
        w = d.sum(1)  # (Z, X)
        rows = w.sum(1) > 0.01 * w.sum(1).max()
        x = np.arange(d.shape[2])
        p = w[rows] / w[rows].sum(1, keepdims=True)
        rms = np.sqrt(((x - (p @ x)[:, None]) ** 2 * p).sum(1))
        assert np.mean(rms < 3) > 0.8


def test_default_shape():
    """The default grid and the torch's narrow shape (its speed is a benchmark's business, not a test's)."""
    sim = FlameSimulation("torch", warmup_steps=30)  # half the default warm-up, to keep the test short
    sim.step()
    d = sim.density
    assert d.shape == (96, 64, 64) and d.dtype == np.float32 and sim.time_index == 1
    vx, vy = lateral_variances(d)
    assert vx / vy < 0.3
