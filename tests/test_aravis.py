"""AravisCamera against real arv-fake-gv-camera-0.8 simulators speaking GVCP/GVSP on loopback.

Each simulator gets its own 127.0.0.x address (added to lo for the test and removed afterwards) and serial.
The simulator honours software trigger (it polls for triggers at 25 Hz), TriggerSource Line0 (never fires),
PixelFormat Mono8/Mono16/RGB8/Bayer*8, and loses packets on request (-r, per thousand).
"""

from __future__ import annotations

import contextlib
import io
import os
import time

import numpy as np
import pytest

from capture.base import CameraSettings, CaptureError, CaptureTimeout
from tests import aravis_sim
from tests.aravis_sim import (
    AravisCamera,
    _aravis,
    fake_rig_text,
    gige_frame_gap,
    gvcp_read_memory,
    port_free,
    simulators,
    streaming,
)

sims = aravis_sim.sims  # the module-scoped pytest fixture, bound here so the tests below can request it


def _gaps(frames):
    return [gige_frame_gap(a.frame_id, b.frame_id) for a, b in zip(frames, frames[1:])]


def test_gige_frame_gap_wraps_at_65535():
    assert gige_frame_gap(65534, 65535) == 1 and gige_frame_gap(65535, 1) == 1 and gige_frame_gap(65534, 2) == 3
    assert gige_frame_gap(7, 9) == 2 and gige_frame_gap(70000, 70002) == 2  # extended ids do not wrap


def test_open_by_address_serial_and_device_id(sims):
    a, b, c = sims
    Aravis = _aravis()
    for key, sim in ((a.address, a), (b.serial, b), (f"Aravis-Fake-{c.serial}", c)):
        cam = AravisCamera("x", key)
        cam.open()
        info = cam.device_info()
        cam.close()
        cam.close()  # twice is fine
        assert (info["serial"], info["address"], info["model"]) == (sim.serial, sim.address, "Fake")
    assert Aravis.get_n_devices() >= 3  # discovery ran for the serial lookup


def test_software_trigger_n_frames_consecutive(sims):
    settings = CameraSettings(
        roi=(8, 4, 64, 48), pixel_format="Mono8", exposure_us=2000, gain_db=1, frame_rate_hz=100, trigger="software"
    )
    with streaming(sims[0], settings, n_buffers=4, packet_size=1000, socket_buffer=1 << 20) as cam:
        assert cam.get_feature("TriggerMode") == "On" and cam.get_feature("TriggerSource") == "Software"
        assert cam.get_feature("TriggerSelector") == "FrameStart" and cam._cam.gv_get_packet_size() == 1000
        with pytest.raises(CaptureTimeout, match="no frame within 0.15 s"):
            cam.grab(0.15)  # nothing without a trigger
        frames = []
        for _ in range(8):
            cam.trigger()
            frames.append(cam.grab(1.0))
        with pytest.raises(CaptureTimeout):
            cam.grab(0.1)  # and exactly one frame per trigger
        counters = cam.counters()
    assert _gaps(frames) == [1] * 7
    assert all(f.status == "ok" and f.image.shape == (48, 64) and f.image.dtype == np.uint8 for f in frames)
    assert all((f.exposure_us, f.gain_db) == (2000.0, 1.0) for f in frames)
    ts = np.array([f.device_timestamp_ns for f in frames])
    assert np.all(np.diff(ts) > 0) and abs(frames[-1].host_timestamp_ns - time.time_ns()) < 5e9
    assert counters["n_completed_buffers"] == 8 and counters["n_failures"] == 0
    assert counters["n_missing_packets"] == 0 and counters["n_underruns"] == 0
    assert cam.counters() == counters  # kept after stop


