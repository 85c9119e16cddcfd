"""PX4 parameters that ground stations read, with what they mean here.

QGroundControl's PX4 plugin reads these when parameters are ready and when the
Vehicle Setup pages open (checked in its source: AirframeComponent reads
SYS_AUTOSTART; SensorsComponent CAL_GYRO0_ID, CAL_ACC0_ID, CAL_MAG0_ID,
SYS_HAS_MAG (+ the summary CAL_MAG1_ID, CAL_MAG2_ID); PX4RadioComponent
COM_RC_IN_MODE and RC_MAP_ROLL/PITCH/YAW/THROTTLE; PowerComponent via
BatteryParams BAT1_SOURCE, BAT1_V_CHARGED, BAT1_V_EMPTY, BAT1_N_CELLS;
SafetyComponentSummary RTL_RETURN_ALT, RTL_DESCEND_ALT, RTL_LAND_DELAY,
COM_RC_LOSS_T, COM_LOW_BAT_ACT, NAV_RCL_ACT, NAV_DLL_ACT; the PX4 plugin
MPC_XY_VEL_MAX (guided speed limits) and SYS_HITL (warning at connect)).
MAVSDK's Action plugin reads and writes MIS_TAKEOFF_ALT, RTL_RETURN_ALT and
MPC_XY_CRUISE.

Same names, units, numbering *and ranges* as PX4 (v1.15's parameter
reference), so a PX4 parameter file is never refused as out of range. Each
value has its PX4 behaviour here; a value of PX4's range that this vehicle
truly cannot honour (another airframe, a hardware-in-the-loop switch, a
sensor id that is a fact of the simulation) is listed as not honoured with
the reason, refused with that reason in a STATUSTEXT, and the PARAM_VALUE
echo (the value kept) still goes out at once. Never silently ignored.

Each parameter is declared beside the code that reads it (STYLE.md §5): the
failsafes' (NAV_*_ACT, COM_*_LOSS_T, GF_*, BAT_*) in ``autopilot.failsafe``,
the navigator's (MIS_TAKEOFF_ALT, RTL_*, MPC_*, NAV_ACC_RAD) in
``autopilot.navigator``, the stick source's in ``autopilot.rc``, the arming
ones in ``autopilot.arming``. Declared here are only those no flight code
reads (the airframe's identity, calibration ids, RC_MAP_*, BAT1_*, circuit
breakers, MPC_TKO_SPEED). :data:`GCS_PX4_PARAMS` lists them all, in PX4's
groups, as ground stations read them.
"""

from __future__ import annotations

from autopilot.arming import COM_ARM_WO_GPS, COM_DISARM_LAND
from autopilot.failsafe import BATTERY_PARAMS, DATALINK_PARAMS, GEOFENCE_PARAMS, NAV_RCL_ACT
from autopilot.navigator.base import NAV_ACC_RAD, SPEED_PARAMS
from autopilot.navigator.rtl import RTL_PARAMS
from autopilot.navigator.takeoff import MIS_TAKEOFF_ALT
from autopilot.params import ParamDef
from autopilot.rc import COM_RC_IN_MODE, COM_RC_LOSS_T

# PX4 SITL's simulated-sensor device ids: a non-zero CAL_*_ID tells QGC "calibrated".
SITL_IMU_DEVICE_ID = 1310988
SITL_MAG_DEVICE_ID = 197388
PX4_AIRFRAME_HEXA_COAX = 11001  # PX4 "Hexarotor Coaxial" (Y6) airframe


INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1


def _i(name: str, default: int, lo: int, hi: int, unit: str, text: str,
       values: tuple[int, ...] | None = None, why: str = "") -> ParamDef:
    return ParamDef(name, default, lo, hi, unit, text, "int", values, None, why)


def _f(name: str, default: float, lo: float, hi: float, unit: str, text: str,
       honoured: tuple[float, float] | None = None, why: str = "") -> ParamDef:
    return ParamDef(name, default, lo, hi, unit, text, "float", None, honoured, why)


def _fixed(name: str, value: int, lo: int, hi: int, text: str, why: str) -> ParamDef:
    """An int PX4 parameter whose value is a fact of this simulation: PX4's range, one honoured value."""
    return _i(name, value, lo, hi, "", text, (value,), why)


