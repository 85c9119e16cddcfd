"""MAV_CMD_INJECT_FAILURE → simulated fault: the one table both processes read.

The autopilot answers a ground station's INJECT_FAILURE with ACCEPTED or
UNSUPPORTED from this table and forwards an accepted one to the SITL,
which turns it into the same fault a ``--fault`` option would give
(:mod:`sitl.faults`). Numbers are common.xml's FAILURE_UNIT and FAILURE_TYPE
(no pymavlink here: both sides import it).

| unit | type | fault |
| --- | --- | --- |
| SYSTEM_MOTOR (101), instance 1..n | OFF | the motor stops (spins down) |
| | WRONG | the propeller gives half its thrust |
| | OK | healthy again |
| SENSOR_GPS (4) | OFF / OK | no more fixes / fixes again |
| SENSOR_BARO (3) | WRONG / OK | a +1 hPa step (≈ 8 m too low) / cleared |
| SENSOR_MAG (2) | WRONG / OK | a (0.2, 0, 0) gauss bias / cleared |
| SENSOR_GYRO (0), SENSOR_ACCEL (1) | STUCK / OK | the IMU freezes / runs again |
| SYSTEM_BATTERY (100) | WRONG / OK | a cell sags by 1 V / cleared |

Anything else is UNSUPPORTED (a reason says why).
"""

from __future__ import annotations

from dataclasses import dataclass

# common.xml FAILURE_UNIT
UNIT_GYRO, UNIT_ACCEL, UNIT_MAG, UNIT_BARO, UNIT_GPS = 0, 1, 2, 3, 4
UNIT_BATTERY, UNIT_MOTOR = 100, 101
# common.xml FAILURE_TYPE
TYPE_OK, TYPE_OFF, TYPE_STUCK, TYPE_GARBAGE, TYPE_WRONG = 0, 1, 2, 3, 4

INJECT_WRONG_THRUST = 0.5  # a WRONG motor: half its thrust
INJECT_BARO_STEP_HPA = 1.0
INJECT_MAG_BIAS_GAUSS = (0.2, 0.0, 0.0)
INJECT_BATTERY_SAG_V = 1.0

_UNIT_NAMES = {UNIT_GYRO: "gyro", UNIT_ACCEL: "accelerometer", UNIT_MAG: "magnetometer", UNIT_BARO: "barometer",
               UNIT_GPS: "GPS", UNIT_BATTERY: "battery", UNIT_MOTOR: "motor"}


@dataclass(frozen=True)
class InjectedFault:
    """A fault in the SITL's own terms: the keys of a ``--fault`` spec (see :mod:`sitl.faults`)."""

    spec: str  # e.g. "motor=1 thrust=0"
    text: str  # for a STATUSTEXT, e.g. "motor 1 off"


def map_inject_failure(unit: int, failure_type: int, instance: int, n_rotors: int) -> InjectedFault | str:
    """The fault for INJECT_FAILURE(unit, type, instance), or the reason it is unsupported."""
    name = _UNIT_NAMES.get(unit, f"unit {unit}")
    if unit == UNIT_MOTOR:
        if not 1 <= instance <= n_rotors:
            return f"motor instance must be 1..{n_rotors}, not {instance}"
        thrust = {TYPE_OFF: 0.0, TYPE_WRONG: INJECT_WRONG_THRUST, TYPE_OK: 1.0}.get(failure_type)
        if thrust is None:
            return f"motor failure type {failure_type} is not simulated (OK, OFF, WRONG are)"
        word = {TYPE_OFF: "off", TYPE_WRONG: "half thrust", TYPE_OK: "ok"}[failure_type]
        return InjectedFault(f"motor={instance} thrust={thrust:g}", f"motor {instance} {word}")
    table: dict[tuple[int, int], str] = {
        (UNIT_GPS, TYPE_OFF): "gps=off", (UNIT_GPS, TYPE_OK): "gps=on",
        (UNIT_BARO, TYPE_WRONG): f"baro_step_hpa={INJECT_BARO_STEP_HPA:g}", (UNIT_BARO, TYPE_OK): "baro_step_hpa=0",
        (UNIT_MAG, TYPE_WRONG): "mag_bias_gauss=" + ",".join(f"{v:g}" for v in INJECT_MAG_BIAS_GAUSS),
        (UNIT_MAG, TYPE_OK): "mag_bias_gauss=0,0,0",
        (UNIT_GYRO, TYPE_STUCK): "imu=freeze", (UNIT_GYRO, TYPE_OK): "imu=ok",
        (UNIT_ACCEL, TYPE_STUCK): "imu=freeze", (UNIT_ACCEL, TYPE_OK): "imu=ok",
        (UNIT_BATTERY, TYPE_WRONG): f"battery_sag_v={INJECT_BATTERY_SAG_V:g}",
        (UNIT_BATTERY, TYPE_OK): "battery_sag_v=0",
    }
    spec = table.get((unit, failure_type))
    if spec is None:
        return f"{name} failure type {failure_type} is not simulated"
    return InjectedFault(spec, f"{name} {spec.split('=', 1)[1]}")


__all__ = ["InjectedFault", "map_inject_failure"]
