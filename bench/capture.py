"""capture: the recorder against a bare Aravis streaming loop and the disk's raw write speed, same run.

N arv-fake-gv-camera-0.8 simulators stream free-run over loopback (each on its own 127.0.0.x, which needs
root). Phase 1 grabs and discards in one thread per camera (what Aravis delivers); phase 2 records the same
cameras for the same time with capture.recorder (what the recorder delivers and writes, then fsync);
phase 3 records again with the live operation on: the dashboard (pipeline.dashboard on a free loopback port,
with a WebSocket client reading every state push, as a page does) and the live reconstruction preview
(`--live-recon`, 1 frameset in --live-every, with models of cameras looking at the rig's volume: the
simulators' test pattern is no flame, but the work is the same); phase 4 writes the same number of bytes
sequentially with fsync (the disk). Ratios: recorder fps / bare fps and live recorder fps / bare fps
(target >= 0.98 each, no complete buffer lost) and recorder MB/s / raw MB/s.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import os
import random
import shutil
import socket
import subprocess
import tempfile
import threading
import time

from recon.errors import ResourceError

FAKE_GV_CAMERA = "arv-fake-gv-camera-0.8"


@dataclasses.dataclass
class FakeCamera:
    address: str
    serial: str
    proc: subprocess.Popen


def port_free(address: str) -> bool:
    """True while nothing listens on address:3956 (GVCP)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((address, 3956))
            return True
        except OSError:
            return False


def _lo_addresses() -> set[str]:
    out = subprocess.run(["ip", "-o", "-4", "addr", "show", "dev", "lo"], capture_output=True, text=True).stdout
    return {line.split()[3].split("/")[0] for line in out.splitlines()}