GCS_PX4_PARAMS: tuple[ParamDef, ...] = (
    # --- identity / airframe -------------------------------------------------
    _fixed("SYS_AUTOSTART", PX4_AIRFRAME_HEXA_COAX, 0, 9999999,
           "Airframe: 11001 = PX4's Hexarotor Coaxial (Y6), the 3P-MAV6 layout",
           "the simulated airframe is the 3P-MAV6 Y6 (11001)"),
    _i("SYS_AUTOCONFIG", 0, 0, 2, "", "Reset parameters to airframe defaults on boot: 0 keep",
       (0,), "reset the parameters by deleting the --params file instead"),
    _i("MAV_SYS_ID", 1, 1, 250, "",
       "MAVLink system id, at the next start; default instance + 1 (PX4's multi-vehicle rule)"),
    _fixed("MAV_COMP_ID", 1, 1, 250, "MAVLink component id of the autopilot", "the autopilot is component 1"),
    _fixed("MAV_TYPE", 13, 0, 43, "MAV_TYPE sent in HEARTBEAT: 13 = hexarotor",
           "the simulated vehicle is a hexarotor (13)"),
    _fixed("SYS_HITL", 0, -1, 2, "Hardware-in-the-loop: 0, this is software-in-the-loop",
           "this is software-in-the-loop with its own simulator"),
    _i("SYS_FAILURE_EN", 0, 0, 1, "", "Allow MAV_CMD_INJECT_FAILURE (1) or deny it (0)"),
    _fixed("SYS_HAS_MAG", 1, 0, 2, "Vehicle has a magnetometer (the SITL simulates one)",
           "the simulated vehicle has a magnetometer and the estimator needs it"),
    _f("SYS_VEHICLE_RESP", -1.0, -1.0, 1.0, "",
       "PX4's responsiveness slider: -1 = off (the Table I gains CTL_* set the response)",
       (-1.0, -1.0), "the response is set by the Table I gains (CTL_*)"),
    _fixed("CAL_GYRO0_ID", SITL_IMU_DEVICE_ID, INT32_MIN, INT32_MAX,
           "Device id of the simulated gyro (non-zero: calibrated)", "it is the id of the simulated gyro"),
    _fixed("CAL_ACC0_ID", SITL_IMU_DEVICE_ID, INT32_MIN, INT32_MAX,
           "Device id of the simulated accelerometer (non-zero: calibrated)",
           "it is the id of the simulated accelerometer"),
    _fixed("CAL_MAG0_ID", SITL_MAG_DEVICE_ID, INT32_MIN, INT32_MAX,
           "Device id of the simulated magnetometer (non-zero: calibrated)",
           "it is the id of the simulated magnetometer"),
    _fixed("CAL_MAG1_ID", 0, INT32_MIN, INT32_MAX, "Second magnetometer: none", "there is one magnetometer"),
    _fixed("CAL_MAG2_ID", 0, INT32_MIN, INT32_MAX, "Third magnetometer: none", "there is one magnetometer"),
    _fixed("SENS_BOARD_ROT", 0, -1, 40, "Autopilot orientation in the frame: 0 = none",
           "the simulated IMU is aligned with the body frame"),
    # --- RC -------------------------------------------------------------------
    # PX4's numbering and default (autopilot/rc.py): "RC" is RC_CHANNELS_OVERRIDE (there is no receiver),
    # "MAVLink" is MANUAL_CONTROL. QGC asks for no radio calibration: RC_MAP_* below are all set.
    COM_RC_IN_MODE,
    *(_i(f"RC_MAP_{axis}", ch, 0, 18, "", f"RC channel of the {axis.lower()} stick (PROTOCOL.md RC table)",
         (ch,), "the stick channels are fixed by the RC table (PROTOCOL.md)")
      for axis, ch in (("ROLL", 1), ("PITCH", 2), ("THROTTLE", 3), ("YAW", 4))),
    _i("RC_MAP_FLTMODE", 0, 0, 18, "", "No flight-mode switch channel: channels 5-8 are axis-mode switches",
       (0,), "channels 5-8 are the axis-mode switches"),
    COM_RC_LOSS_T,
    NAV_RCL_ACT,
    # --- data link / offboard -------------------------------------------------
    *DATALINK_PARAMS,
    # --- take-off, RTL, speeds ------------------------------------------------
    MIS_TAKEOFF_ALT,
    *RTL_PARAMS,
    *SPEED_PARAMS,
    _f("MPC_TKO_SPEED", 1.5, 0.5, 5.0, "m/s", "Climb rate of a take-off"),
    NAV_ACC_RAD,
    COM_DISARM_LAND,
    # --- geofence: a distance/height limit about home (autopilot.failsafe)
    *GEOFENCE_PARAMS,
    # --- battery: the SITL measures the simulated pack; these describe it ------
    _fixed("BAT1_SOURCE", 0, -1, 2, "Battery 1 measurement source: 0 = power module (the simulated one)",
           "the simulated pack is measured as by a power module"),
    _fixed("BAT1_N_CELLS", 4, 0, 16, "Battery 1 cells in series", "the simulated pack is 4S (mav6.toml)"),
    _f("BAT1_CAPACITY", 5000.0, -1.0, 100000.0, "mAh",
       "Battery 1 capacity: informational, the SITL reports the remaining charge of its 5000 mAh pack"),
    _f("BAT1_V_CHARGED", 4.2, 3.5, 4.35, "V",
       "Battery 1 full cell voltage: informational, the SITL reports the remaining charge"),
    _f("BAT1_V_EMPTY", 3.3, 2.5, 3.9, "V",
       "Battery 1 empty cell voltage: informational, the SITL reports the remaining charge"),
    *BATTERY_PARAMS,
    # --- arming checks and circuit breakers -----------------------------------
    COM_ARM_WO_GPS,
    _fixed("CBRK_SUPPLY_CHK", 894281, 0, 894281, "Power-supply check disabled (SITL has no supply rail)",
           "the simulation has no supply rail to check"),
    _fixed("CBRK_USB_CHK", 197848, 0, 197848, "USB-link check disabled (SITL has no USB)",
           "the simulation has no USB link to check"),
    _fixed("CBRK_IO_SAFETY", 22027, 0, 22027, "IO safety switch disabled (SITL has no switch)",
           "the simulation has no safety switch"),
    _fixed("CBRK_AIRSPD_CHK", 162128, 0, 162128, "Airspeed check disabled (a multirotor has no airspeed sensor)",
           "a multirotor has no airspeed sensor"),
)
