"""GigE Vision (2.x) action commands: the ACTION_CMD sender, the scheduler of ``[sync] mode = "action"``,
and an in-process responder that checks every field (for tests; no camera needed).

Packet (GVCP, UDP port 3956, all fields big-endian; GigE Vision 2.0 section 16 "ACTION_CMD", the layout
Wireshark's packet-gvcp.c dissects and Aravis's ArvGvcpHeader declares)::

    byte 0     0x42            key code of a command
    byte 1     flags           0x01 acknowledge required, 0x80 scheduled (action_time present)
    bytes 2-3  0x0100          ACTION_CMD (its acknowledgement: ACTION_ACK 0x0101)
    bytes 4-5  length          payload bytes: 12, or 20 when scheduled
    bytes 6-7  req_id          1..65535 (0 is not allowed), the same for retransmissions of one command
    payload    device_key u32 | group_key u32 | group_mask u32 | [action_time u64, device timestamp ticks]

Acknowledgement: status u16 (0 success, 0x8xxx an error) | 0x0101 | length 0 | ack_id (= req_id).
A device acts (and acknowledges) only when device_key and group_key equal its ActionDeviceKey and
ActionGroupKey and group_mask & ActionGroupMask != 0; otherwise it stays silent. So a missing
acknowledgement means a wrong key, a camera without action support, or a lost packet: the sender
retransmits (same req_id) to the cameras that have not answered, then raises one line.
"""

from __future__ import annotations

import dataclasses
import select
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterable

from .base import CaptureError

GVCP_PORT = 3956
GVCP_KEY = 0x42
FLAG_ACK_REQUIRED = 0x01
FLAG_SCHEDULED = 0x80
ACTION_CMD = 0x0100
ACTION_ACK = 0x0101
HEADER = struct.Struct(">BBHHH")  # key, flags, command, length, req_id
ACK_HEADER = struct.Struct(">HHHH")  # status, acknowledge, length, ack_id
PAYLOAD = struct.Struct(">III")  # device_key, group_key, group_mask
ACTION_TIME = struct.Struct(">Q")
REG_GVCP_CAPABILITY = 0x0934  # bootstrap register: what GVCP commands the device implements
CAP_ACTION = 1 << 6  # action commands (bit 25 in the specification's msb-0 numbering)
CAP_SCHEDULED_ACTION = 1 << 17  # scheduled action commands (bit 14, msb-0)
STATUS = {
    0x0000: "SUCCESS",
    0x8001: "NOT_IMPLEMENTED",
    0x8002: "INVALID_PARAMETER",
    0x8003: "INVALID_ADDRESS",
    0x8006: "ACCESS_DENIED",
    0x8007: "BUSY",
    0x800E: "INVALID_HEADER",
    0x8013: "NO_REF_TIME",
    0x8015: "OVERFLOW",
    0x8016: "ACTION_LATE",
    0x8FFF: "ERROR",
}
U32 = 0xFFFFFFFF


class ActionError(CaptureError):
    """An action command was not acknowledged (or refused); one line naming the cameras.

    failed: the "host:port" of the cameras concerned; result: the ActionResult of the others."""

    def __init__(self, message: str, failed: set[str], result: ActionResult):
        super().__init__(message)
        self.failed, self.result = failed, result


def _u32(name: str, value: int) -> int:
    if not isinstance(value, int) or not 0 <= value <= U32:
        raise ValueError(f"{name} must be an integer in 0..{U32} (0xFFFFFFFF), not {value!r}")
    return value


