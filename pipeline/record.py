"""`firerig record`: open a rig's cameras, record a take (or another part of one) with capture.recorder.

Simulated rigs also store /truth: the flame's density of every frameset and the true camera models.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import threading

import numpy as np

from capture.backends import open_camera, settings_from_spec
from capture.recorder import Recorder, RecordSummary, SyncConfig
from capture.recording import MAIN_PART, RecordingWriter, append_truth, create_truth, has_part
from capture.rig import load_rig
from capture.safeio import check_output, file_kind
from capture.sim import COLOUR_FORMATS
from recon.errors import OptionError, OutputError

LOCKED_PTP = ("master", "slave")


def open_rig_cameras(rig, stack: contextlib.ExitStack, progress=None) -> tuple[list, bool]:
    """Open and configure every camera of the rig (closed by `stack`); returns (cameras in start order:
    hardware-triggered first, so that they see a master's first edge; whether device clocks agree)."""
    cams, hardware = [], set()
    for spec in rig.cameras:
        if spec.backend == "aravis" and ("ptp" in rig.sync or rig.sync["mode"] == "free-run"):
            spec.options.setdefault("ptp", bool(rig.sync.get("ptp", True)))
        settings = settings_from_spec(spec, rig)
        cam = open_camera(spec, rig)
        stack.callback(cam.close)
        cam.open()
        cam.configure(settings)
        cams.append(cam)
        if settings.trigger == "hardware":
            hardware.add(cam.name)
    ptp = {c.name: c.ptp_status() for c in cams if hasattr(c, "ptp_status") and getattr(c, "ptp", False)}
    if ptp and progress is not None:
        print("record: PTP " + ", ".join(f"{n} {s or 'not offered'}" for n, s in ptp.items()), file=progress)
    device_ok = all(c.backend == "sim" or str(ptp.get(c.name)).lower() in LOCKED_PTP for c in cams)
    return sorted(cams, key=lambda c: c.name not in hardware), device_ok


def prepare_output(rig_path, out, part: str, frames, seconds, queue_mb: float, preview, force: bool) -> None:
    """record's options checked and `out` made ready: refused when it is an input or holds `part` already
    (unless force), removed when force replaces a file of another kind."""
    if frames is not None and frames < 1:
        raise OptionError(f"--frames must be >= 1, got {frames}")
    if seconds is not None and not (math.isfinite(seconds) and 0 < seconds <= 1e7):
        raise OptionError(f"--seconds must be > 0 and finite, got {seconds}")
    if not (math.isfinite(queue_mb) and 0 < queue_mb <= 1e6):
        raise OptionError(f"--queue-mb must be > 0, got {queue_mb}")
    check_output(out, [rig_path], "take", force, same_kinds=("chessboard take", "HDF5 file"))
    if preview is not None:
        check_output(preview, [rig_path, out], "PNG image", force, option="--preview")
    if os.path.exists(out) and file_kind(out) not in (None, "take", "chessboard take", "HDF5 file"):
        os.unlink(out)  # force: a file of another kind (check_output refused it without)
    elif os.path.exists(out) and force and has_part(out, part):
        os.unlink(out)
    elif os.path.exists(out) and has_part(out, part):
        raise OutputError(
            f"-o {out}: already holds part {part!r}; write it to another file, or pass --force to start a new one"
        )


def checked_live(live, live_recon, live_every: int, rig, out):
    """The LiveState to publish into: `live`, or a new one when only the live preview (live_recon) needs one;
    live_recon's models and live_every checked."""
    if live_recon is None:
        return live
    from capture.live import LiveState

    from .livepreview import check_models

    check_models(live_recon, rig)
    if live_every < 1:
        raise OptionError(f"--live-every {live_every}: must be at least 1")
    return live if live is not None else LiveState(meta={"take": str(out)})


def describe_live(live, cams, rig, sync, out) -> None:
    """The dashboard's header: rig, take, sync mode and each PTP camera's state."""
    ptp = {c.name: str(c.ptp_status()) for c in cams if hasattr(c, "ptp_status") and getattr(c, "ptp", False)}
    live.meta.update(rig=rig.name, take=str(out), sync=f"{sync.mode} at {sync.frame_rate_hz:g} Hz", ptp=ptp)


def record(
    rig_path,
    out,
    frames: int | None = None,
    seconds: float | None = None,
    *,
    part: str = MAIN_PART,
    compress: str | None = None,
    preview=None,
    queue_mb: float = 128,
    quiet: bool = False,
    force: bool = False,
    live=None,
    live_recon=None,
    live_every: int = 10,
) -> RecordSummary:
    """Record a take (or `part` of one) into `out`; returns the summary (also printed on stderr unless quiet).

    `out` may exist as a take that lacks `part` (the part is added); any other existing file is replaced
    only with force (never the rig file: capture.safeio). live: a capture.live.LiveState the recorder
    publishes its snapshots into (the dashboard); its meta gets the rig, the sync mode and PTP states.
    live_recon: a camera-model folder: every live_every-th frameset is reconstructed in a process of its own
    (pipeline.livepreview) and shown on the dashboard and in the preview PNG."""
    progress = None if quiet else sys.stderr
    rig = load_rig(rig_path)  # validated (capture.rigschema) before any camera opens
    prepare_output(rig_path, out, part, frames, seconds, queue_mb, preview, force)
    live = checked_live(live, live_recon, live_every, rig, out)
    with contextlib.ExitStack() as stack:
        cams, device_ok = open_rig_cameras(rig, stack, progress)
        sync = SyncConfig.from_rig(rig.sync, device_ok)
        if live is not None:
            describe_live(live, cams, rig, sync, out)
        sim = [c for c in cams if c.backend == "sim"]
        truth = _SimTruth(sim) if sim and part == MAIN_PART else None
        for c in sim:  # simulated background captures see the empty scene
            c.empty_scene = part == "background"
        names = [spec.name for spec in rig.cameras]

        def open_writer(shapes):
            return RecordingWriter(
                out,
                rig.text,
                {n: shapes[n] for n in names},
                part=part,
                compression=compress,
                extra=truth.create if truth else None,
                clock=sync.clock,
            )

        live_preview = None
        if live_recon is not None:
            from .livepreview import LivePreview

            live_preview = LivePreview(rig, live_recon, live, every=live_every).start()
            stack.callback(live_preview.close)
        hooks = [h for h in (truth.write if truth else None, getattr(live_preview, "on_frameset", None)) if h]
        rec = Recorder(
            cams,
            open_writer,
            sync,
            frames=frames,
            seconds=seconds,
            queue_mb=queue_mb,
            on_frameset=(lambda w, fs: [h(w, fs) for h in hooks]) if hooks else None,
            progress=progress,
            preview=preview,
            live=live,
            on_frame=live_preview.tap if live_preview else None,
        )
        stack.pop_all()  # from here on the recorder stops and closes the cameras
        try:
            summary = rec.run()
        finally:
            preview_line = live_preview.close() if live_preview else None
    if progress is not None:
        lines = [f"record: {rig.name} ({sync.mode}, framesets by {sync.match}, {sync.clock} clock) -> {out}"]
        lines += summary.lines() + (["  " + preview_line] if preview_line else [])
        print("\n" + "\n".join(lines), file=progress)
    return summary


class _SimTruth:
    """/truth for simulated rigs: the scene's density per frameset, and the true camera models.

    The grab threads render concurrently: the scene's density() is serialized, and each new timestep is
    kept until the writer has stored it."""

    def __init__(self, sim_cams):
        self.cams, self.scene = sim_cams, sim_cams[0]._scene
        self.kept: dict[int, np.ndarray] = {}
        self.kept_velocity: dict[int, np.ndarray] = {}
        self.lock, density = threading.Lock(), self.scene.density

        def locked_density(t):
            with self.lock:
                if t not in self.kept:
                    self.kept[t] = density(t)
                    self.kept_velocity[t] = self.scene.velocity_of_cached(t)
                return self.kept[t]

        self.scene.density = locked_density

    def create(self, f):
        sc = self.scene
        attrs = {"sigma_t": sc.sigma_t, "I_inf": sc.I_inf, "background": sc.background, "preset": sc.preset}
        attrs["seed"] = sc.seed
        if any(c.pixel_format in COLOUR_FORMATS for c in self.cams):
            attrs["colour"] = list(sc.colour)
        create_truth(f, sc.volume.shape, attrs, {c.name: c.model for c in self.cams})

    def write(self, writer, fs):
        """Store the density of frameset fs: the simulator's frame of its cameras' device timestamps (the
        key is the trigger index in software trigger but a timestamp in free-run)."""
        names = {c.name for c in self.cams}
        stamp = next(v for n, v in fs.device_ns.items() if n in names and v > 0)
        t = self.cams[0].frame_index(stamp)
        append_truth(writer.f, writer.n_framesets - 1, self.scene.density(t), self.kept_velocity[t])
        with self.lock:
            for old in [k for k in self.kept if k <= t]:
                del self.kept[old]
                self.kept_velocity.pop(old, None)
