"""A simulated flame: a small, deterministic, seeded 3D fluid solver for ground-truth density sequences.

The solver follows Stam 1999 ("Stable Fluids"): semi-Lagrangian advection, body forces, and a pressure
projection that makes the velocity divergence-free (here exactly, in Fourier space), plus vorticity
confinement (Fedkiw, Stam & Jensen 2001, "Visual simulation of smoke") to keep the small eddies that the
first-order advection smears out. Two scalars ride on the flow: a fuel/soot ``density`` (what the cameras
see) that burns out with time and height, and a temperature excess that drives buoyancy.

Grid: ``shape = (Z, Y, X)`` cubic voxels, z up (index 0 = bottom); fields live on voxel centres. Units:
metres and seconds, with a nominal box height of ``BOX_HEIGHT`` metres, so the voxel size is
``h = BOX_HEIGHT / Z`` (5 mm for the default shape). Density and temperature are dimensionless and O(1)
(the source injects values up to 1). The FFT projection is periodic, so an absorbing sponge layer
damps velocity and scalars outside the central 70 % in x, y and in the top 15 % in z: the
flame never wraps around, and the caller may map the box to any world extent it likes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import fft
from scipy.ndimage import gaussian_filter, map_coordinates

PRESETS = ("plume", "torch")
BOX_HEIGHT = 0.48  # m, nominal; sets the voxel size h = BOX_HEIGHT / Z

# Per-preset physics: source geometry (radius and slot_y as fractions of the box width, slot_x in voxels),
# inflow speed (m/s), buoyancy (m/s^2 per unit temperature), vorticity confinement eps, inflow noise (m/s)
# on the velocity axes noise_axes (1 = y, 2 = x), drag across the sheet x_drag (1/s), relative source
# flicker, and e-folding times (s) of fuel burn-out (at the bottom; faster with height) and of cooling.
_PARAMS: dict[str, dict[str, Any]] = {
    # thick turbulent plume: a wide round source, strong confinement and inflow perturbations
    "plume": dict(
        radius=1 / 8,
        inflow=0.25,
        buoyancy=4.0,
        confine=1.5,
        noise=0.35,
        noise_axes=(1, 2),
        x_drag=0.0,
        flicker=0.25,
        burn_time=1.0,
        cool_time=0.8,
    ),
    # thin sheet-like torch: a slot narrow in x and wide in y, a faster jet, little confinement, and
    # perturbations that do not vary across the sheet (x), which a drag on u_x keeps from flapping
    "torch": dict(
        slot_x=2.5,
        slot_y=1 / 3,
        inflow=0.6,
        buoyancy=3.0,
        confine=0.1,
        noise=0.25,
        noise_axes=(1,),
        x_drag=30.0,
        flicker=0.3,
        burn_time=0.4,
        cool_time=0.4,
    ),
}
_FINE_WARMUP = 8  # the last warm-up steps are dt long, the others 3 dt (semi-Lagrangian is stable)


def _ramp(n: int, lo: float, hi: float) -> np.ndarray:
    """(n,) 0 in the interior of an axis, rising quadratically to 1 over its lowest ``lo`` and highest ``hi``
    fractions (voxel centres at (i + 0.5) / n)."""
    s, r = (np.arange(n) + 0.5) / n, np.zeros(n)
    for margin, dist in ((lo, s), (hi, 1 - s)):
        if margin > 0:
            r = np.maximum(r, (margin - dist) / margin)
    return np.clip(r, 0, 1) ** 2


class FlameSimulation:
    """A time-varying buoyant flame on a (Z, Y, X) grid; one :meth:`step` is one camera frame.

    Parameters: ``preset`` in :data:`PRESETS`; ``shape`` (Z, Y, X) voxels, each >= 16; ``seed`` for
    :func:`numpy.random.default_rng` (the only source of randomness, so runs are bit-identical);
    ``dt`` the frame interval in s; ``warmup_steps`` steps run here, before ``time_index`` 0, so that the
    flame is developed (all but the last ``_FINE_WARMUP`` are 3 dt long: 1.64 s of flame by default).
    Fields: ``_vel`` (3, Z, Y, X) m/s, components along (z, y, x); ``_rho``, ``_temp`` (Z, Y, X), no unit.
    """

    def __init__(
        self, preset: str = "plume", shape=(96, 64, 64), seed: int = 0, dt: float = 0.01, warmup_steps: int = 60
    ):
        if preset not in PRESETS:
            raise ValueError(f"unknown flame preset {preset!r}; choose one of {PRESETS}")
        shape = tuple(int(n) for n in np.atleast_1d(shape))
        if len(shape) != 3 or min(shape) < 16:
            raise ValueError(f"flame shape must be (Z, Y, X) with every size >= 16 voxels, got {shape}")
        if not (dt > 0 and warmup_steps >= 0):
            raise ValueError("dt must be > 0 and warmup_steps >= 0")
        self.preset, self.shape, self.dt = preset, shape, float(dt)
        self.p = _PARAMS[preset]
        self.h = BOX_HEIGHT / shape[0]  # m per voxel
        self._rng = np.random.default_rng(seed)
        Z, Y, X = shape
        self._grid = np.indices(shape, dtype=np.float32)  # voxel coordinates of the centres (3, Z, Y, X)
        self._vel = np.zeros((3,) + shape, np.float32)
        self._rho = np.zeros(shape, np.float32)
        self._temp = np.zeros(shape, np.float32)
        self._noise = np.zeros((3, Y, X), np.float32)  # inflow perturbation (m/s), AR(1) in time

        # source footprint (Y, X) in [0, 1], anti-aliased over one voxel; a slab of 3 voxels near the bottom
        y = np.arange(Y)[:, None] - (Y - 1) / 2
        x = np.arange(X)[None, :] - (X - 1) / 2
        width = min(X, Y)
        if "radius" in self.p:
            footprint = np.clip(self.p["radius"] * width - np.hypot(x, y) + 0.5, 0, 1)
        else:
            footprint = np.clip(self.p["slot_x"] / 2 - np.abs(x) + 0.5, 0, 1) * np.clip(
                self.p["slot_y"] * width / 2 - np.abs(y) + 0.5, 0, 1
            )
        self._src = np.zeros(shape, np.float32)
        self._src[1:4] = footprint
        self._src_slab = slice(1, 4)
        # flicker of the source strength: a few seeded sinusoids around 5-12 Hz (flame puffing)
        self._flicker = (self._rng.uniform(5, 12, 3), self._rng.uniform(0, 2 * np.pi, 3))

        # decay rates (1/s): a sponge outside the central 70 % laterally and in the top 15 %; the fuel burns
        # out faster with height so the top is not saturated; the gas cools
        self._sponge_rate = 60.0 * np.maximum.reduce(
            np.broadcast_arrays(
                _ramp(Z, 0, 0.15)[:, None, None],
                _ramp(Y, 0.15, 0.15)[None, :, None],
                _ramp(X, 0.15, 0.15)[None, None, :],
            )
        )
        z = (np.arange(Z) + 0.5) / Z
        self._burn_rate = (1 + 2 * z)[:, None, None] / self.p["burn_time"]
        self._decay_cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        # wavenumbers (rad/m) for the spectral projection, on the rfft grid
        ks = [2 * np.pi * fft.fftfreq(n, self.h) for n in (Z, Y)] + [2 * np.pi * fft.rfftfreq(X, self.h)]
        self._k = np.stack(np.meshgrid(*ks, indexing="ij")).astype(np.float32)
        k2 = (self._k**2).sum(0)
        k2[0, 0, 0] = 1.0
        self._inv_k2 = (1.0 / k2).astype(np.float32)

        self._t, self.time_index = 0.0, 0  # simulated time since start (s); frames after the warm-up
        for i in range(int(warmup_steps)):
            self._advance((3 if i < warmup_steps - _FINE_WARMUP else 1) * self.dt)

    # -- one frame -------------------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance ``n`` frames of ``dt`` seconds each."""
        for _ in range(int(n)):
            self._advance(self.dt)
            self.time_index += 1

    def _advance(self, dt: float) -> None:
        """One solver step of ``dt`` s: advect, inject at the source, add forces, damp, project."""
        self._advect(dt)
        self._inject()
        self._vel[0] += dt * self.p["buoyancy"] * self._temp  # buoyancy, m/s^2 per unit temperature
        self._vel += dt * self._confinement()
        sponge, burn, cool = self._decay(dt)
        self._vel *= sponge
        self._vel[2] *= np.float32(np.exp(-dt * self.p["x_drag"]))  # torch: drag across the sheet
        self._rho *= burn
        self._temp *= cool
        self._project()
        self._t += dt

    def _decay(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-step damping factors (Z, Y, X) of velocity, fuel and temperature for a step of ``dt`` s."""
        if dt not in self._decay_cache:

            def f(rate):
                return np.exp(-dt * rate).astype(np.float32)

            self._decay_cache[dt] = (
                f(self._sponge_rate),
                f(self._sponge_rate + self._burn_rate),
                f(self._sponge_rate + 1 / self.p["cool_time"]),
            )
        return self._decay_cache[dt]

    def _advect(self, dt: float) -> None:
        """Semi-Lagrangian advection (Stam 1999): every field takes its value at the departure point
        x - dt u(x), trilinearly interpolated (order 1 keeps values in range, so density stays >= 0)."""
        coords = self._grid - (dt / self.h) * self._vel  # departure points in voxel coordinates

        def trace(f):
            return map_coordinates(f, coords, order=1, mode="nearest", output=np.float32)

        self._vel = np.stack([trace(c) for c in self._vel])
        self._rho, self._temp = trace(self._rho), trace(self._temp)

    def _inject(self) -> None:
        """Fuel and heat at the source with a flickering strength; inflow velocity plus seeded, smooth
        (2-voxel Gaussian), AR(1)-correlated random perturbations of the lateral/vertical inflow."""
        freq, phase = self._flicker
        strength = 1 - self.p["flicker"] * (0.5 + 0.5 * np.sin(2 * np.pi * freq * self._t + phase).mean())
        fresh = gaussian_filter(self._rng.standard_normal(self._noise.shape), (0, 2, 2), mode="wrap")
        if 2 not in self.p["noise_axes"]:  # the torch: the same perturbation all across the sheet
            fresh[:] = fresh.mean(axis=2, keepdims=True)
        fresh *= self.p["noise"] / (fresh.std() + 1e-12)
        self._noise = (0.7 * self._noise + np.sqrt(1 - 0.7**2) * fresh).astype(np.float32)
        s, src = self._src_slab, self._src[self._src_slab]
        np.maximum(self._rho[s], strength * src, out=self._rho[s])
        np.maximum(self._temp[s], strength * src, out=self._temp[s])
        v = self._vel[:, s]
        v[0] += src * (self.p["inflow"] * (1 + 0.5 * self._noise[0]) - v[0])
        for a in self.p["noise_axes"]:
            v[a] += src * (self._noise[a] - v[a])

    def _confinement(self) -> np.ndarray:
        """Vorticity confinement force (Fedkiw et al. 2001): eps h (N x omega), N = grad|omega| / |.|,
        omega = curl u; returns (3, Z, Y, X) m/s^2. Index-space cross products are used consistently,
        so the handedness of the (z, y, x) order cancels."""

        def d(f, ax):
            return np.gradient(f, self.h, axis=ax)

        u = self._vel
        omega = np.stack([d(u[2], 1) - d(u[1], 2), d(u[0], 2) - d(u[2], 0), d(u[1], 0) - d(u[0], 1)])
        mag = np.sqrt((omega**2).sum(0))
        grad = np.stack([d(mag, ax) for ax in range(3)])
        grad /= np.sqrt((grad**2).sum(0)) + 1e-6
        force = np.cross(grad, omega, axis=0)
        return (self.p["confine"] * self.h * force).astype(np.float32)

    def _project(self) -> None:
        """Pressure projection (Stam 1999) in Fourier space: remove the gradient part k (k . u^) / |k|^2,
        and the mean flow (no net drift through the periodic box)."""
        U = fft.rfftn(self._vel, axes=(1, 2, 3))
        U -= self._k * ((self._k * U).sum(0) * self._inv_k2)
        U[:, 0, 0, 0] = 0
        self._vel = fft.irfftn(U, s=self.shape, axes=(1, 2, 3)).astype(np.float32)

    @property
    def density(self) -> np.ndarray:
        """(Z, Y, X) float32 copy of the fuel density, >= 0, finite; about 1 at the source."""
        return np.maximum(self._rho, np.float32(0))

    @property
    def velocity(self) -> np.ndarray:
        """(Z, Y, X, 3) float32 copy of the velocity, m/s, components along the world's x, y, z."""
        return np.ascontiguousarray(np.moveaxis(self._vel[::-1], 0, -1))


def flame_density(preset: str, shape=(96, 64, 64), seed: int = 0, t: int = 0) -> np.ndarray:
    """(Z, Y, X) float32 density of ``preset`` after the warm-up plus ``t`` frames (deterministic)."""
    sim = FlameSimulation(preset, shape, seed)
    sim.step(t)
    return sim.density
