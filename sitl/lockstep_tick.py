"""The SITL's lockstep tick as one compiled call (issue 14).

The lockstep loop (:mod:`sitl.runner`) used to run a tick as some forty Python
steps: the answer parsed into a typed command, the commands sanitised, physics
advanced, the sensors sampled into a typed frame, the truth gathered into a
record and five MAVLink frames packed field by field. At ``--speed 1``, where
each tick starts on caches its 4 ms of sleep left cold, that Python took ~380 µs
of CPU a tick, against ~20 µs for the compiled physics and sensors it drove.

Here it is :func:`_tick_kernel`, called once a tick with the Simulation's own
arrays: the answer's commands → sanitised → physics substeps → battery →
sensors of the next tick → that tick's datagram (HEARTBEAT once a simulated
second, HIL_SENSOR, HIL_GPS when due, HIL_STATE_QUATERNION, BATTERY_STATUS
at 10 Hz) packed into a preallocated buffer by :mod:`mav6.link.wire_arrays`.
What stays in Python is what must: the socket calls, the pacing, the draws from
the one random generator (numpy's, in the same order as ever: the wind's
turbulence, the tick's sensor noise, the GPS noise when a fix is due) and the
rare events (a fault due, an injection, a datagram the fast parser refuses).

It computes what :meth:`Simulation.advance`, :meth:`Simulation.sense` and
:meth:`sitl.hil_link.HilLink.encode_tick` compute, with the same compiled
functions in the same order, so the datagrams are byte for byte those of that
path, which stays the reference (tests/unit/test_lockstep_tick.py flies both
with faults, turbulence and a touchdown and compares every datagram), and the
batch, which uses that path, stays bit for bit the lockstep flight.

The Simulation stays whole: its state, battery and sensor arrays are written in
place (``motor_cmd`` too, which :meth:`Simulation.advance` would replace), so
fault injection, the truth side stream and the log read it as before.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mav6.link import libc
from mav6.link.mavlink_io import MAX_DATAGRAMS_PER_READ
from mav6.link.wire_arrays import MAX_PAYLOAD, frame_payload, layout, put_fields, put_frame
from sitl.battery import _battery_kernel
from sitl.dynamics import OMEGA, POS, QUAT, VEL, _step_period
from sitl.hil_link import (
    ABS_PRESSURE_BIT,
    ACCEL_BITS,
    ARMED_MODE_FLAG,
    GYRO_BITS,
    MAG_BITS,
    MILLI_G_M_S2,
    PRESSURE_ALT_BIT,
    STANDARD_GRAVITY_M_S2,
    TEMPERATURE_BIT,
    UNIX_EPOCH_START_US,
    BatteryReading,
    HilLink,
    Truth,
    mavlink,
)
from sitl.sensors import HIST_COLUMNS, NOISE_COLUMNS, _baro_kernel, _gps_kernel, _imu_mag_kernel
from sitl.simulation import Simulation, _sanitize_commands

# BATTERY_STATUS goes with every 25th tick at 250 Hz, not every tick: a pack's state changes on a scale of
# seconds, the autopilot's failsafes act on it with seconds of hysteresis, and its own BATTERY_STATUS
# stream is 1 Hz (PX4's battery status runs at ~10 Hz too). 24 ticks in 25 then encode and parse one
# frame less.
BATTERY_RATE_HZ = 10

# --- the wire layout of each message, read from pymavlink (mav6.link.wire_arrays) ------------------
# Each message's fields in the order _pack fills its ``values``; the tables say where each goes.
_HB = layout("HEARTBEAT")
HB_ID, HB_CRC, HB_SIZE = _HB.msgid, _HB.crc_extra, _HB.size
HB_OFF, HB_CODE = _HB.table(["custom_mode", "type", "autopilot", "base_mode", "system_status", "mavlink_version"])
HB_VALUES = np.array([0, mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, mavlink.MAV_STATE_ACTIVE,
                      3], dtype=float)  # (3: heartbeat_encode's mavlink_version default)

_HS = layout("HIL_SENSOR")
HS_ID, HS_CRC, HS_SIZE = _HS.msgid, _HS.crc_extra, _HS.size
HS_OFF, HS_CODE = _HS.table(["time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag",
                             "abs_pressure", "diff_pressure", "pressure_alt", "temperature", "fields_updated"])

_GP = layout("HIL_GPS")
GP_ID, GP_CRC, GP_SIZE = _GP.msgid, _GP.crc_extra, _GP.size
GP_OFF, GP_CODE = _GP.table(["time_usec", "fix_type", "lat", "lon", "alt", "eph", "epv", "vel", "vn", "ve", "vd",
                             "cog", "satellites_visible"])

_SQ = layout("HIL_STATE_QUATERNION")
SQ_ID, SQ_CRC, SQ_SIZE = _SQ.msgid, _SQ.crc_extra, _SQ.size
SQ_OFF, SQ_CODE = _SQ.table(["time_usec", "attitude_quaternion[0]", "attitude_quaternion[1]",
                             "attitude_quaternion[2]", "attitude_quaternion[3]", "rollspeed", "pitchspeed",
                             "yawspeed", "lat", "lon", "alt", "vx", "vy", "vz", "xacc", "yacc", "zacc"])

_BS = layout("BATTERY_STATUS")
BS_ID, BS_CRC, BS_SIZE = _BS.msgid, _BS.crc_extra, _BS.size
BS_CELLS_MAX = _BS.fields["voltages"][2]
BS_OFF, BS_CODE = _BS.table([f"voltages[{i}]" for i in range(BS_CELLS_MAX)] + [
    "temperature", "current_battery", "current_consumed", "energy_consumed", "battery_function", "type",
    "battery_remaining"])
BS_FUNCTION_VALUE, BS_TYPE_VALUE = mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO

_AC = layout("HIL_ACTUATOR_CONTROLS")
AC_ID, AC_CRC, AC_SIZE = _AC.msgid, _AC.crc_extra, _AC.size
AC_TIME, AC_CONTROLS, AC_MODE = _AC.at("time_usec", "Q"), _AC.at("controls", "f"), _AC.at("mode", "B")
AC_CONTROL_COUNT = _AC.fields["controls"][2]

RAD_TO_DEG = 180.0 / math.pi  # math.degrees(x) and np.degrees(x) are x·(180/π)

# what a call does (the ``stages`` argument)
ADVANCE = 1  # the answer's commands, physics, battery
SENSE = 2  # the sensors of the (new) current tick and its datagram

# _tick_kernel's float parameters (``params``), fixed for a run
(P_DT, P_PERIOD, P_OMEGA_MAX, P_G, P_BAT_AVIONICS, P_BAT_MOTOR_MAX, P_BAT_CAPACITY, P_BAT_EMPTY, P_BAT_SPAN,
 P_BAT_R, P_RW_GYRO, P_RW_ACCEL, P_SIG_ACCEL, P_SIG_GYRO, P_MAG_NOISE, P_BARO_NOISE, P_GPS_H, P_GPS_V,
 P_GPS_VEL, P_LAT0, P_LON0, P_ALT0, P_R_NORTH, P_R_EAST, P_EPH, P_EPV, P_COUNT) = range(27)
# its integer inputs (``ints``): fixed ones, then what Python sets each tick
(I_SUBSTEPS, I_GROUND, I_CELLS, I_SATS, I_FIX, I_SYSID, I_COMPID, I_N_ROTORS,
 I_TICK, I_HIST_ROW, I_GPS_ROW, I_MAG_DUE, I_BARO_DUE, I_GPS_DUE, I_HEARTBEAT, I_BATTERY_DUE, I_FREEZE_IMU,
 I_MAG_BIAS, I_ARMED, I_LEVELLED, I_SEQ,
 I_SIM_TICK, I_HIST_LEN, I_GPS_DELAY, I_MAG_EVERY, I_BARO_EVERY, I_TICKS_PER_S, I_BATTERY_EVERY, I_COUNT) = range(29)
# (I_TICK, the sensors' count, and I_SIM_TICK, the simulation's, are written each tick; the rows and the
# "due" flags of a sensed tick are the kernel's arithmetic on them and the constants after I_SIM_TICK)


@numba.njit(cache=True)
def _i16(x):
    """``hil_link._i16``: round half to even, then clamped to int16."""
    r = np.rint(x)
    if r > 32767.0:
        r = 32767.0
    elif r < -32768.0:
        r = -32768.0
    return np.int64(r)


@numba.njit(cache=True)
def _rounded(x):
    """Python's ``int(round(x))`` of a float: half to even."""
    return np.int64(np.rint(x))


