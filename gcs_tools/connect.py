"""One MAVLink connection to a vehicle, as a ground station holds it.

:class:`Vehicle` opens a pymavlink URL (default: QGroundControl's port of
instance N, ``udpin:0.0.0.0:14550+N``), waits for the autopilot's first
HEARTBEAT, then keeps the latest of each message, the vehicle's clock
(``time_boot_ms``, simulated time in the SITL) and its STATUSTEXTs. It sends
a GCS HEARTBEAT each second, runs commands to their COMMAND_ACK (with the
STATUSTEXT that explains a refusal) and can record everything it receives
and sends (:class:`gcs_tools.record.Recorder`).

Every failure is a :class:`ToolError` whose message is one sentence.
"""

from __future__ import annotations

import collections
import errno
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from mav6.link.ports import Ports  # noqa: E402

M = mavutil.mavlink
GCS_SYSID = 255  # QGroundControl's system id
GCS_COMPID = 190  # MAV_COMP_ID_MISSIONPLANNER, as QGroundControl
HEARTBEAT_PERIOD_S = 1.0
LINK_LOST_S = 5.0  # no vehicle heartbeat for this long (wall clock): the link is lost
CLOCK_STALL_S = 8.0  # the vehicle's clock did not move for this long: the simulator stopped
PREARM_CHECK = M.MAV_SYS_STATUS_PREARM_CHECK

# PX4 flight modes: name → (main mode, sub mode) (px4_custom_mode.h); names as pymavlink prints them.
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "TAKEOFF": (4, 2), "LOITER": (4, 3),
    "MISSION": (4, 4), "RTL": (4, 5), "LAND": (4, 6), "FOLLOWME": (4, 8), "OFFBOARD": (6, 0), "STABILIZED": (7, 0),
}
MODE_ALIASES = {"HOLD": "LOITER", "AUTO.LOITER": "LOITER", "AUTO.MISSION": "MISSION", "AUTO.RTL": "RTL",
                "RETURN": "RTL", "AUTO.LAND": "LAND", "AUTO.TAKEOFF": "TAKEOFF", "POSITION": "POSCTL",
                "ALTITUDE": "ALTCTL", "AUTO.FOLLOW_TARGET": "FOLLOWME", "FOLLOW_ME": "FOLLOWME"}
MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                    5: "IN_PROGRESS", 6: "CANCELLED"}
LANDED_STATE_NAMES = {0: "unknown", 1: "on ground", 2: "in air", 3: "taking off", 4: "landing"}


class ToolError(Exception):
    """A failure the user sees as one sentence (no traceback)."""


def mode_key(name: str) -> str:
    """Canonical PX4 mode name ('hold', 'AUTO.LOITER' → 'LOITER'), or ToolError."""
    key = name.strip().upper()
    key = MODE_ALIASES.get(key, key)
    if key not in PX4_MODES:
        raise ToolError(f"unknown flight mode {name!r}; known: {', '.join(sorted(PX4_MODES))} (and HOLD, RETURN)")
    return key