@contextlib.contextmanager
def fake_gige_cameras(n: int, *args: str):
    """Start n simulators on free 127.0.0.x addresses (added to lo, removed afterwards); wait until they
    listen; kill them afterwards. Yields [FakeCamera]."""
    exe = shutil.which(FAKE_GV_CAMERA)
    if exe is None:
        raise ResourceError(f"{FAKE_GV_CAMERA} is not installed (Debian: aravis-tools)")
    sims: list[FakeCamera] = []
    added: list[str] = []
    candidates = [f"127.0.0.{i}" for i in range(100, 200)]
    random.shuffle(candidates)  # several runs on one machine rarely pick the same
    try:
        for address in candidates:
            if len(sims) == n:
                break
            if not port_free(address):
                continue
            if address not in _lo_addresses():
                subprocess.run(["ip", "addr", "add", f"{address}/32", "dev", "lo"], check=True)
                added.append(address)
            serial = f"FR{os.getpid() % 10000:04d}{address.rsplit('.', 1)[1]}"
            proc = subprocess.Popen(
                [exe, "-i", address, "-s", serial, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
            )
            sims.append(FakeCamera(address, serial, proc))
        deadline = time.monotonic() + 10
        for sim in sims:
            while port_free(sim.address):
                if sim.proc.poll() is not None:
                    raise ResourceError(f"simulator on {sim.address} exited ({sim.proc.returncode})")
                if time.monotonic() > deadline:
                    raise ResourceError(f"simulator on {sim.address} does not listen")
                time.sleep(0.02)
        yield sims
    finally:
        for sim in sims:
            sim.proc.kill()
            sim.proc.wait()
        for address in added:
            subprocess.run(["ip", "addr", "del", f"{address}/32", "dev", "lo"], check=False)


def fake_rig_text(
    sims,
    mode: str = "software",
    rate_hz: float = 20.0,
    roi=(0, 0, 128, 96),
    pixel_format: str = "Mono8",
    extra: str = "",
) -> str:
    """A rig file for the simulators (like rigs/aravis-fake-3cam.toml, at their addresses)."""
    cams = "".join(f'\n[[cameras]]\nname = "cam{i}"\naddress = "{s.address}"\n' for i, s in enumerate(sims))
    return (
        f'name = "fake-{len(sims)}cam"\n[sync]\nmode = "{mode}"\nframe_rate_hz = {rate_hz}\n{extra}\n'
        "[volume]\nmin = [-0.1, -0.1, 0.0]\nmax = [0.1, 0.1, 0.3]\n"
        f'[camera_defaults]\nbackend = "aravis"\npixel_format = "{pixel_format}"\nroi = {list(roi)}\n'
        f"n_buffers = 32\n{cams}"
    )


def add_arguments(p) -> None:
    p.add_argument("--cameras", type=int, default=3, help="simulated GigE cameras (default 3)")
    p.add_argument("--seconds", type=float, default=5.0, help="duration of each phase (default 5)")
    p.add_argument("--size", default="512x512", help="WIDTHxHEIGHT of the ROI (default 512x512)")
    p.add_argument("--rate", type=float, default=100.0, help="free-run frame rate per camera (default 100)")
    p.add_argument("--compress", default="none", help="recorder compression (none, lz4, zstd, gzip)")
    p.add_argument("--dir", default=None, help="folder for the recording and the raw-write file (default: a temp dir)")
    p.add_argument("--out", default=None, help="CSV file for the table")
    p.add_argument("--live-every", type=int, default=10, help="live phase: preview 1 frameset in N (default 10)")
    p.add_argument("--no-live", action="store_true", help="leave out the phase with the dashboard and preview")


def _bare(sims, settings, seconds: float) -> dict:
    """Grab and discard in one thread per camera: what Aravis delivers (frames, bytes, drop counts)."""
    from capture.aravis import AravisCamera
    from capture.base import CaptureTimeout
    from capture.sync import DropDetector

    cams = [AravisCamera(f"cam{i}", s.address, n_buffers=32) for i, s in enumerate(sims)]
    detectors = [DropDetector("aravis", 1e9 / settings.frame_rate_hz) for _ in cams]
    nbytes = [0] * len(cams)
    stop = threading.Event()

    def loop(i):
        while not stop.is_set():
            try:
                f = cams[i].grab(0.2)
            except CaptureTimeout:
                continue
            detectors[i].add(f)
            nbytes[i] += f.image.nbytes

    with contextlib.ExitStack() as stack:
        for cam in cams:
            stack.callback(cam.close)
            cam.open()
            cam.configure(settings)
        for cam in cams:
            cam.start()
        threads = [threading.Thread(target=loop, args=(i,), daemon=True) for i in range(len(cams))]
        t0 = time.monotonic()
        for t in threads:
            t.start()
        time.sleep(seconds)
        stop.set()
        for t in threads:
            t.join()
        elapsed = time.monotonic() - t0
    return {**_counts([d.counts for d in detectors]), "seconds": elapsed, "bytes": sum(nbytes)}


def _counts(counts) -> dict:
    """frames, ok, incomplete, lost (complete buffers: frame-id gaps and queue drops), skipped (timestamps)."""
    frames, incomplete = sum(c.frames for c in counts), sum(c.incomplete for c in counts)
    return {
        "frames": frames,
        "ok": frames - incomplete,
        "incomplete": incomplete,
        "lost": sum(c.lost + c.queue_drops for c in counts),
        "skipped": sum(c.timestamp_gaps for c in counts),
    }


def _models_for(sims, roi, folder: str) -> str:
    """Camera models for the live preview: the rig's cameras on a quarter circle 1 m from its volume."""
    from capture.rig import parse_rig
    from capture.simrig import sim_camera_models

    w, h = roi[2], roi[3]
    cams = "".join(
        f'[[cameras]]\nname = "cam{i}"\nazimuth_deg = {90.0 * i / max(len(sims) - 1, 1)}\n' for i in range(len(sims))
    )
    text = (
        'name = "bench-models"\n[sync]\nmode = "software"\n[scene]\npreset = "plume"\n'
        "[volume]\nmin = [-0.1, -0.1, 0.0]\nmax = [0.1, 0.1, 0.3]\n[camera_defaults]\n"
        f'backend = "sim"\ndistance_m = 1.0\nheight_m = 0.15\nlook_at = [0.0, 0.0, 0.15]\nfocal_px = {1.5 * w}\n'
        f"size = [{w}, {h}]\n{cams}"
    )
    os.makedirs(folder, exist_ok=True)
    for name, m in sim_camera_models(parse_rig(text, "bench-models")).items():
        m.write(os.path.join(folder, f"{name}.cameramodel"))
    return folder


READER = """
import asyncio, signal, sys
import aiohttp

async def main(url):
    got, stop = [0, 0], asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    async with aiohttp.ClientSession() as session, session.ws_connect(url) as ws:
        print("connected", flush=True)
        while not stop.is_set():
            try:
                msg = await ws.receive(timeout=0.2)
            except TimeoutError:
                continue
            if msg.type != aiohttp.WSMsgType.TEXT:
                break
            got[0] += 1
            got[1] += len(msg.data)
    print(got[0], got[1], flush=True)

asyncio.run(main(sys.argv[1]))
"""


@contextlib.contextmanager
def _dashboard_with_a_reader(rig_name: str):
    """A dashboard on a free loopback port and, in a process of its own (as a browser is), a WebSocket client
    reading every push; yields (LiveState, counts), counts filled in when the context ends."""
    import sys

    from capture.live import LiveState
    from pipeline.dashboard import Dashboard

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    dash = Dashboard(rig_name, port=port, log=None).start()
    live = LiveState(meta={})
    dash.set_live(live)
    got = {"messages": 0, "bytes": 0}
    reader = subprocess.Popen(
        [sys.executable, "-c", READER, f"http://127.0.0.1:{port}/ws"], stdout=subprocess.PIPE, text=True
    )
    try:
        assert reader.stdout is not None
        if reader.stdout.readline().strip() != "connected":
            raise ResourceError("bench capture: the dashboard's WebSocket reader did not connect")
        yield live, got
    finally:
        reader.terminate()
        out = reader.communicate(timeout=10)[0].split()
        if len(out) == 2:
            got.update(messages=int(out[0]), bytes=int(out[1]))
        dash.close()


def _recorder(sims, roi, rate, seconds, path, compress, live_every: int = 0) -> dict:
    """Record free-run for `seconds`; live_every > 0: with the dashboard (and a reader) and the live preview."""
    from pipeline.record import record

    rig = os.path.join(os.path.dirname(path), "bench-rig.toml")
    with open(rig, "w") as f:
        f.write(fake_rig_text(sims, mode="free-run", rate_hz=rate, roi=roi, extra="ptp = false"))
    extra: dict = {}
    if live_every:
        models = _models_for(sims, roi, os.path.join(os.path.dirname(path), "bench-models"))
        with _dashboard_with_a_reader(f"fake-{len(sims)}cam") as (live, got):
            s = record(
                rig,
                path,
                seconds=seconds,
                compress=compress,
                quiet=True,
                live=live,
                live_recon=models,
                live_every=live_every,
            )
        p = live.preview or {}
        extra = {
            "pushes": got["messages"],
            "push_mb": got["bytes"] / 1e6,
            "previews": p.get("done", 0),
            "preview_skipped": p.get("skipped", 0),
            "preview_error": p.get("error"),
        }
    else:
        s = record(rig, path, seconds=seconds, compress=compress, quiet=True)
    t0 = time.monotonic()
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    written = sum(r.written for r in s.cameras.values())
    incomplete = sum(r.counts.incomplete for r in s.cameras.values())
    return {
        **_counts([r.counts for r in s.cameras.values()]),
        "ok": written - incomplete,
        "seconds": s.seconds,
        "bytes": s.bytes_written,
        "write_seconds": s.seconds + time.monotonic() - t0,
        "file_bytes": os.path.getsize(path),
        "framesets": s.framesets,
        "missing": s.missing_frames,
        **extra,
    }


def _raw_write(path, nbytes: int) -> dict:
    """Sequential 1 MiB writes of nbytes, then fsync: the disk's raw speed."""
    block = os.urandom(1 << 20)
    t0 = time.monotonic()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        for _ in range(max(1, -(-nbytes // len(block)))):
            os.write(fd, block)
        os.fsync(fd)
    finally:
        os.close(fd)
        elapsed = time.monotonic() - t0
        os.remove(path)
    return {"bytes": max(1, -(-nbytes // len(block))) * len(block), "seconds": elapsed}


def run(args) -> int:
    from capture.base import CameraSettings

    w, h = (int(v) for v in args.size.lower().split("x"))
    roi = (0, 0, w, h)
    settings = CameraSettings(roi=roi, pixel_format="Mono8", frame_rate_hz=args.rate)
    with tempfile.TemporaryDirectory(dir=args.dir) as d, fake_gige_cameras(args.cameras) as sims:
        bare = _bare(sims, settings, args.seconds)
        rec = _recorder(sims, roi, args.rate, args.seconds, os.path.join(d, "bench-take.h5"), args.compress)
        live = None
        if not args.no_live:
            path = os.path.join(d, "bench-live.h5")
            live = _recorder(sims, roi, args.rate, args.seconds, path, args.compress, args.live_every)
        raw = _raw_write(os.path.join(d, "raw.bin"), rec["file_bytes"])
    bare_fps, rec_fps = bare["ok"] / bare["seconds"], rec["ok"] / rec["seconds"]
    rec_mb_s, raw_mb_s = rec["file_bytes"] / 1e6 / rec["write_seconds"], raw["bytes"] / 1e6 / raw["seconds"]
    rows = [
        ("bare Aravis loop", bare_fps, bare["bytes"] / 1e6 / bare["seconds"], bare, ""),
        ("recorder", rec_fps, rec_mb_s, rec, f"{rec_fps / bare_fps:.3f} of bare fps"),
        ("raw write + fsync", float("nan"), raw_mb_s, {}, f"recorder {rec_mb_s / raw_mb_s:.3f} of raw MB/s"),
    ]
    live_fps = float("nan")
    if live is not None:
        live_fps = live["ok"] / live["seconds"]
        live_mb_s = live["file_bytes"] / 1e6 / live["write_seconds"]
        rows.insert(2, ("recorder + live", live_fps, live_mb_s, live, f"{live_fps / bare_fps:.3f} of bare fps"))
    print(
        f"bench capture: {args.cameras} simulated GigE cameras, {w}x{h} Mono8 at {args.rate:g} Hz, "
        f"{args.seconds:g} s per phase, compression {args.compress}"
    )
    cols = ("incomplete", "lost", "skipped")
    print(f"{'phase':<20} {'fps (all cams)':>15} {'MB/s':>9} {'incomplete':>11} {'lost':>6} {'skipped':>8}  ratio")
    for name, fps, mb_s, c, ratio in rows:
        print(
            f"{name:<20} {fps:>15.1f} {mb_s:>9.1f} "
            + " ".join(f"{c.get(k, 0):>{len(k) if k != 'lost' else 6}d}" for k in cols)
            + f"  {ratio}"
        )
    ok = rec_fps >= 0.98 * bare_fps and rec["lost"] == 0
    print(
        f"recorder/bare fps {rec_fps / bare_fps:.3f} (target >= 0.98), complete buffers lost {rec['lost']} "
        f"(skipped: slots the simulators' own timestamps skip), framesets {rec['framesets']} "
        f"({rec['missing']} frames missing): {'PASS' if ok else 'FAIL'}"
    )
    if live is not None:
        live_ok = live_fps >= 0.98 * bare_fps and live["lost"] == 0
        ok = ok and live_ok
        print(
            f"recorder + dashboard + preview/bare fps {live_fps / bare_fps:.3f} (target >= 0.98), complete buffers "
            f"lost {live['lost']}, framesets {live['framesets']}; dashboard pushes {live['pushes']} "
            f"({live['push_mb']:.1f} MB); previews {live['previews']} (1 in {args.live_every}), skipped "
            f"{live['preview_skipped']}"
            + (f", error: {live['preview_error']}" if live["preview_error"] else "")
            + f": {'PASS' if live_ok else 'FAIL'}"
        )
    if args.out:
        with open(args.out, "w", newline="") as f:
            wr = csv.writer(f)
            wr.writerow(["phase", "cameras", "width", "height", "rate_hz", "seconds", "fps", "mb_s", *cols, "ratio"])
            ratios = [1.0, rec_fps / bare_fps] + ([live_fps / bare_fps] if live else []) + [rec_mb_s / raw_mb_s]
            for (name, fps, mb_s, c, _), ratio in zip(rows, ratios):
                wr.writerow(
                    [
                        name,
                        args.cameras,
                        w,
                        h,
                        args.rate,
                        args.seconds,
                        f"{fps:.2f}",
                        f"{mb_s:.2f}",
                        *(c.get(k, 0) for k in cols),
                        f"{ratio:.4f}",
                    ]
                )
    return 0 if ok else 1
