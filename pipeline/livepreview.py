"""The live reconstruction preview (`record --live-recon CAMERAS`): every Nth frameset reconstructed with
the `preview` preset in a process of its own, shown as a maximum projection and a rendered view.

    recorder writer thread --tap(name, index, image): a reference kept (last KEEP frames per camera)
                           --on_frameset: every Nth frameset, if the worker is idle: its images handed over
    feeder thread          --pickles them into the worker's queue (the writer thread never does)
    worker process         --recon.reconstruct(preset preview) -> density -> maximum projection + render
    collector thread       --LiveState.preview (the dashboard) and preview_tiles (the --preview PNG)

It never waits: a frameset due while the worker is still busy is skipped and counted (the dashboard and
the take's summary say how many), as is one due while the worker rests: after each reconstruction it waits
3x its CPU time, so that it never takes more than a quarter of one core (DUTY). The worker warms up before
the take starts (imports, models, one reconstruction of blank images, which builds its caches: each camera's
slice rays and the coarse pass's slice matrices, recon.reuse), then runs at nice 19 (a sliver of a busy
core; the recorder's threads come first) with one BLAS/numba thread and stays up for the take, every
frameset reusing the caches -- the warm start. The rendered view is at most RENDER_PX wide.
"""

from __future__ import annotations

import base64
import collections
import io
import multiprocessing as mp
import os
import queue
import threading
import time
from typing import Any

import numpy as np

KEEP = 64  # frames per camera kept by reference for the framesets still being assembled
DUTY = 0.25  # the worker rests 3x the CPU time of each reconstruction: at most a quarter of one core
RENDER_PX = 160  # width of the rendered view


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())[:200] or type(e).__name__


def _low_priority() -> None:
    """nice 19: about 1.5 % of a busy core against the recorder's threads (CFS weights 15 : 1024), yet never
    starved (SCHED_IDLE could starve it for a whole take on a loaded machine)."""
    os.nice(19 - os.nice(0))


def scaled_model(model, width_px: int = RENDER_PX):
    """The camera with its image scaled to at most width_px wide (fx, fy, cx, cy scaled; the distortion acts
    on normalized coordinates and is kept): a small rendered view at a fraction of the rays."""
    import mrcal

    W, H = (int(v) for v in model.imagersize())
    k = min(1.0, width_px / W)
    if k == 1.0:
        return model
    lensmodel, intr = model.intrinsics()
    intr = np.array(intr, float)
    intr[:2] *= k
    intr[2:4] = (intr[2:4] + 0.5) * k - 0.5
    size = np.array([max(1, round(W * k)), max(1, round(H * k))])
    return mrcal.cameramodel(intrinsics=(lensmodel, intr), imagersize=size, rt_cam_ref=model.rt_cam_ref())


def _worker(requests, results, cameras_dir: str, volume: tuple, scene: dict, names: list[str], view: str) -> None:
    """The preview process: warm up (imports, models, one reconstruction of blank images: the caches), report
    ready, drop to nice 19, then reconstruct each (frameset, images) it is given until None."""
    t_start = time.perf_counter()
    import warnings

    warnings.simplefilter("ignore")  # the recorder's terminal is not the place for recon's advice
    import recon
    from calib.formats import load_camera_models
    from recon.geometry import Volume
    from recon.presets import PREVIEW

    try:
        models = load_camera_models(cameras_dir)
        missing = [n for n in names + [view] if n not in models]
        if missing:
            raise ValueError(f"{cameras_dir}: no model for camera(s) {', '.join(sorted(set(missing)))}")
        vol = Volume(*volume)
        small_view = scaled_model(models[view])
    except Exception as e:
        results.put({"error": _one_line(e), "fatal": True})
        return
    try:  # the warm-up: each camera's slice rays and the coarse pass's matrices are cached (recon.reuse)
        blank = {n: np.full(models[n].imagersize()[::-1], 8, np.uint8) for n in names}
        recon.reconstruct(blank, models, vol, PREVIEW, **scene).render(small_view)
    except Exception:
        pass  # blank images may be degenerate; the first real frameset warms the rest
    results.put({"ready": True, "seconds": time.perf_counter() - t_start})
    _low_priority()
    while (item := requests.get()) is not None:
        t, images = item
        t0, cpu0 = time.perf_counter(), time.process_time()
        try:
            rec = recon.reconstruct({n: images[n] for n in names if n in images}, models, vol, PREVIEW, **scene)
            rho = rec.density()
            render = rec.render(small_view)
            results.put(
                {
                    "frameset": t,
                    "mip": rho.max(axis=1),
                    "render": render,
                    "I_inf": float(np.max(rec.I_inf)),
                    "seconds": time.perf_counter() - t0,
                    "cpu_s": time.process_time() - cpu0,
                }
            )
        except Exception as e:
            results.put({"frameset": t, "error": _one_line(e), "seconds": time.perf_counter() - t0})


