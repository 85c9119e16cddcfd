"""Sticks and per-axis mode switches from RC_CHANNELS_OVERRIDE (PROTOCOL.md "RC").

Pure: the commander hands in the channel values (µs, 0 = released) and the
flight mode; this module says which axis is auto, semi or manual and what
the sticks ask. The paper pairs each control input with its coordinates:
altitude (throttle), yaw, roll ↔ y (east), pitch ↔ x (north); a semi or
manual stick acts on those coordinates in the NED frame, whatever the
heading, so per-axis modes never mix axes.

Stick directions (a pilot's, Mode 2): channel 1 above 1500 µs rolls right
and moves east (+y); channel 2 above 1500 µs is the stick pushed forward:
nose down, moving north (+x); channel 3 is throttle (1000 idle, 2000
full); channel 4 above 1500 yaws right (clockwise seen from above). A
ground station that maps a joystick the other way reverses the channel.

Channels 5-8 choose the mode of altitude, yaw, roll/y, pitch/x: below
1300 µs auto, 1300-1700 semi, above 1700 manual; released (0) or never
sent, the flight mode's preset applies. A value outside 800-2200 µs is
garbage and is ignored (the channel keeps its last good value); a switch
must hold a new position for RC_SW_DEBOUNCE (wall-clock) before the axis
changes mode, so a switch flickering every packet changes nothing.

MANUAL_CONTROL (what QGroundControl sends from a joystick, and MAVSDK's
manual_control plugin) is a second stick source, with PX4's scaling
(mavlink_receiver): x = pitch (+ forward), y = roll (+ right), r = yaw
(+ clockwise), each in [-1000, 1000], and z = thrust in [0, 1000] (PX4
reads 0..1000 as throttle idle..full, 500 centred). The values are mapped
onto the channels above (:func:`manual_control_channels`: 1500 µs + v/2;
throttle 1000 µs + z), so both sources share one path, dead zone and
debounce, and RC_CHANNELS shows what the vehicle follows. The per-axis
switches are aux1..aux4 (altitude, yaw, roll/y, pitch/x) when
``enabled_extensions`` bits 2..5 say they are valid: below
-400 auto, -400..400 semi, above 400 manual (the same thresholds as 1300 /
1700 µs); an aux whose bit is clear is released (the flight mode's preset).
aux5, aux6 are kept on channels 9, 10 with no function. INT16_MAX on x, y,
z or r marks that axis invalid (common.xml): it reads as centred. Buttons
are kept and do nothing, as in PX4 (whose switches act only for an RC
source; QGroundControl turns joystick buttons into commands itself).

Which source flies is PX4's COM_RC_IN_MODE (ManualControlSelector): 0 RC
only, 1 MAVLink only, 2 either (the first valid one, the other when it is
lost), 3 the first source ever seen, until restart (PX4's default), 4
none, 5 RC first with MAVLink as fallback, 6 MAVLink first with RC as
fallback. "RC" here is RC_CHANNELS_OVERRIDE; each link's MANUAL_CONTROL is
its own MAVLink source. A source is lost COM_RC_LOSS_T (wall clock) after
its last message; then the next valid source takes over, or, with none,
the pilot's axes return to auto (the commander's failsafe). A sample that
is not used says why (:meth:`RcInput.update`), so a pilot whose sticks do
nothing is told (PX4 is silent there).
"""

from __future__ import annotations

import collections
import enum
import math
from dataclasses import dataclass

import numpy as np

from autopilot.params import ParamDef
from autopilot.vehicle_status import FlightMode, StickSource
from mav6.quat import wrap_pi
from mav6.records import record


class AxisMode(enum.IntEnum):
    AUTO = 0
    SEMI = 1
    MANUAL = 2


# Axis order: as AXMODE packs them (2 bits an axis, bits 0-1 altitude, ...).
ALT, YAW, ROLL_Y, PITCH_X = 0, 1, 2, 3
AXIS_NAMES = ("alt", "yaw", "roll/y", "pitch/x")
# Where each positional axis lives in the setpoint: its NED index (down, east, north); yaw has none.
NED_INDEX = {ALT: 2, ROLL_Y: 1, PITCH_X: 0}
N_AXES = 4

CH_ROLL, CH_PITCH, CH_THROTTLE, CH_YAW = 0, 1, 2, 3  # 0-based channel indices
CH_SWITCH0 = 4  # channels 5..8: the switches of ALT, YAW, ROLL_Y, PITCH_X
PULSE_MIN_US, PULSE_MAX_US = 800, 2200  # plausible pulse widths; others are garbage
STICK_LOW_US, STICK_CENTRE_US, STICK_HIGH_US = 1000, 1500, 2000
SWITCH_SEMI_US, SWITCH_MANUAL_US = 1300, 1700