def test_free_run_mono16_across_the_frame_id_wrap():
    with simulators(1) as (sim,):  # a fresh simulator starts its block ids at 65400
        settings = CameraSettings(roi=(0, 0, 32, 16), pixel_format="Mono16", frame_rate_hz=400)
        with streaming(sim, settings, n_buffers=64, packet_resend=False) as cam:
            assert cam.get_feature("TriggerMode") == "Off"
            frames = [cam.grab(1.0) for _ in range(200)]
            counters = cam.counters()
            set_rate = cam._cam.get_frame_rate()  # the rate the device was given (what it reaches is load's)
    ids = [f.frame_id for f in frames]
    assert _gaps(frames) == [1] * 199, ids
    assert 65535 in ids and ids[ids.index(65535) + 1] == 1  # the wrap, with 0 skipped
    assert all(f.status == "ok" and f.image.dtype == np.uint16 and f.image.shape == (16, 32) for f in frames)
    assert len({f.image.tobytes() for f in frames}) > 100  # the ramp moves with the frame id
    assert set_rate == pytest.approx(400, rel=0.01) and counters["n_completed_buffers"] >= 200


def test_three_cameras_software_triggered_together(sims):
    settings = CameraSettings(roi=(0, 0, 128, 96), pixel_format="Mono8", trigger="software")
    with contextlib.ExitStack() as stack:
        cams = [stack.enter_context(streaming(s, settings, n_buffers=4)) for s in sims]
        rounds = []
        for _ in range(4):
            for cam in cams:
                cam.trigger()
            rounds.append([cam.grab(1.0) for cam in cams])
        serials = [cam.device_info()["serial"] for cam in cams]
    assert serials == [s.serial for s in sims]
    for i in range(len(cams)):
        assert _gaps([r[i] for r in rounds]) == [1, 1, 1]
    spread = [max(f.host_timestamp_ns for f in r) - min(f.host_timestamp_ns for f in r) for r in rounds]
    assert max(spread) < 0.5e9


def test_hardware_trigger_waits_for_the_line(sims):
    settings = CameraSettings(
        pixel_format="Mono8",
        roi=(0, 0, 32, 32),
        trigger="hardware",
        trigger_line="Line0",
        trigger_activation="RisingEdge",
    )
    with streaming(sims[1], settings) as cam:
        assert (cam.get_feature("TriggerSource"), cam.get_feature("TriggerMode")) == ("Line0", "On")
        assert cam.get_feature("TriggerActivation") == "RisingEdge"
        with pytest.raises(CaptureTimeout):
            cam.grab(0.2)
        with pytest.raises(CaptureError, match="needs trigger = 'software'"):
            cam.trigger()


def test_bad_trigger_line_and_unsupported_pixel_format_are_one_line_errors(sims):
    cam = AravisCamera("cam9", sims[2].address, ptp=True)
    cam.open()
    try:
        assert cam.ptp_status() is None  # the simulator has neither PtpEnable nor GevIEEE1588
        with pytest.raises(CaptureError) as e:
            cam.configure(CameraSettings(pixel_format="Mono12"))
        msg = str(e.value)
        assert "\n" not in msg and msg.startswith("camera cam9: pixel format 'Mono12' is not offered")
        assert "Mono16" in msg
        with pytest.raises(CaptureError, match=r"TriggerSource cannot be 'Line3' \(available: Line0, Software\)"):
            cam.configure(CameraSettings(trigger="hardware", trigger_line="Line3"))
        with pytest.raises(CaptureError, match="no feature NoSuchFeature"):
            cam.set_feature("NoSuchFeature", 1)
    finally:
        cam.close()


@aravis_sim.needs_sims
@pytest.mark.timeout(120)  # no hang: the open gives up on its own (about 4 s of GVCP retries)
def test_wrong_address_is_a_one_line_error():
    address = next(f"127.0.0.{i}" for i in range(250, 200, -1) if port_free(f"127.0.0.{i}"))
    cam = AravisCamera("cam7", address)
    with pytest.raises(CaptureError) as e:
        cam.open()
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"camera cam7: no camera answers at '{address}'")