def check_models(cameras_dir, rig) -> None:
    """The model folder has a model for every camera the preview uses (InputError, one line, if not)."""
    from calib.formats import load_camera_models
    from recon.errors import InputError

    models = load_camera_models(cameras_dir)
    if missing := [c.name for c in rig.cameras if c.name not in models]:
        raise InputError(f"--live-recon {cameras_dir}: no model for camera(s) {', '.join(missing)}")


def to_uint8(a: np.ndarray, top: float) -> np.ndarray:
    """(h, w) float -> uint8 over [0, top] (the page scales it up)."""
    return np.clip(np.nan_to_num(a) * (255.0 / max(top, 1e-12)), 0, 255).astype(np.uint8)


def png_data_url(img: np.ndarray) -> str:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


class LivePreview:
    """Preview every `every`-th frameset of a take of `rig` with the models in `cameras_dir`.

    live: the capture.live.LiveState it reports into (LiveState.preview, LiveState.preview_tiles).
    Use: start(); give the recorder tap (on_frame) and on_frameset; close() after the take.
    """

    def __init__(self, rig, cameras_dir, live, every: int = 10, volume_shape=(48, 32, 32)):
        if every < 1:
            from recon.errors import OptionError

            raise OptionError(f"--live-every {every}: must be at least 1")
        self.rig, self.cameras_dir, self.live, self.every = rig, str(cameras_dir), live, every
        self.names = [c.name for c in rig.cameras if c.role == "input"] or [c.name for c in rig.cameras]
        holdout = [c.name for c in rig.cameras if c.role != "input"]
        self.view = holdout[0] if holdout else self.names[0]
        sc = rig.scene or {}
        self.scene = {k: float(sc[k]) for k in ("I_inf", "sigma_t", "background") if k in sc}
        self.volume = (tuple(rig.volume_min), tuple(rig.volume_max), tuple(volume_shape))
        self.recent: dict[str, collections.OrderedDict] = {n: collections.OrderedDict() for n in self.names}
        self.framesets = self.sent = self.done = self.skipped = 0
        self.busy = self.fatal = False
        self.error: str | None = None
        self.proc: Any = None  # the worker (a spawn-context Process) once started
        self.ready = threading.Event()
        self.warmup_s = float("nan")
        self._handoff: queue.Queue = queue.Queue(maxsize=1)
        self._threads: list[threading.Thread] = []

    # -- in the recorder's writer thread: dict operations only ------------------------------------------
    def tap(self, name: str, index: int, frame) -> None:
        d = self.recent.get(name)
        if d is not None:
            d[index] = frame.image
            if len(d) > KEEP:
                d.popitem(last=False)

    def on_frameset(self, writer, fs) -> None:
        t = self.framesets
        self.framesets += 1
        if t % self.every or self.fatal:
            return
        images = {n: self.recent[n].get(i) for n, i in fs.indices.items() if n in self.recent and i >= 0}
        too_few = len(images) < min(2, len(self.names))  # a frameset missing cameras: no preview from one view
        if self.busy or too_few or any(v is None for v in images.values()):
            self.skipped += 1
            return
        self.busy = True  # before the hand-over: the collector clears it once the result is in
        try:
            self._handoff.put_nowait((t, images))
        except queue.Full:  # the feeder has not taken the last one yet
            self.busy = False
            self.skipped += 1
            return
        self.sent += 1

    # -- the process and its threads -------------------------------------------------------------------
    def start(self, wait_s: float = 120.0) -> LivePreview:
        """Start the worker and wait (up to wait_s) until it is warm, so that its start-up does not compete
        with the take; a worker still warming after that goes on, skipping framesets until it is ready."""
        from .blas import one_thread_env

        ctx = mp.get_context("spawn")  # never fork a process that has HDF5 files open
        self.requests, self.results = ctx.Queue(), ctx.Queue()
        with one_thread_env(numba=True):  # restored after: the parent's numba keeps its thread count
            self.proc = ctx.Process(
                target=_worker,
                args=(self.requests, self.results, self.cameras_dir, self.volume, self.scene, self.names, self.view),
                name="live-preview",
                daemon=True,
            )
            self.proc.start()
        for target in (self._feed, self._collect):
            t = threading.Thread(target=target, name=f"preview-{target.__name__[1:]}", daemon=True)
            t.start()
            self._threads.append(t)
        self._report(None)
        self.ready.wait(wait_s)
        return self

    def _feed(self) -> None:
        while (item := self._handoff.get()) is not None:
            self.requests.put(item)
        self.requests.put(None)

    def _collect(self) -> None:
        while True:
            try:
                r = self.results.get(timeout=0.5)
            except queue.Empty:
                if self.proc is not None and not self.proc.is_alive() and self.results.empty():
                    if self.busy and self.error is None:
                        self.error = "the preview process ended"
                    self.busy = False
                    self._report(None)
                    return
                continue
            if r.get("fatal"):
                self.error, self.fatal = r["error"], True
                self.ready.set()
                self._report(None)
                return
            if r.get("ready"):
                self.warmup_s = r["seconds"]
                self.ready.set()
                continue
            self.done += "error" not in r
            self.error = r.get("error")
            self._report(r)
            time.sleep(r.get("cpu_s", 0.0) * (1 / DUTY - 1))  # framesets due meanwhile are skipped
            self.busy = False

    def _report(self, r: dict | None) -> None:
        """LiveState.preview for the dashboard; preview_tiles for the recorder's --preview PNG."""
        p = dict(self.live.preview or {})
        p.update(
            done=self.done,
            skipped=self.skipped,
            every=self.every,
            error=self.error,
            frameset=p.get("frameset"),
            seconds=p.get("seconds", 0.0),
        )
        if r is not None and "mip" in r:
            mip = to_uint8(r["mip"][::-1], float(r["mip"].max()))  # z up
            render = to_uint8(r["render"], r["I_inf"])
            p.update(
                frameset=r["frameset"],
                seconds=r["seconds"],
                max_projection=png_data_url(mip),
                render=png_data_url(render),
                view=self.view,
            )
            self.live.preview_tiles = [mip, render]
        elif r is not None:
            p.update(frameset=r["frameset"], seconds=r["seconds"])
        self.live.preview = p

    def close(self, timeout: float = 5.0) -> str:
        """End the worker (a reconstruction still running after `timeout` s is abandoned); the summary line."""
        deadline = time.monotonic() + timeout
        try:
            self._handoff.put(None, timeout=timeout)
        except queue.Full:
            pass
        if self.proc is not None:
            self.proc.join(max(0.1, deadline - time.monotonic()))
            if self.proc.is_alive():
                self.proc.terminate()
                self.proc.join(5)
        for t in self._threads:
            t.join(max(0.1, deadline - time.monotonic()))
        return (
            f"live preview: {self.done} of {self.framesets} framesets reconstructed (1 in {self.every}), "
            f"{self.skipped} skipped while it was behind" + (f"; {self.error}" if self.error else "")
        )
