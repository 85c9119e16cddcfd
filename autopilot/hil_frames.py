"""The simulator link's per-tick frames on arrays, for the autopilot (issue 14: "the codec on arrays").

:func:`parse_tick` reads a SITL datagram (HEARTBEAT, HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION,
BATTERY_STATUS) in compiled code straight into preallocated arrays: the IMU, magnetometer,
barometer, GPS, truth and battery values, already scaled as :meth:`autopilot.hil_link.SimLink._decode`
scales them (``gps.lat * 1e-7`` and the like, the same IEEE operations), with the checks it makes
(finite IMU, finite magnetometer and barometer, a fix on the globe, the battery's "unknown" markers).
No message object is made. :func:`pack_answer` packs the HIL_ACTUATOR_CONTROLS.

A datagram that is not made only of clean unsigned MAVLink 2 frames of those messages, each at most
once, is refused (``NOT_FAST``) and goes to the slow path, pymavlink, as before: the reference, and
what tests/unit/test_hil_frames.py compares this with, field by field.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mav6.link.wire_arrays import MAX_PAYLOAD, frame_at, frame_msgid, layout, put_frame

_HB = layout("HEARTBEAT")
_HS = layout("HIL_SENSOR")
_GP = layout("HIL_GPS")
_SQ = layout("HIL_STATE_QUATERNION")
_BS = layout("BATTERY_STATUS")
_AC = layout("HIL_ACTUATOR_CONTROLS")
HB_ID, HB_CRC, HB_SIZE = _HB.msgid, _HB.crc_extra, _HB.size
HS_ID, HS_CRC, HS_SIZE = _HS.msgid, _HS.crc_extra, _HS.size
GP_ID, GP_CRC, GP_SIZE = _GP.msgid, _GP.crc_extra, _GP.size
SQ_ID, SQ_CRC, SQ_SIZE = _SQ.msgid, _SQ.crc_extra, _SQ.size
BS_ID, BS_CRC, BS_SIZE = _BS.msgid, _BS.crc_extra, _BS.size
AC_ID, AC_CRC, AC_SIZE = _AC.msgid, _AC.crc_extra, _AC.size

HS_TIME, HS_ACC, HS_GYR = _HS.at("time_usec", "Q"), _HS.at("xacc", "f"), _HS.at("xgyro", "f")
HS_MAG, HS_ABS, HS_TEMP = _HS.at("xmag", "f"), _HS.at("abs_pressure", "f"), _HS.at("temperature", "f")
HS_UPDATED = _HS.at("fields_updated", "I")
if [_HS.at(f, "f") for f in ("yacc", "zacc", "ygyro", "zgyro", "ymag", "zmag")] != \
        [HS_ACC + 4, HS_ACC + 8, HS_GYR + 4, HS_GYR + 8, HS_MAG + 4, HS_MAG + 8]:
    raise TypeError("HIL_SENSOR's vectors are not three consecutive floats")  # read as such below
GP_TIME, GP_LAT, GP_LON, GP_ALT = _GP.at("time_usec", "Q"), _GP.at("lat", "i"), _GP.at("lon", "i"), _GP.at("alt", "i")
GP_EPH, GP_EPV = _GP.at("eph", "H"), _GP.at("epv", "H")
GP_VN, GP_VE, GP_VD = _GP.at("vn", "h"), _GP.at("ve", "h"), _GP.at("vd", "h")
GP_FIX, GP_SATS = _GP.at("fix_type", "B"), _GP.at("satellites_visible", "B")
SQ_TIME, SQ_QUAT = _SQ.at("time_usec", "Q"), _SQ.at("attitude_quaternion", "f")
SQ_P, SQ_Q, SQ_R = _SQ.at("rollspeed", "f"), _SQ.at("pitchspeed", "f"), _SQ.at("yawspeed", "f")
SQ_LAT, SQ_LON, SQ_ALT = _SQ.at("lat", "i"), _SQ.at("lon", "i"), _SQ.at("alt", "i")
SQ_VX, SQ_VY, SQ_VZ = _SQ.at("vx", "h"), _SQ.at("vy", "h"), _SQ.at("vz", "h")
BS_VOLTAGES, BS_CELLS_MAX = _BS.at("voltages", "H"), _BS.fields["voltages"][2]
BS_CURRENT, BS_CONSUMED = _BS.at("current_battery", "h"), _BS.at("current_consumed", "i")
BS_REMAINING = _BS.at("battery_remaining", "b")
AC_TIME, AC_FLAGS, AC_CONTROLS, AC_MODE = (_AC.at("time_usec", "Q"), _AC.at("flags", "Q"), _AC.at("controls", "f"),
                                           _AC.at("mode", "B"))
AC_CONTROL_COUNT = _AC.fields["controls"][2]

MAG_BITS = 0b111 << 6
ABS_PRESSURE_BIT = 1 << 9
MAX_FRAMES = 8

# parse_tick's result: NOT_FAST (the slow path decides), else these bits
NOT_FAST = -1
SENSOR = 1  # a HIL_SENSOR came
IMU_OK = 2  # ... with six finite IMU fields (else the tick is refused: no answer)
MAG_OK = 4  # its magnetometer is updated and finite
BARO_OK = 8  # its barometer is updated and finite
GPS_OK = 16  # a HIL_GPS with a 2D/3D fix on the globe (its time in ``times[T_GPS]``)
TRUTH_OK = 32  # a HIL_STATE_QUATERNION with a finite attitude and rate
BATTERY = 64  # a BATTERY_STATUS
# ``ints``: the HIL_SENSOR's, HIL_GPS's and HIL_STATE_QUATERNION's time_usec; the fix type, satellites, cells
T_SENSOR, T_GPS, T_TRUTH, I_FIX, I_SATS, I_CELLS = 0, 1, 2, 3, 4, 5
INTS = 6
# ``values``' slots
# ``values``' slots: each sensor's are written only when its sample is good (a record made from them
# earlier, which a stream may still show, keeps the last good values)
(V_ACC, V_GYR, V_MAG, V_PRESSURE, V_TEMP, V_LAT, V_LON, V_ALT, V_VEL, V_EPH, V_EPV,
 V_Q, V_OMEGA, V_TRUTH_LAT, V_TRUTH_LON, V_TRUTH_ALT, V_TRUTH_VEL, V_VOLTS, V_CURRENT, V_CONSUMED, V_REMAINING,
 V_SCRATCH) = (0, 3, 6, 9, 10, 11, 12, 13, 14, 17, 18, 19, 23, 26, 27, 28, 29, 32, 33, 34, 35, 36)
VALUES = 45


@numba.njit(cache=True, inline="always")
def _finite3(a, b, c):
    return math.isfinite(a) and math.isfinite(b) and math.isfinite(c)


@numba.njit(cache=True)
def parse_tick(data, n, payload, values, ints):
    """Read ``data[:n]`` into ``values`` and ``ints``; returns the bits above, or ``NOT_FAST``."""
    f32, u64, i32 = payload.view(np.float32), payload.view(np.uint64), payload.view(np.int32)
    u16, i16, i8 = payload.view(np.uint16), payload.view(np.int16), payload.view(np.int8)
    u32 = payload.view(np.uint32)
    seen = 0
    flags = 0
    pos = 0
    frames = 0
    while pos < n:
        frames += 1
        msgid = frame_msgid(data, pos, n)
        if msgid == HS_ID:
            size, crc_extra, bit = HS_SIZE, HS_CRC, 1
        elif msgid == GP_ID:
            size, crc_extra, bit = GP_SIZE, GP_CRC, 2
        elif msgid == SQ_ID:
            size, crc_extra, bit = SQ_SIZE, SQ_CRC, 4
        elif msgid == BS_ID:
            size, crc_extra, bit = BS_SIZE, BS_CRC, 8
        elif msgid == HB_ID:
            size, crc_extra, bit = HB_SIZE, HB_CRC, 16
        else:  # not one of the tick's messages, or no clean MAVLink 2 header
            return NOT_FAST
        if frames > MAX_FRAMES or seen & bit:
            return NOT_FAST
        seen |= bit
        pos = frame_at(data, pos, n, msgid, np.int64(crc_extra), np.int64(size), payload)
        if pos < 0:
            return NOT_FAST
        if msgid == HS_ID:
            flags |= SENSOR
            ints[T_SENSOR] = np.int64(u64[HS_TIME // 8])
            a, b = HS_ACC // 4, HS_GYR // 4
            if _finite3(f32[a], f32[a + 1], f32[a + 2]) and _finite3(f32[b], f32[b + 1], f32[b + 2]):
                flags |= IMU_OK
                for j in range(3):
                    values[V_ACC + j] = f32[a + j]
                    values[V_GYR + j] = f32[b + j]
            updated = np.int64(u32[HS_UPDATED // 4])
            m = HS_MAG // 4
            if updated & MAG_BITS and _finite3(f32[m], f32[m + 1], f32[m + 2]):
                flags |= MAG_OK
                for j in range(3):
                    values[V_MAG + j] = f32[m + j]
            pressure, temp = f32[HS_ABS // 4], f32[HS_TEMP // 4]
            if updated & ABS_PRESSURE_BIT and math.isfinite(pressure) and math.isfinite(temp):
                flags |= BARO_OK
                values[V_PRESSURE] = pressure
                values[V_TEMP] = temp
        elif msgid == GP_ID:
            lat, lon = np.int64(i32[GP_LAT // 4]), np.int64(i32[GP_LON // 4])
            fix = np.int64(payload[GP_FIX])
            if fix >= 2 and abs(lat) <= 90 * 10**7 and abs(lon) <= 180 * 10**7:
                flags |= GPS_OK
                ints[T_GPS] = np.int64(u64[GP_TIME // 8])
                values[V_LAT] = lat * 1e-7
                values[V_LON] = lon * 1e-7
                values[V_ALT] = np.int64(i32[GP_ALT // 4]) * 1e-3
                values[V_VEL] = np.int64(i16[GP_VN // 2]) * 0.01
                values[V_VEL + 1] = np.int64(i16[GP_VE // 2]) * 0.01
                values[V_VEL + 2] = np.int64(i16[GP_VD // 2]) * 0.01
                ints[I_FIX] = fix
                ints[I_SATS] = payload[GP_SATS]
                values[V_EPH] = np.int64(u16[GP_EPH // 2]) * 0.01
                values[V_EPV] = np.int64(u16[GP_EPV // 2]) * 0.01
        elif msgid == SQ_ID:
            q, w = SQ_QUAT // 4, SQ_P // 4
            if _finite3(f32[q], f32[q + 1], f32[q + 2]) and math.isfinite(f32[q + 3]) \
                    and _finite3(f32[w], f32[SQ_Q // 4], f32[SQ_R // 4]):
                flags |= TRUTH_OK
                ints[T_TRUTH] = np.int64(u64[SQ_TIME // 8])
                for j in range(4):
                    values[V_Q + j] = f32[q + j]
                values[V_OMEGA] = f32[w]
                values[V_OMEGA + 1] = f32[SQ_Q // 4]
                values[V_OMEGA + 2] = f32[SQ_R // 4]
                values[V_TRUTH_LAT] = np.int64(i32[SQ_LAT // 4]) * 1e-7
                values[V_TRUTH_LON] = np.int64(i32[SQ_LON // 4]) * 1e-7
                values[V_TRUTH_ALT] = np.int64(i32[SQ_ALT // 4]) * 1e-3
                values[V_TRUTH_VEL] = np.int64(i16[SQ_VX // 2]) * 0.01
                values[V_TRUTH_VEL + 1] = np.int64(i16[SQ_VY // 2]) * 0.01
                values[V_TRUTH_VEL + 2] = np.int64(i16[SQ_VZ // 2]) * 0.01
        elif msgid == BS_ID:
            flags |= BATTERY
            cells = 0
            millivolts = 0
            for i in range(BS_CELLS_MAX):
                mv = np.int64(u16[BS_VOLTAGES // 2 + i])
                if mv != 65535:
                    cells += 1
                    millivolts += mv
            current = np.int64(i16[BS_CURRENT // 2])
            consumed = np.int64(i32[BS_CONSUMED // 4])
            remaining = np.int64(i8[BS_REMAINING])
            # common.xml's "unknown" markers (-1) become NaN, never a number the streams would report
            values[V_VOLTS] = millivolts * 1e-3 if cells else np.nan
            values[V_CURRENT] = current * 0.01 if current != -1 else np.nan
            values[V_CONSUMED] = np.float64(consumed) if consumed != -1 else np.nan
            values[V_REMAINING] = np.float64(remaining) if remaining != -1 else np.nan
            ints[I_CELLS] = cells
    if n == 0:
        return NOT_FAST
    return flags


@numba.njit(cache=True)
def pack_answer(out, payload, time_us, motor_cmd, armed, mode, flags, seq, sysid, compid):
    """The HIL_ACTUATOR_CONTROLS frame into ``out``; returns its length. Its controls are ``motor_cmd``
    (float64, as float32) when ``armed``, the slots past it and every slot when disarmed 0."""
    f32, u64 = payload.view(np.float32), payload.view(np.uint64)
    payload[:AC_SIZE] = 0
    u64[AC_TIME // 8] = time_us
    u64[AC_FLAGS // 8] = flags
    if armed:
        for i in range(min(motor_cmd.shape[0], AC_CONTROL_COUNT)):
            f32[AC_CONTROLS // 4 + i] = motor_cmd[i]
    payload[AC_MODE] = mode
    return put_frame(out, 0, payload, np.int64(AC_SIZE), seq, sysid, compid, np.int64(AC_ID), np.int64(AC_CRC))


def new_payload() -> np.ndarray:
    """A payload scratch buffer for the functions above (8-byte aligned, room for any message)."""
    return np.zeros(MAX_PAYLOAD + 1, dtype=np.uint8)


__all__ = ["BARO_OK", "BATTERY", "GPS_OK", "IMU_OK", "MAG_OK", "NOT_FAST", "SENSOR", "TRUTH_OK", "VALUES",
           "new_payload", "pack_answer", "parse_tick"]
