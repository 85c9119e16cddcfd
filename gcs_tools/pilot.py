"""``gcs_tools pilot``: fly the vehicle yourself from a terminal (a Textual cockpit).

Three parts, so each can be tested on its own:

* :class:`SpringStick` and :func:`encode_manual_control` / :func:`encode_rc_override`
  (pure): keys push a stick, a released key lets it spring back; the sticks and
  the per-axis switches become MANUAL_CONTROL (default) or RC_CHANNELS_OVERRIDE.
* :class:`CockpitLink`: a thread that owns the MAVLink connection. It sends the
  sticks at a steady rate (``--rate``, 25 Hz) whatever the screen does, keeps a
  snapshot of what the vehicle reports, and runs the commands the keys ask for
  (arm, take off, land, …) without pausing the sticks.
* :class:`CockpitApp`: the screen (Textual), redrawn 10 times a second from the
  snapshot; keys go to the sticks, switches and command queue.

Terminals report key presses, not releases: a held key arrives as a press and
then the terminal's auto-repeat. So a stick stays where a key put it for
KEY_HOLD_S after the last press (longer than the usual first auto-repeat delay,
so a held key holds it steadily) and then returns to centre linearly in
STICK_RETURN_S: a released key is back at centre within 1 s.

Closing the cockpit (``q``) releases everything cleanly: switches released and
sticks centred for a moment, then Hold if the vehicle is flying in a pilot mode
or with a pilot axis, then the input stops (RC: an explicit release). The
vehicle says it holds in a STATUSTEXT, which the cockpit prints as it exits.
"""

from __future__ import annotations

import collections
import math
import queue
import threading
import time
from dataclasses import dataclass, field

from gcs_tools.connect import LANDED_STATE_NAMES, M, StatusText, ToolError, Vehicle
from gcs_tools.ui import SEVERITY_NAMES

AXES = ("alt", "yaw", "roll/y", "pitch/x")  # AXMODE's order (2 bits an axis)
MODE_NAMES = ("auto", "semi", "manual", "?")
SWITCH_CYCLE = ("auto", "semi", "manual")
KEY_HOLD_S = 0.7  # a stick stays put this long after its key's last press (auto-repeat delays are 0.25-0.66 s)
STICK_RETURN_S = 0.3  # then it springs back to centre in this long
STICK_LEVEL = 0.5  # a key deflects its stick this far (a shifted key: fully)
DEFAULT_RATE_HZ = 25.0
RELEASE_S = 0.5  # on quit: released switches and centred sticks are sent this long before the input stops
UINT16_MAX = 0xFFFF
# MANUAL_CONTROL aux switch values (autopilot.rc: below -400 auto, above 400 manual)
AUX_VALUE = {"auto": -1000, "semi": 0, "manual": 1000}
SWITCH_US = {"auto": 1000, "semi": 1500, "manual": 2000}

# key → (stick, direction, level); the shifted key deflects fully
STICK_KEYS: dict[str, tuple[str, float, float]] = {
    "right": ("roll", 1.0, STICK_LEVEL), "left": ("roll", -1.0, STICK_LEVEL),
    "up": ("pitch", 1.0, STICK_LEVEL), "down": ("pitch", -1.0, STICK_LEVEL),
    "w": ("throttle", 1.0, STICK_LEVEL), "s": ("throttle", -1.0, STICK_LEVEL),
    "d": ("yaw", 1.0, STICK_LEVEL), "a": ("yaw", -1.0, STICK_LEVEL),
    "shift+right": ("roll", 1.0, 1.0), "shift+left": ("roll", -1.0, 1.0),
    "shift+up": ("pitch", 1.0, 1.0), "shift+down": ("pitch", -1.0, 1.0),
    "W": ("throttle", 1.0, 1.0), "S": ("throttle", -1.0, 1.0),
    "D": ("yaw", 1.0, 1.0), "A": ("yaw", -1.0, 1.0),
}
SWITCH_KEYS = {"1": 0, "2": 1, "3": 2, "4": 3}  # cycle that axis's switch semi → manual → auto → semi
COMMAND_KEYS = {"g": "arm", "k": "disarm", "t": "takeoff", "l": "land", "r": "rtl", "h": "hold",
                "p": "position"}
