"""The live dashboard (pipeline.dashboard) in headless Chromium (Debian's, driven by playwright): a take of
test cameras (one drops frames, one saturates, one vanishes) shown live, stopped from the page; the token
off loopback; a second dashboard on a taken port; a folder that cannot be written; a browser that leaves."""

from __future__ import annotations

import io
import json
import shutil
import socket
import subprocess
import threading
import time
import urllib.error
import urllib.request

import h5py
import numpy as np
import pytest

from capture.base import CaptureTimeout, Frame
from capture.live import LiveState
from capture.recorder import Recorder, SyncConfig
from capture.recording import RecordingWriter
from pipeline.cli import main
from pipeline.dashboard import Dashboard, TakeStarter, check_folder
from recon.errors import OutputError, ResourceError

CHROMIUM = shutil.which("chromium")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install -y --no-install-recommends chromium)"
)
RATE = 40.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class TestCamera:
    """A free-running camera at RATE Hz: frame ids skip every `drop_every`-th (a camera dropping frames),
    `saturate` clips the left half of the image, `vanish_after` frames it stops delivering (unplugged)."""

    __test__ = False
    backend = "test"

    def __init__(self, name, drop_every=0, saturate=False, vanish_after=0):
        self.name, self.drop_every, self.saturate, self.vanish_after = name, drop_every, saturate, vanish_after
        self.id = self.n = 0
        self.next_t = 0.0

    def start(self):
        self.next_t = time.monotonic()

    def grab(self, timeout_s=1.0):
        if self.vanish_after and self.n >= self.vanish_after:
            time.sleep(timeout_s)
            raise CaptureTimeout("no frame")
        time.sleep(max(0.0, self.next_t - time.monotonic()))
        self.next_t += 1 / RATE
        self.id += 2 if self.drop_every and self.n and self.n % self.drop_every == 0 else 1
        self.n += 1
        img = np.full((96, 128), (self.id * 7) % 200, np.uint8)
        img[40:56, (self.id * 3) % 112 :][:, :16] = 250  # a moving bright square: the picture changes
        if self.saturate:
            img[:, :64] = 255
        return Frame(img, int(self.id * 1e9 / RATE), time.time_ns(), self.id)

    def counters(self):
        return {}

    def trigger(self):
        pass

    def stop(self):
        pass

    def close(self):
        pass


def run_take(tmp_path, live, cams):
    """Record `cams` free-run (up to 60 s) into tmp_path/take.h5 in a thread; returns (thread, result dict)."""
    sync = SyncConfig(mode="free-run", frame_rate_hz=RATE, lost_after_s=0.5)
    out: dict = {}

    def open_writer(shapes):
        return RecordingWriter(tmp_path / "take.h5", "", shapes)

    def run():
        out["summary"] = Recorder(cams, open_writer, sync, seconds=60, live=live).run()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t, out


@pytest.fixture
def browser():
    pw = pytest.importorskip("playwright.sync_api")
    with pw.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"], headless=True)
        yield b
        b.close()


def watch(page) -> list[str]:
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    return errors


def camera_text(page, name: str, selector: str) -> str:
    return page.inner_text(f"#cam-{name} {selector}")


@needs_chromium
def test_live_take_in_chromium(tmp_path, browser):
    """Images update, counters move with a dropping camera, a vanished camera is named, saturation warns,
    the stop button ends the take with a complete file; no console errors, no frame lost to the page."""
    log = io.StringIO()
    dash = Dashboard("testrig", port=free_port(), log=log).start()
    live = LiveState(meta={"take": str(tmp_path / "take.h5"), "sync": "free-run at 40 Hz"})
    dash.set_live(live)
    cams = [TestCamera("a", saturate=True), TestCamera("b", drop_every=5), TestCamera("c", vanish_after=30)]
    thread, result = run_take(tmp_path, live, cams)
    try:
        page = browser.new_page()
        errors = watch(page)
        page.goto(dash.url)
        page.wait_for_function(
            "window.firerig.updates() >= 2 && document.querySelector('#cam-a img').src", timeout=20000
        )
        first = page.get_attribute("#cam-a img", "src")
        dropped_1 = int(camera_text(page, "b", ".dropped"))
        page.wait_for_function(
            f"document.querySelector('#cam-a img').src !== {json.dumps(first)}", timeout=10000
        )  # images update
        page.wait_for_function(f"+document.querySelector('#cam-b .dropped').textContent > {dropped_1}", timeout=10000)
        page.wait_for_function("document.querySelector('#banner').textContent.includes('camera c lost')", timeout=10000)
        assert "LOST" in camera_text(page, "c", ".lostmsg")
        assert "clipping" in camera_text(page, "a", ".sat") and "clipping" not in camera_text(page, "b", ".sat")
        assert "fps" in camera_text(page, "a", ".fps")
        assert "disk free" in page.inner_text("#disk")
        page.click("#stop")
        thread.join(20)
        assert not thread.is_alive()
        page.wait_for_function("document.querySelector('#state').textContent.startsWith('done')", timeout=10000)
        assert errors == [], errors
    finally:
        live.request_stop()
        thread.join(20)
        dash.close()
    s = result["summary"]
    assert s.stopped == "stopped from the dashboard" and s.lost_cameras == ["c"]
    assert s.cameras["b"].counts.lost > 0 and s.cameras["a"].counts.dropped == 0
    assert all(r.counts.queue_drops == 0 for r in s.cameras.values())  # nothing lost to the page
    with h5py.File(tmp_path / "take.h5") as f:
        assert f.attrs["complete"] and f.attrs["stopped"] == "stopped from the dashboard"
        assert f["cameras/a/frames"].shape[0] == s.cameras["a"].written > 40
        assert f["framesets/index"].shape[0] == s.framesets > 0
    assert "browser 127.0.0.1 connected" in log.getvalue()