@numba.njit(cache=True)
def _parse_answer(data, n, payload, controls):
    """(1, time_usec, mode) when ``data[:n]`` is one clean HIL_ACTUATOR_CONTROLS frame with finite controls
    (then in ``controls``), else (0, 0, 0): the caller's slow path decides (pymavlink, injections, junk)."""
    if not frame_payload(data, n, AC_ID, AC_CRC, AC_SIZE, payload):
        return 0, 0, 0
    for i in range(AC_CONTROL_COUNT):
        c = np.float64(payload[AC_CONTROLS + 4 * i:AC_CONTROLS + 4 * i + 4].view(np.float32)[0])
        if not math.isfinite(c):
            return 0, 0, 0
        controls[i] = c
    return 1, np.int64(payload[AC_TIME:AC_TIME + 8].view(np.uint64)[0]), np.int64(payload[AC_MODE])


@numba.njit(cache=True)
def _pack(tx, payload, values, ints, params, time_us, x, accel_ned, accel, gyro, mag, baro, gps_fix, gps_vel,
          voltage, current, consumed):
    """The datagram of the tick at ``time_us`` into ``tx``; returns its length (``ints[I_SEQ]`` advanced).
    Each message's field values go into ``values`` in its table's order (module top), then
    ``put_fields`` writes them and ``put_frame`` frames them; the expressions are encode_tick's."""
    sysid, compid = ints[I_SYSID], ints[I_COMPID]
    seq = ints[I_SEQ]
    pos = 0
    v = values
    if ints[I_HEARTBEAT]:
        put_fields(payload, HB_SIZE, HB_OFF, HB_CODE, HB_VALUES)
        pos = put_frame(tx, pos, payload, np.int64(HB_SIZE), seq, sysid, compid, np.int64(HB_ID), np.int64(HB_CRC))
        seq = (seq + 1) % 256

    updated = ACCEL_BITS | GYRO_BITS
    if ints[I_MAG_DUE]:
        updated |= MAG_BITS
    if ints[I_BARO_DUE]:
        updated |= ABS_PRESSURE_BIT | PRESSURE_ALT_BIT | TEMPERATURE_BIT
    v[0] = time_us
    for j in range(3):
        v[1 + j] = accel[0, j]
        v[4 + j] = gyro[0, j]
        v[7 + j] = mag[0, j]
    v[10], v[11], v[12], v[13], v[14] = baro[0, 0], 0.0, baro[1, 0], baro[2, 0], updated
    put_fields(payload, HS_SIZE, HS_OFF, HS_CODE, v)
    pos = put_frame(tx, pos, payload, np.int64(HS_SIZE), seq, sysid, compid, np.int64(HS_ID), np.int64(HS_CRC))
    seq = (seq + 1) % 256

    if ints[I_GPS_DUE]:
        vn, ve, vd = gps_vel[0, 0], gps_vel[0, 1], gps_vel[0, 2]
        ground_speed = math.sqrt(vn * vn + ve * ve)
        cog = 65535
        if ground_speed > 0.2:
            cog = np.int64((math.atan2(ve, vn) * RAD_TO_DEG % 360.0) * 100) % 65536
        v[0], v[1] = UNIX_EPOCH_START_US + time_us, ints[I_FIX]
        v[2], v[3], v[4] = _rounded(gps_fix[0, 0] * 1e7), _rounded(gps_fix[1, 0] * 1e7), _rounded(gps_fix[2, 0] * 1000)
        v[5], v[6] = _rounded(params[P_EPH] * 100), _rounded(params[P_EPV] * 100)  # cm, as PX4 reads them
        v[7], v[8], v[9], v[10] = _rounded(ground_speed * 100), _i16(vn * 100), _i16(ve * 100), _i16(vd * 100)
        v[11], v[12] = cog, ints[I_SATS]
        put_fields(payload, GP_SIZE, GP_OFF, GP_CODE, v)
        pos = put_frame(tx, pos, payload, np.int64(GP_SIZE), seq, sysid, compid, np.int64(GP_ID), np.int64(GP_CRC))
        seq = (seq + 1) % 256

    v[0] = time_us
    for j in range(4):
        v[1 + j] = x[0, QUAT + j]
    for j in range(3):
        v[5 + j] = x[0, OMEGA + j]
    lat = params[P_LAT0] + (x[0, POS] / params[P_R_NORTH]) * RAD_TO_DEG  # ned_to_lla of one position
    lon = params[P_LON0] + (x[0, POS + 1] / params[P_R_EAST]) * RAD_TO_DEG
    alt = params[P_ALT0] - x[0, POS + 2]
    v[8], v[9], v[10] = _rounded(lat * 1e7), _rounded(lon * 1e7), _rounded(alt * 1000)
    for j in range(3):
        v[11 + j] = _i16(x[0, VEL + j] * 100)
    v[14] = _i16(accel_ned[0, 0] / MILLI_G_M_S2)
    v[15] = _i16(accel_ned[0, 1] / MILLI_G_M_S2)
    v[16] = _i16((accel_ned[0, 2] - STANDARD_GRAVITY_M_S2) / MILLI_G_M_S2)
    put_fields(payload, SQ_SIZE, SQ_OFF, SQ_CODE, v)
    pos = put_frame(tx, pos, payload, np.int64(SQ_SIZE), seq, sysid, compid, np.int64(SQ_ID), np.int64(SQ_CRC))
    seq = (seq + 1) % 256

    if ints[I_BATTERY_DUE]:
        cells = ints[I_CELLS]
        cell_mv = np.int64(min(65534.0, voltage[0] * 1000 / max(cells, 1)))
        for i in range(BS_CELLS_MAX):
            v[i] = cell_mv if i < cells else 65535
        remaining = 1.0 - consumed[0] / params[P_BAT_CAPACITY]  # Battery.remaining
        remaining = min(max(remaining, 0.0), 1.0)
        k = BS_CELLS_MAX
        v[k], v[k + 1], v[k + 2] = 32767, np.int64(min(32767.0, current[0] * 100)), np.int64(consumed[0])
        v[k + 3], v[k + 4], v[k + 5], v[k + 6] = -1, BS_FUNCTION_VALUE, BS_TYPE_VALUE, _rounded(remaining * 100)
        put_fields(payload, BS_SIZE, BS_OFF, BS_CODE, v)
        pos = put_frame(tx, pos, payload, np.int64(BS_SIZE), seq, sysid, compid, np.int64(BS_ID), np.int64(BS_CRC))
        seq = (seq + 1) % 256
    ints[I_SEQ] = seq
    return pos