def decode_mode(custom_mode: int) -> str:
    """A PX4 HEARTBEAT.custom_mode as a mode name ('MODE(main.sub)' when unknown)."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    for name, (m, s) in PX4_MODES.items():
        if m == main and (s == sub or (main != 4 and s == 0)):
            return name
    return f"MODE({main}.{sub})"


def default_url(instance: int, api: bool = False) -> str:
    p = Ports(instance)
    return f"udpin:0.0.0.0:{p.api_remote if api else p.gcs_remote}"


def _check_udpin_free(url: str) -> None:
    """A udpin URL whose port another program holds (QGroundControl?) fails here, in one sentence."""
    if not url.startswith("udpin:"):
        return
    host, _, port = url[len("udpin:"):].rpartition(":")
    try:
        port_n = int(port)
    except ValueError:
        raise ToolError(f"bad connection URL {url!r}: expected udpin:HOST:PORT") from None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host or "0.0.0.0", port_n))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise ToolError(f"UDP port {port_n} is already in use by another program (QGroundControl? "
                                f"another gcs_tools?): close it, or connect elsewhere with --connect / --api") from None
            raise ToolError(f"cannot listen on {url}: {e.strerror}") from None


@dataclass
class StatusText:
    wall_s: float
    severity: int
    text: str


@dataclass
class VehicleState:
    armed: bool = False
    mode: str = "?"
    time_boot_ms: int = 0
    landed_state: int = 0
    last: dict[str, object] = field(default_factory=dict)


class Vehicle:
    """A connected vehicle (system ``target_system``), see the module docstring."""

    def __init__(self, url: str, timeout_s: float = 10.0, recorder=None,
                 on_statustext: Callable[[StatusText], None] | None = None, sysid: int | None = None) -> None:
        _check_udpin_free(url)
        try:
            self.master = mavutil.mavlink_connection(url, source_system=GCS_SYSID, source_component=GCS_COMPID)
        except (OSError, ValueError) as e:
            raise ToolError(f"cannot open {url}: {getattr(e, 'strerror', None) or e}") from None
        self.url = url
        self.recorder = recorder
        self.on_statustext = on_statustext
        self.state = VehicleState()
        self.statustexts: collections.deque[StatusText] = collections.deque(maxlen=50)
        self._chunks: dict[int, list[str]] = {}  # STATUSTEXT id → chunks of a text over 50 bytes
        self.target_system = 1
        self.target_component = 1
        self.wanted_sysid = sysid  # None: the first vehicle heard
        self._next_heartbeat_s = 0.0
        self._last_vehicle_hb_s = 0.0
        self._clock_moved_s = time.monotonic()
        self._handlers: list[Callable[[object], None]] = []
        self.clock_known = False  # a message with time_boot_ms has arrived
        self.watchdog: Callable[[], None] | None = None  # called on every pump (raises ToolError to stop)
        self._wait_heartbeat(timeout_s)

    # --- plumbing -------------------------------------------------------------
    def close(self) -> None:
        try:
            self.master.close()
        finally:
            if self.recorder is not None:
                self.recorder.close()

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def add_handler(self, fn: Callable[[object], None]) -> None:
        """Call ``fn(msg)`` for every message received from the vehicle."""
        self._handlers.append(fn)

    def send(self, msg) -> None:
        """Send a message (an ``*_encode`` result); recorded like received ones."""
        self.master.mav.send(msg)
        if self.recorder is not None:
            self.recorder.record(msg, sent=True)

    def _wait_heartbeat(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        others = 0
        while time.monotonic() < deadline:
            m = self._recv(0.2)
            if m is None:
                continue
            if m.get_type() == "HEARTBEAT" and m.type != M.MAV_TYPE_GCS and m.autopilot != M.MAV_AUTOPILOT_INVALID \
                    and self.wanted_sysid in (None, m.get_srcSystem()):
                self.target_system, self.target_component = m.get_srcSystem(), m.get_srcComponent()
                self._on_message(m)
                return
            others += 1
        if others and self.wanted_sysid is not None:
            raise ToolError(f"no HEARTBEAT from system {self.wanted_sysid} on {self.url} within {timeout_s:g} s "
                            "(instance N of gcs_tools stack is system N+1)")
        if others:
            raise ToolError(f"messages arrive on {self.url} but no vehicle HEARTBEAT within {timeout_s:g} s: "
                            "is that a vehicle's port?")
        raise ToolError(f"no heartbeat on {self.url} within {timeout_s:g} s: is the stack running "
                        "(gcs_tools stack) with the same -i?")

    def _recv(self, timeout_s: float):
        now = time.monotonic()
        if now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + HEARTBEAT_PERIOD_S
            self.send(self.master.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        try:
            m = self.master.recv_match(blocking=True, timeout=timeout_s)
        except ConnectionRefusedError:
            raise ToolError(f"nothing is listening at {self.url} (connection refused)") from None
        if m is None or m.get_type() == "BAD_DATA":
            return None
        return m

    def _on_message(self, m) -> None:
        if m.get_srcSystem() != self.target_system:
            return
        if self.recorder is not None:
            self.recorder.record(m)
        t = m.get_type()
        st = self.state
        st.last[t] = m
        now = time.monotonic()
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None and m.get_srcComponent() == self.target_component:
            if tb != st.time_boot_ms:
                self._clock_moved_s = now
            st.time_boot_ms = tb
            self.clock_known = True
        if t == "HEARTBEAT" and m.get_srcComponent() == self.target_component:
            self._last_vehicle_hb_s = now
            st.armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            st.mode = decode_mode(m.custom_mode)
        elif t == "EXTENDED_SYS_STATE":
            st.landed_state = m.landed_state
        elif t == "STATUSTEXT":
            text = self._join_statustext(m)
            if text is not None:
                s = StatusText(now, m.severity, text)
                self.statustexts.append(s)
                if self.on_statustext is not None:
                    self.on_statustext(s)
        for h in self._handlers:
            h(m)

    def _join_statustext(self, m) -> str | None:
        """The text of a STATUSTEXT, or None while a longer one is still arriving in chunks (common.xml:
        the same non-zero id, chunk_seq counting up, the last chunk shorter than 50 bytes)."""
        text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
        text = text.rstrip("\x00")
        msg_id = int(getattr(m, "id", 0) or 0)
        if not msg_id:
            return text
        parts = self._chunks.setdefault(msg_id, [])
        parts.append(text)
        if len(text.encode()) >= 50 and len(parts) < 20:
            return None
        return "".join(self._chunks.pop(msg_id))

    def pump(self, timeout_s: float = 0.05):
        """Receive one message from the vehicle (or None); raises ToolError when the link is lost."""
        m = self._recv(timeout_s)
        if self.watchdog is not None:
            self.watchdog()
        now = time.monotonic()
        if now - self._last_vehicle_hb_s > LINK_LOST_S:
            raise ToolError(f"lost the vehicle: no heartbeat on {self.url} for {LINK_LOST_S:g} s")
        if m is None or m.get_srcSystem() != self.target_system:
            return None
        self._on_message(m)
        return m

    def check_clock(self) -> None:
        """ToolError when the vehicle's clock stands still (the simulator stopped) during a flight."""
        if time.monotonic() - self._clock_moved_s > CLOCK_STALL_S:
            raise ToolError(f"the vehicle's clock stopped at t = {self.state.time_boot_ms / 1000:.1f} s for "
                            f"{CLOCK_STALL_S:g} s: is the SITL still running?")

    def wait(self, type_: str, cond: Callable[[object], bool] = lambda m: True, timeout_s: float = 10.0,
             each: Callable[[], None] | None = None, what: str | None = None):
        """The next ``type_`` message that satisfies ``cond``; ToolError after ``timeout_s`` (wall)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if each is not None:
                each()
            m = self.pump()
            if m is not None and m.get_type() == type_ and cond(m):
                return m
        raise ToolError(f"the vehicle sent no {what or type_} within {timeout_s:g} s")

    def wait_clock(self, timeout_s: float = 5.0) -> float:
        """The vehicle's clock, once a message has carried it (HEARTBEAT does not)."""
        deadline = time.monotonic() + timeout_s
        while not self.clock_known:
            if time.monotonic() > deadline:
                raise ToolError(f"the vehicle sent no timed message (ATTITUDE, …) within {timeout_s:g} s")
            self.pump()
        return self.time_s

    @property
    def time_s(self) -> float:
        """The vehicle's clock (time_boot_ms) in seconds: simulated time in the SITL."""
        return self.state.time_boot_ms / 1000.0

    # --- commands --------------------------------------------------------------
    def command(self, cmd: int, *params: float, name: str | None = None, each: Callable[[], None] | None = None,
                timeout_s: float = 1.5, tries: int = 3, check: bool = True) -> int:
        """COMMAND_LONG → COMMAND_ACK.result. With ``check``, a refusal is a ToolError that gives
        the result and the STATUSTEXT the vehicle sent with it."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        label = name or _command_name(cmd)
        sent_s = time.monotonic()
        ack = None
        for attempt in range(tries):
            self.send(self.master.mav.command_long_encode(self.target_system, self.target_component, cmd,
                                                          attempt, *p))
            try:
                ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout_s, each)
                break
            except ToolError:
                continue
        if ack is None:
            raise ToolError(f"the vehicle did not answer {label} ({tries} tries)")
        if ack.result in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS) or not check:
            return ack.result
        raise ToolError(f"the vehicle refused {label} ({MAV_RESULT_NAMES.get(ack.result, ack.result)})"
                        + self._reason_since(sent_s, each=each))

    def _reason_since(self, sent_s: float, wait_s: float = 0.5, each: Callable[[], None] | None = None) -> str:
        """': <STATUSTEXT>' the vehicle sent since ``sent_s`` (waiting up to ``wait_s`` for it), or ''.
        ``each`` is called while waiting (a stick stream must not pause)."""
        deadline = time.monotonic() + wait_s
        while True:
            since = [s for s in self.statustexts if s.wall_s >= sent_s]
            warnings = [s.text for s in since if s.severity <= M.MAV_SEVERITY_WARNING]  # a refusal's reason
            if warnings:
                return ": " + warnings[-1]
            if time.monotonic() >= deadline:
                return ": " + since[-1].text if since else ""
            if each is not None:
                each()
            self.pump()

    def set_mode(self, name: str, each: Callable[[], None] | None = None, timeout_s: float = 5.0) -> None:
        """DO_SET_MODE to a PX4 mode, confirmed by the heartbeat."""
        key = mode_key(name)
        main, sub = PX4_MODES[key]
        self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                     name=f"mode {key}", each=each)
        if self.state.mode != key:
            self.wait("HEARTBEAT", lambda m: decode_mode(m.custom_mode) == key, timeout_s, each,
                      what=f"heartbeat in mode {key}")

    def wait_ready(self, timeout_s: float = 60.0, each: Callable[[], None] | None = None) -> None:
        """Until SYS_STATUS says the pre-arm checks pass (estimator and GPS ready), or already armed."""
        if self.state.armed:
            return
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if each is not None:
                each()
            m = self.pump()
            if self.state.armed:
                return
            if m is not None and m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & PREARM_CHECK:
                return
        raise ToolError(f"the vehicle was not ready to arm within {timeout_s:g} s (pre-arm checks failing)"
                        + self._reason_since(0.0, 0.0))

    def arm(self, each: Callable[[], None] | None = None) -> None:
        if self.state.armed:
            return
        self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, name="arming", each=each)
        if not self.state.armed:
            self.wait("HEARTBEAT", lambda m: bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED), 5.0, each,
                      what="armed heartbeat")

    def request_message(self, msg_id: int, type_: str, timeout_s: float = 3.0):
        self.command(M.MAV_CMD_REQUEST_MESSAGE, msg_id, name=f"request {type_}")
        return self.wait(type_, timeout_s=timeout_s)

    def set_rate(self, msg_id: int, hz: float) -> None:
        self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz, name="SET_MESSAGE_INTERVAL")


def _command_name(cmd: int) -> str:
    e = M.enums["MAV_CMD"].get(cmd)
    return e.name.replace("MAV_CMD_", "") if e is not None else f"command {cmd}"


def open_vehicle(args, recorder=None, on_statustext=None) -> Vehicle:
    """The vehicle of the common options (``--connect``, ``-i``, ``--api``, ``--timeout``)."""
    url = args.connect or default_url(args.instance, getattr(args, "api", False))
    return Vehicle(url, args.timeout, recorder, on_statustext, getattr(args, "sysid", None))


__all__ = ["M", "PX4_MODES", "StatusText", "ToolError", "Vehicle", "decode_mode", "default_url", "mode_key",
           "open_vehicle"]