RC_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("MAN_TILT_MAX", 20.0, 1.0, 45.0, "deg", "Tilt at full roll/pitch stick on a manual axis"),
    ParamDef("MAN_YAW_RATE", 45.0, 5.0, 200.0, "deg/s", "Yaw rate at full yaw stick (manual and semi yaw)"),
    ParamDef("MAN_SEMI_VXY", 2.0, 0.1, 10.0, "m/s", "Speed of the x/y setpoint at full stick on a semi axis"),
    ParamDef("MAN_SEMI_VZ", 1.5, 0.1, 5.0, "m/s", "Climb rate of the altitude setpoint at full semi throttle"),
    ParamDef("MAN_DEADZONE", 0.05, 0.0, 0.3, "", "Stick dead zone around centre, fraction of half travel"),
    ParamDef("RC_SW_DEBOUNCE", 0.2, 0.0, 2.0, "s", "A mode switch must hold a new position this long"),
)

# The stick-source parameters: PX4's names, numbering and defaults (autopilot.gcs.px4_params lists them for
# ground stations). "RC" is RC_CHANNELS_OVERRIDE (there is no receiver), "MAVLink" is MANUAL_CONTROL.
COM_RC_IN_MODE = ParamDef(
    "COM_RC_IN_MODE", 3, 0, 6, "",
    "Stick source: 0 RC only, 1 MAVLink (MANUAL_CONTROL) only, 2 either with fallback, 3 the first "
    "one kept, 4 none, 5 RC first, MAVLink fallback, 6 MAVLink first, RC fallback", "int")
COM_RC_LOSS_T = ParamDef(
    "COM_RC_LOSS_T", 0.5, 0.0, 35.0, "s",
    "Stick input (RC override, MANUAL_CONTROL) loss timeout, wall clock: pilot axes return to auto, "
    "then NAV_RCL_ACT")

# COM_RC_IN_MODE values
IN_RC, IN_MAVLINK, IN_EITHER, IN_KEEP_FIRST, IN_DISABLED, IN_RC_FIRST, IN_MAVLINK_FIRST = range(7)

# The flight modes as presets of the per-axis modes (PROTOCOL.md "Flight modes").
_PRESETS: dict[FlightMode, tuple[AxisMode, AxisMode, AxisMode, AxisMode]] = {
    FlightMode.MANUAL: (AxisMode.MANUAL,) * N_AXES,
    FlightMode.STABILIZED: (AxisMode.MANUAL,) * N_AXES,
    # PX4's ALTCTL: throttle moves the altitude setpoint, sticks tilt, yaw stick turns
    FlightMode.ALTCTL: (AxisMode.SEMI, AxisMode.SEMI, AxisMode.MANUAL, AxisMode.MANUAL),
    # POSCTL is the paper's semi-automatic mode: the pilot moves the coordinates
    FlightMode.POSCTL: (AxisMode.SEMI,) * N_AXES,
}
_AUTO = (AxisMode.AUTO,) * N_AXES


def preset(mode: FlightMode) -> tuple[AxisMode, ...]:
    return _PRESETS.get(mode, _AUTO)


def pack_axmode(modes: tuple[AxisMode, ...]) -> int:
    """NAMED_VALUE_INT AXMODE: 2 bits an axis."""
    return sum(int(m) << (2 * i) for i, m in enumerate(modes))


def describe(modes: tuple[AxisMode, ...]) -> str:
    return "Axes " + ", ".join(f"{n} {m.name.lower()}" for n, m in zip(AXIS_NAMES, modes, strict=True))


@dataclass(frozen=True)
class Sticks:
    """Stick deflections: roll, pitch, yaw in [-1, 1] (dead zone applied), throttle in [0, 1]."""

    roll: float = 0.0
    pitch: float = 0.0  # + = pushed forward
    yaw: float = 0.0
    throttle: float = 0.5
    throttle_centred: float = 0.0  # throttle as [-1, 1] about centre, dead zone applied


def _deflection(us: int, deadzone: float) -> float:
    x = (min(max(us, STICK_LOW_US), STICK_HIGH_US) - STICK_CENTRE_US) / (STICK_HIGH_US - STICK_CENTRE_US)
    if abs(x) <= deadzone:
        return 0.0
    return (abs(x) - deadzone) / (1.0 - deadzone) * (1.0 if x > 0 else -1.0)