@numba.njit(cache=True)
def _tick_kernel(stages, ints, params, time_us, controls, x, cmd, stopped, wind, tscale, on_ground, accel_ned,
                 level, masses, inertias, inertia_invs, wrench, taus, cgs, drag_lin, drag_ang, consumed, sag,
                 current, voltage, noise, gyro_bias, accel_bias, field, noise_scale, accel, gyro, imu_scratch, mag,
                 mag_bias, hist, baro, baro_offset_hpa, gnoise, gps_fix, gps_vel, tx, payload, values):
    """One lockstep tick of vehicle 0: with ``ADVANCE``, the answer's ``controls`` over one sensor period
    (:meth:`Simulation.advance`); with ``SENSE``, the sensors at ``time_us`` and that tick's datagram
    (:meth:`Simulation.sense`, then ``HilLink.encode_tick``) into ``tx``. Returns the datagram's length (0
    without ``SENSE``); ``ints[I_LEVELLED]`` carries the touchdown levelling from the one to the other."""
    if stages & ADVANCE:
        n_rot = ints[I_N_ROTORS]
        armed = ints[I_ARMED] != 0
        for i in range(n_rot):  # the runner's command: the answer's first n, all zero when disarmed
            c = 0.0
            if armed and i < controls.shape[0]:
                c = controls[i]
            cmd[0, i] = c
        _sanitize_commands(cmd, stopped, cmd)
        levelled = _step_period(x, cmd, wind, tscale, params[P_DT], ints[I_SUBSTEPS], ints[I_GROUND] != 0,
                                on_ground, accel_ned, level, masses, inertias, inertia_invs, wrench,
                                params[P_OMEGA_MAX], taus, cgs, drag_lin, drag_ang, params[P_G])
        ints[I_LEVELLED] = 1 if levelled else 0
        _battery_kernel(cmd, params[P_PERIOD], consumed, sag, params[P_BAT_AVIONICS], params[P_BAT_MOTOR_MAX],
                        params[P_BAT_CAPACITY], ints[I_CELLS], params[P_BAT_EMPTY], params[P_BAT_SPAN],
                        params[P_BAT_R], current, consumed, voltage)
    if not stages & SENSE:
        return 0
    k, tick = ints[I_TICK], ints[I_SIM_TICK]  # (LockstepTick._call's rows and rates, as Simulation.sense has them)
    ints[I_HIST_ROW] = k % ints[I_HIST_LEN]
    ints[I_GPS_ROW] = max(k - ints[I_GPS_DELAY], 0) % ints[I_HIST_LEN]
    ints[I_MAG_DUE] = 1 if k % ints[I_MAG_EVERY] == 0 else 0
    ints[I_BARO_DUE] = 1 if k % ints[I_BARO_EVERY] == 0 else 0
    ints[I_HEARTBEAT] = 1 if tick % ints[I_TICKS_PER_S] == 0 else 0
    ints[I_BATTERY_DUE] = 1 if tick % ints[I_BATTERY_EVERY] == 0 else 0
    omega = imu_scratch[2]  # the gyro's truth: ω, plus the touchdown's levelling rate (Simulation.sense)
    for j in range(3):
        omega[0, j] = x[0, OMEGA + j] + level[0, j] if ints[I_LEVELLED] else x[0, OMEGA + j]
    frozen = ints[I_FREEZE_IMU] != 0 and ints[I_TICK] > 0  # a frozen IMU repeats its last reading
    mag_due = ints[I_MAG_DUE] != 0
    _imu_mag_kernel(x[:, QUAT:QUAT + 4], accel_ned, params[P_G], omega, x[:, POS:POS + 3], x[:, VEL:VEL + 3],
                    noise, gyro_bias, accel_bias, params[P_RW_GYRO], params[P_RW_ACCEL], params[P_SIG_ACCEL],
                    params[P_SIG_GYRO], field, params[P_MAG_NOISE], noise_scale, mag_due,
                    imu_scratch[0] if frozen else accel, imu_scratch[1] if frozen else gyro, mag,
                    hist[ints[I_HIST_ROW]])
    if mag_due and ints[I_MAG_BIAS]:
        for j in range(3):
            mag[0, j] = mag[0, j] + mag_bias[j]
    if ints[I_BARO_DUE]:
        _baro_kernel(params[P_ALT0], x[:, POS:POS + 3], noise, params[P_BARO_NOISE], noise_scale, baro_offset_hpa,
                     baro[0], baro[1], baro[2])
    if ints[I_GPS_DUE]:
        _gps_kernel(hist[ints[I_GPS_ROW]], gnoise, params[P_GPS_H], params[P_GPS_V], params[P_GPS_VEL],
                    noise_scale, params[P_LAT0], params[P_LON0], params[P_ALT0], params[P_R_NORTH],
                    params[P_R_EAST], gps_fix[0], gps_fix[1], gps_fix[2], gps_vel)
    return _pack(tx, payload, values, ints, params, time_us, x, accel_ned, accel, gyro, mag, baro, gps_fix,
                 gps_vel, voltage, current, consumed)


