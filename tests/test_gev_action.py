"""GigE Vision action commands: the sender and scheduler against an in-process responder that checks every
field against the specification (GigE Vision 2.0 ACTION_CMD), on loopback UDP; no camera needed.
What arv-fake-gv-camera-0.8 answers (nothing: it implements no action command) is in tests/test_aravis.py."""

from __future__ import annotations

import socket
import time

import pytest

from capture.base import CaptureError
from capture.gev_action import ActionError, ActionResponder, ActionScheduler, ActionSender, action_packet, parse_ack

KEYS = dict(device_key=0x12345678, group_key=0x00000024, group_mask=0x00000005)
# How long a try waits for an answering responder: an answer ends the wait, so a generous wait costs nothing
# where every camera answers and keeps a loaded machine (a responder thread scheduled late) from turning into
# an extra try; the tests assert tries and packet counts, never how long a send took. Where a camera is meant
# to stay silent the wait runs out every try, so those tests keep it short.
ANSWERED_S = 2.0


def _until(condition, limit_s: float = 30.0) -> bool:
    """Wait for a responder's thread to have handled what was sent (an event, not a duration)."""
    t_end = time.monotonic() + limit_s
    while not condition() and time.monotonic() < t_end:
        time.sleep(0.01)
    return condition()


def test_packet_bytes_follow_the_specification():
    # written out by hand from the specification: 0x42, flags, 0x0100, length, req_id, then the payload
    plain = bytes.fromhex("42 01 0100 000c 000712345678 00000024 00000005")
    assert action_packet(0x12345678, 0x24, 0x5, req_id=7) == plain
    scheduled = bytes.fromhex("42 81 0100 0014 ffff12345678 00000024 000000050000 0123 4567 89ab")
    assert action_packet(0x12345678, 0x24, 0x5, req_id=0xFFFF, action_time=0x0123456789AB) == scheduled
    assert action_packet(1, 2, 3, req_id=1, ack_required=False)[1] == 0x00
    assert parse_ack(bytes.fromhex("0000 0101 0000 0007")) == (0, 0x0101, 0, 7)
    for bad in (dict(req_id=0), dict(req_id=1, action_time=-1)):
        with pytest.raises(ValueError):
            action_packet(1, 2, 3, **bad)
    with pytest.raises(ValueError, match=r"action_group_key must be an integer in 0..4294967295"):
        ActionSender(["127.0.0.1"], 1, 1 << 32, 1)
    with pytest.raises(ValueError, match="action_group_mask 0 selects no camera"):
        ActionSender(["127.0.0.1"], 1, 1, 0)


@pytest.fixture
def two():
    with ActionResponder(**KEYS) as a, ActionResponder(**KEYS) as b:
        yield a, b


def test_every_field_and_req_id_increment(two):
    a, b = two
    sender = ActionSender([a.address, b.address], 0x12345678, 0x24, 0x4, timeout_s=ANSWERED_S)
    times = [10**12 + 33_333_333 * i for i in range(3)]
    results = [sender.send(t) for t in times]
    results.append(sender.send())  # unscheduled: acts at once
    sender.close()
    assert [r.req_id for r in results] == [1, 2, 3, 4] and all(r.tries == 1 for r in results)
    assert all(r.acked == {a.address: 0, b.address: 0} for r in results)
    for resp in two:
        assert resp.violations == []
        got = resp.packets
        assert [p["req_id"] for p in got] == [1, 2, 3, 4]
        for p, t in zip(got[:3], times):
            assert (p["key"], p["flags"], p["command"], p["length"], p["size"]) == (0x42, 0x81, 0x0100, 20, 28)
            assert (p["device_key"], p["group_key"], p["group_mask"], p["action_time"]) == (0x12345678, 0x24, 0x4, t)
        assert (got[3]["flags"], got[3]["length"], got[3]["size"]) == (0x01, 12, 20) and "action_time" not in got[3]
        assert resp.fired == [*times, None]


def test_req_id_wraps_past_65535_to_1():
    s = ActionSender(["127.0.0.1"], 1, 1, 1)
    s._req_id = 65534
    assert [s.next_req_id() for _ in range(3)] == [65535, 1, 2]
    s.close()