def switch_position(us: int) -> AxisMode | None:
    if us == 0:
        return None
    if us < SWITCH_SEMI_US:
        return AxisMode.AUTO
    return AxisMode.SEMI if us <= SWITCH_MANUAL_US else AxisMode.MANUAL


class RcInput:
    """Every stick source's last good channels, the chosen source (COM_RC_IN_MODE), the
    debounced switches and the sticks. ``channels_us`` and ``last_wall_s`` are the chosen
    source's (all 0 and -inf when none is chosen)."""

    def __init__(self) -> None:
        self.channels_us = [0] * 18  # 0 = released / never sent
        self.last_wall_s = -math.inf
        self.chosen: StickSource | None = None
        self.buttons = 0  # MANUAL_CONTROL buttons of the chosen source (no function, as PX4)
        self._src_channels: dict[StickSource, list[int]] = {}
        self._src_last_wall_s: dict[StickSource, float] = {}
        self._first: StickSource | None = None  # for COM_RC_IN_MODE 3
        self._switch: list[AxisMode | None] = [None] * N_AXES
        self._pending: list[tuple[AxisMode | None, float] | None] = [None] * N_AXES

    # --- source selection (PX4's ManualControlSelector) ------------------------------
    def _last(self, source: StickSource) -> float:
        return self._src_last_wall_s.get(source, -math.inf)

    def _valid(self, source: StickSource, now_wall_s: float, timeout_s: float, in_mode: int) -> bool:
        if not now_wall_s - self._last(source) <= timeout_s:
            return False
        if in_mode == IN_RC:
            return not source.is_mavlink
        if in_mode == IN_MAVLINK:
            return source.is_mavlink
        if in_mode == IN_EITHER:
            return True
        if in_mode == IN_KEEP_FIRST:
            return self._first is None or source == self._first
        if in_mode == IN_RC_FIRST:  # MAVLink only while RC is silent
            return not source.is_mavlink or now_wall_s - self._last(StickSource.RC) > timeout_s
        if in_mode == IN_MAVLINK_FIRST:
            return source.is_mavlink or all(now_wall_s - self._last(s) > timeout_s
                                            for s in StickSource if s.is_mavlink)
        return False  # IN_DISABLED, or a value PX4 does not define

    def _choose(self, source: StickSource | None) -> None:
        self.chosen = source
        if source is None:
            self.channels_us = [0] * 18
            self.last_wall_s = -math.inf
        else:
            self.channels_us = list(self._src_channels[source])
            self.last_wall_s = self._last(source)
            if self._first is None:
                self._first = source

    def update(self, channels_us: tuple[int | None, ...], now_wall_s: float, debounce_s: float,
               source: StickSource = StickSource.RC, in_mode: int = IN_KEEP_FIRST,
               timeout_s: float = math.inf, buttons: int = 0) -> str | None:
        """Apply one sample of ``source``: None leaves a channel, 0 releases it, garbage is ignored.

        As PX4: the chosen source is dropped first if it has timed out or no longer fits
        ``in_mode``; the sample's source then becomes (or stays) the chosen one if it is
        valid and no other valid source is chosen. Returns None when the sample flies, else
        why not ('RC unused: Manual control (GCS link) flies', '... unused: COM_RC_IN_MODE 0')."""
        ch = self._src_channels.setdefault(source, [0] * 18)
        for i, v in enumerate(channels_us[: len(ch)]):
            if v is None:
                continue
            if v == 0 or PULSE_MIN_US <= v <= PULSE_MAX_US:
                ch[i] = int(v)
        self._src_last_wall_s[source] = now_wall_s
        if self.chosen is not None and not self._valid(self.chosen, now_wall_s, timeout_s, in_mode):
            self._choose(None)
        if (self.chosen is None or self.chosen == source) and self._valid(source, now_wall_s, timeout_s, in_mode):
            self._choose(source)
            self.buttons = int(buttons)
        if self.chosen != source:
            if self.chosen is not None:
                return f"{source.where} unused: {self.chosen.where} flies"
            return f"{source.where} unused: COM_RC_IN_MODE {in_mode}"
        for axis in range(N_AXES):
            want = switch_position(self.channels_us[CH_SWITCH0 + axis])
            if want == self._switch[axis]:
                self._pending[axis] = None
            elif self._pending[axis] is None or self._pending[axis][0] != want:
                self._pending[axis] = (want, now_wall_s)
        self.settle(now_wall_s, debounce_s)
        return None

    def settle(self, now_wall_s: float, debounce_s: float) -> None:
        if self._pending.count(None) == N_AXES:  # (nothing pending: every tick without a pilot)
            return
        for axis in range(N_AXES):
            p = self._pending[axis]
            if p is not None and now_wall_s - p[1] >= debounce_s:
                self._switch[axis] = p[0]
                self._pending[axis] = None

    def release_all(self) -> None:
        for ch in self._src_channels.values():
            ch[:] = [0] * 18
        self.channels_us = [0] * 18
        self._switch = [None] * N_AXES
        self._pending = [None] * N_AXES

    def check_loss(self, now_wall_s: float, timeout_s: float, in_mode: int) -> StickSource | None:
        """Once a tick: when the chosen source has timed out (or no longer fits ``in_mode``),
        hand over to the freshest other valid source (PX4's fallback), or choose none. Returns
        the source lost with nothing to take over while it held a stick or switch (every
        channel is then released: the failsafe's business), else None."""
        lost = self.chosen
        if lost is None or self._valid(lost, now_wall_s, timeout_s, in_mode):
            return None
        others = [s for s in self._src_channels if s != lost and self._valid(s, now_wall_s, timeout_s, in_mode)]
        if others:
            self._choose(max(others, key=self._last))
            return None
        was_active = self.active()
        self._choose(None)
        if not was_active:
            return None
        self.release_all()
        return lost

    def active(self) -> bool:
        return any(self.channels_us[:8])

    def axis_modes(self, mode: FlightMode) -> tuple[AxisMode, ...]:
        base = preset(mode)
        if self._switch.count(None) == N_AXES:  # no switch set: the mode's preset
            return base
        return tuple(base[a] if self._switch[a] is None else self._switch[a] for a in range(N_AXES))

    def sticks(self, deadzone: float) -> Sticks:
        ch = self.channels_us
        thr_us = ch[CH_THROTTLE] or STICK_CENTRE_US  # a released throttle reads as centre (hold)
        return Sticks(
            roll=_deflection(ch[CH_ROLL] or STICK_CENTRE_US, deadzone),
            pitch=_deflection(ch[CH_PITCH] or STICK_CENTRE_US, deadzone),
            yaw=_deflection(ch[CH_YAW] or STICK_CENTRE_US, deadzone),
            throttle=(min(max(thr_us, STICK_LOW_US), STICK_HIGH_US) - STICK_LOW_US) / (STICK_HIGH_US - STICK_LOW_US),
            throttle_centred=_deflection(thr_us, deadzone),
        )