def _rates(period_us: int) -> tuple[int, int]:
    """(ticks a simulated second: one HEARTBEAT each, ticks between two BATTERY_STATUS)."""
    ticks_per_s = int(round(1e6 / period_us))
    return ticks_per_s, max(1, ticks_per_s // BATTERY_RATE_HZ)


class Answer:
    """An accepted HIL_ACTUATOR_CONTROLS for the tick waited for: its controls are in the tick's buffer
    (:attr:`LockstepTick.controls`); ``injections`` are the INJECT_FAILUREs the datagram carried."""

    __slots__ = ("armed", "injections")

    def __init__(self, armed: bool, injections: tuple[tuple[int, int, int], ...] = ()) -> None:
        self.armed, self.injections = armed, injections


class LockstepTick:
    """Vehicle 0 of ``sim`` (N = 1) driven through :func:`_tick_kernel` over ``link``'s socket.

    Per tick the runner calls :meth:`receive` until it gives the answer for the tick sent, then
    :meth:`step` (or :meth:`advance`, its hooks, :meth:`sense`), then sends :attr:`datagram`.
    """

    def __init__(self, sim: Simulation, link: HilLink) -> None:
        if sim.n != 1:
            raise ValueError("the lockstep tick flies one vehicle")
        if link.mav.signing.sign_outgoing:
            raise ValueError("the lockstep tick's frames are unsigned")
        self.sim, self.link = sim, link
        s, sensors, bat = sim.vehicle.sensors, sim.sensors, sim.battery
        m, b = sim.model, sim.body
        self._wrench, self._drag_lin, self._drag_ang = (m.wrench_per_omega2, m.drag_linear_n_s_m,
                                                        m.drag_angular_n_m_s_rad)
        self._body = (b.mass_kg, b.inertia_kg_m2, b.inertia_inv, b.motor_tau_s, b.cg_offset_frd_m)
        r_north, r_east = sensors.radii_m
        params = np.zeros(P_COUNT)
        params[[P_DT, P_PERIOD, P_OMEGA_MAX, P_G]] = sim.dt_s, sim.period_us * 1e-6, m.omega_max_rad_s, m.gravity_m_s2
        bs = bat.spec
        params[[P_BAT_AVIONICS, P_BAT_MOTOR_MAX, P_BAT_CAPACITY, P_BAT_EMPTY, P_BAT_SPAN, P_BAT_R]] = (
            bs.avionics_current_a, bs.motor_current_max_a, bs.capacity_mah, bs.cell_empty_v,
            bs.cell_full_v - bs.cell_empty_v, bs.internal_resistance_ohm)
        params[[P_RW_GYRO, P_RW_ACCEL, P_SIG_ACCEL, P_SIG_GYRO, P_MAG_NOISE]] = (
            sensors._rw_gyro, sensors._rw_accel, sensors._sig_accel, sensors._sig_gyro, s.mag_noise_gauss)
        params[[P_BARO_NOISE, P_GPS_H, P_GPS_V, P_GPS_VEL]] = (
            s.baro_noise_hpa, s.gps_noise_horizontal_m, s.gps_noise_vertical_m, s.gps_noise_velocity_m_s)
        o = sensors.origin
        params[[P_LAT0, P_LON0, P_ALT0, P_R_NORTH, P_R_EAST]] = o.lat_deg, o.lon_deg, o.alt_m, r_north, r_east
        params[[P_EPH, P_EPV]] = max(s.gps_noise_horizontal_m, 0.01), max(s.gps_noise_vertical_m, 0.01)
        self.params = params
        ints = np.zeros(I_COUNT, dtype=np.int64)
        ints[[I_SUBSTEPS, I_GROUND, I_CELLS, I_SATS, I_FIX, I_SYSID, I_COMPID, I_N_ROTORS]] = (
            sim.substeps, int(sim.config.ground), bs.cells, s.gps_satellites, 3, link.mav.srcSystem,
            link.mav.srcComponent, m.n_rotors)
        ints[[I_HIST_LEN, I_GPS_DELAY, I_MAG_EVERY, I_BARO_EVERY, I_TICKS_PER_S, I_BATTERY_EVERY]] = (
            len(sensors._hist), sensors.gps_delay_ticks, sensors.mag_every, sensors.baro_every, *_rates(sim.period_us))
        self.ints = ints
        # the arrays the Simulation's own objects hand on (sense() replaces some of them: here in place)
        self.noise = np.empty((1, NOISE_COLUMNS))
        self.gnoise = np.zeros((1, HIST_COLUMNS))
        self.accel = np.zeros((1, 3))
        self.gyro = np.zeros((1, 3))
        self.imu_scratch = np.zeros((3, 1, 3))  # a frozen IMU's accel, gyro; the gyro's truth
        self.mag = np.array(sensors._mag, dtype=float).reshape(1, 3)
        sensors._mag = self.mag
        self.baro = np.array(sensors._baro, dtype=float).reshape(3, 1)  # pressure, its altitude, temperature
        sensors._baro = (self.baro[0], self.baro[1], self.baro[2])
        self.gps_fix = np.zeros((3, 1))
        self.gps_vel = np.zeros((1, 3))
        self.controls = np.zeros(16)
        bat.current_a = np.array(bat.current_a, dtype=float)  # written in place from here on
        bat.consumed_mah = np.array(bat.consumed_mah, dtype=float)
        bat.voltage_v = np.array(bat.voltage_v, dtype=float)
        self.tx = np.zeros(6 * (MAX_PAYLOAD + 12), dtype=np.uint8)
        self._tx_view = memoryview(self.tx)
        self.datagram: memoryview = self._tx_view[:0]
        self.rx = bytearray(65536)
        self._rx_array = np.frombuffer(self.rx, dtype=np.uint8)
        self._payload = np.zeros(MAX_PAYLOAD + 1, dtype=np.uint8)
        self._rx_payload = np.zeros(MAX_PAYLOAD + 1, dtype=np.uint8)
        self._no_bias = np.zeros(3)
        self._values = np.zeros(32)  # one message's field values (_pack)
        # exchange(): the autopilot's address and the buffers of its call
        self._ap_sockaddr, self._ap_any_host = None, False
        self._src, self._src_len, self._timespec = np.zeros(16, np.uint8), np.zeros(1, np.int32), np.zeros(2, np.int64)
        self._exchange_out = np.zeros(EX_SIZE, dtype=np.int64)
        self._serve_out, self._wall0 = np.zeros(SV_SIZE, dtype=np.int64), np.zeros(1)
        self._normals = np.empty(SERVE_MAX_TICKS * (NOISE_COLUMNS + HIST_COLUMNS))
        self.sent_ns = 0
        self._wind = np.array(np.broadcast_to(sim.wind_ned_m_s, (1, 3)), dtype=float)

    # --- the answer --------------------------------------------------------------------------
    def receive(self, t_us: int) -> Answer | None:
        """Read the socket up to the answer for ``t_us`` (None: not (yet) there; others are dropped)."""
        rx, link = self.rx, self.link
        for _ in range(MAX_DATAGRAMS_PER_READ):
            n = link.next_datagram(rx)
            if n is None:
                return None
            ok, time_us, mode = _parse_answer(self._rx_array, n, self._rx_payload, self.controls)  # (parse())
            if ok:
                if time_us == t_us:
                    return _ARMED if mode & ARMED_MODE_FLAG else _DISARMED
                continue
            answer = self._slow(bytes(rx[:n]), t_us)  # pymavlink: injections beside it, v1, junk
            if answer is not None:
                return answer
        return None

    def parse(self, n: int) -> tuple[int, int, int]:
        """``_parse_answer`` of the first ``n`` bytes of :attr:`rx` (controls into :attr:`controls`)."""
        return _parse_answer(self._rx_array, n, self._rx_payload, self.controls)

    def _slow(self, data: bytes, t_us: int) -> Answer | None:
        for cmd in self.link.decode(data):
            if cmd.time_us == t_us:
                self.controls[:] = 0.0
                k = min(len(cmd.motor_cmd), len(self.controls))
                self.controls[:k] = cmd.motor_cmd[:k]
                return Answer(cmd.armed, cmd.injections)
        return None

    def exchange(self, t_us: int, wake_ns: int, resend_ns: int) -> Answer | None:
        """Paced, in one compiled call (:func:`_exchange_kernel`): send :attr:`datagram` (the tick at ``t_us``),
        sleep to ``wake_ns`` (``time.monotonic``'s clock, in ns; at most ``resend_ns`` after the send), and read
        the socket as :meth:`receive` does (another sender's datagrams counted and dropped, answers for other
        ticks dropped); the answer for ``t_us``, or None (not yet there: the caller waits and resends from
        :attr:`sent_ns`). A datagram the compiled parser refuses (injections beside the answer, MAVLink 1,
        junk) is read by the slow path here, as :meth:`receive` reads it."""
        link = self.link
        if self._ap_sockaddr is None:
            host, port = link._autopilot_addr
            self._ap_sockaddr, self._ap_any_host = libc.sockaddr_in(host, port), host == "0.0.0.0"
            self._pollfd = libc.pollfds([link.sock.fileno()])
        out = self._exchange_out
        got = _exchange_kernel(link.sock.fileno(), len(self.datagram), self.tx, self._ap_sockaddr, self._ap_any_host,
                               wake_ns, resend_ns, t_us, self._rx_array, self._rx_payload, self.controls, self._src,
                               self._src_len, self._timespec, out)
        if out[EX_FOREIGN]:
            link.foreign_datagrams += int(out[EX_FOREIGN])
        self.sent_ns = int(out[EX_SENT_NS])
        if got == EX_ARMED:
            return _ARMED
        if got == EX_DISARMED:
            return _DISARMED
        if got == EX_SLOW:
            answer = self._slow(bytes(self.rx[:out[EX_BYTES]]), t_us)
            return answer if answer is not None else self.receive(t_us)
        return None

    def servable(self) -> bool:
        """Can :meth:`serve` fly the next ticks? Not with turbulence (its draws interleave each tick's, and
        its state is Python's) nor before the first exchange (:meth:`exchange` learns the address)."""
        return self._ap_sockaddr is not None and not self.sim.wind.config.turbulence_m_s > 0

    def serve(self, n_max: int, wall0_s: float, wall_per_us: float, slack_s: float, resend_ns: int,
              handback_s: float) -> tuple[int, int, Answer | None, float, int]:
        """Paced, no log: up to ``n_max`` ticks (each as :meth:`exchange` then :meth:`step`) in one compiled call
        (:func:`_serve_kernel`), the first at the current tick, whose :attr:`datagram` is not sent yet; none of
        them may have a fault due nor end the run (the caller counts). Returns (ticks stepped, pace restarts,
        the answer (or None) for the tick it stopped at without stepping (sent at :attr:`sent_ns`; ``why`` not
        ``SV_DONE``), the pace's ``wall0`` (moved on by restarts), ``why``).

        The generator's draws for all ``n_max`` ticks are taken at once, which gives the very numbers the
        ticks one by one take (numpy's normals are a stream); when fewer ticks are stepped, the generator is
        put back and advanced by what they used, so the next tick draws what it would have."""
        sim, sensors, link = self.sim, self.sim.sensors, self.link
        rng, faults, ints = sim.rng, sensors.faults, self.ints
        k = sensors._tick
        if faults.gps_silent:
            fixes = 0
        else:  # (the multiples of gps_every in [k, k + n_max))
            fixes = (k + n_max - 1) // sensors.gps_every - (k - 1) // sensors.gps_every
        drawn = n_max * NOISE_COLUMNS + fixes * HIST_COLUMNS
        if self._normals.shape[0] < drawn:
            self._normals = np.empty(drawn)
        state = rng.bit_generator.state
        normals = self._normals[:drawn]
        rng.standard_normal(out=normals)
        wind = self._wind
        wind[:] = sim.wind.step(sim.period_us * 1e-6, rng)  # (calm: no draw, the same wind each tick until a fault)
        sim.wind_ned_m_s = wind
        ints[I_FREEZE_IMU] = faults.freeze_imu
        bias = self._no_bias if faults.mag_bias_gauss is None else faults.mag_bias_gauss
        ints[I_MAG_BIAS] = faults.mag_bias_gauss is not None
        ints[I_SEQ] = link.mav.seq
        mass, inertia, inertia_invs, taus, cgs = self._body
        bat, out, ex_out = sim.battery, self._serve_out, self._exchange_out
        handback_ns = int(handback_s * 1e9) if handback_s < NEVER_S else NEVER_NS
        why = _serve_kernel(n_max, sim.period_us, sim.tick, k, wall0_s, wall_per_us, int(slack_s * 1e9), resend_ns,
                            handback_ns, len(self.datagram), normals, sensors.gps_every, faults.gps_silent,
                            link.sock.fileno(), self._pollfd, self._ap_sockaddr, self._ap_any_host, self._rx_array,
                            self._rx_payload, self._src, self._src_len, self._timespec, ex_out, out, self._wall0,
                            ints, self.params, self.controls, sim.x, sim.motor_cmd, sim.motor_stopped, wind,
                            sim.thrust_scale, sim.on_ground, sim.accel_ned_m_s2, sim.level_rate_frd_rad_s, mass,
                            inertia, inertia_invs, self._wrench, taus, cgs, self._drag_lin, self._drag_ang,
                            bat.consumed_mah, bat.sag_v, bat.current_a, bat.voltage_v, self.noise, sensors.gyro_bias,
                            sensors.accel_bias, sensors.field_ned_gauss, sensors.noise_scale, self.accel, self.gyro,
                            self.imu_scratch, self.mag, bias, sensors._hist, self.baro, faults.baro_offset_hpa,
                            self.gnoise, self.gps_fix, self.gps_vel, self.tx, self._payload, self._values)
        served, used = int(out[SV_SERVED]), int(out[SV_NORMALS])
        if ex_out[EX_FOREIGN]:
            link.foreign_datagrams += int(ex_out[EX_FOREIGN])
        if used < drawn:  # put the generator back, then draw what the ticks stepped used
            rng.bit_generator.state = state
            if used:
                rng.standard_normal(out=normals[:used])
        if served:
            sim.tick += served
            sensors._tick = k + served
            sim._levelled = bool(ints[I_LEVELLED])
            link.mav.seq = int(ints[I_SEQ])
            self.datagram = self._tx_view[:int(out[SV_BYTES])]
        answer = None
        if why != SV_DONE:
            self.sent_ns = int(ex_out[EX_SENT_NS])
            if why == SV_SLOW:  # (as exchange() reads it)
                t_us = sim.tick * sim.period_us
                answer = self._slow(bytes(self.rx[:ex_out[EX_BYTES]]), t_us)
                if answer is None:
                    answer = self.receive(t_us)
        return served, int(out[SV_RESTARTS]), answer, float(self._wall0[0]), why

    # --- the tick ----------------------------------------------------------------------------
    def step(self, answer: Answer) -> None:
        """Advance under ``answer`` and sense the next tick: :attr:`datagram` is then its datagram."""
        self._call(ADVANCE | SENSE, answer)

    def advance(self, answer: Answer) -> None:
        """Advance under ``answer`` only (then the runner's hooks, then :meth:`sense`)."""
        self._call(ADVANCE, answer)

    def sense(self) -> None:
        """The sensors of the current tick: :attr:`datagram` is its datagram."""
        self._call(SENSE, None)

    def _call(self, stages: int, answer: Answer | None) -> None:
        sim = self.sim
        ints, sensors = self.ints, sim.sensors
        rng = sim.rng
        wind = self._wind  # (always this one array: a read-only or strided one would be another specialisation)
        if stages & ADVANCE:
            ints[I_ARMED] = answer.armed
            # the wind over the period to come: its turbulence's draws come first, as in Simulation.advance
            wind[:] = sim.wind.step(sim.period_us * 1e-6, rng)
            sim.wind_ned_m_s = wind
            tick = sim.tick + 1
        else:
            tick = sim.tick
        k = sensors._tick
        faults = sensors.faults
        sensing = stages & SENSE
        bias = self._no_bias
        if sensing:  # (the sensors' own count k is the tick about to be sensed)
            rng.standard_normal(out=self.noise)  # SensorSuite.sample's draws, in its order
            gps_due = k % sensors.gps_every == 0 and not faults.gps_silent
            if gps_due:
                rng.standard_normal(out=self.gnoise)
            ints[I_TICK] = k
            ints[I_SIM_TICK] = tick
            ints[I_GPS_DUE] = gps_due
            ints[I_FREEZE_IMU] = faults.freeze_imu
            if faults.mag_bias_gauss is not None:
                bias = faults.mag_bias_gauss
            ints[I_MAG_BIAS] = faults.mag_bias_gauss is not None
            ints[I_SEQ] = self.link.mav.seq
        if not stages & ADVANCE:  # (an advance sets it for the sensing that follows)
            ints[I_LEVELLED] = sim._levelled
        mass, inertia, inertia_inv, taus, cgs = self._body
        bat = sim.battery
        n = _tick_kernel(stages, ints, self.params, tick * sim.period_us, self.controls, sim.x, sim.motor_cmd,
                         sim.motor_stopped, wind, sim.thrust_scale, sim.on_ground, sim.accel_ned_m_s2,
                         sim.level_rate_frd_rad_s, mass, inertia, inertia_inv, self._wrench, taus, cgs,
                         self._drag_lin, self._drag_ang, bat.consumed_mah, bat.sag_v, bat.current_a, bat.voltage_v,
                         self.noise, sensors.gyro_bias, sensors.accel_bias, sensors.field_ned_gauss,
                         sensors.noise_scale, self.accel, self.gyro, self.imu_scratch, self.mag,
                         bias, sensors._hist, self.baro,
                         faults.baro_offset_hpa, self.gnoise, self.gps_fix, self.gps_vel, self.tx, self._payload,
                         self._values)
        if stages & ADVANCE:
            sim._levelled = bool(ints[I_LEVELLED])
            sim.tick = tick
        if sensing:
            sensors._tick = k + 1
            self.link.mav.seq = int(ints[I_SEQ])
            self.datagram = self._tx_view[:n]


_ARMED, _DISARMED = Answer(True), Answer(False)  # the answers without injections (never written: shared)

EX_NONE, EX_ARMED, EX_DISARMED, EX_SLOW = range(4)  # _exchange_kernel's result
EX_BYTES, EX_SENT_NS, EX_FOREIGN, EX_SIZE = range(4)  # its out array


@numba.njit(cache=True)
def _exchange_kernel(fd, n_datagram, tx, ap_addr, ap_any_host, wake_ns, resend_ns, t_us, rx, rx_payload, controls,
                     src, src_len, timespec, out):
    """:meth:`LockstepTick.exchange`: the send (``sendto``), the sleep (``clock_nanosleep`` to ``wake_ns``, at most
    ``resend_ns`` after the send), the answer's read (``recvfrom``: :mod:`mav6.link.libc`). Returns ``EX_ARMED`` /
    ``EX_DISARMED`` (the answer for ``t_us``, its controls in ``controls``), ``EX_SLOW`` (a datagram the compiled
    parser refuses, ``out[EX_BYTES]`` long, in ``rx``) or ``EX_NONE``."""
    out[EX_FOREIGN] = 0
    out[EX_BYTES] = 0
    libc.sendto(fd, tx, n_datagram, 0, ap_addr)  # (an error: the resend covers it, as HilLink.send lets it)
    sent = libc.monotonic_ns(timespec)
    out[EX_SENT_NS] = sent
    wake = min(wake_ns, sent + resend_ns)
    if wake > sent:
        libc.sleep_until_ns(wake, timespec)
    return _read_answer(fd, ap_addr, ap_any_host, t_us, rx, rx_payload, controls, src, src_len, out)


@numba.njit(cache=True)
def _read_answer(fd, ap_addr, ap_any_host, t_us, rx, rx_payload, controls, src, src_len, out):
    """The socket read of :func:`_exchange_kernel` (its result; another sender's datagrams counted in
    ``out[EX_FOREIGN]``)."""
    for _ in range(MAX_DATAGRAMS_PER_READ):
        src_len[0] = src.shape[0]
        n = libc.recvfrom(fd, rx, libc.MSG_DONTWAIT, src, src_len)
        if n < 0:
            return EX_NONE
        if not libc.same_address(src, ap_addr, ap_any_host):  # (HilLink.from_autopilot)
            out[EX_FOREIGN] += 1
            continue
        ok, time_answered, mode = _parse_answer(rx, n, rx_payload, controls)
        if not ok:
            out[EX_BYTES] = n
            return EX_SLOW
        if time_answered == t_us:
            return EX_ARMED if mode & ARMED_MODE_FLAG else EX_DISARMED
    return EX_NONE


SV_DONE, SV_UNANSWERED, SV_SLOW = range(3)  # _serve_kernel's result
SV_SERVED, SV_NORMALS, SV_BYTES, SV_RESTARTS, SV_SIZE = range(5)  # its out array (ex_out: _exchange_kernel's)
NEVER_S, NEVER_NS = 9e9, 9 * 10**18  # a hand-back time that never comes (inf does not fit the kernel's int64)
# At most a serve() call: 64 ticks, and 0.25 s of the pace's wall clock (a Ctrl-C waits for the call's end; the
# signal cuts one sleep short, not the call)
SERVE_MAX_TICKS, SERVE_MAX_WALL_S = 64, 0.25


@numba.njit(cache=True)
def _serve_kernel(n_max, period_us, sim_tick, k, wall0, wall_per_us, slack_ns, resend_ns, handback_ns, n_datagram,
                  normals, gps_every, gps_silent, fd, pollfd, ap_addr, ap_any_host, rx, rx_payload, src, src_len,
                  timespec, ex_out, out, wall0_out,
                  ints, params, controls, x, cmd, stopped, wind, tscale, on_ground, accel_ned, level, masses,
                  inertias, inertia_invs, wrench, taus, cgs, drag_lin, drag_ang, consumed, sag, current, voltage, noise,
                  gyro_bias, accel_bias, field, noise_scale, accel, gyro, imu_scratch, mag, mag_bias, hist, baro,
                  baro_offset_hpa, gnoise, gps_fix, gps_vel, tx, payload, values):
    """:meth:`LockstepTick.serve`: up to ``n_max`` paced ticks, each as the runner's loop flies it when paced and
    without a log: the pace (a restart when over ``slack_ns`` behind), the exchange (:func:`_exchange_kernel`),
    then :func:`_tick_kernel` (advance and sense) with the noise of that tick taken from ``normals`` (the random
    generator's draws for the ticks to come, in its order: the 16 of each tick, the GPS's 6 after them on a tick
    a fix is due). Hands back early after a tick once the wall clock passes ``handback_ns`` (the truth stream's
    turn), or at a tick not answered by its resend time (``SV_UNANSWERED``: sent; an answer that comes after the
    next tick's deadline is waited for with ``poll``, as the runner's loop does) or answered by a datagram the
    compiled parser refuses (``SV_SLOW``: ``ex_out[EX_BYTES]`` of it in ``rx``)."""
    served, used, restarts, foreign = 0, 0, 0, 0
    n_dg = n_datagram
    why = SV_DONE
    for _ in range(n_max):
        t_us = sim_tick * period_us
        now = libc.monotonic_ns(timespec)
        due = np.int64((wall0 + t_us * wall_per_us) * 1e9)
        if now - due > slack_ns:  # far behind: pace from now (RunConfig.pace_slack_s)
            wall0 += (now - due) * 1e-9
            restarts += 1
        elif due > now:
            libc.sleep_until_ns(due, timespec)
        wake = np.int64((wall0 + (t_us + period_us) * wall_per_us) * 1e9)
        got = _exchange_kernel(fd, n_dg, tx, ap_addr, ap_any_host, wake, resend_ns, t_us, rx, rx_payload, controls,
                               src, src_len, timespec, ex_out)
        resend_at = ex_out[EX_SENT_NS] + resend_ns
        while got == EX_NONE:  # late (a decision, a loaded machine): wait for it up to the resend time
            now = libc.monotonic_ns(timespec)
            if now >= resend_at or libc.poll(pollfd, 1, (resend_at - now + 999_999) // 1_000_000) < 0:
                break  # (the resend, or a signal: the caller's)
            got = _read_answer(fd, ap_addr, ap_any_host, t_us, rx, rx_payload, controls, src, src_len, ex_out)
        foreign += ex_out[EX_FOREIGN]
        if got != EX_ARMED and got != EX_DISARMED:
            why = SV_SLOW if got == EX_SLOW else SV_UNANSWERED
            break
        ints[I_ARMED] = 1 if got == EX_ARMED else 0
        sim_tick += 1
        for j in range(NOISE_COLUMNS):  # (LockstepTick._call's draws)
            noise[0, j] = normals[used + j]
        used += NOISE_COLUMNS
        gps_due = k % gps_every == 0 and not gps_silent
        if gps_due:
            for j in range(HIST_COLUMNS):
                gnoise[0, j] = normals[used + j]
            used += HIST_COLUMNS
        ints[I_TICK] = k
        ints[I_SIM_TICK] = sim_tick
        ints[I_GPS_DUE] = 1 if gps_due else 0
        n_dg = _tick_kernel(ADVANCE | SENSE, ints, params, sim_tick * period_us, controls, x, cmd, stopped, wind,
                            tscale, on_ground, accel_ned, level, masses, inertias, inertia_invs, wrench, taus, cgs,
                            drag_lin, drag_ang, consumed, sag, current, voltage, noise, gyro_bias, accel_bias, field,
                            noise_scale, accel, gyro, imu_scratch, mag, mag_bias, hist, baro, baro_offset_hpa, gnoise,
                            gps_fix, gps_vel, tx, payload, values)
        k += 1
        served += 1
        if libc.monotonic_ns(timespec) >= handback_ns:
            break
    out[SV_SERVED], out[SV_NORMALS], out[SV_BYTES], out[SV_RESTARTS] = served, used, n_dg, restarts
    ex_out[EX_FOREIGN] = foreign
    wall0_out[0] = wall0
    return why


def reference_datagram(sim: Simulation, link: HilLink) -> bytes:
    """The current tick's datagram by the reference path: :meth:`Simulation.sense`, the truth and battery
    records, :meth:`HilLink.encode_tick` (Python, ``fast_mavlink``). :class:`LockstepTick` gives the same
    bytes (tests/unit/test_lockstep_tick.py); a batch flies this path."""
    frame = sim.sense()
    x0, lay = sim.x[0], sim.layout
    truth = Truth(x0[lay.pos], x0[lay.vel], x0[lay.quat], x0[lay.omega], sim.accel_ned_m_s2[0])
    ticks_per_s, battery_every = _rates(sim.period_us)
    battery = None
    if sim.tick % battery_every == 0:
        b = sim.battery
        battery = BatteryReading(float(b.voltage_v[0]), float(b.current_a[0]), float(b.consumed_mah[0]),
                                 float(b.remaining[0]), sim.vehicle.battery.cells)
    return link.encode_tick(frame, truth, heartbeat=sim.tick % ticks_per_s == 0, battery=battery)


__all__ = ["ADVANCE", "Answer", "BATTERY_RATE_HZ", "LockstepTick", "SENSE", "reference_datagram"]
