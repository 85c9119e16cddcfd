"""Arming checks and the auto-disarm (PX4's commander: HealthAndArmingChecks, auto-disarm).

Pure: the commander hands in the estimate, the mode and what it knows; these
functions say why arming is refused ("" when it is not) and why the vehicle
disarms by itself now (None when it does not). Time is simulated time.
"""

from __future__ import annotations

import math

from autopilot.messages import EstimatedState
from autopilot.params import ParamDef
from autopilot.vehicle_status import FlightMode

# PX4's names and ranges; ground stations read the first two (autopilot.gcs.px4_params lists them).
COM_ARM_WO_GPS = ParamDef("COM_ARM_WO_GPS", 0, 0, 1, "", "Allow arming without a GPS fix (1) or not (0)", "int")
COM_DISARM_LAND = ParamDef("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "Disarm this long after landing; -1 = never")
COM_DISARM_PRFLT = ParamDef("COM_DISARM_PRFLT", 10.0, -1.0, 60.0, "s",
                            "Disarm when armed on the ground this long without taking off (-1: never)")

# Modes a pilot may arm in (PX4 refuses arming in LAND and RTL).
ARMABLE = frozenset({FlightMode.MANUAL, FlightMode.STABILIZED, FlightMode.ALTCTL, FlightMode.POSCTL,
                     FlightMode.AUTO_TAKEOFF, FlightMode.AUTO_LOITER, FlightMode.AUTO_MISSION,
                     FlightMode.OFFBOARD})


def estimator_refusal(est: EstimatedState | None, params) -> str:
    """Why the estimate is not good enough to arm ("" when it is)."""
    if est is None:
        return "no sensor data yet"
    if not est.attitude_ok[0]:
        return "attitude estimate not ready"
    if not est.heading_ok[0]:
        return "heading estimate not ready"
    if not (est.position_ok[0] and est.velocity_ok[0]) and params["COM_ARM_WO_GPS"] == 0:
        return "no position estimate (waiting for GPS)"
    return ""


def prearm_refusal(est: EstimatedState | None, params, mode: FlightMode, offboard_fresh: bool, has_mission: bool,
                   battery_remaining_pct: float) -> str:
    """Why arming is refused now ("" when the pre-arm checks pass), in the order PX4 reports them."""
    why = estimator_refusal(est, params)
    if why:
        return why
    if mode not in ARMABLE:
        return f"not in {mode.value}"
    if mode == FlightMode.OFFBOARD and not offboard_fresh:
        return "no offboard setpoint"
    if mode == FlightMode.AUTO_MISSION and not has_mission:
        return "no mission"
    crit = params["BAT_CRIT_THR"] * 100.0
    if math.isfinite(battery_remaining_pct) and battery_remaining_pct < crit:
        return "battery critical"
    return ""


def auto_disarm_reason(time_us: int, landed_since_us: int, armed_since_us: int, has_flown: bool, wants_air: bool,
                       params) -> str | None:
    """Armed and on the ground: the STATUSTEXT of a disarm due now, else None. After a flight,
    COM_DISARM_LAND after touchdown; before any take-off, COM_DISARM_PRFLT after arming unless the
    setpoint or the throttle asks to fly."""
    if has_flown:
        if time_us - landed_since_us >= params["COM_DISARM_LAND"] * 1e6 and params["COM_DISARM_LAND"] >= 0:
            return "Disarmed after landing"
        return None
    t = params["COM_DISARM_PRFLT"]
    if t >= 0 and time_us - armed_since_us >= t * 1e6 and not wants_air:
        return "Disarmed: no takeoff"
    return None


__all__ = ["ARMABLE", "COM_ARM_WO_GPS", "COM_DISARM_LAND", "COM_DISARM_PRFLT", "auto_disarm_reason",
           "estimator_refusal", "prearm_refusal"]
