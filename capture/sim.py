"""Simulated cameras: the flame of capture.simflame rendered through each camera's true mrcal model
with recon's image-formation model (one implementation of the physics), plus sensor noise.

Sensor model per pixel: signal S (DN, float) -> electrons S * full_well / full_scale, Poisson shot noise
-> back to DN, + Gaussian read noise (DN), rounded, clipped to [0, full_scale] (saturation), cast to
uint8 (Mono8, RGB8) or uint16 (Mono16). A colour flame (RGB8 cameras) renders channel c from the density
times the [scene] colour weight c (default FLAME_COLOUR: the red channel sees the densest smoke, blue the
least), so the channels differ in optical depth, not only in scale. Intensities in the rig's [scene]
(I_inf, background) are 8-bit DN and scale by 257 for Mono16.
"""

from __future__ import annotations

import zlib

import numpy as np

from recon.geometry import Volume
from recon.render import render_image

from .base import Camera, CameraSettings, CaptureError, CaptureTimeout, Frame, host_now_ns
from .rig import CameraSpec, Rig, RigError
from .simflame import PRESETS, FlameSimulation
from .simrig import sim_camera_model

PIXEL_FORMATS = {"Mono8": (np.uint8, 1.0), "Mono16": (np.uint16, 257.0), "RGB8": (np.uint8, 1.0)}
COLOUR_FORMATS = ("RGB8",)
FLAME_COLOUR = (1.0, 0.55, 0.2)  # default density weight per channel (R, G, B) of a colour flame: orange


def add_noise(clean_dn, dtype, full_well: float, read_noise: float, rng: np.random.Generator) -> np.ndarray:
    """The sensor model: clean signal (DN, float) -> shot noise at `full_well` electrons full scale, Gaussian
    read noise (DN), rounded and clipped to the full scale of `dtype` (uint8 / uint16)."""
    full_scale = float(np.iinfo(dtype).max)
    gain = full_well / full_scale  # electrons per DN
    electrons = rng.poisson(np.clip(clean_dn, 0, None) * gain)
    dn = electrons / gain + rng.normal(0.0, read_noise, clean_dn.shape)
    return np.clip(np.rint(dn), 0, full_scale).astype(dtype)


class SimScene:
    """The rig's simulated flame, shared by its cameras: density(t) for frame index t (cached)."""

    def __init__(self, rig: Rig):
        sc = rig.scene
        if not sc:
            raise RigError(f"{rig.path}: simulated cameras need a [scene] table")
        self.preset = sc.get("preset", "plume")
        self.seed = int(sc.get("seed", 0))
        self.volume = Volume(tuple(rig.volume_min), tuple(rig.volume_max), tuple(sc.get("shape", (96, 64, 64))))
        self.sigma_t = float(sc.get("sigma_t", 10.0))
        self.I_inf = float(sc.get("I_inf", 240.0))
        self.background = float(sc.get("background", 0.0))
        self.colour = tuple(float(w) for w in sc.get("colour", FLAME_COLOUR))
        if self.preset not in PRESETS:
            raise RigError(f"{rig.path}: [scene] preset must be one of {', '.join(PRESETS)}, not {self.preset!r}")
        self._path = rig.path
        self._sim: FlameSimulation | None = None  # started (with its warm-up) on the first density() call
        self._cache: dict[int, np.ndarray] = {}
        self._velocity: dict[int, np.ndarray] = {}

    @classmethod
    def for_rig(cls, rig: Rig) -> SimScene:
        scene = getattr(rig, "_sim_scene", None)
        if scene is None:
            scene = cls(rig)
            # one scene per Rig object, cached on it (not a dataclass field: it is no part of the rig's value)
            rig._sim_scene = scene  # type: ignore[attr-defined]
        return scene

    def density(self, t: int) -> np.ndarray:
        """Flame density (Z, Y, X) float32 at frame index t >= current (steps forward as needed)."""
        if self._sim is None:
            try:
                self._sim = FlameSimulation(self.preset, self.volume.shape, self.seed)
            except ValueError as e:
                raise RigError(f"{self._path}: [scene]: {e}") from None
        if t not in self._cache:
            if t < self._sim.time_index:
                raise ValueError(f"the simulation has moved past frame {t}")
            self._sim.step(t - self._sim.time_index)
            self._cache = {k: v for k, v in self._cache.items() if k >= t - 2}
            self._velocity = {k: v for k, v in self._velocity.items() if k >= t - 2}
            self._cache[t] = self._sim.density
            self._velocity[t] = self._sim.velocity
        return self._cache[t]

    def velocity(self, t: int) -> np.ndarray:
        """The flame's velocity (Z, Y, X, 3) float32, m/s (x, y, z components), at frame index t."""
        self.density(t)
        return self._velocity[t]

    def velocity_of_cached(self, t: int) -> np.ndarray:
        """velocity(t) of a frame whose density() was just computed (no simulation step)."""
        return self._velocity[t]


