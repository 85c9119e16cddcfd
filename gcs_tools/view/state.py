"""What the viewer knows about one flight: a pure model fed one MAVLink message at a time.

The same :meth:`FlightState.ingest` takes a live link's messages and a
``.tlog``'s (replay goes through the live path, as in pymavlink/MAVProxy);
the autopilot's CSV log comes in through :meth:`FlightState.ingest_csv_row`.
No sockets, no clocks: time is the vehicle's ``time_boot_ms`` (simulated
seconds in the SITL).

Sources, told apart by component id: the autopilot (component 1) gives the
*estimate* (LOCAL_POSITION_NED, ATTITUDE), the setpoint
(POSITION_TARGET_LOCAL_NED), rotor commands (SERVO_OUTPUT_RAW, 1000–2000 µs),
PHASE/AXMODE, mode, battery, home, STATUSTEXT and the mission; the SITL's
truth side stream (component 200, ``sitl/truth_stream.py``) gives the *truth*
in its own home frame, moved here into the autopilot's local frame once
HOME_POSITION says where that frame's origin is.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np

from mav6.geo import GeoOrigin, lla_to_ned, ned_to_lla
from mav6.link.ports import AUTOPILOT_COMPONENT_ID, SITL_COMPONENT_ID
from mav6.quat import quat_to_euler

# one chart row: t, estimate (x, y, h, φ, θ, ψ), setpoint (x, y, h, ψ), truth (x, y, h, φ, θ, ψ)
ROW_FIELDS = ("t_s", "est_x", "est_y", "est_h", "est_roll", "est_pitch", "est_yaw",
              "sp_x", "sp_y", "sp_h", "sp_yaw", "tru_x", "tru_y", "tru_h", "tru_roll", "tru_pitch", "tru_yaw")
PHASE_NAMES = {1: "altitude", 2: "yaw", 3: "roll/y", 4: "pitch/x"}
AXES = ("altitude", "yaw", "roll/y", "pitch/x")  # AXMODE: 2 bits each, from bit 0 (PROTOCOL.md)
AXIS_MODES = {0: "auto", 1: "semi", 2: "manual", 3: "?"}
SEVERITY = {0: "EMERGENCY", 1: "ALERT", 2: "CRITICAL", 3: "ERROR", 4: "WARNING", 5: "NOTICE", 6: "INFO", 7: "DEBUG"}
PWM_MIN_US, PWM_RANGE_US = 1000.0, 1000.0  # SERVO_OUTPUT_RAW: command 0 → 1000 µs, 1 → 2000 µs
NAN3 = (math.nan,) * 3
# messages the viewer reads; anything else is counted as skipped
USED = {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "POSITION_TARGET_LOCAL_NED",
        "SET_POSITION_TARGET_LOCAL_NED", "SERVO_OUTPUT_RAW", "NAMED_VALUE_INT", "STATUSTEXT", "HOME_POSITION",
        "BATTERY_STATUS", "SYS_STATUS", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_CURRENT",
        "EXTENDED_SYS_STATE", "GPS_GLOBAL_ORIGIN", "WIND_COV", "ACTUATOR_OUTPUT_STATUS"}


@dataclass
class FlightState:
    max_rows: int = 4000  # chart rows kept; older ones are thinned to every other one
    t_s: float = 0.0
    armed: bool = False
    mode: str = "?"
    landed: str = "?"
    phase: int = 0
    axmode: int = 0
    phase_changes: list[tuple[float, int]] = field(default_factory=list)
    begun: dict[int, float] = field(default_factory=dict)  # Table I phase → time it began (this episode)
    est_pos: tuple[float, float, float] | None = None
    est_pos_t_s: float = math.nan  # the time of est_pos (the clock t_s may be ahead: other messages move it)
    est_eul: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sp_pos: tuple[float, float, float] | None = None
    sp_yaw: float = math.nan
    truth_pos: tuple[float, float, float] | None = None  # in the autopilot's local frame when known
    truth_q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    truth_eul: tuple[float, float, float] = NAN3
    wind_ned: tuple[float, float, float] | None = None
    home_ned: tuple[float, float, float] | None = None
    motor_cmd: tuple[float, ...] = ()
    rotor_speed: tuple[float, ...] = ()
    battery_v: float = math.nan
    battery_pct: float = math.nan
    mission: dict[int, tuple[int, tuple[float, float, float] | None]] = field(default_factory=dict)
    mission_count: int | None = None
    mission_seq: int = 0
    statustexts: collections.deque = field(default_factory=lambda: collections.deque(maxlen=200))
    rows: list[tuple[float, ...]] = field(default_factory=list)
    trail: list[tuple[float, float, float]] = field(default_factory=list)
    truth_trail: list[tuple[float, float, float]] = field(default_factory=list)
    used: collections.Counter = field(default_factory=collections.Counter)
    skipped: collections.Counter = field(default_factory=collections.Counter)
    revision: int = 0  # bumped by every change, so a page redraws only when something moved
    _ap_origin: GeoOrigin | None = None
    _sitl_origin: GeoOrigin | None = None
    _truth_offset: np.ndarray | None = None

    # --- MAVLink -----------------------------------------------------------------
    def ingest(self, m) -> bool:
        """Take one pymavlink message; True if the viewer used it."""
        name = m.get_type()
        comp = m.get_srcComponent()
        if name not in USED or comp not in (AUTOPILOT_COMPONENT_ID, SITL_COMPONENT_ID) and \
                name != "SET_POSITION_TARGET_LOCAL_NED":
            self.skipped[name] += 1
            return False
        handler = getattr(self, f"_on_{name.lower()}")
        if handler(m, comp == SITL_COMPONENT_ID) is False:
            self.skipped[name] += 1
            return False
        self.used[name] += 1
        self.revision += 1
        return True

    def _clock(self, ms: int) -> float:
        t = ms * 1e-3
        self.t_s = max(self.t_s, t)
        return t

    def _on_heartbeat(self, m, truth: bool):
        from gcs_tools.connect import M, decode_mode

        if truth or m.type == M.MAV_TYPE_GCS:
            return False
        self.armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        self.mode = decode_mode(m.custom_mode) if m.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else "?"

    def _on_local_position_ned(self, m, truth: bool):
        t = self._clock(m.time_boot_ms)
        if truth:
            pos = np.array([m.x, m.y, m.z])
            if self._truth_offset is not None:
                pos = pos + self._truth_offset
            self.truth_pos = tuple(pos.tolist())
            _append_trail(self.truth_trail, self.truth_pos)
        else:
            self.est_pos, self.est_pos_t_s = (m.x, m.y, m.z), t
            _append_trail(self.trail, self.est_pos)
        self._row(t)

    def _on_attitude(self, m, truth: bool):
        t = self._clock(m.time_boot_ms)
        self.est_eul = (m.roll, m.pitch, m.yaw)
        self._row(t)

    def _on_attitude_quaternion(self, m, truth: bool):
        if not truth:
            return False  # the estimate comes from ATTITUDE
        self._clock(m.time_boot_ms)
        self.truth_q = (m.q1, m.q2, m.q3, m.q4)
        self.truth_eul = tuple(float(v) for v in quat_to_euler(np.array(self.truth_q)))

    def _on_position_target_local_ned(self, m, truth: bool):
        if m.type_mask & 0b111:  # position not used: not a position setpoint
            return False
        self.sp_pos = (m.x, m.y, m.z)
        self.sp_yaw = m.yaw if not m.type_mask & (1 << 10) else math.nan

    _on_set_position_target_local_ned = _on_position_target_local_ned  # what a recorded ground station sent

    def _on_servo_output_raw(self, m, truth: bool):
        raw = [getattr(m, f"servo{i}_raw", 0) for i in range(1, 17)]
        n = len(self.motor_cmd) or _count_outputs(raw)
        self.motor_cmd = tuple(min(max((v - PWM_MIN_US) / PWM_RANGE_US, 0.0), 1.0) for v in raw[:n])

    def _on_actuator_output_status(self, m, truth: bool):
        if not truth:
            return False
        n = bin(m.active).count("1")
        self.rotor_speed = tuple(float(v) for v in m.actuator[:n])

    def _on_named_value_int(self, m, truth: bool):
        name = m.name.rstrip("\x00") if isinstance(m.name, str) else m.name.decode(errors="replace").rstrip("\x00")
        t = self._clock(m.time_boot_ms)
        if name == "AXMODE":
            self.axmode = int(m.value)
        elif name == "PHASE":
            self.set_phase(t, int(m.value))
        else:
            return False

    def set_phase(self, t: float, p: int) -> None:
        """A reported Table I phase. Phases are a priority order: when the vehicle reports
        phase p, phases 1..p are all running, so a jump 1 → 3 means phase 2 began with 3."""
        if p == self.phase:
            return
        if self.phase_changes and t < self.phase_changes[-1][0]:
            return  # an older report arriving late
        self.phase_changes.append((t, p))
        if p < self.phase:  # a new episode (a jump of the setpoint restarts the phases)
            self.begun = {k: v for k, v in self.begun.items() if k <= p}
        for k in range(1, p + 1):
            self.begun.setdefault(k, t)
        self.phase = p
        self._row(t, marker=True)

    def _on_statustext(self, m, truth: bool):
        text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
        self.statustexts.append((self.t_s, int(m.severity), text.rstrip("\x00")))

    def _on_home_position(self, m, truth: bool):
        if truth:
            return False
        self.home_ned = (m.x, m.y, m.z)
        home = GeoOrigin(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
        # the local frame's origin: home moved back by home's local position
        lat, lon, alt = ned_to_lla(home, -np.array(self.home_ned))
        self._ap_origin = GeoOrigin(float(lat), float(lon), float(alt))
        self._update_truth_offset()

    def _on_gps_global_origin(self, m, truth: bool):
        o = GeoOrigin(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
        if truth:
            if self._sitl_origin == o:
                return
            self._sitl_origin = o
        else:
            self._ap_origin = o
        self._update_truth_offset()

    def _update_truth_offset(self) -> None:
        if self._ap_origin is not None and self._sitl_origin is not None:
            s = self._sitl_origin
            self._truth_offset = lla_to_ned(self._ap_origin, s.lat_deg, s.lon_deg, s.alt_m)

    def _on_battery_status(self, m, truth: bool):
        cells = [v for v in m.voltages if v != 65535]
        if cells:
            self.battery_v = sum(cells) * 1e-3
        if m.battery_remaining >= 0:
            self.battery_pct = float(m.battery_remaining)

    def _on_sys_status(self, m, truth: bool):
        if m.voltage_battery not in (0, 65535) and math.isnan(self.battery_v):
            self.battery_v = m.voltage_battery * 1e-3
        if m.battery_remaining >= 0:
            self.battery_pct = float(m.battery_remaining)

    def _on_wind_cov(self, m, truth: bool):
        self.wind_ned = (m.wind_x, m.wind_y, m.wind_z)

    def _on_extended_sys_state(self, m, truth: bool):
        from gcs_tools.connect import LANDED_STATE_NAMES

        self.landed = LANDED_STATE_NAMES.get(m.landed_state, "?")

    def _on_mission_count(self, m, truth: bool):
        if getattr(m, "mission_type", 0) != 0:
            return False
        if m.count != self.mission_count:
            self.mission = {}
        self.mission_count = m.count

    def _on_mission_item_int(self, m, truth: bool):
        if getattr(m, "mission_type", 0) != 0:
            return False
        ned = None
        if self._ap_origin is not None and m.frame in (0, 3, 5, 6, 10, 11):  # global frames (altitude relative
            # to home for 3/6; AMSL for 0/5; terrain treated as relative)
            alt = m.z + (self._home_alt() if m.frame in (3, 6, 10, 11) else 0.0)
            ned = tuple(lla_to_ned(self._ap_origin, m.x * 1e-7, m.y * 1e-7, alt).tolist())
        elif m.frame == 1:  # MAV_FRAME_LOCAL_NED
            ned = (m.x * 1e-4, m.y * 1e-4, m.z)
        self.mission[m.seq] = (m.command, ned)

    def _home_alt(self) -> float:
        assert self._ap_origin is not None
        return self._ap_origin.alt_m - (self.home_ned[2] if self.home_ned else 0.0)

    def _on_mission_current(self, m, truth: bool):
        self.mission_seq = int(m.seq)
        total = getattr(m, "total", 65535)
        if total not in (65535, self.mission_count):  # the vehicle's mission changed: fetch it again
            self.mission_count, self.mission = None, {}

    def missing_mission_items(self) -> list[int]:
        if self.mission_count is None:
            return []
        return [i for i in range(self.mission_count) if i not in self.mission]

    # --- the autopilot's CSV log -----------------------------------------------------
    def ingest_csv_row(self, r: dict[str, float]) -> None:
        """One row of the autopilot's ``--log`` (estimate, setpoint, phase, commands at a tick)."""
        t = self._clock(int(round(r["time_s"] * 1000)))
        self.est_pos, self.est_pos_t_s = (r["x_m"], r["y_m"], r["z_m"]), t
        self.est_eul = (r["roll_rad"], r["pitch_rad"], r["yaw_rad"])
        if r["armed"] > 0.5:
            self.sp_pos, self.sp_yaw = (r["sp_x_m"], r["sp_y_m"], r["sp_z_m"]), r["sp_yaw_rad"]
        self.armed = r["armed"] > 0.5
        self.axmode = int(r["axmode"])
        self.motor_cmd = tuple(r[k] for k in sorted((k for k in r if k.startswith("cmd")), key=lambda k: int(k[3:])))
        _append_trail(self.trail, self.est_pos)
        self.set_phase(t, int(r["phase"]))
        self._row(t)
        self.used["csv row"] += 1
        self.revision += 1

    # --- chart rows ------------------------------------------------------------
    def _row(self, t: float, marker: bool = False) -> None:
        e, a = self.est_pos or NAN3, self.est_eul
        sp = self.sp_pos or NAN3
        tr = self.truth_pos or NAN3
        row = (t, e[0], e[1], -e[2], a[0], a[1], a[2], sp[0], sp[1], -sp[2], self.sp_yaw,
               tr[0], tr[1], -tr[2], *self.truth_eul)
        if self.rows and t < self.rows[-1][0]:
            return  # the charts' time axis only moves forward
        self.rows.append(row)
        if len(self.rows) > self.max_rows:
            self.rows = self.rows[::2] if self.rows[-1] is row else self.rows[::2] + [row]

    def chart_arrays(self) -> dict[str, np.ndarray]:
        """The rows as arrays by field name (NaN where a source has said nothing yet)."""
        if not self.rows:
            return {k: np.zeros(0) for k in ROW_FIELDS}
        a = np.array(self.rows, dtype=float)
        return {k: a[:, i] for i, k in enumerate(ROW_FIELDS)}

    def skipped_summary(self) -> str:
        return ", ".join(f"{n} {k}" for k, n in self.skipped.most_common())


def _append_trail(trail: list, p: tuple[float, float, float], min_step_m: float = 0.05, max_len: int = 3000) -> None:
    if trail and sum((a - b) ** 2 for a, b in zip(trail[-1], p, strict=True)) < min_step_m ** 2:
        return
    trail.append(p)
    if len(trail) > max_len:
        del trail[: len(trail) - max_len]


def _count_outputs(raw: list[int]) -> int:
    """How many outputs are in use: up to the last non-zero one (0 µs means "not used")."""
    n = len(raw)
    while n and raw[n - 1] == 0:
        n -= 1
    return n