HELP = ("arrows roll/pitch  w/s throttle  a/d yaw  (shift: full stick)   1-4 switch alt/yaw/roll/pitch  "
        "0 release switches   t takeoff  g arm  k disarm  l land  r RTL  h hold  p position   q quit")


class SpringStick:
    """One stick axis in [-1, 1], pushed by key presses, springing back to 0 (see the module docstring)."""

    def __init__(self) -> None:
        self._target = 0.0
        self._pressed_s = -math.inf

    def press(self, value: float, now_s: float) -> None:
        self._target = max(-1.0, min(1.0, value))
        self._pressed_s = now_s

    def value(self, now_s: float) -> float:
        since = now_s - self._pressed_s - KEY_HOLD_S
        if since <= 0.0:
            return self._target
        return self._target * max(0.0, 1.0 - since / STICK_RETURN_S)


@dataclass
class StickState:
    """What the cockpit sends: sticks in [-1, 1] (throttle: 0 = centred), switches None = released."""

    roll: float = 0.0
    pitch: float = 0.0  # + = pushed forward
    throttle: float = 0.0
    yaw: float = 0.0
    switches: list[str | None] = field(default_factory=lambda: [None] * 4)


def encode_manual_control(mav, target_system: int, s: StickState):
    """MANUAL_CONTROL as PX4 reads it: x pitch, y roll, r yaw in ±1000, z throttle 0..1000 (500 centred);
    the set switches on aux1..aux4 with their enabled_extensions bits."""
    ext = sum(1 << (2 + i) for i, sw in enumerate(s.switches) if sw is not None)
    aux = [AUX_VALUE[sw] if sw is not None else 0 for sw in s.switches]

    def k(v: float) -> int:
        return int(round(max(-1.0, min(1.0, v)) * 1000))

    z = int(round(500 + max(-1.0, min(1.0, s.throttle)) * 500))
    return mav.manual_control_encode(target_system, k(s.pitch), k(s.roll), z, k(s.yaw), 0, 0, ext, 0, 0,
                                     *aux, 0, 0)


def encode_rc_override(mav, target_system: int, target_component: int, s: StickState | None):
    """RC_CHANNELS_OVERRIDE (PROTOCOL.md "RC"): sticks on 1-4, switches on 5-8; None releases every channel."""
    if s is None:
        ch = [0] * 8
    else:
        def us(v: float) -> int:
            return int(round(1500 + max(-1.0, min(1.0, v)) * 500))

        ch = [us(s.roll), us(s.pitch), us(s.throttle), us(s.yaw)] + [
            SWITCH_US[sw] if sw is not None else 0 for sw in s.switches]
    return mav.rc_channels_override_encode(target_system, target_component, *ch, *([UINT16_MAX] * 10))


@dataclass
class Snapshot:
    """What the screen shows, copied out of the link thread."""

    connected: bool = False
    time_s: float = 0.0
    mode: str = "?"
    armed: bool = False
    phase: int = 0
    axmode: int | None = None
    pos_ned_m: tuple[float, float, float] | None = None
    yaw_deg: float | None = None
    sp_ned_m: tuple[float, float, float] | None = None
    sp_yaw_deg: float | None = None
    battery_pct: int | None = None
    battery_v: float | None = None
    landed: str = "?"
    sticks: StickState = field(default_factory=StickState)
    sent: int = 0
    texts: list[str] = field(default_factory=list)
    error: str | None = None