def action_packet(
    device_key: int,
    group_key: int,
    group_mask: int,
    req_id: int,
    action_time: int | None = None,
    ack_required: bool = True,
) -> bytes:
    """An ACTION_CMD datagram; ``action_time`` (device ticks, ns with PTP) makes it a scheduled one."""
    if not 1 <= req_id <= 0xFFFF:
        raise ValueError(f"req_id must be 1..65535, not {req_id}")
    payload = PAYLOAD.pack(_u32("device_key", device_key), _u32("group_key", group_key), _u32("group_mask", group_mask))
    flags = FLAG_ACK_REQUIRED if ack_required else 0
    if action_time is not None:
        if not 0 <= action_time < 1 << 64:
            raise ValueError(f"action_time must fit 64 bits, not {action_time}")
        flags |= FLAG_SCHEDULED
        payload += ACTION_TIME.pack(action_time)
    return HEADER.pack(GVCP_KEY, flags, ACTION_CMD, len(payload), req_id) + payload


def ack_packet(req_id: int, status: int = 0) -> bytes:
    """An ACTION_ACK datagram (what a device answers)."""
    return ACK_HEADER.pack(status, ACTION_ACK, 0, req_id)


def parse_ack(data: bytes) -> tuple[int, int, int, int]:
    """(status, acknowledge, length, ack_id) of a GVCP acknowledgement; ValueError if too short."""
    if len(data) < ACK_HEADER.size:
        raise ValueError(f"GVCP acknowledgement of {len(data)} bytes (at least 8)")
    return ACK_HEADER.unpack_from(data)


def status_name(status: int) -> str:
    return f"0x{status:04X} {STATUS.get(status, 'unknown status')}"


@dataclasses.dataclass
class ActionResult:
    req_id: int
    action_time: int | None
    acked: dict  # "address:port" -> status (0 = success)
    tries: int


class ActionSender:
    """Send action commands to a rig's cameras and collect their acknowledgements.

    destinations: camera addresses ("192.168.1.20" or "host:port"; port 3956 by default), every one of which
    must acknowledge. broadcast: an address (e.g. "192.168.1.255") to send the first copy to, once, instead of
    one unicast per camera; retransmissions go by unicast to the cameras that have not answered.
    timeout_s: the wait for acknowledgements after each try; retries: retransmissions after the first try.
    """

    def __init__(
        self,
        destinations: Iterable[str],
        device_key: int,
        group_key: int,
        group_mask: int,
        *,
        broadcast: str | None = None,
        timeout_s: float = 0.1,
        retries: int = 2,
        bind: str = "0.0.0.0",
    ):
        self.destinations = [self._addr(d) for d in destinations]
        self.keys = (
            _u32("action_device_key", device_key),
            _u32("action_group_key", group_key),
            _u32("action_group_mask", group_mask),
        )
        if group_mask == 0:
            raise ValueError("action_group_mask 0 selects no camera")
        self.broadcast = self._addr(broadcast) if broadcast else None
        self.timeout_s, self.retries = float(timeout_s), int(retries)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self.broadcast:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self.sock.bind((bind, 0))
        self.sock.setblocking(False)
        self._req_id = 0
        self.lock = threading.Lock()

    @staticmethod
    def _addr(text: str) -> tuple[str, int]:
        host, _, port = str(text).partition(":")
        return socket.gethostbyname(host), int(port or GVCP_PORT)

    def add(self, address: str) -> str:
        """Expect an acknowledgement from one more camera; returns its "host:port"."""
        dest = self._addr(address)
        if dest not in self.destinations:
            self.destinations.append(dest)
        host, port = dest
        return f"{host}:{port:d}"

    def remove(self, address: str) -> None:
        dest = self._addr(address)
        if dest in self.destinations:
            self.destinations.remove(dest)

    def next_req_id(self) -> int:
        self._req_id = self._req_id % 0xFFFF + 1  # 1..65535, then 1 again
        return self._req_id

    def send(self, action_time: int | None = None) -> ActionResult:
        """One action command (scheduled at ``action_time`` device ticks, or at once); returns when every
        destination acknowledged; ActionError after the last retry, or on an error status."""
        with self.lock:
            if not self.destinations:
                raise ValueError("an action command needs at least one camera address")
            req_id = self.next_req_id()
            packet = action_packet(*self.keys, req_id, action_time)
            pending = set(self.destinations)
            acked: dict[str, int] = {}
            tries = 0
            for tries in range(1, self.retries + 2):
                targets = [self.broadcast] if tries == 1 and self.broadcast else sorted(pending)
                for dest in targets:
                    try:
                        self.sock.sendto(packet, dest)
                    except OSError as e:
                        who = f"{dest[0]}:{dest[1]:d}"
                        raise ActionError(
                            f"cannot send the action command to {who}: {e.strerror or e}",
                            {f"{h}:{p}" for h, p in pending},
                            ActionResult(req_id, action_time, acked, tries),
                        ) from None
                t_end = time.monotonic() + self.timeout_s
                while pending and (left := t_end - time.monotonic()) > 0:
                    if not select.select([self.sock], [], [], left)[0]:
                        break
                    data, src = self.sock.recvfrom(64)
                    try:
                        status, ack, _length, ack_id = parse_ack(data)
                    except ValueError:
                        continue
                    if ack != ACTION_ACK or ack_id != req_id or src not in self.destinations:
                        continue  # a late answer to an earlier command, or not from the rig
                    acked[f"{src[0]}:{src[1]}"] = status
                    pending.discard(src)
                if not pending:
                    break
            result = ActionResult(req_id, action_time, acked, tries)
            bad = {k: s for k, s in acked.items() if s != 0}
            if bad:
                raise ActionError(
                    "action command refused by " + ", ".join(f"{k} ({status_name(s)})" for k, s in sorted(bad.items())),
                    set(bad),
                    result,
                )
            if pending:
                silent = [f"{h}:{p}" for h, p in sorted(pending)]
                raise ActionError(
                    f"no ACTION_ACK from {', '.join(silent)} after {tries} tries of "
                    f"{self.timeout_s * 1e3:.0f} ms (req_id {req_id}): wrong action keys, or the "
                    "camera does not implement GigE Vision action commands",
                    set(silent),
                    result,
                )
            return result

    def close(self) -> None:
        self.sock.close()