@needs_chromium
def test_browser_that_disconnects(tmp_path, browser):
    """A page closed mid-take: one line on the log; the recorder goes on and nothing is dropped."""
    log = io.StringIO()
    dash = Dashboard("testrig", port=free_port(), log=log).start()
    live = LiveState(meta={"take": str(tmp_path / "take.h5")})
    dash.set_live(live)
    thread, result = run_take(tmp_path, live, [TestCamera("a"), TestCamera("b")])
    try:
        page = browser.new_page()
        page.goto(dash.url)
        page.wait_for_function("window.firerig.updates() >= 2", timeout=20000)
        page.close()
        deadline = time.monotonic() + 10
        while "disconnected" not in log.getvalue() and time.monotonic() < deadline:
            time.sleep(0.05)
        written = live.snapshot()["cameras"]["a"]["written"]
        time.sleep(0.5)
        assert live.snapshot()["cameras"]["a"]["written"] > written  # still recording
    finally:
        live.request_stop()
        thread.join(20)
        dash.close()
    lines = [line for line in log.getvalue().splitlines() if "disconnected" in line]
    assert lines == ["dashboard: browser 127.0.0.1 disconnected"]
    assert result["summary"].dropped == 0 and result["summary"].stopped == "stopped from the dashboard"


def status_of(url: str, headers=None) -> int:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers or {}), timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


def test_token_needed_off_loopback():
    dash = Dashboard("r", host="0.0.0.0", port=free_port(), log=None).start()
    try:
        assert dash.token and len(dash.token) >= 16  # made up when none was given
        base = f"http://127.0.0.1:{dash.port}"
        for path in ("/", "/api/state", "/ws"):
            assert status_of(base + path) == 401
            assert status_of(base + path + "?token=wrong-token") == 403
        assert status_of(f"{base}/?token={dash.token}") == 200
        assert status_of(f"{base}/api/state", {"X-Firerig-Token": dash.token}) == 200
        assert status_of(f"{base}/api/state", {"X-Firerig-Token": "nope-nope"}) == 403
    finally:
        dash.close()
    dash = Dashboard("r", port=free_port(), log=None).start()  # loopback: no token
    try:
        assert dash.token is None and status_of(f"http://127.0.0.1:{dash.port}/api/state") == 200
    finally:
        dash.close()