def test_lost_packets_give_incomplete_frames_not_silence():
    with simulators(1, "-r", "150") as (sim,):  # 15 % of GVSP packets lost
        settings = CameraSettings(roi=(0, 0, 256, 64), pixel_format="Mono8", frame_rate_hz=100)
        with streaming(sim, settings, n_buffers=8, packet_resend=False) as cam:
            frames = [cam.grab(1.0) for _ in range(12)]
            counters = cam.counters()
    bad = [f for f in frames if f.status != "ok"]
    assert len(frames) == 12 and bad and all(f.status == "incomplete" for f in bad)
    assert all(f.image.shape == (64, 256) and not f.image.any() for f in bad)  # flagged, not dropped
    assert counters["n_missing_packets"] > 0 and counters["n_failures"] >= len(bad)
    known = [f for f in frames if f.frame_id >= 0]
    assert all(1 <= g < 100 for g in _gaps(known))  # ids that are reported move forward
    assert all(f.device_timestamp_ns == 0 for f in frames if f.frame_id < 0)
    host = [f.host_timestamp_ns for f in known]
    assert host == sorted(host) and all(abs(f.host_timestamp_ns - time.time_ns()) < 10e9 for f in frames)


@pytest.mark.timeout(240)  # the no-hang bound: grabs time out, stop/close give up on the dead camera
def test_killed_simulator_times_out_instead_of_hanging():
    with simulators(1) as (sim,):
        settings = CameraSettings(roi=(0, 0, 64, 64), pixel_format="Mono8", frame_rate_hz=50)
        with streaming(sim, settings, n_buffers=4) as cam:
            assert cam.grab(1.0).status == "ok"
            sim.proc.kill()
            sim.proc.wait()
            with pytest.raises(CaptureTimeout):
                for _ in range(10):  # frames already in flight may still come out
                    cam.grab(0.3)
        # stop/close give up on the dead camera: each GVCP write (AcquisitionStop, stream channel, control
        # release) times out after ~4 s; the test's timeout is the bound


def test_open_camera_list_cameras_and_cli(sims):
    from capture.backends import list_cameras, open_camera, settings_from_spec
    from capture.rig import load_rig
    from pipeline.commands import cameras as cli

    rig = load_rig(os.path.join(os.path.dirname(__file__), "..", "rigs", "aravis-fake-3cam.toml"))
    assert [c.backend for c in rig.cameras] == ["aravis"] * 3 and rig.sync["mode"] == "software"
    spec = rig.cameras[0]
    spec.options["address"] = sims[0].address  # the rig names 127.0.0.1-3; the test's simulators live elsewhere
    settings = settings_from_spec(spec, rig)
    assert settings.trigger == "software" and settings.pixel_format == "Mono8"
    with open_camera(spec, rig) as cam:
        assert isinstance(cam, AravisCamera) and cam.device_info()["serial"] == sims[0].serial
        cam.configure(settings)
        cam.start()
        cam.trigger()
        assert cam.grab(1.0).status == "ok"
    rows = list_cameras()
    seen = {r.get("serial") for r in rows if r["backend"] == "aravis"}
    assert {s.serial for s in sims} <= seen
    import argparse

    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["cameras"])
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert args.func(args) == 0
    text = out.getvalue()
    assert all(s.serial in text and s.address in text for s in sims)


PTP_NODES = """
    <Boolean Name="GevIEEE1588" NameSpace="Standard">
        <pValue>FirerigPtpReg</pValue><OnValue>1</OnValue><OffValue>0</OffValue>
    </Boolean>
    <IntReg Name="FirerigPtpReg">
        <Address>0x300</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort>
        <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
    </IntReg>
"""


def test_ptp_switched_on_where_the_camera_has_it(sims, tmp_path):
    """A simulator whose GenICam file declares GevIEEE1588 (on a spare register): ptp=true sets it."""
    xml = tmp_path / "fake-ptp.xml"
    text = _genicam_document(sims[0])
    xml.write_text(text.replace("</RegisterDescription>", PTP_NODES + "</RegisterDescription>"))
    with simulators(1, "-g", str(xml)) as (sim,):
        plain = AravisCamera("plain", sim.address)
        plain.open()
        assert plain.ptp_status() == "disabled"
        plain.close()
        cam = AravisCamera("ptp", sim.address, ptp=True)
        cam.open()
        try:
            assert cam.ptp_status() == "enabled" and cam.get_feature("GevIEEE1588") is True
        finally:
            cam.close()


