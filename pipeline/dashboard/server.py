"""The dashboard: an aiohttp web server (WebSocket push) showing a take live from capture.live.LiveState.

    GET  /             the page (page.html): cameras, histograms, counters, disk, preview, takes
    GET  /ws           WebSocket: the state as JSON, pushed every 0.25 s while it changes
    GET  /api/state    the same state once (JSON, without images)
    POST /api/start    start a take (when the dashboard was given a take starter: `firerig serve`)
    POST /api/stop     stop the take being recorded (the file is closed complete)
    GET  /takes/NAME   a report page (.html) or picture (.png) of the take folder

Every request carries the token (``?token=`` or the ``X-Firerig-Token`` header) when one is set; one is
required for any address other than loopback. The page's state is built from the recorder's published
snapshot in the server's own thread (images encoded once per snapshot for every browser); nothing here
waits on the recorder or blocks it.
"""

from __future__ import annotations

import asyncio
import base64
import errno
import hmac
import io
import ipaddress
import json
import pathlib
import secrets
import shutil
import sys
import threading
import time

import numpy as np
from aiohttp import WSMsgType, web

from capture.live import LiveState
from recon.errors import OptionError, ResourceError

PAGE = pathlib.Path(__file__).with_name("page.html")
PUSH_S = 0.25
HIST_BINS = 64
FPS_WINDOW_S = 2.0
SATURATION_WARN = 0.01  # fraction of saturated pixels that turns the camera's warning on


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and 'localhost'."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bind(host: str, port: int, token: str | None) -> str | None:
    """The token to require: None on loopback without one; on any other address the given one or a new one."""
    if not 0 < port < 65536:
        raise OptionError(f"--port {port}: must be 1..65535")
    if token is not None and len(token) < 8:
        raise OptionError("--token: use at least 8 characters")
    if token is None and not is_loopback(host):
        return secrets.token_urlsafe(18)
    return token


def image_data_url(img: np.ndarray, full_scale: float) -> str:
    """A grey thumbnail (h, w) as a JPEG data URL (8 bits: 16-bit images scaled by their full scale)."""
    from PIL import Image

    a = img if img.dtype == np.uint8 else np.clip(img.astype(np.float32) * (255.0 / full_scale), 0, 255)
    buf = io.BytesIO()
    Image.fromarray(a.astype(np.uint8)).save(buf, format="JPEG", quality=80)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode()


def png_data_url(rgb_or_grey: np.ndarray) -> str:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb_or_grey).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


class StateBuilder:
    """Turns LiveState snapshots into the page's JSON: fps from successive snapshots, histograms, the
    saturated fraction, disk space and time left; images encoded once per snapshot."""

    def __init__(self, saturation_warn: float = SATURATION_WARN):
        self.saturation_warn = saturation_warn
        self._history: dict[str, list[tuple[float, int]]] = {}
        self._cache: tuple | None = None

    def camera(self, name: str, c: dict, t: float) -> dict:
        """One camera's entry: counters, fps (frames written over the last FPS_WINDOW_S), histogram (log
        counts, normalized), saturated fraction."""
        h = [(t0, n0) for t0, n0 in self._history.get(name, []) if t - t0 <= FPS_WINDOW_S and t0 < t]
        self._history[name] = h + [(t, c["written"])]
        out = {k: c[k] for k in ("written", "counts", "lost", "queue", "size")}
        out["fps"] = (c["written"] - h[0][1]) / (t - h[0][0]) if h else 0.0
        out["dropped"] = sum(c["counts"][k] for k in ("lost", "incomplete", "timestamp_gaps", "queue_drops"))
        img = c.get("image")
        if img is not None:
            fs = c["full_scale"] or 255.0
            q = img.astype(np.uint32) * HIST_BINS // int(fs + 1)  # bincount: ~10x faster than np.histogram
            hist = np.bincount(q.ravel(), minlength=HIST_BINS)[:HIST_BINS]
            sat = float(np.count_nonzero(img >= fs) / img.size)
            out.update(
                histogram=(np.log1p(hist) / max(np.log1p(hist.max()), 1e-9)).round(3).tolist(),
                saturated=sat,
                saturation_warning=sat > self.saturation_warn,
                image=image_data_url(img, fs),
            )
        return out

    def build(self, live: LiveState | None, with_images: bool = True) -> dict:
        """The state JSON of `live` (None: no take yet)."""
        if live is None:
            return {"state": "idle", "meta": {}}
        snap = live.snapshot()
        if snap is None:
            return {"state": "starting", "meta": live.meta}
        key = (id(live), live.version, with_images)
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        cams = {n: self.camera(n, c, snap["t"]) for n, c in snap["cameras"].items()}
        if not with_images:
            for c in cams.values():
                c.pop("image", None)
        out = {k: snap[k] for k in ("state", "t", "framesets", "incomplete", "missing", "bytes", "saved")}
        out.update(
            cameras=cams,
            meta=live.meta,
            stopped=snap["stopped"],
            summary=snap["summary"],
            message=snap["message"],
            rate_bps=snap["bytes"] / max(snap["t"], 1e-9),
            preview=live.preview,
        )
        take = live.meta.get("take")
        if take:
            d = pathlib.Path(take).absolute().parent
            free = shutil.disk_usage(d).free if d.is_dir() else 0
            out.update(disk_free=free, seconds_left=free / out["rate_bps"] if out["rate_bps"] > 0 else None)
        self._cache = (key, out)
        return out


