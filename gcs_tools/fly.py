"""``goto``: PX4's offboard sequence to a local NED point; ``mode``, ``arm``, ``disarm``, ``land``, ``rtl``.

Why offboard and not takeoff + DO_REPOSITION: offboard flies the paper's
scenario as the paper states it, one jump of the setpoint from rest on the
ground to (x, y, h, ψ), so the Table I phases run in their order (altitude,
yaw, roll/y, pitch/x) exactly as in Fig. 5. A takeoff first would climb
with the horizontal loops closed and then reposition: a different flight.
Offboard also takes the target in the local NED frame directly (DO_REPOSITION
takes latitude/longitude) and is what MAVSDK and ROS users send.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from gcs_tools.connect import LANDED_STATE_NAMES, M, ToolError, Vehicle, mode_key, open_vehicle
from gcs_tools.record import Recorder
from gcs_tools.ui import PHASE_NAMES, LiveLine, say, statustext_printer

POSITION_AND_YAW_MASK = 0b0000_1001_1111_1000  # SET_POSITION_TARGET_LOCAL_NED: use x, y, z and yaw
STREAM_PERIOD_S = 0.1  # offboard setpoints at 10 Hz wall clock (PX4 wants more than 2 Hz)


@dataclass
class GotoResult:
    arm_time_s: float
    arrival_s: float | None  # simulated seconds from arming to arrival
    final_error_m: float
    max_tilt_deg: float
    final_pos_ned_m: tuple[float, float, float]


class SetpointStream:
    """Sends SET_POSITION_TARGET_LOCAL_NED every STREAM_PERIOD_S (wall clock) when called."""

    def __init__(self, vehicle: Vehicle, target_ned_m: np.ndarray, yaw_rad: float) -> None:
        self.vehicle = vehicle
        self.target = target_ned_m
        self.yaw = yaw_rad
        self.sent = 0
        self._next = 0.0

    def __call__(self) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + STREAM_PERIOD_S
        v = self.vehicle
        x, y, z = (float(c) for c in self.target)
        # time_boot_ms = the vehicle's clock, so a log lines the setpoints up with the telemetry
        v.send(v.master.mav.set_position_target_local_ned_encode(
            v.state.time_boot_ms, v.target_system, v.target_component, M.MAV_FRAME_LOCAL_NED,
            POSITION_AND_YAW_MASK, x, y, z, 0, 0, 0, 0, 0, 0, self.yaw, 0))
        self.sent += 1


def fly_to(vehicle: Vehicle, x: float, y: float, h: float, yaw_deg: float = 0.0, radius_m: float = 0.5,
           tilt_deg: float = 2.0, hold_s: float = 5.0, max_time_s: float = 120.0, ready_timeout_s: float = 60.0,
           then: str = "LOITER") -> GotoResult:
    """Arm in OFFBOARD and fly to local NED (x, y, −h); return when within ``radius_m`` with tilt
    under ``tilt_deg`` for ``hold_s`` simulated seconds. ``then``: the mode to switch to after."""
    target = np.array([x, y, -h], dtype=float)
    stream = SetpointStream(vehicle, target, math.radians(yaw_deg))
    st = vehicle.state
    with LiveLine() as live:
        live.update("waiting for the vehicle to be ready to arm (estimator, GPS)…")
        vehicle.wait_ready(ready_timeout_s, each=stream)
        while stream.sent < 5:  # PX4 wants the stream running before OFFBOARD is entered
            stream()
            vehicle.pump()
        vehicle.set_mode("OFFBOARD", each=stream)
        vehicle.arm(each=stream)
        t_arm = vehicle.time_s
        say(f"  t = {t_arm:6.1f} s  armed in OFFBOARD, flying to x {x:g} m, y {y:g} m, h {h:g} m, "
            f"yaw {yaw_deg:g}°")
        pos = np.full(3, math.nan)
        euler = np.zeros(3)
        phase = None
        max_tilt = 0.0
        arrived_at = None
        while True:
            stream()
            m = vehicle.pump()
            vehicle.check_clock()
            if not st.armed and vehicle.time_s > t_arm + 1.0:
                raise ToolError(f"the vehicle disarmed at t = {vehicle.time_s:.1f} s before arriving")
            if m is None:
                continue
            t = m.get_type()
            if t == "LOCAL_POSITION_NED":
                pos = np.array([m.x, m.y, m.z])
            elif t == "ATTITUDE":
                euler = np.array([m.roll, m.pitch, m.yaw])
                max_tilt = max(max_tilt, math.degrees(max(abs(m.roll), abs(m.pitch))))
            elif t == "NAMED_VALUE_INT" and m.name == "PHASE":
                phase = m.value  # the vehicle announces each change in a STATUSTEXT too
            else:
                continue
            dist = float(np.linalg.norm(pos - target))
            tilt = math.degrees(max(abs(euler[0]), abs(euler[1])))
            now_s = vehicle.time_s
            if dist < radius_m and tilt < tilt_deg:
                if arrived_at is None:
                    arrived_at = now_s
                elif now_s - arrived_at >= hold_s:
                    break
            else:
                arrived_at = None
            if now_s - t_arm > max_time_s:
                raise ToolError(f"the vehicle did not arrive within {max_time_s:g} s of simulated time "
                                f"(still {dist:.1f} m away)")
            r, p, yw = np.degrees(euler)
            live.update(f"t {now_s:6.1f} s  distance {dist:6.2f} m  phase {PHASE_NAMES.get(phase, '?')}  "
                        f"φ {r:+5.1f}° θ {p:+5.1f}° ψ {yw:+6.1f}°  {LANDED_STATE_NAMES.get(st.landed_state, '')}")
        say(f"  t = {arrived_at:6.1f} s  arrived (within {radius_m:g} m, tilt under {tilt_deg:g}°), "
            f"held {hold_s:g} s")
        if then:
            vehicle.set_mode(then, each=stream)
    return GotoResult(t_arm, arrived_at - t_arm, dist, max_tilt, tuple(float(c) for c in pos))


def summary_lines(res: GotoResult) -> list[str]:
    x, y, z = res.final_pos_ned_m
    return [f"arrival: {res.arrival_s:.1f} s after arming (simulated time)",
            f"final error: {res.final_error_m:.2f} m (at x {x:.2f}, y {y:.2f}, h {-z:.2f} m)",
            f"max tilt: {res.max_tilt_deg:.1f}°"]


def cmd_goto(args) -> int:
    rec = Recorder(args.tlog, args.csv) if (args.tlog or args.csv) else None
    with open_vehicle(args, rec) as v:
        v.on_statustext = statustext_printer(lambda: v.time_s)
        v.wait_clock()
        say(f"connected to system {v.target_system} on {v.url}: {v.state.mode}, "
            f"{'armed' if v.state.armed else 'disarmed'}, t = {v.time_s:.1f} s")
        res = fly_to(v, args.x, args.y, args.h, args.yaw, args.radius, args.tilt, args.hold, args.max_time,
                     then=args.then)
    for line in summary_lines(res):
        say(line)
    if rec is not None:
        say("recorded " + " and ".join(str(p) for p in (rec.tlog_path, rec.csv_path) if p))
    return 0


def cmd_simple(args) -> int:
    """mode NAME / arm / disarm / land / rtl."""
    if args.command == "mode":
        mode_key(args.name)  # a bad name fails before connecting
    with open_vehicle(args) as v:
        if args.command == "mode":
            v.set_mode(args.name)
            say(f"mode {v.state.mode}")
        elif args.command == "arm":
            v.wait_ready(args.timeout)
            v.arm()
            say(f"armed in {v.state.mode}")
        elif args.command == "disarm":
            v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if args.force else 0, name="disarming")
            say("disarmed")
        elif args.command == "land":
            v.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan, name="LAND")
            say("landing")
        elif args.command == "rtl":
            v.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, name="RTL")
            say("returning to launch")
    return 0