def test_retransmits_the_same_req_id_to_the_camera_that_dropped_it(two):
    a, b = two
    a.drop = 1  # its first datagram is lost
    sender = ActionSender([a.address, b.address], **KEYS, timeout_s=ANSWERED_S, retries=2)
    r = sender.send(5_000_000)
    sender.close()
    assert r.tries == 2 and r.acked == {a.address: 0, b.address: 0}
    assert [p["req_id"] for p in a.packets] == [1]  # the retransmission (the first copy was dropped)
    assert [p["req_id"] for p in b.packets] == [1]  # b answered the first: it got no second copy
    assert a.fired == b.fired == [5_000_000] and a.violations == b.violations == []


def test_a_retransmission_does_not_act_twice():
    with ActionResponder(**KEYS, answer=False) as quiet:
        sender = ActionSender([quiet.address], **KEYS, timeout_s=0.05, retries=2)
        with pytest.raises(ActionError):
            sender.send(77)
        sender.close()
        assert _until(lambda: len(quiet.packets) >= 3)
    assert [p["req_id"] for p in quiet.packets] == [1, 1, 1] and quiet.fired == [77]


def test_no_ack_is_a_one_line_error_not_a_hang():
    with ActionResponder(**KEYS, answer=False) as mute:
        sender = ActionSender([mute.address], **KEYS, timeout_s=0.1, retries=2)
        with pytest.raises(ActionError) as e:
            sender.send(123)
        sender.close()
        assert _until(lambda: len(mute.packets) >= 3)
    assert [p["req_id"] for p in mute.packets] == [1, 1, 1]  # it waited out every try: three copies, no more
    assert str(e.value) == (
        f"no ACTION_ACK from {mute.address} after 3 tries of 100 ms (req_id 1): wrong action "
        "keys, or the camera does not implement GigE Vision action commands"
    )
    assert e.value.failed == {mute.address} and isinstance(e.value, CaptureError)


@pytest.mark.parametrize(
    "keys", [dict(KEYS, device_key=0x12345679), dict(KEYS, group_key=0x25), dict(KEYS, group_mask=0x2)]
)
def test_a_camera_ignores_an_action_not_for_it(keys):
    with ActionResponder(**KEYS) as cam:
        sender = ActionSender(
            [cam.address], keys["device_key"], keys["group_key"], keys["group_mask"], timeout_s=0.05, retries=0
        )
        with pytest.raises(ActionError, match="no ACTION_ACK"):
            sender.send(1)
        sender.close()
    assert len(cam.packets) == 1 and cam.fired == [] and cam.violations == []


def test_late_action_is_refused_with_its_status():
    with ActionResponder(**KEYS, clock_ns=lambda: 2_000_000_000) as cam:
        sender = ActionSender([cam.address], **KEYS, timeout_s=ANSWERED_S)
        assert sender.send(2_000_500_000).acked == {cam.address: 0}
        with pytest.raises(ActionError) as e:
            sender.send(1_999_000_000)  # already past on the camera's clock
        sender.close()
    assert str(e.value) == f"action command refused by {cam.address} (0x8016 ACTION_LATE)"
    assert cam.fired == [2_000_500_000]


def test_broadcast_first_then_unicast_to_the_silent():
    wire = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # stands for the subnet's broadcast address
    wire.bind(("127.0.0.1", 0))
    wire.settimeout(1)
    with ActionResponder(**KEYS) as cam:
        sender = ActionSender([cam.address], **KEYS, broadcast=f"127.0.0.1:{wire.getsockname()[1]:d}", timeout_s=1.0)
        r = sender.send(42)
        sender.close()
    first = wire.recv(64)
    wire.close()
    assert first == action_packet(**KEYS, req_id=1, action_time=42)
    assert r.tries == 2 and [p["req_id"] for p in cam.packets] == [1]  # the camera heard the unicast retry


def test_scheduler_one_command_per_frameset_lead_ahead_of_the_clock():
    clock = iter(range(10**9, 10**10, 1_000_000))  # the cameras' PTP time (ns), 1 ms on per reading
    with ActionResponder(**KEYS) as a, ActionResponder(**KEYS) as b, ActionResponder(**KEYS) as c:
        sender = ActionSender([], **KEYS, timeout_s=ANSWERED_S)
        for r in (a, b, c):
            sender.add(r.address)
        sched = ActionScheduler(sender, lambda: next(clock), lead_ms=4.0)
        for name in "abc":
            sched.reset(name)
        for _ in range(3):  # three framesets; every camera asks, as the recorder's trigger loop does
            results = [sched.trigger(name, r.address) for r, name in zip((a, b, c), "abc")]
            assert len({id(x) for x in results}) == 1  # one command served the frameset
        sender.close()
    for r in (a, b, c):
        assert [p["req_id"] for p in r.packets] == [1, 2, 3] and r.violations == []
        assert r.fired == [10**9 + 4_000_000, 10**9 + 5_000_000, 10**9 + 6_000_000]
    with pytest.raises(ValueError, match="action_lead_ms must be > 0"):
        ActionScheduler(sender, time.monotonic_ns, 0)


