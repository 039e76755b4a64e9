"""GigE Vision (and USB3 Vision) cameras through Aravis 0.8 (PyGObject).

Rig-file options of an ``backend = "aravis"`` camera:

- ``address`` / ``device_id`` / ``serial``: which camera (an IP address, an Aravis device id such as
  ``Aravis-Fake-GV01``, or a serial number, looked up in the discovered devices).
- ``n_buffers`` (16): buffers pushed into the stream at start.
- ``packet_size`` ("auto"): GVSP packet size in bytes, or "auto" to negotiate the largest that gets through.
- ``packet_delay_ns``: inter-packet delay (GevSCPD), to spread several cameras' bursts on one link.
- ``socket_buffer`` ("auto"): receive socket buffer size in bytes, or "auto".
- ``packet_resend`` (true): ask the camera to resend lost packets.
- ``ptp`` (false): switch PtpEnable / GevIEEE1588 on where the camera has it (see ``ptp_status``).
- ``features``: a table of raw GenICam features set in order after configure (e.g. an output line of a
  trigger master: ``{LineSelector = "Line1", LineMode = "Output", LineSource = "ExposureActive"}``).

``[sync] mode = "action"`` (rig-wide: ``action_device_key``, ``action_group_key``, ``action_group_mask``,
``action_lead_ms``, optional ``action_broadcast`` address): configure arms each camera's action trigger through
GenICam (ActionDeviceKey/ActionGroupKey/ActionGroupMask, TriggerSource = Action1, TriggerMode = On, PTP on
where offered) and trigger() sends one scheduled action command per frameset for all of them
(capture.gev_action), at the cameras' PTP time plus ``action_lead_ms``.

Frame ids are the GVSP block ids: 16 bits, running 1..65535 and wrapping to 1 (0 is reserved);
:func:`gige_frame_gap` counts frames between two of them. A frame that did not arrive whole comes back with
status "incomplete" and a zero image; its frame_id is -1 (and device timestamp 0) where Aravis could not
tell which frame it was.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from .base import Camera, CameraSettings, CaptureError, CaptureTimeout, Frame, host_now_ns

if TYPE_CHECKING:
    from .gev_action import ActionScheduler

log = logging.getLogger(__name__)

GIGE_FRAME_ID_WRAP = 65535  # ids 1..65535, then 1 again


def gige_frame_gap(prev: int, cur: int, wrap: int = GIGE_FRAME_ID_WRAP) -> int:
    """Frames from id ``prev`` to id ``cur`` (1 = consecutive) across the 16-bit wrap."""
    if prev > wrap or cur > wrap:  # extended (64-bit) ids do not wrap
        return cur - prev
    return (cur - prev) % wrap


def _aravis():
    """The Aravis GI module, or a CaptureError saying how to install it."""
    try:
        import gi

        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis
    except (ImportError, ValueError) as e:
        raise CaptureError(
            f"Aravis is not available ({e}): install gir1.2-aravis-0.8 and PyGObject<3.51 (scripts/setup.sh)"
        ) from None
    return Aravis


def _msg(err) -> str:
    """One line from a GLib.Error (or any exception)."""
    return " ".join(str(getattr(err, "message", None) or err).split())


def _glib_error():
    from gi.repository import GLib

    return GLib.Error


def list_devices() -> list[dict]:
    """What Aravis discovers (GigE Vision on every interface, USB3 Vision, Fake if enabled)."""
    Aravis = _aravis()
    Aravis.update_device_list()
    out = []
    for i in range(Aravis.get_n_devices()):
        out.append(
            {
                "backend": "aravis",
                "id": Aravis.get_device_id(i),
                "address": Aravis.get_device_address(i),
                "vendor": Aravis.get_device_vendor(i),
                "model": Aravis.get_device_model(i),
                "serial": Aravis.get_device_serial_nbr(i),
                "protocol": Aravis.get_device_protocol(i),
            }
        )
    return out


# Buffer status -> Frame.status. TIMEOUT means the frame's packets stopped arriving: incomplete.
_STATUS = {
    "success": "ok",
    "missing-packets": "incomplete",
    "timeout": "incomplete",
    "aborted": "incomplete",
    "wrong-packet-id": "incomplete",
}


def _layout(pixel_format: str, pfnc: int) -> tuple[np.dtype, int, bool] | None:
    """(dtype, channels, bgr) of an unpacked pixel format, None where firerig cannot take it."""
    bits = (pfnc >> 16) & 0xFF
    if pixel_format.startswith(("Mono", "Bayer")) and bits in (8, 16):
        return np.dtype(np.uint8 if bits == 8 else "<u2"), 1, False
    if pixel_format in ("RGB8", "BGR8", "RGB8Packed", "BGR8Packed"):
        return np.dtype(np.uint8), 3, pixel_format.startswith("BGR")
    if pixel_format in ("RGB16", "BGR16"):
        return np.dtype("<u2"), 3, pixel_format.startswith("BGR")
    return None


class AravisCamera(Camera):
    """One Aravis camera. ``AravisCamera(name, address=..., n_buffers=16, packet_size="auto", ...)``."""

    backend = "aravis"

    def __init__(
        self,
        name: str,
        address: str | None = None,
        *,
        n_buffers: int = 16,
        packet_size="auto",
        packet_delay_ns: int | None = None,
        socket_buffer="auto",
        packet_resend: bool = True,
        ptp: bool = False,
        features: dict | None = None,
        action: dict | None = None,
    ):
        super().__init__(name)
        self.address = address
        self.n_buffers = int(n_buffers)
        self.packet_size, self.packet_delay_ns = packet_size, packet_delay_ns
        self.socket_buffer, self.packet_resend = socket_buffer, bool(packet_resend)
        self.ptp, self.features = bool(ptp), dict(features or {})
        # Aravis.Camera / Aravis.Device / Aravis.Stream: PyGObject objects, opaque to mypy (hence Any)
        self._cam: Any = None
        self._dev: Any = None
        self._stream: Any = None
        self._lost_handler: int | None = None
        self.control_lost = False
        self._trigger = "free-run"
        self._counters: dict[str, int] = {}
        self._exposure_us = self._gain_db = float("nan")
        self._last_id: int | None = None
        self.action = dict(action) if action else None  # ACTION_KEYS of the rig's [sync] table
        self._scheduler: ActionScheduler | None = None
        self._gvcp_address: str | None = None

    frame_gap = staticmethod(gige_frame_gap)  # 16-bit GVSP block ids (capture.sync.DropDetector)
    _OPTIONS = ("n_buffers", "packet_size", "packet_delay_ns", "socket_buffer", "packet_resend", "ptp", "features")

    @classmethod
    def from_spec(cls, spec, rig=None) -> AravisCamera:
        """From a rig file's camera table (options listed in the module docstring)."""
        o = spec.options
        address = o.get("address") or o.get("device_id") or o.get("serial")
        if not address:
            raise CaptureError(f"camera {spec.name}: an aravis camera needs options address, device_id or serial")
        sync = rig.sync if rig is not None else {}
        action = None
        if sync.get("mode") == "action":
            missing = [k for k in ACTION_KEYS[:3] if k not in sync]
            if missing:
                raise CaptureError(f'camera {spec.name}: [sync] mode = "action" needs {", ".join(missing)}')
            action = {k: sync[k] for k in ACTION_KEYS if k in sync}
        return cls(spec.name, str(address), action=action, **{k: o[k] for k in cls._OPTIONS if k in o})

    # -- opening ---------------------------------------------------------------------------------------
    def _err(self, what: str, err) -> CaptureError:
        return CaptureError(f"camera {self.name}: {what}: {_msg(err)}")

    def open(self) -> None:
        if self._cam is not None:
            return
        Aravis, GError = _aravis(), _glib_error()
        if not self.address:
            raise CaptureError(f"camera {self.name}: no address, device_id or serial given")
        try:
            self._cam = Aravis.Camera.new(self.address)
        except GError as first:
            self._cam = self._open_by_serial(Aravis, GError, first)
        self._dev = self._cam.get_device()
        self._lost_handler = self._dev.connect("control-lost", self._on_control_lost)
        try:
            if self._cam.is_gv_device():
                if self.packet_size == "auto":
                    self._cam.gv_auto_packet_size()
                elif self.packet_size is not None:
                    self._cam.gv_set_packet_size(int(self.packet_size))
                if self.packet_delay_ns is not None:
                    self._cam.gv_set_packet_delay(int(self.packet_delay_ns))
        except GError as e:
            raise self._err("cannot set the GigE packet size/delay", e) from None
        if self.ptp:
            self._enable_ptp()

    def _open_by_serial(self, Aravis, GError, first):
        """Second try: ``address`` may be a serial number or an address that discovery lists."""
        Aravis.update_device_list()
        for i in range(Aravis.get_n_devices()):
            if self.address in (Aravis.get_device_serial_nbr(i), Aravis.get_device_address(i)):
                try:
                    return Aravis.Camera.new(Aravis.get_device_id(i))
                except GError as e:
                    raise self._err(f"cannot open {self.address!r}", e) from None
        raise CaptureError(
            f"camera {self.name}: no camera answers at {self.address!r} (address, device id or serial): {_msg(first)}"
        )

    def _on_control_lost(self, *_):
        self.control_lost = True
        log.warning("camera %s: control lost (camera disconnected or not answering heartbeats)", self.name)

    def device_info(self) -> dict:
        """Vendor, model, serial, device id and address of the open camera."""
        self._need_open()
        c = self._cam
        addr = self._dev.get_device_address().to_string().rsplit(":", 1)[0] if c.is_gv_device() else None
        return {
            "vendor": c.get_vendor_name(),
            "model": c.get_model_name(),
            "serial": c.get_device_serial_number(),
            "id": c.get_device_id(),
            "address": addr,
        }

    def _need_open(self):
        if self._cam is None:
            raise CaptureError(f"camera {self.name}: not open")

    # -- features --------------------------------------------------------------------------------------
    def has_feature(self, feature: str) -> bool:
        self._need_open()
        return self._dev.get_feature(feature) is not None

    def _node_kind(self, feature: str) -> str:
        """The GenICam node class name of `feature` (e.g. 'ArvGcFloatNode'); one-line error if absent."""
        self._need_open()
        node = self._dev.get_feature(feature)
        if node is None:
            raise CaptureError(f"camera {self.name}: no feature {feature}")
        return type(node).__name__

    def get_feature(self, feature: str):
        """A GenICam feature's value, typed by its node (enumeration/string, integer, float, boolean)."""
        kind = self._node_kind(feature)
        try:
            if "Boolean" in kind:
                return self._dev.get_boolean_feature_value(feature)
            if "Integer" in kind:
                return self._dev.get_integer_feature_value(feature)
            if "Float" in kind:
                return self._dev.get_float_feature_value(feature)
            return self._dev.get_string_feature_value(feature)
        except _glib_error() as e:
            raise self._err(f"cannot read {feature}", e) from None

    def set_feature(self, feature: str, value) -> None:
        """Set (or, for a command, execute) a GenICam feature by its node type; one-line errors."""
        kind = self._node_kind(feature)
        try:
            if "Command" in kind:
                self._dev.execute_command(feature)
            elif "Boolean" in kind:
                self._dev.set_boolean_feature_value(feature, bool(value))
            elif "Integer" in kind:
                self._dev.set_integer_feature_value(feature, int(value))
            elif "Float" in kind:
                self._dev.set_float_feature_value(feature, float(value))
            else:
                if "Enumeration" in kind:
                    entries = self._dev.dup_available_enumeration_feature_values_as_strings(feature)
                    if str(value) not in entries:
                        raise CaptureError(
                            f"camera {self.name}: {feature} cannot be {value!r} (available: {', '.join(entries)})"
                        )
                self._dev.set_string_feature_value(feature, str(value))
        except _glib_error() as e:
            raise self._err(f"cannot set {feature}={value!r}", e) from None

    # -- configuration ---------------------------------------------------------------------------------
    def configure(self, settings: CameraSettings) -> None:
        self._need_open()
        if self._stream is not None:
            raise CaptureError(f"camera {self.name}: configure before start (or after stop)")
        c, GError = self._cam, _glib_error()
        if settings.trigger not in ("free-run", "software", "hardware", "action"):
            raise CaptureError(
                f"camera {self.name}: trigger must be free-run, software, hardware or action, not {settings.trigger!r}"
            )
        if self.has_feature("TriggerMode"):  # free-running while the rest is changed
            if self._select_frame_start(strict=False):
                self.set_feature("TriggerMode", "Off")
        if settings.pixel_format is not None:
            available = c.dup_available_pixel_formats_as_strings()
            if settings.pixel_format not in available:
                raise CaptureError(
                    f"camera {self.name}: pixel format {settings.pixel_format!r} is not offered "
                    f"(available: {', '.join(available)})"
                )
            try:
                c.set_pixel_format_from_string(settings.pixel_format)
            except GError as e:
                raise self._err(f"cannot set pixel format {settings.pixel_format}", e) from None
        pf = c.get_pixel_format_as_string()
        if _layout(pf, c.get_pixel_format()) is None:
            raise CaptureError(
                f"camera {self.name}: pixel format {pf} is not supported by firerig "
                "(use Mono8, Mono16, Bayer*8/16, RGB8 or BGR8)"
            )
        if settings.roi is not None:
            x, y, w, h = (int(v) for v in settings.roi)
            try:
                c.set_region(x, y, w, h)
            except GError as e:
                raise self._err(f"cannot set ROI {x},{y} {w}x{h}", e) from None
            got = tuple(c.get_region())
            if got != (x, y, w, h):
                raise CaptureError(
                    f"camera {self.name}: ROI {x},{y} {w}x{h} became {got[0]},{got[1]} "
                    f"{got[2]}x{got[3]} (mind the camera's increments)"
                )
        try:
            if settings.exposure_us is not None:
                if c.is_exposure_auto_available():
                    c.set_exposure_time_auto(_aravis().Auto.OFF)
                c.set_exposure_time(float(settings.exposure_us))
            if settings.gain_db is not None:
                if c.is_gain_auto_available():
                    c.set_gain_auto(_aravis().Auto.OFF)
                c.set_gain(float(settings.gain_db))
            if settings.frame_rate_hz is not None:
                c.set_frame_rate(float(settings.frame_rate_hz))
        except GError as e:
            raise self._err("cannot set exposure/gain/frame rate", e) from None
        if settings.trigger == "action":
            self._arm_action()
        elif settings.trigger != "free-run":
            self._set_trigger(settings)
        self._trigger = settings.trigger
        for feature, value in self.features.items():
            self.set_feature(feature, value)
        try:
            self._exposure_us, self._gain_db = float(c.get_exposure_time()), float(c.get_gain())
        except GError:
            self._exposure_us = self._gain_db = float("nan")

    def _set_trigger(self, s: CameraSettings):
        if not self.has_feature("TriggerMode"):
            raise CaptureError(f"camera {self.name}: has no TriggerMode feature, so no {s.trigger} trigger")
        source = "Software" if s.trigger == "software" else (s.trigger_line or "Line0")
        self._select_frame_start(strict=True)  # set_frame_rate may have moved the selector
        self.set_feature("TriggerSource", source)
        if s.trigger == "hardware" and self.has_feature("TriggerActivation"):
            self.set_feature("TriggerActivation", s.trigger_activation or "RisingEdge")
        self.set_feature("TriggerMode", "On")

    def _select_frame_start(self, strict: bool) -> bool:
        """Point TriggerSelector at FrameStart where there is one; False if the camera cannot."""
        if not self.has_feature("TriggerSelector"):
            return True
        if not strict and "FrameStart" not in self._dev.dup_available_enumeration_feature_values_as_strings(
            "TriggerSelector"
        ):
            return False
        self.set_feature("TriggerSelector", "FrameStart")
        return True

    # -- action commands -------------------------------------------------------------------------------
    def _arm_action(self):
        """TriggerSource = Action1 on FrameStart with the rig's keys (ActionSelector 1 where there is one),
        PTP on where offered, and a place in the rig's ActionScheduler."""
        if not self.action:
            raise CaptureError(
                f'camera {self.name}: trigger = "action" needs the rig\'s [sync] action_device_key, '
                "action_group_key and action_group_mask"
            )
        if not self._cam.is_gv_device():
            raise CaptureError(f"camera {self.name}: action commands need a GigE Vision camera")
        need = ["TriggerMode", "TriggerSource", "ActionDeviceKey", "ActionGroupKey", "ActionGroupMask"]
        missing = [f for f in need if not self.has_feature(f)]
        sources = (
            self._dev.dup_available_enumeration_feature_values_as_strings("TriggerSource")
            if self.has_feature("TriggerSource")
            else []
        )
        if missing or "Action1" not in sources:
            what = (
                f"no {', '.join(missing)} feature"
                if missing
                else f"TriggerSource has no Action1 (available: {', '.join(sources)})"
            )
            raise CaptureError(
                f"camera {self.name}: cannot arm action triggers: {what}; the camera does not "
                "support GigE Vision action commands"
            )
        if not any(self.has_feature(a) and self.has_feature(b) for a, b in _LATCHES):
            raise CaptureError(
                f"camera {self.name}: cannot schedule action commands: no TimestampLatch/"
                "TimestampLatchValue (nor GevTimestampControlLatch/GevTimestampValue) to read its "
                "PTP time"
            )
        if self.has_feature("ActionSelector"):
            self.set_feature("ActionSelector", 1)
        for feature, key in (
            ("ActionDeviceKey", "action_device_key"),
            ("ActionGroupKey", "action_group_key"),
            ("ActionGroupMask", "action_group_mask"),
        ):
            self.set_feature(feature, int(self.action[key]))
        self._select_frame_start(strict=True)
        self.set_feature("TriggerSource", "Action1")
        self.set_feature("TriggerMode", "On")
        self._enable_ptp()
        self._join_scheduler()

    def _join_scheduler(self):
        self._leave_scheduler()  # configured again
        self._gvcp_address = self._dev.get_device_address().to_string().rsplit(":", 1)[0]
        self._scheduler = _action_scheduler(self.action, self)
        self._scheduler.sender.add(self._gvcp_address)

    def _leave_scheduler(self):
        if self._scheduler is not None:
            _release_scheduler(self._scheduler, self)
            self._scheduler = None

    def device_time(self) -> int:
        """The camera's timestamp counter now (ticks: ns with PTP), latched through GenICam
        (TimestampLatch + TimestampLatchValue, or GevTimestampControlLatch + GevTimestampValue)."""
        for latch, value in _LATCHES:
            if self.has_feature(latch) and self.has_feature(value):
                self.set_feature(latch, None)
                return int(self.get_feature(value))
        raise CaptureError(
            f"camera {self.name}: no TimestampLatch/TimestampLatchValue (nor GevTimestampControlLatch/"
            "GevTimestampValue): cannot read its PTP time to schedule action commands"
        )

    # -- PTP -------------------------------------------------------------------------------------------
    def _enable_ptp(self):
        for feature in ("PtpEnable", "GevIEEE1588"):
            if self.has_feature(feature):
                self.set_feature(feature, True)
                return
        log.warning("camera %s: ptp = true, but it has neither PtpEnable nor GevIEEE1588", self.name)

    def ptp_status(self) -> str | None:
        """PTP state read back (PtpStatus / GevIEEE1588Status, else "enabled"/"disabled"); None if no PTP."""
        self._need_open()
        for feature in ("PtpStatus", "GevIEEE1588Status"):
            if self.has_feature(feature):
                return str(self.get_feature(feature))
        for feature in ("PtpEnable", "GevIEEE1588"):
            if self.has_feature(feature):
                return "enabled" if self.get_feature(feature) else "disabled"
        return None

    # -- streaming -------------------------------------------------------------------------------------
    def start(self) -> None:
        self._need_open()
        if self._stream is not None:
            return
        Aravis, GError, c = _aravis(), _glib_error(), self._cam
        try:
            pf = c.get_pixel_format_as_string()
            layout = _layout(pf, c.get_pixel_format())
            if layout is None:
                raise CaptureError(f"camera {self.name}: pixel format {pf} is not supported by firerig")
            region = c.get_region()
            self._geom = (region.height, region.width, *layout)
            self._last_id = None
            payload = c.get_payload()
            stream = c.create_stream(None, None)
            if isinstance(stream, Aravis.GvStream):
                stream.set_property(
                    "packet-resend",
                    Aravis.GvStreamPacketResend.ALWAYS if self.packet_resend else Aravis.GvStreamPacketResend.NEVER,
                )
                if self.socket_buffer not in (None, "auto"):
                    stream.set_property("socket-buffer", Aravis.GvStreamSocketBuffer.FIXED)
                    stream.set_property("socket-buffer-size", int(self.socket_buffer))
                else:
                    stream.set_property("socket-buffer", Aravis.GvStreamSocketBuffer.AUTO)
            for _ in range(self.n_buffers):
                stream.push_buffer(Aravis.Buffer.new_allocate(payload))
            c.set_acquisition_mode(Aravis.AcquisitionMode.CONTINUOUS)
            self._stream = stream
            if self._scheduler is not None:
                self._scheduler.reset(self.name)
            c.start_acquisition()
        except GError as e:
            self._stream = None
            raise self._err("cannot start streaming", e) from None

    def grab(self, timeout_s: float = 1.0) -> Frame:
        if self._stream is None:
            raise CaptureError(f"camera {self.name}: not started")
        buf = self._stream.timeout_pop_buffer(max(1, int(timeout_s * 1e6)))
        if buf is None:
            why = " (control lost: camera disconnected?)" if self.control_lost else ""
            raise CaptureTimeout(f"camera {self.name}: no frame within {timeout_s:g} s{why}")
        try:
            return self._frame(buf)
        finally:
            self._stream.push_buffer(buf)

    def _frame(self, buf) -> Frame:
        h, w, dtype, channels, bgr = self._geom
        shape = (h, w) if channels == 1 else (h, w, channels)
        status = _STATUS.get(buf.get_status().value_nick, "error")
        image = None
        if status == "ok":
            data = buf.get_image_data()
            size_ok = len(data) == h * w * channels * dtype.itemsize
            if (buf.get_image_width(), buf.get_image_height()) == (w, h) and size_ok:
                image = np.frombuffer(data, dtype).reshape(shape)
                if bgr:
                    image = np.ascontiguousarray(image[..., ::-1])
            else:
                status = "error"  # a size the configuration did not ask for
        if image is None:
            image = np.zeros(shape, dtype)  # no usable pixels: keep the frame, flag it
        fid, device_ns = int(buf.get_frame_id()), int(buf.get_timestamp())
        host = int(buf.get_system_timestamp()) or host_now_ns()
        if status != "ok" and (
            fid == 0 or (self._last_id is not None and not 0 < gige_frame_gap(self._last_id, fid) < 32768)
        ):
            # A buffer that Aravis failed without filling keeps the id and timestamps of its previous use
            # (or 0 when new): the frame is unknown.
            fid, device_ns, host = -1, 0, host_now_ns()
        if fid >= 0:
            self._last_id = fid
        return Frame(image, device_ns, host, fid, status, self._exposure_us, self._gain_db)

    def trigger(self) -> None:
        if self._trigger == "action":
            assert self._scheduler is not None and self._gvcp_address is not None  # set by configure()
            self._scheduler.trigger(self.name, self._gvcp_address)
            return
        if self._trigger != "software":
            raise CaptureError(f"camera {self.name}: trigger() needs trigger = 'software' (it is {self._trigger})")
        self._need_open()
        try:
            self._cam.software_trigger()
        except _glib_error() as e:
            raise self._err("software trigger failed", e) from None

    def counters(self) -> dict[str, int]:
        """The stream's uint64 statistics (n_completed_buffers, n_failures, n_underruns, n_missing_packets...)."""
        if self._stream is None:
            return dict(self._counters)
        from gi.repository import GObject

        s = self._stream
        return {
            s.get_info_name(i): int(s.get_info_uint64(i))
            for i in range(s.get_n_infos())
            if s.get_info_type(i) == GObject.TYPE_UINT64
        }

    def stop(self) -> None:
        if self._stream is None:
            return
        self._counters = self.counters()
        try:
            self._cam.stop_acquisition()
        except _glib_error() as e:
            log.warning("camera %s: stopping acquisition failed: %s", self.name, _msg(e))
        finally:
            self._stream = None  # its receiving thread ends with it

    def close(self) -> None:
        self.stop()
        self._leave_scheduler()
        if self._dev is not None and self._lost_handler is not None:
            self._dev.disconnect(self._lost_handler)
        self._cam = self._dev = self._lost_handler = None


