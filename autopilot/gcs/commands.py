"""COMMAND_LONG / COMMAND_INT → vehicle calls → COMMAND_ACK (PROTOCOL.md "Services").

Each command is decoded into one :class:`CommandArgs` (COMMAND_INT's x/y are
degE7 and its frame says what z means; COMMAND_LONG's param5/6 are degrees
and param7 is AMSL, as PX4 reads them), then handled once. Every command
gets exactly one COMMAND_ACK; a refusal with a reason also gets a STATUSTEXT.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs import px4_modes
from autopilot.gcs.interface import CommandOutcome, MavResult, VehicleInterface
from autopilot.gcs.streams import MessageBuilder, StreamSchedule

M = mavlink
ARM_FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: force (PX4)
INT32_MAX = 2**31 - 1
# Messages in pymavlink's development dialect only: this link speaks common, so it says so at once.
DEVELOPMENT_ONLY_MESSAGES = frozenset({435, 436, 437})  # AVAILABLE_MODES, CURRENT_MODE, AVAILABLE_MODES_MONITOR

GLOBAL_AMSL_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT})
GLOBAL_REL_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})


@dataclass(frozen=True)
class CommandArgs:
    """A command decoded from either message. lat/lon in degrees, alt AMSL in m (NaN = not given)."""

    command: int
    p1: float
    p2: float
    p3: float
    p4: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    raw_p7: float  # param7 / z as sent (some commands use it as a plain number)


def _nan_if_unset_e7(v: int) -> float:
    return math.nan if v == INT32_MAX else v / 1e7


def args_from_command_long(msg: mavlink.MAVLink_message) -> CommandArgs:
    return CommandArgs(msg.command, msg.param1, msg.param2, msg.param3, msg.param4,
                       msg.param5, msg.param6, msg.param7, msg.param7)


def args_from_command_int(msg: mavlink.MAVLink_message, home_alt_amsl_m: float | None) -> CommandArgs | None:
    """None when the frame is one we cannot interpret (terrain, local frames)."""
    lat, lon, z = _nan_if_unset_e7(msg.x), _nan_if_unset_e7(msg.y), msg.z
    if msg.frame in GLOBAL_AMSL_FRAMES:
        alt = z
    elif msg.frame in GLOBAL_REL_FRAMES:
        alt = z + home_alt_amsl_m if home_alt_amsl_m is not None and math.isfinite(z) else math.nan
    elif msg.frame == M.MAV_FRAME_MISSION:  # no position: only the params matter
        lat = lon = alt = math.nan
    else:
        return None
    return CommandArgs(msg.command, msg.param1, msg.param2, msg.param3, msg.param4, lat, lon, alt, z)


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _int_or(v: float, default: int) -> int:
    """A float parameter as an int; ``default`` when NaN or infinite (clients send NaN for "unset")."""
    return int(v) if math.isfinite(v) else default


class CommandHandler:
    """Runs commands against the vehicle; the link sends the ACK and messages."""

    def __init__(
        self,
        vehicle: VehicleInterface,
        schedule: StreamSchedule,
        builder: MessageBuilder,
        send_now: Callable[[list[mavlink.MAVLink_message]], None],
        now_wall_s: Callable[[], float],
    ) -> None:
        self._vehicle = vehicle
        self._schedule = schedule
        self._builder = builder
        self._send_now = send_now
        self._now = now_wall_s
        self._after_ack: list[mavlink.MAVLink_message] = []
        self._handlers: dict[int, Callable[[CommandArgs], CommandOutcome]] = {
            M.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            # deprecated for REQUEST_MESSAGE(HOME_POSITION), which it is here; MAVProxy still sends it at connect
            M.MAV_CMD_GET_HOME_POSITION: lambda a: self._send_once(M.MAVLINK_MSG_ID_HOME_POSITION),
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            M.MAV_CMD_DO_SET_MODE: self._do_set_mode,
            M.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            M.MAV_CMD_NAV_LAND: lambda a: self._vehicle.land(),
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda a: self._vehicle.return_to_launch(),
            M.MAV_CMD_DO_REPOSITION: self._reposition,
            M.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            M.MAV_CMD_DO_SET_MISSION_CURRENT: self._set_mission_current,
            M.MAV_CMD_MISSION_START: self._mission_start,
            M.MAV_CMD_INJECT_FAILURE: self._inject_failure,
            M.MAV_CMD_PREFLIGHT_CALIBRATION: self._calibration,
            M.MAV_CMD_DO_ORBIT: self._orbit,
        }

    def supported(self, command: int) -> bool:
        return command in self._handlers

    def run(self, args: CommandArgs) -> tuple[CommandOutcome, list[mavlink.MAVLink_message]]:
        """The outcome and the messages to send right after the ACK."""
        self._after_ack = []
        handler = self._handlers.get(args.command)
        if handler is None:
            return CommandOutcome(MavResult.UNSUPPORTED), []
        try:
            outcome = handler(args)
        except (ValueError, OverflowError, TypeError):
            outcome = CommandOutcome(MavResult.DENIED, f"Command {args.command}: invalid parameters")
        after, self._after_ack = self._after_ack, []
        return outcome, after if outcome.result == MavResult.ACCEPTED else []

    # --- message control --------------------------------------------------------
    def _request_message(self, a: CommandArgs) -> CommandOutcome:
        mid = int(a.p1)
        if mid in DEVELOPMENT_ONLY_MESSAGES:
            return CommandOutcome(MavResult.UNSUPPORTED)
        return self._send_once(mid)

    def _send_once(self, mid: int) -> CommandOutcome:
        """Message ``mid`` sent once, after the ACK (UNSUPPORTED when it cannot be built)."""
        if not self._builder.can_build(mid):
            return CommandOutcome(MavResult.UNSUPPORTED)
        msgs = self._builder.build(mid, self._vehicle.telemetry())
        if not msgs:
            return CommandOutcome(MavResult.TEMPORARILY_REJECTED)  # e.g. HOME_POSITION before home is set
        self._after_ack = msgs
        return CommandOutcome.ok()

    def _set_message_interval(self, a: CommandArgs) -> CommandOutcome:
        mid = int(a.p1)
        if not self._schedule.streamable(mid):
            return CommandOutcome(MavResult.UNSUPPORTED)
        if not math.isfinite(a.p2):
            return CommandOutcome(MavResult.DENIED, "SET_MESSAGE_INTERVAL: interval is not a number")
        self._schedule.set_interval_us(mid, a.p2, self._now())
        return CommandOutcome.ok()

    # --- arming and modes ---------------------------------------------------------
    def _arm_disarm(self, a: CommandArgs) -> CommandOutcome:
        if a.p1 not in (0.0, 1.0):
            return CommandOutcome(MavResult.DENIED, f"Arm/disarm: param1 must be 0 or 1, not {a.p1:g}")
        return self._vehicle.arm(a.p1 == 1.0, force=_int_or(a.p2, 0) == ARM_FORCE_MAGIC)

    def _do_set_mode(self, a: CommandArgs) -> CommandOutcome:
        base, main, sub = _int_or(a.p1, 0), _int_or(a.p2, 0), _int_or(a.p3, 0)
        mode = px4_modes.decode_set_mode(base, main, sub)
        if mode is None:
            return CommandOutcome(MavResult.UNSUPPORTED, f"Flight mode {main}.{sub} is not available on this vehicle")
        return self._vehicle.set_mode(mode)

    # --- navigation -------------------------------------------------------------
    def _home_alt(self) -> float | None:
        home = self._vehicle.telemetry().home
        return home.alt_amsl_m if home is not None else None

    def _takeoff(self, a: CommandArgs) -> CommandOutcome:
        alt_rel: float | None = None
        if math.isfinite(a.alt_amsl_m):
            home_alt = self._home_alt()
            if home_alt is None:
                return CommandOutcome.denied("Takeoff denied: home position not set yet")
            alt_rel = a.alt_amsl_m - home_alt
            if alt_rel <= 0.0:
                return CommandOutcome.denied(
                    f"Takeoff denied: {a.alt_amsl_m:.1f} m AMSL is not above home ({home_alt:.1f} m); "
                    "NAV_TAKEOFF altitude is AMSL as in PX4")
        yaw = math.radians(a.p4) if math.isfinite(a.p4) else None
        return self._vehicle.takeoff(alt_rel, _finite_or_none(a.lat_deg), _finite_or_none(a.lon_deg), yaw)

    def _reposition(self, a: CommandArgs) -> CommandOutcome:
        speed = a.p1 if math.isfinite(a.p1) and a.p1 > 0 else math.nan  # -1 / 0: default speed
        yaw = a.p4 if math.isfinite(a.p4) else math.nan
        return self._vehicle.reposition(a.lat_deg, a.lon_deg, a.alt_amsl_m, yaw, speed)

    def _orbit(self, a: CommandArgs) -> CommandOutcome:
        # PX4 reads NaN as "default" in every field; param3 NaN or out of range: the default (face the centre)
        yaw_behaviour = _int_or(a.p3, 0)
        return self._vehicle.orbit(a.p1, a.p2, yaw_behaviour, a.lat_deg, a.lon_deg, a.alt_amsl_m)

    def _change_speed(self, a: CommandArgs) -> CommandOutcome:
        speed_type = _int_or(a.p1, 1)
        if speed_type in (2, 3):
            return CommandOutcome(MavResult.UNSUPPORTED, "Change speed: climb/descent speed is not supported")
        if not math.isfinite(a.p2) or a.p2 < 0:
            return CommandOutcome.ok()  # -1: no change (as PX4)
        return self._vehicle.change_speed(a.p2)

    def _set_mission_current(self, a: CommandArgs) -> CommandOutcome:
        return self._vehicle.set_mission_current(int(a.p1))

    def _mission_start(self, a: CommandArgs) -> CommandOutcome:
        first, last = _int_or(a.p1, 0), _int_or(a.p2, 0)
        return self._vehicle.start_mission(first, last)

    def _inject_failure(self, a: CommandArgs) -> CommandOutcome:
        p = self._vehicle.params
        if "SYS_FAILURE_EN" not in p or p["SYS_FAILURE_EN"] != 1:
            return CommandOutcome.denied("Failure injection is disabled: set SYS_FAILURE_EN to 1")
        return self._vehicle.inject_failure(_int_or(a.p1, -1), _int_or(a.p2, -1), _int_or(a.p3, 0))

    # --- calibration (simulated sensors are calibrated already) ---------------------
    def _calibration(self, a: CommandArgs) -> CommandOutcome:
        """MAV_CMD_PREFLIGHT_CALIBRATION as PX4 answers it: ACCEPTED, then the "[cal] …" STATUSTEXTs
        QGroundControl and MAVSDK's calibration plugin parse (started: 2 <sensor>, progress <N>, done).
        The simulated gyro, accelerometer, magnetometer and barometer need no calibration (their
        CAL_*_ID are set), so it completes at once; nothing is changed. RC, ESC and airspeed are
        refused with their reason."""
        if self._vehicle.telemetry().armed:
            return CommandOutcome(MavResult.TEMPORARILY_REJECTED, "[cal] calibration denied: system armed")
        # COMMAND_LONG's param5/6 arrive as lat_deg/lon_deg (plain numbers here)
        p = [_int_or(v, 0) for v in (a.p1, a.p2, a.p3, a.p4, a.lat_deg, a.lon_deg, a.raw_p7)]
        gyro, mag, baro, rc, accel, airspeed, p7 = p
        if rc:
            return CommandOutcome.unsupported("[cal] RC calibration: sticks come from the GCS")
        if p7 == 1:
            return CommandOutcome.unsupported("[cal] ESC calibration: simulated motors need none")
        if airspeed:
            return CommandOutcome.unsupported("[cal] airspeed calibration: no airspeed sensor")
        kind = ("gyro" if gyro == 1 else "mag" if mag == 1 else "baro" if baro == 1 or p7 == 3
                else "level" if accel == 2 else "accel" if accel in (1, 4) else None)
        if kind is None:
            if not any(p):  # all zero: PX4's "cancel calibration"; nothing runs
                return CommandOutcome.ok()
            return CommandOutcome(MavResult.DENIED, "[cal] calibration: no such sensor on this vehicle")
        enc = self._builder.mav.statustext_encode
        info = M.MAV_SEVERITY_INFO
        self._after_ack = [enc(info, f"[cal] calibration started: 2 {kind}".encode(), 0, 0),
                           enc(info, b"[cal] simulated sensor, already calibrated", 0, 0),
                           enc(info, b"[cal] progress <100>", 0, 0),
                           enc(info, f"[cal] calibration done: {kind}".encode(), 0, 0)]
        return CommandOutcome.ok()