def test_scheduler_error_goes_to_the_silent_camera_only():
    with ActionResponder(**KEYS) as ok, ActionResponder(**KEYS, answer=False) as mute:
        sender = ActionSender([ok.address, mute.address], **KEYS, timeout_s=1.0, retries=1)
        sched = ActionScheduler(sender, lambda: 10**9, lead_ms=5)
        sched.reset("ok")
        sched.reset("mute")
        assert sched.trigger("ok", ok.address).acked == {ok.address: 0}
        with pytest.raises(ActionError, match=f"no ACTION_ACK from {mute.address} after 2 tries"):
            sched.trigger("mute", mute.address)
        sender.close()
    assert len(ok.packets) == 1 and len(mute.packets) == 2


class _ActionCamera:
    """A test camera that exposes when its responder acts on an action command: trigger() goes through the
    rig's ActionScheduler (as AravisCamera's does), the frame's device timestamp is the scheduled time."""

    backend = "sim"

    def __init__(self, name, sched):
        import threading

        self.name, self.sched, self.pending, self.lock = name, sched, [], threading.Lock()
        self.responder = ActionResponder(**KEYS, on_fire=self._expose)
        sched.sender.add(self.responder.address)

    def _expose(self, action_time):
        with self.lock:
            self.pending.append(action_time)

    def start(self):
        self.sched.reset(self.name)

    def trigger(self):
        self.sched.trigger(self.name, self.responder.address)

    def grab(self, timeout_s=1.0):
        import numpy as np

        from capture.base import CaptureTimeout, Frame

        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            with self.lock:
                if self.pending:
                    t = self.pending.pop(0)
                    return Frame(np.full((4, 4), t % 251, np.uint8), t, time.time_ns(), len(self.responder.fired) - 1)
            time.sleep(0.002)
        raise CaptureTimeout("no action")

    def counters(self):
        return {}

    def stop(self):
        pass

    def close(self):
        self.responder.close()


def test_recorder_in_action_mode_one_command_per_frameset(tmp_path):
    """[sync] mode = "action" through the recorder: each frameset is one scheduled command that every
    camera acknowledged; the framesets' device timestamps are the scheduled times, equal across cameras."""
    import h5py
    import numpy as np

    from capture.recorder import Recorder, SyncConfig
    from capture.recording import RecordingWriter

    now = time.monotonic_ns
    sender = ActionSender([], **KEYS, timeout_s=ANSWERED_S)
    sched = ActionScheduler(sender, now, lead_ms=3.0)
    cams = [_ActionCamera(n, sched) for n in ("a", "b", "c")]
    sync = SyncConfig.from_rig({"mode": "action", "frame_rate_hz": 50.0}, True)
    assert (sync.match, sync.clock) == ("timestamp", "device")  # matched by the scheduled PTP times

    def open_writer(shapes):
        return RecordingWriter(tmp_path / "t.h5", "", shapes, clock="device")

    t0 = now()
    summary = Recorder(cams, open_writer, sync, frames=5).run()
    sender.close()
    assert summary.framesets == 5 and summary.dropped == 0 and not summary.lost_cameras
    for cam in cams:
        assert cam.responder.violations == []
        req_ids = [p["req_id"] for p in cam.responder.packets]
        assert req_ids == list(range(1, len(req_ids) + 1)) and len(req_ids) >= 5  # one command per frameset
        assert all(p["flags"] == 0x81 for p in cam.responder.packets)
    fired = [c.responder.fired for c in cams]
    assert fired[0] == fired[1] == fired[2] and all(t > t0 + 3_000_000 for t in fired[0])
    assert summary.skew_ns["device"] == (0, 0)  # every camera exposed at the same scheduled time
    with h5py.File(tmp_path / "t.h5") as f:
        np.testing.assert_array_equal(f["cameras/a/timestamp_ns"][:5], fired[0][:5])


def test_a_send_the_kernel_refuses_is_one_line():
    sender = ActionSender(["255.255.255.255"], **KEYS)  # broadcast without SO_BROADCAST: EACCES, nothing sent
    with pytest.raises(
        ActionError, match=r"^cannot send the action command to 255.255.255.255:3956: Permission denied$"
    ):
        sender.send(1)
    sender.close()