class CockpitLink(threading.Thread):
    """The cockpit's MAVLink side, in its own thread (see the module docstring)."""

    def __init__(self, vehicle: Vehicle, send: str = "manual", rate_hz: float = DEFAULT_RATE_HZ,
                 gamepad=None) -> None:
        super().__init__(name="cockpit-link", daemon=True)
        if send not in ("manual", "rc"):
            raise ToolError(f"--send takes manual or rc, not {send!r}")
        self.vehicle = vehicle
        self.send_kind = send
        self.period_s = 1.0 / rate_hz
        self.gamepad = gamepad
        self.sticks = {name: SpringStick() for name in ("roll", "pitch", "throttle", "yaw")}
        self.switches: list[str | None] = [None] * 4
        self._lock = threading.Lock()
        self._commands: queue.Queue[str] = queue.Queue()
        self._stop = threading.Event()
        self._done = threading.Event()
        self._next_send_s = 0.0
        self._texts: collections.deque[str] = collections.deque(maxlen=200)
        self.final_texts: list[str] = []  # what the vehicle said while the cockpit closed
        self._snap = Snapshot()
        self._sent = 0
        self._last_sent = StickState()
        vehicle.on_statustext = self._on_statustext  # (texts over 50 bytes arrive joined)

    # --- called from the screen's thread ------------------------------------------
    def press(self, key: str) -> bool:
        """A key: a stick, a switch or a command. False if the key means nothing here."""
        now = time.monotonic()
        with self._lock:
            if key in STICK_KEYS:
                name, sign, level = STICK_KEYS[key]
                self.sticks[name].press(sign * level, now)
                return True
            if key in SWITCH_KEYS:
                i = SWITCH_KEYS[key]
                cur = self.switches[i]  # released (the flight mode's preset) → semi first: the usual flip
                self.switches[i] = SWITCH_CYCLE[(SWITCH_CYCLE.index(cur) + 1) % 3] if cur else "semi"
                return True
            if key == "0":
                self.switches = [None] * 4
                return True
        if key in COMMAND_KEYS:
            self._commands.put(COMMAND_KEYS[key])
            return True
        return False

    def snapshot(self) -> Snapshot:
        with self._lock:
            s = self._snap
            return Snapshot(**{**s.__dict__, "texts": list(self._texts), "sticks": self._last_sent, "sent": self._sent})

    def close(self, timeout_s: float = 10.0) -> list[str]:
        """Release and stop (see the module docstring); returns what the vehicle said meanwhile."""
        self._stop.set()
        self._done.wait(timeout_s)
        return list(self.final_texts)

    # --- the thread -----------------------------------------------------------------
    def _stick_state(self, now: float) -> StickState:
        return StickState(*(self.sticks[n].value(now) for n in ("roll", "pitch", "throttle", "yaw")),
                          switches=list(self.switches))

    def _on_statustext(self, st: StatusText) -> None:
        sev = "" if st.severity >= 5 else f"{SEVERITY_NAMES.get(st.severity, st.severity)}: "  # warnings and worse
        with self._lock:
            self._texts.append(f"{self.vehicle.time_s:7.1f} s  {sev}{st.text}")
        if self._stop.is_set():
            self.final_texts.append(st.text)

    def service(self) -> None:
        """Send the sticks when due (also called while a command waits for its answer)."""
        now = time.monotonic()
        if now < self._next_send_s:
            return
        self._next_send_s = max(now, self._next_send_s + self.period_s)  # steady, no catch-up burst
        with self._lock:
            s = self._stick_state(now)
        if self.gamepad is not None:  # added to the keys' deflection; read in this thread only
            pad = self.gamepad.read()
            s.roll, s.pitch, s.throttle, s.yaw = (max(-1.0, min(1.0, a + b)) for a, b in
                                                  zip((s.roll, s.pitch, s.throttle, s.yaw), pad, strict=True))
        self._send_sticks(s)

    def _send_sticks(self, s: StickState | None) -> None:
        v = self.vehicle
        if self.send_kind == "rc":
            v.send(encode_rc_override(v.master.mav, v.target_system, v.target_component, s))
        elif s is not None:
            v.send(encode_manual_control(v.master.mav, v.target_system, s))
        with self._lock:
            self._sent += 1
            if s is not None:
                self._last_sent = s

    def _update_snapshot(self) -> None:
        st = self.vehicle.state
        last = st.last
        with self._lock:
            sn = self._snap
            sn.connected = True
            sn.time_s, sn.mode, sn.armed = self.vehicle.time_s, st.mode, st.armed
            sn.landed = LANDED_STATE_NAMES.get(st.landed_state, "?")
            p = last.get("LOCAL_POSITION_NED")
            if p is not None:
                sn.pos_ned_m = (p.x, p.y, p.z)
            a = last.get("ATTITUDE")
            if a is not None:
                sn.yaw_deg = math.degrees(a.yaw)
            t = last.get("POSITION_TARGET_LOCAL_NED")
            if t is not None:
                sn.sp_ned_m, sn.sp_yaw_deg = (t.x, t.y, t.z), math.degrees(t.yaw)
            b = last.get("SYS_STATUS")
            if b is not None:
                sn.battery_pct = None if b.battery_remaining < 0 else int(b.battery_remaining)
                sn.battery_v = None if b.voltage_battery == UINT16_MAX else b.voltage_battery / 1000.0

    def _on_message(self, m) -> None:
        if m.get_type() == "NAMED_VALUE_INT":
            name = m.name if isinstance(m.name, str) else m.name.decode(errors="replace")
            with self._lock:
                if name.rstrip("\x00") == "AXMODE":
                    self._snap.axmode = int(m.value)
                elif name.rstrip("\x00") == "PHASE":
                    self._snap.phase = int(m.value)

    def _say(self, text: str) -> None:
        with self._lock:
            self._texts.append(f"{self.vehicle.time_s:7.1f} s  cockpit: {text}")

    def _run_command(self, name: str) -> None:
        v = self.vehicle
        try:
            if name == "arm":
                v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, name="arming", each=self.service)
            elif name == "disarm":
                v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, name="disarming", each=self.service)
            elif name == "takeoff":  # PX4's order: take-off mode first, then arm
                v.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan,
                          name="TAKEOFF", each=self.service)
                if not v.state.armed:
                    v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, name="arming", each=self.service)
            elif name == "land":
                v.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan, name="LAND",
                          each=self.service)
            elif name == "rtl":
                v.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, name="RTL", each=self.service)
            elif name in ("hold", "position"):
                v.set_mode("LOITER" if name == "hold" else "POSCTL", each=self.service)
        except ToolError as e:
            self._say(str(e))

    def run(self) -> None:
        v = self.vehicle
        v.add_handler(self._on_message)
        try:
            while not self._stop.is_set():
                self.service()
                try:
                    name = self._commands.get_nowait()
                except queue.Empty:
                    name = None
                if name is not None:
                    self._run_command(name)
                v.pump(0.005)
                self._update_snapshot()
            self._release()
        except ToolError as e:
            with self._lock:
                self._snap.error = str(e)
        except Exception as e:  # the screen shows it in one line; the thread must not die silently
            with self._lock:
                self._snap.error = f"cockpit link failed: {e!r}"
        finally:
            self._done.set()

    def _release(self) -> None:
        """Quit: switches released and sticks centred for RELEASE_S, Hold if a pilot is flying it, input off."""
        v = self.vehicle
        for stick in self.sticks.values():
            stick.press(0.0, -math.inf)
        self.switches = [None] * 4
        end = time.monotonic() + RELEASE_S
        while time.monotonic() < end:
            self.service()
            v.pump(0.005)
        st = v.state
        ax = self._snap.axmode or 0
        piloted = st.mode in ("MANUAL", "STABILIZED", "ALTCTL", "POSCTL") or ax != 0
        if st.armed and piloted:
            try:
                v.set_mode("LOITER", each=self.service)
            except ToolError as e:
                self.final_texts.append(f"cockpit: {e}")
        if self.send_kind == "rc":  # an explicit release: the vehicle sees no loss
            for _ in range(3):
                self._send_sticks(None)
        # flying, the vehicle says what it does now the input has stopped (MANUAL_CONTROL: after COM_RC_LOSS_T)
        deadline = time.monotonic() + (5.0 if st.armed else 0.0)  # COM_RC_LOSS_T: 0.5 s by default (PX4's)
        while time.monotonic() < deadline and not any(("holding" in t or "Hold" in t) for t in self.final_texts):
            v.pump(0.02)