class ActionScheduler:
    """``[sync] mode = "action"``: one scheduled action command per frameset for every camera of a rig.

    Each camera's ``trigger()`` calls :meth:`trigger` (the recorder fires every camera once per frameset): the
    first camera to ask for frameset k sends its command, scheduled ``lead_ms`` ahead on ``clock_ns`` (the
    cameras' PTP time in ticks), and the others of that frameset share it; a camera that did not acknowledge
    frameset k gets its ActionError.
    """

    def __init__(self, sender: ActionSender, clock_ns: Callable[[], int], lead_ms: float):
        if not lead_ms > 0:
            raise ValueError(f"action_lead_ms must be > 0, not {lead_ms!r}")
        self.sender, self.clock_ns, self.lead_ns = sender, clock_ns, int(round(lead_ms * 1e6))
        self.sent = 0
        self.asked: dict[str, int] = {}
        self.results: dict[int, ActionResult | CaptureError] = {}
        self.lock = threading.Lock()

    def reset(self, name: str) -> None:
        """`name` starts streaming: its next trigger is the next frameset."""
        with self.lock:
            self.asked[name] = self.sent

    def trigger(self, name: str, address: str) -> ActionResult:
        with self.lock:
            k = self.asked[name] = self.asked.get(name, self.sent) + 1
            if k > self.sent:
                self.sent = k
                try:
                    self.results[k] = self.sender.send(self.clock_ns() + self.lead_ns)
                except CaptureError as e:  # ActionError: some cameras; another (no clock): all
                    self.results[k] = e
                for old in [j for j in self.results if j < k - 64]:
                    del self.results[old]
            out = self.results[k]
        if isinstance(out, ActionError):
            host, port = ActionSender._addr(address)
            if f"{host}:{port:d}" in out.failed:
                raise out
            return out.result
        if isinstance(out, CaptureError):
            raise out
        return out