# --- MANUAL_CONTROL -----------------------------------------------------------------

INT16_MAX = 0x7FFF  # MANUAL_CONTROL: "this axis is invalid"
MC_AXIS_MAX = 1000  # x, y, r, aux in [-1000, 1000]; z in [-1000, 1000], read as 0..1000
MC_AUX_SEMI, MC_AUX_MANUAL = -400, 400  # aux switch thresholds (= 1300 / 1700 µs)
MC_RATE_MAX_HZ = 200  # more MANUAL_CONTROL than this from one link within a second is a flood
MC_RATE_WINDOW_S = 1.0


def manual_control_channels(x: int, y: int, z: int, r: int, enabled_extensions: int,
                            aux: tuple[int, ...]) -> tuple[int | None, ...]:
    """MANUAL_CONTROL (already checked: :meth:`ManualControlGate.check`) as the 18 channels.

    Sticks: 1500 µs + v/2 (x → channel 2, y → 1, r → 4); throttle 1000 µs + z (z < 0 is
    idle). aux1..aux4 with their ``enabled_extensions`` bit (2..5) → channels 5..8 at the
    switch's position (1000 auto, 1500 semi, 2000 manual), aux5, aux6 → channels 9, 10 at
    1500 µs + aux/2; a clear bit → 0 (released). Channels 11-18 stay unchanged (None)."""
    def stick(v: int) -> int:
        return STICK_CENTRE_US if v == INT16_MAX else STICK_CENTRE_US + int(round(v / 2))

    def switch(a: int) -> int:  # the switch position itself, so rounding cannot move a threshold
        return STICK_LOW_US if a < MC_AUX_SEMI else STICK_HIGH_US if a > MC_AUX_MANUAL else STICK_CENTRE_US

    thr = STICK_CENTRE_US if z == INT16_MAX else STICK_LOW_US + min(max(int(z), 0), MC_AXIS_MAX)
    switches = [(switch(a) if i < N_AXES else STICK_CENTRE_US + int(round(a / 2)))
                if enabled_extensions & (1 << (2 + i)) else 0 for i, a in enumerate(aux[:6])]
    return (stick(y), stick(x), thr, stick(r), *switches, *([None] * 8))