class Gamepad:
    """A joystick through pygame (the ``gamepad`` extra), read as (roll, pitch, throttle, yaw) in [-1, 1].

    ``axes`` maps them to the pad's axis numbers, a leading '-' inverting one: the default
    3,-4,-1,0 is Mode 2 on an Xbox-style pad under Linux (right stick roll/pitch, left stick
    throttle/yaw; SDL's y axes point down, hence the inversions)."""

    def __init__(self, axes: str = "3,-4,-1,0", index: int = 0) -> None:
        try:
            import os

            os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
            os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # no window: events only (joystick)
            os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
            import pygame
        except ImportError:
            raise ToolError("--gamepad needs pygame: pip install 'mav6-sitl[gamepad]'") from None
        self.map = parse_axes(axes)
        self._pygame = pygame
        pygame.display.init()  # the event queue (event.pump) lives in the video subsystem
        pygame.joystick.init()
        if pygame.joystick.get_count() <= index:
            raise ToolError(f"no gamepad {index} found (pygame sees {pygame.joystick.get_count()})")
        self.js = pygame.joystick.Joystick(index)
        self.js.init()
        need = max(abs(a) for a, _ in self.map)
        if self.js.get_numaxes() <= need:
            raise ToolError(f"gamepad {self.js.get_name()!r} has {self.js.get_numaxes()} axes; --gamepad-axes "
                            f"asks for axis {need}")

    def read(self) -> tuple[float, ...]:
        self._pygame.event.pump()
        return tuple(sign * self.js.get_axis(a) for a, sign in self.map)