# -- GigE Vision action commands against the simulator ------------------------------------------------------
ACTION = {"action_device_key": 0x11, "action_group_key": 0x22, "action_group_mask": 0x1, "action_lead_ms": 5.0}
ACTION_NODES = """
    <Integer Name="ActionDeviceKey" NameSpace="Standard"><pValue>FirerigActionDeviceKeyReg</pValue></Integer>
    <IntReg Name="FirerigActionDeviceKeyReg">
        <Address>0x3a0</Address><Length>4</Length><AccessMode>WO</AccessMode><pPort>Device</pPort>
        <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
    </IntReg>
    <Integer Name="ActionGroupKey" NameSpace="Standard"><pValue>FirerigActionGroupKeyReg</pValue></Integer>
    <IntReg Name="FirerigActionGroupKeyReg">
        <Address>0x3a4</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort>
        <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
    </IntReg>
    <Integer Name="ActionGroupMask" NameSpace="Standard"><pValue>FirerigActionGroupMaskReg</pValue></Integer>
    <IntReg Name="FirerigActionGroupMaskReg">
        <Address>0x3a8</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort>
        <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
    </IntReg>
    <Command Name="TimestampLatch" NameSpace="Standard">
        <pValue>FirerigLatchReg</pValue><CommandValue>2</CommandValue>
    </Command>
    <IntReg Name="FirerigLatchReg">
        <Address>0x3ac</Address><Length>4</Length><AccessMode>WO</AccessMode><pPort>Device</pPort>
        <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
    </IntReg>
    <Integer Name="TimestampLatchValue" NameSpace="Standard"><pValue>FirerigLatchValueReg</pValue></Integer>
    <IntReg Name="FirerigLatchValueReg">
        <Address>0x3b0</Address><Length>8</Length><AccessMode>RO</AccessMode><pPort>Device</pPort>
        <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
    </IntReg>
"""


def _simulator_xml(sim, tmp_path, name: str, transform) -> str:
    """The simulator's own GenICam file, changed by `transform(text)`, for `-g`."""
    path = tmp_path / name
    path.write_text(transform(_genicam_document(sim)))
    return str(path)


def _genicam_document(sim) -> str:
    """The simulator's GenICam XML as text, read as bytes with GVCP READMEM from the address and length its
    first URL register (0x200, "Local:NAME;ADDRESS;LENGTH" in hex) gives. Aravis's get_genicam_xml is not
    used: PyGObject decodes its buffer as UTF-8 including stray bytes past the document, which can fail."""
    url = gvcp_read_memory(sim.address, 0x200, 512).split(b"\0")[0].decode("ascii")
    _, address, length = url.split(";")
    return gvcp_read_memory(sim.address, int(address, 16), int(length, 16)).decode("utf-8")


def test_action_trigger_on_the_plain_simulator_is_a_one_line_error(sims):
    """arv-fake-gv-camera-0.8 has no Action features, advertises no action support (GVCP capability
    register) and ignores ACTION_CMD: arming fails at once, and a command sent anyway times out cleanly."""
    from capture.gev_action import CAP_ACTION, CAP_SCHEDULED_ACTION, REG_GVCP_CAPABILITY, ActionError, ActionSender

    cam = AravisCamera("cam5", sims[0].address, action=ACTION)
    cam.open()
    try:
        with pytest.raises(CaptureError) as e:
            cam.configure(CameraSettings(trigger="action"))
        assert str(e.value) == (
            "camera cam5: cannot arm action triggers: no ActionDeviceKey, ActionGroupKey, "
            "ActionGroupMask feature; the camera does not support GigE Vision action commands"
        )
        cap = cam._dev.read_register(REG_GVCP_CAPABILITY)
        cap = cap[-1] if isinstance(cap, tuple) else cap
        assert not cap & (CAP_ACTION | CAP_SCHEDULED_ACTION)
    finally:
        cam.close()
    sender = ActionSender([sims[0].address], 0x11, 0x22, 0x1, timeout_s=0.1, retries=2)
    with pytest.raises(ActionError, match=rf"^no ACTION_ACK from {sims[0].address}:3956 after 3 tries of 100 ms"):
        sender.send(10**9)
    sender.close()