# -- the rig's action-command scheduler (one per set of keys, shared by the cameras that armed it) ----------
_LATCHES = (("TimestampLatch", "TimestampLatchValue"), ("GevTimestampControlLatch", "GevTimestampValue"))
ACTION_KEYS = ("action_device_key", "action_group_key", "action_group_mask", "action_lead_ms", "action_broadcast")
DEFAULT_ACTION_LEAD_MS = 5.0
_schedulers: dict[tuple, tuple] = {}  # keys -> (ActionScheduler, [AravisCamera] that armed it)
_schedulers_lock = threading.Lock()


class LatchedClock:
    """The cameras' PTP time (device ticks) from the host: a TimestampLatch of one camera, carried forward on
    the host's monotonic clock and latched again every ``relatch_s`` (host and camera clocks drift)."""

    def __init__(self, cam: AravisCamera, relatch_s: float = 1.0):
        self.cam, self.relatch_s = cam, relatch_s
        self._at: tuple[int, int] | None = None  # (host monotonic ns, device ticks)
        self._lock = threading.Lock()
        tick_hz = cam.get_feature("GevTimestampTickFrequency") if cam.has_feature("GevTimestampTickFrequency") else 0
        self.ticks_per_ns = (float(tick_hz) or 1e9) / 1e9

    def __call__(self) -> int:
        with self._lock:
            now = time.monotonic_ns()
            if self._at is None or now - self._at[0] > self.relatch_s * 1e9:
                t0 = time.monotonic_ns()
                ticks = self.cam.device_time()
                self._at = ((t0 + time.monotonic_ns()) // 2, ticks)
                now = time.monotonic_ns()
            return self._at[1] + int((now - self._at[0]) * self.ticks_per_ns)


def _action_scheduler(action: dict, cam: AravisCamera):
    from .gev_action import ActionScheduler, ActionSender

    try:
        keys = tuple(int(action[k]) for k in ACTION_KEYS[:3])
        lead = float(action.get("action_lead_ms", DEFAULT_ACTION_LEAD_MS))
        key = (*keys, lead, action.get("action_broadcast"))
        with _schedulers_lock:
            if key not in _schedulers:
                sender = ActionSender([], *keys, broadcast=action.get("action_broadcast"))
                _schedulers[key] = (ActionScheduler(sender, LatchedClock(cam), lead), [])
            sched, users = _schedulers[key]
            users.append(cam)
    except (TypeError, ValueError) as e:
        raise CaptureError(f"camera {cam.name}: [sync] action settings: {e}") from None
    return sched


def _release_scheduler(sched, cam: AravisCamera):
    with _schedulers_lock:
        for key, (s, users) in list(_schedulers.items()):
            if s is sched:
                if cam in users:
                    users.remove(cam)
                sched.sender.remove(cam._gvcp_address)
                if users and sched.clock_ns.cam is cam:  # the clock camera leaves: latch another one
                    try:
                        sched.clock_ns = LatchedClock(users[0])
                    except CaptureError as e:
                        log.warning("action clock: %s", e)
                if not users:
                    sched.sender.close()
                    del _schedulers[key]