class SimCamera(Camera):
    """A genlocked simulated camera. In 'software' trigger mode, trigger() exposes the next frame;
    in 'free-run' grab() returns the next frame at once. Frame ids are 16-bit and wrap, like GigE."""

    backend = "sim"

    @staticmethod
    def frame_gap(prev: int, cur: int) -> int:
        return (cur - prev) % 65536  # ids are t & 0xFFFF

    def __init__(self, spec: CameraSpec, rig: Rig):
        super().__init__(spec.name)
        self.spec, self.rig = spec, rig
        self.model = sim_camera_model(spec)
        o = spec.options
        self.full_well = float(o.get("full_well_e", 6000.0))
        self.read_noise = float(o.get("read_noise_dn", 1.0))
        self.pixel_format = o.get("pixel_format", "Mono8")
        self._rng = np.random.default_rng([int((rig.scene or {}).get("seed", 0)), zlib.crc32(spec.name.encode())])
        self._scene: SimScene | None = None
        self.empty_scene = False  # True: the flame is out (background captures)
        self._pending: list[int] = []
        self._next = 0
        self._running = False
        self.trigger_mode = "free-run"

    @classmethod
    def from_spec(cls, spec: CameraSpec, rig: Rig | None = None) -> SimCamera:
        if rig is None:
            raise CaptureError(f"camera {spec.name}: a simulated camera needs its rig (the [scene] table)")
        return cls(spec, rig)

    def open(self) -> None:
        self._scene = SimScene.for_rig(self.rig)
        if self.pixel_format not in PIXEL_FORMATS:
            raise CaptureError(
                f"camera {self.name}: unsupported pixel format {self.pixel_format!r} "
                f"(simulated cameras: {', '.join(PIXEL_FORMATS)})"
            )

    def configure(self, settings: CameraSettings) -> None:
        if settings.pixel_format is not None:
            if settings.pixel_format not in PIXEL_FORMATS:
                raise CaptureError(f"camera {self.name}: unsupported pixel format {settings.pixel_format!r}")
            self.pixel_format = settings.pixel_format
        if settings.trigger not in ("free-run", "software"):
            raise CaptureError(f"camera {self.name}: simulated cameras take free-run or software trigger")
        self.trigger_mode = settings.trigger

    def start(self) -> None:
        if self._scene is None:
            raise CaptureError(f"camera {self.name}: start() before open()")
        self._running = True

    def trigger(self) -> None:
        self._pending.append(self._next)
        self._next += 1

    def grab(self, timeout_s: float = 1.0) -> Frame:
        if not self._running:
            raise CaptureError(f"camera {self.name}: grab() while not started")
        if self.trigger_mode == "software":
            if not self._pending:
                raise CaptureTimeout(f"camera {self.name}: no trigger pending")
            t = self._pending.pop(0)
        else:
            t, self._next = self._next, self._next + 1
        # the device clock ticks from one period before frame 0 (0 would read as "unknown": capture.base.Frame)
        return Frame(
            self.render(t),
            device_timestamp_ns=int(round((t + 1) * 1e9 / self.rig.frame_rate_hz)),
            host_timestamp_ns=host_now_ns(),
            frame_id=t & 0xFFFF,
        )

    def frame_index(self, device_timestamp_ns: int) -> int:
        """The simulator's frame index t of a frame from its device timestamp (grab's clock)."""
        return int(round(device_timestamp_ns * self.rig.frame_rate_hz / 1e9)) - 1

    def render(self, t: int) -> np.ndarray:
        """The noisy, quantized image of frame t: (H, W) uint8 or uint16, (H, W, 3) uint8 for RGB8."""
        sc = self._scene
        assert sc is not None, "render() before open()"
        dtype, scale = PIXEL_FORMATS[self.pixel_format]
        rho = np.zeros(sc.volume.shape, np.float32) if self.empty_scene else sc.density(t)
        weights = sc.colour if self.pixel_format in COLOUR_FORMATS else (1.0,)
        clean = np.stack(
            [
                scale * render_image(rho, sc.volume, self.model, w * sc.sigma_t, sc.I_inf, sc.background)
                for w in weights
            ],
            axis=-1,
        )
        clean = clean[..., 0] if len(weights) == 1 else clean
        return self.add_noise(clean, dtype)

    def add_noise(self, clean_dn, dtype) -> np.ndarray:
        return add_noise(clean_dn, dtype, self.full_well, self.read_noise, self._rng)

    def stop(self) -> None:
        self._running = False