def parse_axes(text: str) -> list[tuple[int, float]]:
    """'3,-4,-1,0' → [(3, 1.0), (4, -1.0), (1, -1.0), (0, 1.0)]; a bad list is a ToolError."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 4:
        raise ToolError(f"--gamepad-axes takes four axis numbers (roll,pitch,throttle,yaw), not {text!r}")
    out = []
    for p in parts:
        try:
            n = int(p)
        except ValueError:
            raise ToolError(f"--gamepad-axes: {p!r} is not an axis number") from None
        out.append((abs(n), -1.0 if p.startswith("-") else 1.0))
    return out


# --- the screen --------------------------------------------------------------------------

def _fmt(v: float | None, unit: str, width: int = 7) -> str:
    return f"{'—':>{width}}" if v is None or not math.isfinite(v) else f"{v:{width}.1f}{unit}"


def panel_text(s: Snapshot, link_desc: str) -> str:
    """The cockpit's panel as plain text (the screen shows it; tests read it)."""
    phase_names = {0: "0 (on ground)", 1: "1 altitude", 2: "2 yaw", 3: "3 roll/y", 4: "4 pitch/x"}
    batt = "—" if s.battery_pct is None else f"{s.battery_pct}%"
    if s.battery_v is not None:
        batt += f" {s.battery_v:.1f} V"
    lines = [
        f"{link_desc}",
        f"t = {s.time_s:7.1f} s   mode {s.mode:<10} {'ARMED' if s.armed else 'disarmed':<9} {s.landed:<10} "
        f"Table I phase {phase_names.get(s.phase, s.phase)}   battery {batt}",
        "",
        f"{'axis':<8} {'mode':<7} {'switch':<7} {'stick':>6} {'setpoint':>10} {'estimate':>10}",
    ]
    p, sp = s.pos_ned_m, s.sp_ned_m
    rows = (
        ("alt", s.sticks.throttle, None if sp is None else -sp[2], None if p is None else -p[2], " m"),
        ("yaw", s.sticks.yaw, s.sp_yaw_deg, s.yaw_deg, "°"),
        ("roll/y", s.sticks.roll, None if sp is None else sp[1], None if p is None else p[1], " m"),
        ("pitch/x", s.sticks.pitch, None if sp is None else sp[0], None if p is None else p[0], " m"),
    )
    for i, (name, stick, spv, est, unit) in enumerate(rows):
        mode = "?" if s.axmode is None else MODE_NAMES[(s.axmode >> (2 * i)) & 3]
        sw = s.sticks.switches[i] or "-"
        lines.append(f"{name:<8} {mode:<7} {sw:<7} {stick:+6.2f} {_fmt(spv, unit, 8):>10} {_fmt(est, unit, 8):>10}")
    lines.append("")
    lines.append(f"sticks sent: {s.sent}   (alt: height up; yaw: heading; roll/y: east; pitch/x: north)")
    if s.error:
        lines.append(f"LINK ERROR: {s.error}")
    return "\n".join(lines)