class ManualControlGate:
    """The checks a MANUAL_CONTROL passes before it reaches the sticks (one per link).

    Ignored, each counted under its reason: ``system`` (for another system id;
    0 = broadcast is taken, as PX4), ``range`` (x, y, r outside ±1000 and not
    INT16_MAX, z outside ±1000, an enabled aux outside ±1000), ``rate`` (more
    than MC_RATE_MAX_HZ messages from this link within the last second, wall
    clock: a flood is not a pilot). Ignored messages change nothing, not even
    the loss timer. Pure: the link passes the wall-clock time.
    """

    def __init__(self) -> None:
        self.rejected: collections.Counter[str] = collections.Counter()
        self._arrivals: collections.deque[float] = collections.deque()

    def check(self, target: int, own_sysid: int, x: int, y: int, z: int, r: int, enabled_extensions: int,
              aux: tuple[int, ...], now_wall_s: float) -> str | None:
        """None when the message may be used, else the reason it is ignored (counted)."""
        arr = self._arrivals
        arr.append(now_wall_s)
        while arr and arr[0] <= now_wall_s - MC_RATE_WINDOW_S:
            arr.popleft()
        reason = None
        if target not in (0, own_sysid):
            reason = "system"
        elif len(arr) > MC_RATE_MAX_HZ * MC_RATE_WINDOW_S:
            reason = "rate"
        elif any(abs(v) > MC_AXIS_MAX and v != INT16_MAX for v in (x, y, z, r)) or any(
                abs(a) > MC_AXIS_MAX for i, a in enumerate(aux[:6]) if enabled_extensions & (1 << (2 + i))):
            reason = "range"
        if reason is not None:
            self.rejected[reason] += 1
        return reason

    def summary(self) -> list[str]:
        """['12 out of range', '3 for another system', '900 too fast']: the non-zero counts so far."""
        names = (("range", "out of range"), ("system", "for another system"), ("rate", "too fast"))
        return [f"{self.rejected[k]} {text}" for k, text in names if self.rejected[k]]


def manual_thrust_n(throttle: float, hover_n: float, max_n: float) -> float:
    """Throttle [0, 1] → collective thrust: 0 at idle, hover at mid-stick, u_max at full
    (PX4's MPC_THR_CURVE "rescale to hover thrust"), so a pilot hovers with the stick centred."""
    if throttle <= 0.5:
        return 2.0 * throttle * hover_n
    return hover_n + (2.0 * throttle - 1.0) * (max_n - hover_n)


# --- per-axis manual / semi-automatic control -------------------------------------

_ALL_AUTO = (AxisMode.AUTO,) * N_AXES


@record
class ManualOutput:
    """The setpoint after the pilot's axes are applied, and the law's overrides."""

    pos_ned_m: np.ndarray  # (3,)
    vel_ned_m_s: np.ndarray  # (3,)
    yaw_rad: float
    modes: tuple[AxisMode, ...]
    thrust_n: float | None  # manual altitude: collective thrust
    tilt_sp_rad: tuple[float | None, float | None]  # manual (roll, pitch) angles
    yaw_rate_sp_rad_s: float | None  # manual yaw
    hold_updates: dict[int, float]  # axis → coordinate the hold target takes (pilot left it there)


