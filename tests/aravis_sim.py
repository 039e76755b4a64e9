"""Shared helpers for tests against arv-fake-gv-camera-0.8 simulators on loopback (skips without them).

simulators(n, *args): a context manager yielding n running simulators (bench.capture); the
module-scoped `sims` fixture holds three; streaming(sim, settings) yields a started AravisCamera.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import struct

import pytest

from bench.capture import FAKE_GV_CAMERA, fake_gige_cameras, fake_rig_text, port_free  # noqa: F401
from capture.aravis import AravisCamera, _aravis, gige_frame_gap  # noqa: F401 (imports without Aravis too)
from capture.base import CameraSettings, CaptureError


def _missing() -> str | None:
    """Why the simulators cannot run here, or None."""
    try:
        _aravis()
    except CaptureError as e:  # pragma: no cover - machines without Aravis
        return str(e)
    if shutil.which(FAKE_GV_CAMERA) is None or shutil.which("ip") is None or os.geteuid() != 0:  # pragma: no cover
        return "needs arv-fake-gv-camera-0.8, iproute2 and root (loopback addresses)"
    return None


MISSING = _missing()
# tests that need the simulators skip, saying why; the pure-logic tests of the same modules run everywhere
needs_sims = pytest.mark.skipif(MISSING is not None, reason=MISSING or "")


@contextlib.contextmanager
def simulators(n: int, *args, **kwargs):
    """n running simulators (bench.capture.fake_gige_cameras); skips the calling test where they cannot run."""
    if MISSING is not None:
        pytest.skip(MISSING)
    with fake_gige_cameras(n, *args, **kwargs) as sims:
        yield sims


@pytest.fixture(scope="module")
def sims():
    with simulators(3) as s:
        yield s


@contextlib.contextmanager
def streaming(sim_or_address, settings: CameraSettings, **options):
    cam = AravisCamera("cam", getattr(sim_or_address, "address", sim_or_address), **options)
    cam.open()
    try:
        cam.configure(settings)
        cam.start()
        yield cam
    finally:
        cam.close()


def gvcp_read_memory(host: str, address: int, count: int, timeout_s: float = 2.0) -> bytes:
    """`count` bytes of a GigE Vision device's memory from `address`: GVCP READMEM_CMD (0x0084) on UDP 3956,
    up to 512 bytes a request (reads need no control privilege, so an open AravisCamera may hold it)."""
    out = b""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        for req_id in range(1, 0xFFFF):
            if len(out) >= count:
                return out[:count]
            n = min(512, -(-(count - len(out)) // 4) * 4)  # whole 32-bit words
            s.sendto(struct.pack(">BBHHHIHH", 0x42, 1, 0x84, 8, req_id, address + len(out), 0, n), (host, 3956))
            ack = s.recv(12 + n)
            status, answer, _, ack_id = struct.unpack(">HHHH", ack[:8])
            if status or answer != 0x85 or ack_id != req_id:
                raise CaptureError(f"{host}: READMEM at {address + len(out):#x} answered status {status:#x}")
            out += ack[12:]
    raise CaptureError(f"{host}: READMEM of {count} bytes did not finish")