def test_record_with_an_action_rig_on_the_simulators_stops_with_one_line(sims, tmp_path):
    """Simulators of its own: in one full run a shared simulator timed out a register write before the action
    features were looked for (likely still held by an earlier test's control channel)."""
    from capture.rig import parse_rig
    from pipeline.record import record

    keys = "action_device_key = 0x11\naction_group_key = 0x22\naction_group_mask = 0x1\naction_lead_ms = 5.0\n"
    rig = tmp_path / "action.toml"
    out = tmp_path / "take.h5"
    with simulators(2) as own:
        rig.write_text(fake_rig_text(own, mode="action", extra=keys))
        with pytest.raises(CaptureError) as e:
            record(str(rig), str(out), frames=3, quiet=True)
    assert str(e.value).startswith("camera cam0: cannot arm action triggers: no ActionDeviceKey")
    assert not out.exists()
    text = fake_rig_text(sims[:1], mode="action", extra=keys.replace("action_group_mask = 0x1\n", ""))
    r = parse_rig(text)
    with pytest.raises(CaptureError, match=r'camera cam0: \[sync\] mode = "action" needs action_group_mask$'):
        AravisCamera.from_spec(r.cameras[0], r)


def test_action_trigger_armed_through_genicam_then_the_unanswered_command_is_an_error(sims, tmp_path):
    """A simulator whose GenICam file declares the action features (on spare registers) and Action1: arming
    runs through real Aravis and lands in the device's registers; the simulator still ignores ACTION_CMD, so
    trigger() raises one line within the retries (no frame comes, no hang)."""

    def add_actions(text):
        text = text.replace(
            '<EnumEntry Name="Software" NameSpace="Standard">\n\t\t\t<Value>1</Value>\n\t\t</EnumEntry>',
            '<EnumEntry Name="Software" NameSpace="Standard">\n\t\t\t<Value>1</Value>\n\t\t</EnumEntry>'
            '\n\t\t<EnumEntry Name="Action1" NameSpace="Standard"><Value>2</Value></EnumEntry>',
            1,
        )
        assert "Action1" in text
        return text.replace("</RegisterDescription>", ACTION_NODES + "</RegisterDescription>")

    xml = _simulator_xml(sims[0], tmp_path, "fake-action.xml", add_actions)
    with simulators(1, "-g", xml) as (sim,):
        cam = AravisCamera("act", sim.address, action=ACTION)
        cam.open()
        try:
            cam.configure(CameraSettings(pixel_format="Mono8", roi=(0, 0, 32, 32), trigger="action"))
            assert (cam.get_feature("TriggerSource"), cam.get_feature("TriggerMode")) == ("Action1", "On")
            assert cam.get_feature("TriggerSelector") == "FrameStart"
            assert (cam.get_feature("ActionGroupKey"), cam.get_feature("ActionGroupMask")) == (0x22, 0x1)
            dev_key = cam._dev.read_register(0x3A0)
            assert (dev_key[-1] if isinstance(dev_key, tuple) else dev_key) == 0x11  # write-only: the register
            cam.start()
            with pytest.raises(CaptureError) as e:
                cam.trigger()
            assert str(e.value).startswith(f"no ACTION_ACK from {sim.address}:3956 after 3 tries of 100 ms")
            assert "\n" not in str(e.value)
            with pytest.raises(CaptureTimeout):
                cam.grab(0.2)
        finally:
            cam.close()
    from capture import aravis

    assert aravis._schedulers == {}  # closed cameras leave the scheduler; the last one closes it