class ManualControl:
    """Turns sticks and switches into setpoint changes and law overrides (one vehicle).

    *Semi*: the stick moves that coordinate's setpoint at up to MAN_SEMI_VXY
    (x, y), MAN_SEMI_VZ (altitude) or MAN_YAW_RATE (heading), with that speed
    as feed-forward; the law keeps regulating it, so orientation stays
    stabilised. The setpoint never runs more than a leash ahead of the
    vehicle (:data:`LEASH_M`), so a held stick cannot wind up an error.
    *Manual*: the stick is the control input (collective thrust, tilt angle,
    yaw rate), orientation still stabilised by the law.

    Transitions are bumpless: an axis entering semi starts from the setpoint
    it had; one leaving semi for auto leaves the hold target where the pilot
    put it; one leaving manual holds where the vehicle is (the altitude
    integral is preset by the flight core so the thrust does not jump).
    """

    LEASH_M = 3.0

    def __init__(self) -> None:
        self.modes: tuple[AxisMode, ...] = (AxisMode.AUTO,) * N_AXES
        self._semi_pos = np.zeros(3)
        self._semi_yaw = 0.0

    def step(self, rc: RcInput, flight_mode: FlightMode, params, est_pos, est_yaw: float, nav_pos, nav_vel,
             nav_yaw: float, dt_s: float, hover_n: float, max_n: float) -> ManualOutput:
        modes = rc.axis_modes(flight_mode)
        if modes == self.modes == _ALL_AUTO:  # no pilot: the navigator's setpoint (what the rest gives too)
            return ManualOutput(pos_ned_m=np.array(nav_pos, dtype=float), vel_ned_m_s=np.array(nav_vel, dtype=float),
                                yaw_rad=nav_yaw, modes=modes, thrust_n=None, tilt_sp_rad=(None, None),
                                yaw_rate_sp_rad_s=None, hold_updates={})
        holds: dict[int, float] = {}
        for axis, (old, new) in enumerate(zip(self.modes, modes, strict=True)):
            if old == new:
                continue
            idx = NED_INDEX.get(axis)
            if new == AxisMode.SEMI:  # start from the setpoint it had (from manual: from here)
                if idx is not None:
                    self._semi_pos[idx] = nav_pos[idx] if old == AxisMode.AUTO else est_pos[idx]
                else:
                    self._semi_yaw = nav_yaw if old == AxisMode.AUTO else est_yaw
            elif new == AxisMode.AUTO:
                if old == AxisMode.SEMI:
                    holds[axis] = self._semi_pos[idx] if idx is not None else self._semi_yaw
                else:
                    holds[axis] = est_pos[idx] if idx is not None else est_yaw
        self.modes = modes

        s = rc.sticks(params["MAN_DEADZONE"])
        pos = np.array(nav_pos, dtype=float)
        vel = np.array(nav_vel, dtype=float)
        yaw = nav_yaw
        for axis, value in holds.items():  # the hold target moves to where the pilot left it
            idx = NED_INDEX.get(axis)
            if idx is None:
                yaw = value
            else:
                pos[idx] = value
        v_xy, v_z = params["MAN_SEMI_VXY"], params["MAN_SEMI_VZ"]
        yaw_rate = np.radians(params["MAN_YAW_RATE"])
        rates = {ALT: -s.throttle_centred * v_z, ROLL_Y: s.roll * v_xy, PITCH_X: s.pitch * v_xy}
        for axis, rate in rates.items():
            idx = NED_INDEX[axis]
            if modes[axis] == AxisMode.SEMI:
                p = self._semi_pos[idx] + rate * dt_s
                self._semi_pos[idx] = min(max(p, est_pos[idx] - self.LEASH_M), est_pos[idx] + self.LEASH_M)
                pos[idx], vel[idx] = self._semi_pos[idx], rate
            elif modes[axis] == AxisMode.MANUAL:
                pos[idx], vel[idx] = est_pos[idx], 0.0  # hold target follows the vehicle
                holds.setdefault(axis, est_pos[idx])
        if modes[YAW] == AxisMode.SEMI:
            self._semi_yaw = float(wrap_pi(self._semi_yaw + s.yaw * yaw_rate * dt_s))
            if abs(wrap_pi(self._semi_yaw - est_yaw)) > np.radians(45.0):  # leash on heading too
                self._semi_yaw = float(wrap_pi(est_yaw + np.sign(wrap_pi(self._semi_yaw - est_yaw))
                                               * np.radians(45.0)))
            yaw = self._semi_yaw
        elif modes[YAW] == AxisMode.MANUAL:
            yaw = est_yaw
            holds.setdefault(YAW, est_yaw)

        tilt = np.radians(params["MAN_TILT_MAX"])
        return ManualOutput(
            pos_ned_m=pos, vel_ned_m_s=vel, yaw_rad=yaw, modes=modes,
            thrust_n=manual_thrust_n(s.throttle, hover_n, max_n) if modes[ALT] == AxisMode.MANUAL else None,
            tilt_sp_rad=(s.roll * tilt if modes[ROLL_Y] == AxisMode.MANUAL else None,
                         -s.pitch * tilt if modes[PITCH_X] == AxisMode.MANUAL else None),
            yaw_rate_sp_rad_s=s.yaw * yaw_rate if modes[YAW] == AxisMode.MANUAL else None,
            hold_updates=holds,
        )