class Dashboard:
    """The web server of one rig, in a thread of its own (start() binds, or raises ResourceError).

    live: the take being shown (set_live for the next one). start_take: optional callable(dashboard) that
    starts a take and returns its LiveState (`firerig serve`); folder: where takes and their reports are.
    """

    def __init__(
        self,
        rig_name: str,
        host: str = "127.0.0.1",
        port: int = 8470,
        token: str | None = None,
        *,
        folder=None,
        start_take=None,
        saturation_warn: float = SATURATION_WARN,
        log=sys.stderr,
    ):
        self.rig_name, self.host, self.port = rig_name, host, port
        self.token = check_bind(host, port, token)
        self.folder = pathlib.Path(folder) if folder is not None else None
        self.start_take, self.log = start_take, log
        self.live: LiveState | None = None
        self.builder = StateBuilder(saturation_warn)
        self.messages: list[str] = []
        self.browsers = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._runner: web.AppRunner | None = None
        self._lock = threading.Lock()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    def say(self, line: str) -> None:
        """One line on the log and in the page's message list."""
        self.messages = (self.messages + [f"{time.strftime('%H:%M:%S')} {line}"])[-50:]
        if self.log is not None:
            print(f"dashboard: {line}", file=self.log, flush=True)

    def set_live(self, live: LiveState | None) -> None:
        self.live = live

    # -- requests --------------------------------------------------------------------------------------
    @web.middleware
    async def _auth(self, request: web.Request, handler):
        if self.token is not None:
            given = request.query.get("token") or request.headers.get("X-Firerig-Token")
            if not given:
                return web.Response(status=401, text="firerig dashboard: this address needs ?token=...\n")
            if not hmac.compare_digest(given.encode(), self.token.encode()):
                return web.Response(status=403, text="firerig dashboard: wrong token\n")
        return await handler(request)

    async def _page(self, request):
        html = (
            PAGE.read_text()
            .replace("{{RIG}}", self.rig_name)
            .replace("{{CAN_START}}", str(bool(self.start_take)).lower())
        )
        return web.Response(text=html, content_type="text/html")

    def _state(self, with_images: bool) -> dict:
        with self._lock:  # one builder for every browser (fps from successive snapshots)
            out = dict(self.builder.build(self.live, with_images))
        out.update(rig=self.rig_name, messages=self.messages, takes=self.takes(), can_start=bool(self.start_take))
        return out

    async def _api_state(self, request):
        loop = asyncio.get_running_loop()
        return web.json_response(await loop.run_in_executor(None, self._state, False))

    async def _api_stop(self, request):
        live = self.live
        if live is None or (live.snapshot() or {}).get("state") == "done":
            return web.json_response({"ok": False, "error": "no take is being recorded"}, status=409)
        live.request_stop()
        self.say(f"stop requested for {live.meta.get('take', 'the take')}")
        return web.json_response({"ok": True})

    async def _api_start(self, request):
        if self.start_take is None:
            return web.json_response(
                {"ok": False, "error": "this dashboard only shows a take (record --serve)"}, status=409
            )
        if (
            self.live is not None
            and (self.live.snapshot() or {}).get("state") != "done"
            and not self.live.meta.get("ended")
        ):
            return web.json_response({"ok": False, "error": "a take is already being recorded"}, status=409)
        try:
            live = self.start_take(self)
        except Exception as e:  # the take's own check (an unwritable folder...): one line on the page
            self.say(f"could not start a take: {' '.join(str(e).split())}")
            return web.json_response({"ok": False, "error": str(e)}, status=400)
        self.set_live(live)
        self.say(f"take started: {live.meta.get('take')}")
        return web.json_response({"ok": True, "take": live.meta.get("take")})

    async def _take_file(self, request):
        name = request.match_info["name"]
        if self.folder is None or "/" in name or name.startswith(".") or not name.endswith((".html", ".png")):
            raise web.HTTPNotFound()
        p = self.folder / name
        if not p.is_file():
            raise web.HTTPNotFound()
        return web.FileResponse(p)

    async def _ws(self, request):
        ws = web.WebSocketResponse(heartbeat=10)
        await ws.prepare(request)
        peer = request.remote or "?"
        self.browsers += 1
        self.say(f"browser {peer} connected")
        loop = asyncio.get_running_loop()
        sender = asyncio.ensure_future(self._push(ws, loop))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT and msg.data == "ping":
                    await ws.send_str('{"pong":true}')
        finally:
            sender.cancel()
            self.browsers -= 1
            self.say(f"browser {peer} disconnected")
        return ws

    async def _push(self, ws: web.WebSocketResponse, loop) -> None:
        last = None
        try:
            while not ws.closed:
                state = await loop.run_in_executor(None, self._state, True)
                key = (state.get("t"), state.get("state"), len(self.messages), json.dumps(state.get("takes")))
                if key != last:
                    await ws.send_str(json.dumps(state))
                    last = key
                await asyncio.sleep(PUSH_S)
        except (ConnectionResetError, RuntimeError, asyncio.CancelledError):
            return  # the browser went away: _ws says so

    def takes(self) -> list[dict]:
        """The takes of the folder (newest first): name, size, and the report pages beside them."""
        if self.folder is None or not self.folder.is_dir():
            return []
        pages = sorted(p.name for p in self.folder.glob("*.html"))
        out = []
        for p in sorted(self.folder.glob("*.h5"), key=lambda p: p.stat().st_mtime, reverse=True)[:100]:
            out.append(
                {"name": p.name, "bytes": p.stat().st_size, "reports": [h for h in pages if h.startswith(p.stem)]}
            )
        return out

    # -- the server thread -----------------------------------------------------------------------------
    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._auth])
        app.add_routes(
            [
                web.get("/", self._page),
                web.get("/ws", self._ws),
                web.get("/api/state", self._api_state),
                web.post("/api/stop", self._api_stop),
                web.post("/api/start", self._api_start),
                web.get("/takes/{name}", self._take_file),
            ]
        )
        return app

    def start(self) -> Dashboard:
        """Bind and serve in a daemon thread; ResourceError when the address is taken or cannot be bound."""
        ready: dict = {}
        started = threading.Event()

        def run():
            loop = asyncio.new_event_loop()
            self._loop = loop
            asyncio.set_event_loop(loop)
            try:
                self._runner = web.AppRunner(self.app(), handle_signals=False, access_log=None)
                loop.run_until_complete(self._runner.setup())
                loop.run_until_complete(web.TCPSite(self._runner, self.host, self.port, reuse_address=False).start())
            except OSError as e:
                ready["error"] = e
                started.set()
                return
            started.set()
            loop.run_forever()
            loop.run_until_complete(self._runner.cleanup())
            loop.close()

        self._thread = threading.Thread(target=run, name="dashboard", daemon=True)
        self._thread.start()
        started.wait(30)
        if (e := ready.get("error")) is not None:
            if e.errno == errno.EADDRINUSE:
                raise ResourceError(
                    f"dashboard: {self.host}:{self.port} is already in use (another dashboard?); choose another --port"
                ) from None
            raise ResourceError(f"dashboard: cannot serve on {self.host}:{self.port} ({e.strerror or e})") from None
        return self

    def close(self) -> None:
        """Stop serving (open pages lose their connection)."""
        if self._loop is not None and self._thread is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(10)
