"""A simple in-memory :class:`VehicleInterface` for link tests and tools.

No physics: commands change state at once (take-off "arrives" instantly),
and every call is recorded so a test can check what reached the vehicle.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

from autopilot.gcs.interface import (
    AutopilotVersion,
    CommandOutcome,
    FlightMode,
    HomePosition,
    LandedState,
    MissionCurrentChangedEvent,
    OffboardSetpoint,
    RcOverride,
    Severity,
    StatusTextEvent,
    Telemetry,
    VehicleEvent,
)
from autopilot.gcs.px4_params import GCS_PX4_PARAMS
from autopilot.mission import MissionItem
from autopilot.params import ParamDef, ParamRegistry

FAKE_HOME = HomePosition(lat_deg=47.397742, lon_deg=8.545594, alt_amsl_m=488.0)
FAKE_EXTRA_PARAMS = (
    ParamDef("TST_FLOAT", 1.5, 0.0, 10.0, "m", "A float for tests"),
    ParamDef("TST_INT", 7, -100000, 100000, "", "An integer for tests", "int"),
)


@dataclass
class CallLog:
    """What reached the fake vehicle, in order."""

    calls: list[tuple[str, tuple]] = field(default_factory=list)

    def add(self, name: str, *args) -> None:
        self.calls.append((name, args))

    def named(self, name: str) -> list[tuple]:
        return [a for n, a in self.calls if n == name]


class FakeVehicle:
    """Implements :class:`autopilot.gcs.interface.VehicleInterface` in memory."""

    def __init__(self, extra_params: Sequence[ParamDef] = FAKE_EXTRA_PARAMS, prearm_ok: bool = True) -> None:
        self.params = ParamRegistry((*GCS_PX4_PARAMS, *extra_params))
        self.autopilot_version = AutopilotVersion(flight_sw=(1, 15, 4), uid=0x3F6)
        self.log = CallLog()
        self.mode = FlightMode.POSCTL
        self.armed = False
        self.prearm_ok = prearm_ok
        self.home: HomePosition | None = FAKE_HOME
        self.time_boot_ms = 0
        self.phase = 0
        self.axmode = 0
        self._mission: list[MissionItem] = []
        self._mission_seq = 0
        self._events: list[VehicleEvent] = []
        self.refuse_mission = False
        self.offboard: OffboardSetpoint | None = None
        self.rc: RcOverride | None = None
        self.gcs_heartbeats = 0
        self._plans: dict[int, list[MissionItem]] = {}

    # --- state ----------------------------------------------------------------
    def telemetry(self) -> Telemetry:
        h = self.home or FAKE_HOME
        return Telemetry(
            time_boot_ms=self.time_boot_ms, armed=self.armed, mode=self.mode,
            landed_state=LandedState.IN_AIR if self.armed else LandedState.ON_GROUND,
            pos_ned_m=(0.0, 0.0, 0.0), vel_ned_m_s=(0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0),
            omega_frd_rad_s=(0.0, 0.0, 0.0), q_ned_frd=(1.0, 0.0, 0.0, 0.0),
            lat_deg=h.lat_deg, lon_deg=h.lon_deg, alt_amsl_m=h.alt_amsl_m, alt_rel_m=0.0, home=self.home,
            motor_outputs=(0.0,) * 6, phase=self.phase, axmode=self.axmode, mission_seq=self._mission_seq,
            prearm_ok=self.prearm_ok,
            rc_channels_us=tuple(0 if c is None else c for c in (self.rc.channels_us if self.rc else (0,) * 18)),
        )

    def change_key(self) -> tuple[object, ...]:
        return (self.mode, self.armed, self.phase, self.axmode, self._mission_seq, len(self._mission))

    def drain_events(self) -> list[VehicleEvent]:
        out, self._events = self._events, []
        return out

    def plan_items(self, mission_type: int) -> list[MissionItem]:
        return list(self._plans.get(mission_type, []))

    def replace_plan(self, mission_type: int, items) -> CommandOutcome:
        self._plans[mission_type] = list(items)
        return CommandOutcome.ok()

    def orbit(self, radius_m, speed_m_s, yaw_behaviour, lat_deg, lon_deg, alt_amsl_m) -> CommandOutcome:
        return CommandOutcome.ok() if radius_m else CommandOutcome.denied("Orbit refused: radius must be non-zero")

    def imu_report(self):
        return None  # no sensors: the IMU streams send nothing

    def say(self, severity: Severity, text: str) -> None:
        self._events.append(StatusTextEvent(severity, text))

    # --- commands -----------------------------------------------------------------
    def arm(self, arm: bool, force: bool) -> CommandOutcome:
        self.log.add("arm", arm, force)
        if arm and not (self.prearm_ok or force):
            return CommandOutcome.denied("Arming denied: pre-arm checks failed", Severity.CRITICAL)
        self.armed = arm
        return CommandOutcome.ok()

    def set_mode(self, mode: FlightMode) -> CommandOutcome:
        self.log.add("set_mode", mode)
        self.mode = mode
        return CommandOutcome.ok()

    def takeoff(self, alt_rel_m, lat_deg=None, lon_deg=None, yaw_rad=None) -> CommandOutcome:
        self.log.add("takeoff", alt_rel_m, lat_deg, lon_deg, yaw_rad)
        self.mode = FlightMode.AUTO_TAKEOFF
        return CommandOutcome.ok()

    def land(self) -> CommandOutcome:
        self.log.add("land")
        self.mode = FlightMode.AUTO_LAND
        return CommandOutcome.ok()

    def return_to_launch(self) -> CommandOutcome:
        self.log.add("return_to_launch")
        self.mode = FlightMode.AUTO_RTL
        return CommandOutcome.ok()

    def reposition(self, lat_deg, lon_deg, alt_amsl_m, yaw_rad, speed_m_s) -> CommandOutcome:
        self.log.add("reposition", lat_deg, lon_deg, alt_amsl_m, yaw_rad, speed_m_s)
        self.mode = FlightMode.AUTO_LOITER
        return CommandOutcome.ok()

    def change_speed(self, speed_m_s: float) -> CommandOutcome:
        self.log.add("change_speed", speed_m_s)
        return CommandOutcome.ok()

    def start_mission(self, first_seq: int, last_seq: int) -> CommandOutcome:
        self.log.add("start_mission", first_seq, last_seq)
        if not self._mission:
            return CommandOutcome.denied("Mission start denied: no mission")
        self.mode = FlightMode.AUTO_MISSION
        return CommandOutcome.ok()

    def set_mission_current(self, seq: int) -> CommandOutcome:
        self.log.add("set_mission_current", seq)
        if not 0 <= seq < max(len(self._mission), 1):
            return CommandOutcome.denied(f"Mission item {seq} does not exist")
        self._mission_seq = seq
        self._events.append(MissionCurrentChangedEvent(seq))
        return CommandOutcome.ok()

    def inject_failure(self, unit: int, failure_type: int, instance: int) -> CommandOutcome:
        self.log.add("inject_failure", unit, failure_type, instance)
        return CommandOutcome.ok()

    def set_offboard_target(self, setpoint: OffboardSetpoint) -> bool:
        self.log.add("set_offboard_target", setpoint)
        self.offboard = setpoint
        return True

    def follow_target(self, fix) -> CommandOutcome:
        self.log.add("follow_target", fix)
        return CommandOutcome.ok()

    def rc_override(self, override: RcOverride) -> None:
        self.log.add("rc_override", override)
        merged = list(self.rc.channels_us) if self.rc else [0] * 18
        for i, v in enumerate(override.channels_us):
            if v is not None:
                merged[i] = v
        self.rc = replace(override, channels_us=tuple(merged))

    def gcs_heartbeat(self, received_wall_s: float) -> None:
        self.gcs_heartbeats += 1

    # --- mission storage ----------------------------------------------------------
    def mission_items(self) -> list[MissionItem]:
        return list(self._mission)

    def replace_mission(self, items: Sequence[MissionItem]) -> CommandOutcome:
        self.log.add("replace_mission", len(items))
        if self.refuse_mission:
            return CommandOutcome.denied("Mission refused: vehicle busy")
        self._mission = list(items)
        self._mission_seq = 0
        return CommandOutcome.ok()

    def mission_current(self) -> int:
        return self._mission_seq

    def on_param_changed(self, name: str) -> None:
        self.log.add("on_param_changed", name)