class ActionResponder:
    """A GVCP device that answers ACTION_CMD on ``address:port`` (port 0: any free one), in a thread.

    It checks every field of each datagram against the specification and records what it got in
    ``packets`` (dicts) and any violation in ``violations``; it acknowledges (status 0, or ACTION_LATE for a
    time already past on ``clock_ns``) when the keys match and the ack flag is set, like a camera.
    drop: how many datagrams to ignore first (lost packets). answer=False: never acknowledge.
    on_fire(action_time): called when it acts (a test camera exposes then).
    """

    def __init__(
        self,
        device_key: int,
        group_key: int,
        group_mask: int,
        *,
        address: str = "127.0.0.1",
        port: int = 0,
        drop: int = 0,
        answer: bool = True,
        clock_ns: Callable[[], int] | None = None,
        on_fire: Callable[[int | None], None] | None = None,
    ):
        self.keys = (device_key, group_key, group_mask)
        self.drop, self.answer, self.clock_ns, self.on_fire = drop, answer, clock_ns, on_fire
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((address, port))
        host, port = self.sock.getsockname()
        self.address = f"{host}:{port:d}"
        self.packets: list[dict] = []
        self.violations: list[str] = []
        self.fired: list[int | None] = []  # action times of the commands it acted on (None: at once)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"gvcp-responder-{self.address}")
        self._thread.start()

    def check(self, data: bytes) -> dict:
        """The fields of an ACTION_CMD datagram; appends to ``violations`` what breaks the specification."""
        bad = self.violations.append
        if len(data) < HEADER.size:
            bad(f"datagram of {len(data)} bytes, shorter than the 8-byte header")
            return {}
        key, flags, command, length, req_id = HEADER.unpack_from(data)
        p = {"key": key, "flags": flags, "command": command, "length": length, "req_id": req_id, "size": len(data)}
        if key != GVCP_KEY:
            bad(f"key code 0x{key:02X}, not 0x42")
        if flags & ~(FLAG_ACK_REQUIRED | FLAG_SCHEDULED):
            bad(f"flags 0x{flags:02X} set bits other than 0x01 (ack) and 0x80 (scheduled)")
        if command != ACTION_CMD:
            bad(f"command 0x{command:04X}, not ACTION_CMD 0x0100")
        if req_id == 0:
            bad("req_id 0")
        want = 20 if flags & FLAG_SCHEDULED else 12
        if length != want:
            bad(f"length {length}, not {want} for flags 0x{flags:02X}")
        if len(data) != HEADER.size + length:
            bad(f"datagram of {len(data)} bytes, header says {HEADER.size} + {length}")
        if len(data) >= HEADER.size + PAYLOAD.size:
            p["device_key"], p["group_key"], p["group_mask"] = PAYLOAD.unpack_from(data, HEADER.size)
        if flags & FLAG_SCHEDULED and len(data) >= HEADER.size + PAYLOAD.size + ACTION_TIME.size:
            (p["action_time"],) = ACTION_TIME.unpack_from(data, HEADER.size + PAYLOAD.size)
        return p

    def _run(self):
        while not self._stop.is_set():
            if not select.select([self.sock], [], [], 0.05)[0]:
                continue
            try:
                data, src = self.sock.recvfrom(2048)
            except OSError:
                return
            if self.drop > 0:
                self.drop -= 1
                continue
            p = self.check(data)
            self.packets.append(p)
            if (
                "device_key" not in p
                or (p["device_key"], p["group_key"]) != self.keys[:2]
                or not p["group_mask"] & self.keys[2]
            ):
                continue  # not for this device: silently discarded, as the specification says
            t = p.get("action_time")
            late = t is not None and self.clock_ns is not None and t < self.clock_ns()
            if not late and p["req_id"] != self._last_fired_req:  # a retransmission does not act twice
                self.fired.append(t)
                self._last_fired_req = p["req_id"]
                if self.on_fire is not None:
                    self.on_fire(t)
            if self.answer and p["flags"] & FLAG_ACK_REQUIRED:
                self.sock.sendto(ack_packet(p["req_id"], 0x8016 if late else 0), src)

    _last_fired_req = None

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