def make_app(link: CockpitLink, link_desc: str):
    """The Textual app (imported here so ``gcs_tools --help`` stays instant)."""
    from textual.app import App, ComposeResult
    from textual.widgets import RichLog, Static

    class CockpitApp(App):
        TITLE = "3P-MAV6 cockpit"
        CSS = """
        #panel { height: auto; padding: 0 1; }
        #texts { height: 1fr; border: round $accent; }
        #help { height: auto; padding: 0 1; color: $text-muted; }
        """
        ENABLE_COMMAND_PALETTE = False

        def __init__(self) -> None:
            super().__init__()
            self.link = link
            self._shown_texts = 0

        def compose(self) -> ComposeResult:
            yield Static("", id="panel")
            yield RichLog(id="texts", max_lines=200, wrap=True)
            yield Static(HELP, id="help")

        def on_mount(self) -> None:
            self.query_one("#texts", RichLog).border_title = "vehicle messages (STATUSTEXT)"
            self.set_interval(0.1, self.refresh_panel)  # the screen's rate; the sticks keep their own

        def refresh_panel(self) -> None:
            s = self.link.snapshot()
            self.query_one("#panel", Static).update(panel_text(s, link_desc))
            log = self.query_one("#texts", RichLog)
            for line in s.texts[self._shown_texts:]:
                log.write(line)
            self._shown_texts = len(s.texts)

        def on_key(self, event) -> None:
            if event.key in ("q", "ctrl+c"):
                event.stop()
                self.exit()
                return
            if self.link.press(event.key if event.character is None or not event.character.isupper()
                               else event.character):
                event.stop()

    return CockpitApp()


def cmd_pilot(args) -> int:
    from gcs_tools.connect import open_vehicle
    from gcs_tools.ui import say

    if not 5.0 <= args.rate <= 100.0:
        raise ToolError("--rate must be between 5 and 100 Hz")
    gamepad = Gamepad(args.gamepad_axes) if args.gamepad else None
    vehicle = open_vehicle(args)
    try:
        link = CockpitLink(vehicle, args.send, args.rate, gamepad)
        kind = "MANUAL_CONTROL" if args.send == "manual" else "RC_CHANNELS_OVERRIDE"
        desc = f"system {vehicle.target_system} on {vehicle.url}: {kind} at {args.rate:g} Hz"
        link.start()
        app = make_app(link, desc)
        app.run()
        said = link.close()
        error = link.snapshot().error
    finally:
        vehicle.close()
    if error:
        raise ToolError(error)
    say("cockpit closed: sticks released" + (f"; vehicle: {'; '.join(said)}" if said else ""))
    return 0


__all__ = ["CockpitLink", "Gamepad", "SpringStick", "StickState", "cmd_pilot", "encode_manual_control",
           "encode_rc_override", "make_app", "panel_text", "parse_axes"]
