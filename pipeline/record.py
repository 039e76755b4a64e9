"""`firerig record`: drive a rig's cameras and write a take (capture.recording)."""
from __future__ import annotations

import sys
import time

import numpy as np

from capture.base import CameraSettings, CaptureTimeout
from capture.recording import RecordingWriter
from capture.rig import load_rig


def open_rig_cameras(rig):
    """Open every camera of the rig through its backend (capture.backends, or the simulator)."""
    try:
        from capture.backends import open_camera
    except ModuleNotFoundError:  # pragma: no cover - until the hardware backends land
        from capture.sim import SimCamera

        def open_camera(spec, rig):
            return SimCamera.from_spec(spec, rig)
    return [open_camera(spec, rig) for spec in rig.cameras]


def record(rig_path, frames: int, out, progress=sys.stderr) -> dict:
    """Record `frames` framesets; returns counts. Simulated rigs also store /truth."""
    rig = load_rig(rig_path)
    if frames < 1:
        raise ValueError(f"--frames must be >= 1, got {frames}")
    cams = open_rig_cameras(rig)
    trigger = "software" if rig.sync["mode"] == "software" else "free-run"
    for c in cams:
        c.open()
        c.configure(CameraSettings(trigger=trigger))
    probe = {c.name: c for c in cams}
    shapes = {}
    for c in cams:  # first frame of each camera fixes the dataset shape
        c.start()
    first = {}
    for c in cams:
        if trigger == "software":
            c.trigger()
        first[c.name] = c.grab()
        shapes[c.name] = (first[c.name].image.shape, first[c.name].image.dtype)
    sim = [c for c in cams if c.backend == "sim"]
    extra = _truth_writer(sim, frames) if sim else None
    counts = {"framesets": 0, "missing": 0}
    t0 = time.monotonic()
    with RecordingWriter(out, rig.text, shapes, extra=extra) as w:
        for t in range(frames):
            got = {}
            if t == 0:
                frames_now = first
            else:
                if trigger == "software":
                    for c in cams:
                        c.trigger()
                frames_now = {}
                for c in cams:
                    try:
                        frames_now[c.name] = c.grab()
                    except CaptureTimeout:
                        counts["missing"] += 1
            for name, fr in frames_now.items():
                got[name] = w.append(name, fr)
            ts = min(fr.device_timestamp_ns for fr in frames_now.values()) if frames_now else -1
            w.add_frameset(got, ts)
            if sim:
                w.f["truth/density"][t] = sim[0]._scene.density(t)
            counts["framesets"] += 1
            rate = (t + 1) / max(time.monotonic() - t0, 1e-9)
            print(f"\rrecord: {t + 1}/{frames} framesets, {rate:.2f}/s, missing frames {counts['missing']}",
                  end="", file=progress, flush=True)
        print(file=progress)
    for c in probe.values():
        c.stop()
        c.close()
    return counts


def _truth_writer(sim_cams, frames):
    scene = sim_cams[0]._scene

    def extra(f):
        g = f.create_group("truth")
        g.attrs.update(sigma_t=scene.sigma_t, I_inf=scene.I_inf, background=scene.background,
                       preset=scene.preset, seed=scene.seed)
        g.create_dataset("density", shape=(frames, *scene.volume.shape), dtype=np.float32,
                         chunks=(1, *scene.volume.shape), compression="gzip", compression_opts=1)
        for c in sim_cams:
            g.create_dataset(f"cameras/{c.name}", data=_model_text(c.model))
    return extra


def _model_text(model) -> str:
    import io
    buf = io.StringIO()
    model.write(buf)
    return buf.getvalue()