def test_second_dashboard_on_the_same_port(capsys):
    port = free_port()
    dash = Dashboard("r", port=port, log=None).start()
    try:
        with pytest.raises(ResourceError, match=f"127.0.0.1:{port} is already in use"):
            Dashboard("r", port=port, log=None).start()
        assert main(["record", "rigs/sim-5cam.toml", "--frames", "1", "-o", "/tmp/never.h5", "--serve", str(port)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [
            f"firerig: error: dashboard: 127.0.0.1:{port} is already in use (another dashboard?); choose another --port"
        ]
    finally:
        dash.close()


def test_folder_that_cannot_be_written(tmp_path, capsys):
    with pytest.raises(OutputError, match="cannot be written there"):
        check_folder("/sys")
    assert main(["serve", "rigs/sim-5cam.toml", "--folder", str(tmp_path / "nope"), "--port", str(free_port())]) == 2
    assert "not a folder (it does not exist)" in capsys.readouterr().err
    # a folder that goes away after the dashboard started: the page's Start says why, one line
    d = tmp_path / "takes"
    d.mkdir()
    log = io.StringIO()
    dash = Dashboard(
        "r", port=free_port(), folder=d, start_take=TakeStarter("rigs/sim-5cam.toml", d, frames=1), log=log
    ).start()
    try:
        d.rmdir()
        req = urllib.request.Request(f"http://127.0.0.1:{dash.port}/api/start", method="POST")
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(req, timeout=10)
        assert e.value.code == 400
        assert log.getvalue().strip().splitlines() == [
            f"dashboard: could not start a take: --folder {d}: not a folder (it does not exist)"
        ]
    finally:
        dash.close()


SMALL = "rigs/sim-small.toml"


def start_cli(argv, ready: str):
    """Run `firerig ARGV` in a process of its own; wait for `ready` on its stderr. Returns (proc, lines)."""
    import os
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", *map(str, argv)],
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    lines: list[str] = []

    def read():
        for line in proc.stderr:
            lines.append(line.rstrip("\n"))

    threading.Thread(target=read, daemon=True).start()
    deadline = time.monotonic() + 60
    while not any(ready in line for line in lines) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert any(ready in line for line in lines), lines
    return proc, lines


@needs_chromium
def test_serve_starts_and_stops_takes(tmp_path, browser):
    """`firerig serve`: Start on the page records a take of the simulated rig into the folder, Stop ends it
    complete, the take and its report page are listed, the live preview shows; Ctrl-C ends the server."""
    import signal

    folder = tmp_path / "takes"
    folder.mkdir()
    port = free_port()
    assert main(["sim-models", SMALL, "-o", str(tmp_path / "models")]) == 0
    argv = ["serve", SMALL, "--folder", folder, "--port", port, "--live-recon", tmp_path / "models", "--live-every", 5]
    proc, lines = start_cli(argv, "dashboard of rig sim-small")
    try:
        page = browser.new_page()
        errors = watch(page)
        page.goto(f"http://127.0.0.1:{port}/")
        page.wait_for_function("window.firerig.updates() >= 1", timeout=20000)
        assert page.inner_text("#state") == "idle"
        page.click("#start")
        page.wait_for_function(
            "window.firerig.state.state === 'recording' && document.querySelector('#cam-cam2 img').src", timeout=30000
        )
        page.wait_for_function("+document.querySelector('#framesets').textContent.split(' ')[1] >= 10", timeout=30000)
        assert "sync software at 20 Hz" in page.inner_text("#sync")
        page.wait_for_selector("#pvmax:not([hidden])", timeout=60000)  # the live reconstruction preview
        page.wait_for_selector("#pvrender:not([hidden])", timeout=10000)
        assert "1 frameset in 5" in page.inner_text("#pvinfo")
        page.click("#stop")
        page.wait_for_function(
            "document.querySelector('#messages').textContent.includes('stopped: stopped')", timeout=30000
        )
        takes = list(folder.glob("take-*.h5"))
        assert len(takes) == 1
        (folder / f"{takes[0].stem}.html").write_text("<html><body>report</body></html>")
        page.wait_for_function(
            f"document.querySelector('#takes').textContent.includes('{takes[0].stem}.html')", timeout=10000
        )
        assert errors == [], errors
        page.click(f"text={takes[0].stem}.html")  # served from the folder (this page has no favicon: a 404)
        page.wait_for_function("document.body.textContent === 'report'", timeout=10000)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(60)
        except subprocess.TimeoutExpired:  # say what it printed, and leave no server behind
            proc.kill()
            raise AssertionError("serve did not end within 60 s of SIGINT:\n" + "\n".join(lines)) from None
        assert rc == 0, "\n".join(lines)
    with h5py.File(takes[0]) as f:
        assert f.attrs["complete"] and f.attrs["stopped"] == "stopped from the dashboard"
        n = f["framesets/index"].shape[0]
        assert n >= 10 and all(f[f"cameras/cam{i}/frames"].shape[0] >= n for i in range(3))


def test_record_serve_stop_over_http(tmp_path):
    """`firerig record --serve PORT`: the dashboard's stop (POST /api/stop) ends the take, exit 0, file complete."""
    port = free_port()
    out = tmp_path / "take.h5"
    proc, lines = start_cli(["record", SMALL, "--seconds", 120, "-o", out, "--serve", port], "dashboard at")
    try:
        deadline = time.monotonic() + 30
        state: dict = {}
        while state.get("framesets", 0) < 5 and time.monotonic() < deadline:
            time.sleep(0.2)
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/state", timeout=10) as r:
                state = json.load(r)
        assert state["state"] == "recording" and state["meta"]["rig"] == "sim-small"
        req = urllib.request.Request(f"http://127.0.0.1:{port}/api/stop", method="POST")
        with urllib.request.urlopen(req, timeout=10) as r:
            assert json.load(r) == {"ok": True}
        assert proc.wait(60) == 0, "\n".join(lines)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert any("stopped: stopped from the dashboard" in line for line in lines), lines
    with h5py.File(out) as f:
        assert f.attrs["complete"] and f["framesets/index"].shape[0] >= 5
