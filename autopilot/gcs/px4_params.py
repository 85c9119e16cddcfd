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

Same names, units and numbering as PX4, so a client's metadata describes
them correctly; ranges are PX4's or narrower where this vehicle cannot do
more (a range of one value marks a fact of the simulation that cannot be
changed). The commander reads the values; which failsafe actions it honours
is its documentation's business: a value it does not implement must be
refused by narrowing the range here, never silently ignored.
"""

from __future__ import annotations

from autopilot.params import ParamDef

# PX4 SITL's simulated-sensor device ids: a non-zero CAL_*_ID tells QGC "calibrated".
SITL_IMU_DEVICE_ID = 1310988
SITL_MAG_DEVICE_ID = 197388
PX4_AIRFRAME_HEXA_COAX = 11001  # PX4 "Hexarotor Coaxial" (Y6) airframe


def _i(name: str, default: int, lo: int, hi: int, unit: str, text: str) -> ParamDef:
    return ParamDef(name, default, lo, hi, unit, text, "int")


def _f(name: str, default: float, lo: float, hi: float, unit: str, text: str) -> ParamDef:
    return ParamDef(name, default, lo, hi, unit, text, "float")


GCS_PX4_PARAMS: tuple[ParamDef, ...] = (
    # --- identity / airframe -------------------------------------------------
    _i("SYS_AUTOSTART", PX4_AIRFRAME_HEXA_COAX, PX4_AIRFRAME_HEXA_COAX, PX4_AIRFRAME_HEXA_COAX, "",
       "Airframe: 11001 = PX4's Hexarotor Coaxial (Y6), the 3P-MAV6 layout (fixed)"),
    _i("SYS_AUTOCONFIG", 0, 0, 0, "", "Reset parameters to airframe defaults on boot: not used (always 0)"),
    _i("MAV_SYS_ID", 1, 1, 250, "", "MAVLink system id (takes effect at restart; -i does not change it)"),
    _i("MAV_COMP_ID", 1, 1, 1, "", "MAVLink component id of the autopilot (fixed)"),
    _i("MAV_TYPE", 13, 13, 13, "", "MAV_TYPE sent in HEARTBEAT: 13 = hexarotor (fixed)"),
    _i("SYS_HITL", 0, 0, 0, "", "Hardware-in-the-loop: 0, this is software-in-the-loop (fixed)"),
    _i("SYS_FAILURE_EN", 0, 0, 1, "", "Allow MAV_CMD_INJECT_FAILURE (1) or deny it (0)"),
    _i("SYS_HAS_MAG", 1, 1, 1, "", "Vehicle has a magnetometer (the SITL simulates one)"),
    _i("SYS_VEHICLE_RESP", 0, 0, 0, "", "Not used (PX4's responsiveness slider): 0"),
    _i("CAL_GYRO0_ID", SITL_IMU_DEVICE_ID, SITL_IMU_DEVICE_ID, SITL_IMU_DEVICE_ID, "",
       "Device id of the simulated gyro (non-zero: no calibration needed)"),
    _i("CAL_ACC0_ID", SITL_IMU_DEVICE_ID, SITL_IMU_DEVICE_ID, SITL_IMU_DEVICE_ID, "",
       "Device id of the simulated accelerometer (non-zero: no calibration needed)"),
    _i("CAL_MAG0_ID", SITL_MAG_DEVICE_ID, SITL_MAG_DEVICE_ID, SITL_MAG_DEVICE_ID, "",
       "Device id of the simulated magnetometer (non-zero: no calibration needed)"),
    _i("CAL_MAG1_ID", 0, 0, 0, "", "Second magnetometer: none"),
    _i("CAL_MAG2_ID", 0, 0, 0, "", "Third magnetometer: none"),
    _i("SENS_BOARD_ROT", 0, 0, 0, "", "Autopilot orientation in the frame: 0 = none (fixed)"),
    # --- RC -------------------------------------------------------------------
    # PX4's numbering and default (autopilot/rc.py): "RC" is RC_CHANNELS_OVERRIDE (there is no receiver),
    # "MAVLink" is MANUAL_CONTROL. QGC asks for no radio calibration: RC_MAP_* below are all set.
    _i("COM_RC_IN_MODE", 3, 0, 6, "",
       "Stick source: 0 RC only, 1 MAVLink (MANUAL_CONTROL) only, 2 either with fallback, 3 the first "
       "one kept, 4 none, 5 RC first, MAVLink fallback, 6 MAVLink first, RC fallback"),
    _i("RC_MAP_ROLL", 1, 1, 1, "", "RC channel of the roll stick (PROTOCOL.md RC table)"),
    _i("RC_MAP_PITCH", 2, 2, 2, "", "RC channel of the pitch stick"),
    _i("RC_MAP_THROTTLE", 3, 3, 3, "", "RC channel of the throttle stick"),
    _i("RC_MAP_YAW", 4, 4, 4, "", "RC channel of the yaw stick"),
    _i("RC_MAP_FLTMODE", 0, 0, 0, "", "No flight-mode switch channel: channels 5-8 are axis-mode switches"),
    _f("COM_RC_LOSS_T", 0.5, 0.0, 35.0, "s",
       "Stick input (RC override, MANUAL_CONTROL) loss timeout, wall clock: pilot axes return to auto, hold"),
    _i("NAV_RCL_ACT", 1, 1, 1, "",
       "Action on RC loss: 1 = hold (semi/manual axes return to auto and hold position)"),
    # --- data link / offboard -------------------------------------------------
    _i("NAV_DLL_ACT", 0, 0, 3, "", "Action on ground-station link loss: 0 none, 1 hold, 2 return, 3 land"),
    _i("COM_DL_LOSS_T", 10, 5, 300, "s", "Ground-station link (heartbeat) loss timeout"),
    _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "Offboard setpoint loss timeout"),
    _i("COM_OBL_RC_ACT", 5, 3, 5, "", "Action on offboard loss: 3 return, 4 land, 5 hold"),
    # --- take-off, RTL, speeds ------------------------------------------------
    _f("MIS_TAKEOFF_ALT", 2.5, 0.5, 100.0, "m", "Take-off altitude above home (NAV_TAKEOFF without altitude)"),
    _f("RTL_RETURN_ALT", 30.0, 0.0, 150.0, "m", "RTL: climb to at least this altitude above home before returning"),
    _f("RTL_DESCEND_ALT", 10.0, 0.0, 150.0, "m", "RTL: descend to this altitude above home before landing"),
    _f("RTL_LAND_DELAY", 0.0, -1.0, 300.0, "s", "RTL: hover time before landing; -1 = hover, do not land"),
    _f("MPC_XY_CRUISE", 5.0, 0.5, 20.0, "m/s", "Default horizontal speed in missions, RTL and repositions"),
    _f("MPC_XY_VEL_MAX", 12.0, 0.5, 20.0, "m/s", "Maximum horizontal speed"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "Maximum climb rate"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "Maximum descent rate"),
    _f("MPC_LAND_SPEED", 0.7, 0.2, 2.0, "m/s", "Descent rate of the last metres of a landing"),
    _f("MPC_TKO_SPEED", 1.5, 0.5, 5.0, "m/s", "Climb rate of a take-off"),
    _f("NAV_ACC_RAD", 2.0, 0.05, 200.0, "m", "Default acceptance radius of a mission waypoint"),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "Disarm this long after landing; -1 = never"),
    # --- geofence: a distance/height limit about home (autopilot.failsafe); fence items are not
    # honoured, so MISSION_FENCE is not advertised
    _i("GF_ACTION", 1, 0, 5, "",
       "Geofence breach action: 0 none, 1 warning, 2 hold, 3 return, 4 terminate (motors off), 5 land"),
    _f("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "m", "Maximum horizontal distance from home: 0 = no limit"),
    _f("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "m", "Maximum altitude above home: 0 = no limit"),
    # --- battery ----------------------------------------------------------------
    _i("BAT1_SOURCE", 0, 0, 0, "", "Battery 1 measurement source: 0 = power module (the simulated one)"),
    _i("BAT1_N_CELLS", 4, 1, 12, "", "Battery 1 cells in series (the simulated pack is 4S)"),
    _f("BAT1_CAPACITY", 5000.0, 100.0, 50000.0, "mAh", "Battery 1 capacity"),
    _f("BAT1_V_CHARGED", 4.2, 3.5, 4.35, "V", "Battery 1 cell voltage when full (as the simulated pack)"),
    _f("BAT1_V_EMPTY", 3.3, 2.5, 3.9, "V", "Battery 1 cell voltage when empty (as the simulated pack)"),
    _f("BAT_LOW_THR", 0.15, 0.12, 0.5, "", "Low battery: remaining fraction that warns"),
    _f("BAT_CRIT_THR", 0.07, 0.05, 0.5, "", "Critical battery: remaining fraction that triggers COM_LOW_BAT_ACT"),
    _f("BAT_EMERGEN_THR", 0.05, 0.03, 0.5, "", "Emergency battery: remaining fraction that lands at once"),
    _i("COM_LOW_BAT_ACT", 0, 0, 3, "",
       "Low battery action: 0 warning, 2 land at critical, 3 return at critical and land at emergency"),
    # --- arming checks and circuit breakers -----------------------------------
    _i("COM_ARM_WO_GPS", 0, 0, 1, "", "Allow arming without a GPS fix (1) or not (0)"),
    _i("CBRK_SUPPLY_CHK", 894281, 894281, 894281, "", "Power-supply check disabled (SITL has no supply rail)"),
    _i("CBRK_USB_CHK", 197848, 197848, 197848, "", "USB-link check disabled (SITL has no USB)"),
    _i("CBRK_IO_SAFETY", 22027, 22027, 22027, "", "IO safety switch disabled (SITL has no switch)"),
    _i("CBRK_AIRSPD_CHK", 162128, 162128, 162128, "", "Airspeed check disabled (a multirotor has no airspeed sensor)"),
)
