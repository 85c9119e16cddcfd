"""The autopilot's side of the simulator link (PROTOCOL.md "Simulator link").

Listens for the SITL, decodes HIL_SENSOR / HIL_GPS / HIL_STATE_QUATERNION /
BATTERY_STATUS into typed samples, and answers with HIL_ACTUATOR_CONTROLS.
Lockstep bookkeeping lives here too: an answer is stored per ``time_usec``,
so a resent HIL_SENSOR gets the very same answer without the estimator or
controller stepping again. Only link code imports pymavlink; the per-tick
frames go through ``mav6.link.fast_mavlink`` (pymavlink's bytes, a fifth of the cost).

Who the SITL is: the first address that sends a HIL_SENSOR with finite IMU
fields becomes the peer for the rest of the run (answers go there), and
every datagram from any other address is counted and dropped unread. A
stray or hostile sender can then neither feed the estimator nor redirect
the answers; a SITL restarted on a new port needs a new autopilot (its
clock restarts at 0 anyway, which an autopilot never goes back to).
From the peer, a tick is judged field by field: a non-finite IMU refuses
the whole tick (no answer; nothing to predict with), a non-finite
magnetometer, barometer or truth, or a GPS fix off the globe, drops just
that sample.
"""

from __future__ import annotations

import math
import select
import socket
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autopilot import hil_frames as F
from autopilot.messages import BaroSample, GpsSample, ImuSample, MagSample
from mav6.link.fast_mavlink import parse as parse_tick
from mav6.link.mavlink_io import MAX_DATAGRAMS_PER_READ, advance_seq, new_codec, pack_frame, read_datagram
from mav6.link.ports import AUTOPILOT_COMPONENT_ID, SITL_COMPONENT_ID, SYSTEM_ID
from mav6.link.urls import UdpAddress
from mav6.records import record

MAG_BITS = 0b111 << 6
ABS_PRESSURE_BIT = 1 << 9
ARMED_FLAG = 128  # MAV_MODE_FLAG_SAFETY_ARMED
LOCKSTEP_FLAG = 1  # HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
MODE_CUSTOM = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
INJECT_FAILURE_CMD = 420  # MAV_CMD_INJECT_FAILURE


@dataclass(frozen=True)
class TruthSample:
    """HIL_STATE_QUATERNION: ground truth, for logging and ``--estimator truth`` only."""

    time_us: int
    q_ned_frd: np.ndarray  # (4,)
    omega_frd_rad_s: np.ndarray  # (3,)
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    vel_ned_m_s: np.ndarray  # (3,)


@record
class SimBattery:
    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining_pct: float  # NaN = unknown
    cells: int


@record
class SimTick:
    """Everything one datagram from the SITL brought (the sensors of one tick)."""

    imu: ImuSample
    mag: MagSample | None
    baro: BaroSample | None
    gps: GpsSample | None
    truth: TruthSample | None
    battery: SimBattery | None


class SimLinkError(OSError):
    pass


CLK_LAST_TIME_US, CLK_LAST_GPS_US, CLK_FLAGS = range(3)  # SimLink.clock


def _int64(time_usec: int) -> int:
    """A uint64 time_usec as the compiled parser reads it (int64, ``hil_frames.parse_tick``) and the link's
    clock holds it: one past 2^63 is negative, so never a new tick."""
    return time_usec - (1 << 64) if time_usec >= 1 << 63 else time_usec


def _finite(*values: float) -> bool:
    return all(map(math.isfinite, values))


class SimLink:
    def __init__(self, listen: UdpAddress, want_truth: bool = True) -> None:
        self.listen = listen
        self.want_truth = want_truth  # decode HIL_STATE_QUATERNION (only --estimator truth needs it)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind(listen.sockaddr)
        except OSError as e:
            self.sock.close()
            raise SimLinkError(f"cannot listen for the SITL on udp {listen.host}:{listen.port}: {e.strerror}"
                               " (is another autopilot running? use -i N)") from None
        self.sock.setblocking(False)
        self.mav = new_codec(SYSTEM_ID, AUTOPILOT_COMPONENT_ID)
        self.peer: tuple[str, int] | None = None
        self._answers: OrderedDict[int, bytes] = OrderedDict()
        # the last tick's and the last GPS fix's time_usec (-1: none yet), in an array that the flight
        # process's compiled tick reads and writes too (autopilot.wire_tick; CLK_*), and the flags that
        # parse_tick gave its datagram
        self.clock = np.array([-1, -1, 0], dtype=np.int64)
        self.bad_datagrams = 0
        self.foreign_datagrams = 0  # from an address other than the SITL's: dropped unread
        self.repeats = 0
        # the fast path (autopilot.hil_frames): datagrams are read into one buffer and parsed in compiled
        # code into two arrays, which the tick's samples are views of (written only when good, so a sample
        # a stream still holds keeps the last good values, as a new array each tick did)
        self._rx = bytearray(65536)
        self._rx_array = np.frombuffer(self._rx, dtype=np.uint8)
        self._payload = F.new_payload()
        self._tx = np.zeros(F.MAX_PAYLOAD + 16, dtype=np.uint8)
        # the last answers the flight process's compiled loop sent (its own store: time, length, bytes)
        self.ring_t = np.full(64, -1, dtype=np.int64)
        self.ring_n = np.zeros(64, dtype=np.int64)
        self.ring = np.zeros((64, len(self._tx)), dtype=np.uint8)
        v = self._values = np.zeros(F.VALUES)
        i = self._ints = np.zeros(F.INTS, dtype=np.int64)
        self._accel, self._gyro = v[F.V_ACC:F.V_ACC + 3].reshape(1, 3), v[F.V_GYR:F.V_GYR + 3].reshape(1, 3)
        self._mag = v[F.V_MAG:F.V_MAG + 3].reshape(1, 3)
        self._pressure, self._temp = v[F.V_PRESSURE:F.V_PRESSURE + 1], v[F.V_TEMP:F.V_TEMP + 1]
        self._gps = (v[F.V_LAT:F.V_LAT + 1], v[F.V_LON:F.V_LON + 1], v[F.V_ALT:F.V_ALT + 1],
                     v[F.V_VEL:F.V_VEL + 3].reshape(1, 3), i[F.I_FIX:F.I_FIX + 1], i[F.I_SATS:F.I_SATS + 1],
                     v[F.V_EPH:F.V_EPH + 1], v[F.V_EPV:F.V_EPV + 1])

    last_time_us = property(lambda self: int(self.clock[CLK_LAST_TIME_US]),
                            lambda self, v: self.clock.__setitem__(CLK_LAST_TIME_US, v))
    _last_gps_time_us = property(lambda self: int(self.clock[CLK_LAST_GPS_US]),
                                 lambda self, v: self.clock.__setitem__(CLK_LAST_GPS_US, v))

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    def wait(self, timeout_s: float) -> bool:
        r, _, _ = select.select([self.sock], [], [], max(timeout_s, 0.0))
        return bool(r)

    def receive(self, limit: int | None = None) -> list[SimTick]:
        """New ticks waiting in the socket, in order, at most ``limit`` of them (the rest wait in the
        socket: the runner takes one a turn, so a lockstep turn does not pay a last ``recvfrom`` that
        finds nothing, ~4 µs). A tick already answered is answered again from the store here and not
        returned."""
        ticks: list[SimTick] = []
        for _ in range(MAX_DATAGRAMS_PER_READ):  # (bounded: a flood must not starve the links)
            got = self.read()
            if got is None:
                break
            tick = self.tick_from(*got)
            if tick is not None:
                ticks.append(tick)
                if len(ticks) == limit:
                    return ticks
        return ticks

    def read(self) -> tuple[int, tuple[str, int]] | None:
        """The next datagram into the receive buffer: (its length, its sender), or None when none waits."""
        return read_datagram(self.sock, self._rx)

    def from_peer(self, addr: tuple[str, int]) -> bool:
        """Whether a datagram from ``addr`` is the SITL's (before the first tick: anyone's)."""
        return self.peer is None or (addr[0], addr[1]) == self.peer

    def tick_from(self, n: int, addr: tuple[str, int]) -> SimTick | None:
        """The tick of the datagram of ``n`` bytes in the receive buffer (None: not a new tick from the SITL;
        a resend is answered again here). Another sender's is counted and dropped unread."""
        if not self.from_peer(addr):
            self.foreign_datagrams += 1
            return None
        flags = F.parse_tick(self._rx_array, n, self._payload, self._values, self._ints)
        if flags != F.NOT_FAST:
            return self._from_arrays(flags, addr)
        # anything the compiled parser refuses: pymavlink, field by field as it reads them
        msgs = parse_tick(self.mav, bytes(self._rx[:n]))  # mav6.link.fast_mavlink, then pymavlink
        if not msgs:
            self.bad_datagrams += 1
            return None
        return self._decode(msgs, addr)

    def _accept(self, t_us: int, addr: tuple[str, int]) -> bool:
        """A HIL_SENSOR with a finite IMU for ``t_us`` came from ``addr``: is it a new tick? (A resend of
        one answered gets its stored answer again here.) The first such sender is the peer."""
        if self.peer is None:
            self.peer = (addr[0], addr[1])
        if t_us <= self.last_time_us:
            stored = self._answers.get(t_us)
            if stored is None:  # (or one the compiled loop sent: autopilot.wire_tick.serve_ticks)
                row = np.flatnonzero(self.ring_t == t_us)
                if len(row):
                    stored = self.ring[row[0], :self.ring_n[row[0]]].tobytes()
            if stored is not None:  # a resend: same answer, no second step
                self.repeats += 1
                self._send(stored)
            return False
        self.last_time_us = t_us
        return True

    def _from_arrays(self, flags: int, addr: tuple[str, int]) -> SimTick | None:
        """:meth:`_decode` of what ``hil_frames.parse_tick`` read (the same checks, the same numbers)."""
        if not flags & F.SENSOR:
            return None
        if not flags & F.IMU_OK:
            self.bad_datagrams += 1
            return None
        ints = self._ints
        t_us = int(ints[F.T_SENSOR])
        if not self._accept(t_us, addr):
            return None
        gps_new = flags & F.GPS_OK and ints[F.T_GPS] != self._last_gps_time_us
        if gps_new:
            self._last_gps_time_us = int(ints[F.T_GPS])
        return self.samples(flags, t_us, bool(gps_new))

    def samples(self, flags: int, t_us: int, gps_new: bool) -> SimTick:
        """The typed samples of the tick ``parse_tick`` read into the arrays with these ``flags`` (its GPS fix
        when ``gps_new``): views of the arrays (see __init__), but the truth's and the battery's."""
        imu = ImuSample(t_us, self._accel, self._gyro)
        mag = MagSample(t_us, self._mag) if flags & F.MAG_OK else None
        baro = BaroSample(t_us, self._pressure, self._temp) if flags & F.BARO_OK else None
        gps = GpsSample(t_us, *self._gps) if gps_new else None
        ints = self._ints
        truth = battery = None
        v = self._values
        if flags & F.TRUTH_OK and self.want_truth:
            truth = TruthSample(time_us=int(ints[F.T_TRUTH]), q_ned_frd=v[F.V_Q:F.V_Q + 4].copy(),
                                omega_frd_rad_s=v[F.V_OMEGA:F.V_OMEGA + 3].copy(), lat_deg=float(v[F.V_TRUTH_LAT]),
                                lon_deg=float(v[F.V_TRUTH_LON]), alt_amsl_m=float(v[F.V_TRUTH_ALT]),
                                vel_ned_m_s=v[F.V_TRUTH_VEL:F.V_TRUTH_VEL + 3].copy())
        if flags & F.BATTERY:
            battery = SimBattery(float(v[F.V_VOLTS]), float(v[F.V_CURRENT]), float(v[F.V_CONSUMED]),
                                 float(v[F.V_REMAINING]), int(ints[F.I_CELLS]))
        return SimTick(imu, mag, baro, gps, truth, battery)

    def _decode(self, msgs: list, addr: tuple[str, int]) -> SimTick | None:
        sensor = gps = truth = battery = None
        for m in msgs:
            t = m.get_type()
            if t == "HIL_SENSOR":
                sensor = m
            elif t == "HIL_GPS":
                gps = m
            elif t == "HIL_STATE_QUATERNION":
                truth = m
            elif t == "BATTERY_STATUS":
                battery = m
        if sensor is None:
            return None
        vals = (sensor.xacc, sensor.yacc, sensor.zacc, sensor.xgyro, sensor.ygyro, sensor.zgyro)
        if not all(map(math.isfinite, vals)):
            self.bad_datagrams += 1
            return None
        t_us = _int64(sensor.time_usec)
        if not self._accept(t_us, addr):
            return None
        imu = ImuSample(t_us, np.array([[sensor.xacc, sensor.yacc, sensor.zacc]]),
                        np.array([[sensor.xgyro, sensor.ygyro, sensor.zgyro]]))
        mag = baro = None
        if sensor.fields_updated & MAG_BITS and _finite(sensor.xmag, sensor.ymag, sensor.zmag):
            mag = MagSample(t_us, np.array([[sensor.xmag, sensor.ymag, sensor.zmag]]))
        if sensor.fields_updated & ABS_PRESSURE_BIT and _finite(sensor.abs_pressure, sensor.temperature):
            baro = BaroSample(t_us, np.array([sensor.abs_pressure]), np.array([sensor.temperature]))
        gps_sample = None
        if gps is not None and _int64(gps.time_usec) != self._last_gps_time_us and gps.fix_type >= 2 \
                and abs(gps.lat) <= 90 * 10**7 and abs(gps.lon) <= 180 * 10**7:
            self._last_gps_time_us = _int64(gps.time_usec)
            gps_sample = GpsSample(
                time_us=t_us, lat_deg=np.array([gps.lat * 1e-7]), lon_deg=np.array([gps.lon * 1e-7]),
                alt_amsl_m=np.array([gps.alt * 1e-3]),
                vel_ned_m_s=np.array([[gps.vn * 0.01, gps.ve * 0.01, gps.vd * 0.01]]),
                fix_type=np.array([gps.fix_type]), satellites=np.array([gps.satellites_visible]),
                eph_m=np.array([gps.eph * 0.01]), epv_m=np.array([gps.epv * 0.01]))
        truth_sample = None
        if truth is not None and self.want_truth and _finite(
                *truth.attitude_quaternion, truth.rollspeed, truth.pitchspeed, truth.yawspeed):
            truth_sample = TruthSample(
                time_us=int(truth.time_usec), q_ned_frd=np.array(truth.attitude_quaternion, dtype=float),
                omega_frd_rad_s=np.array([truth.rollspeed, truth.pitchspeed, truth.yawspeed]),
                lat_deg=truth.lat * 1e-7, lon_deg=truth.lon * 1e-7, alt_amsl_m=truth.alt * 1e-3,
                vel_ned_m_s=np.array([truth.vx, truth.vy, truth.vz]) * 0.01)
        batt = None
        if battery is not None:
            cell_mv = [v for v in battery.voltages if v != 65535]
            cells, volts = len(cell_mv), sum(cell_mv) * 1e-3
            # common.xml's "unknown" markers (-1) become NaN, never a number the streams would report.
            batt = SimBattery(
                voltage_v=volts if cells else math.nan,
                current_a=battery.current_battery * 0.01 if battery.current_battery != -1 else math.nan,
                consumed_mah=float(battery.current_consumed) if battery.current_consumed != -1 else math.nan,
                remaining_pct=float(battery.battery_remaining) if battery.battery_remaining != -1 else math.nan,
                cells=cells)
        return SimTick(imu, mag, baro, gps_sample, truth_sample, batt)

    def answer(self, time_us: int, motor_cmd: np.ndarray, armed: bool,
               injections: Sequence[tuple[int, int, int]] = ()) -> None:
        """Send (and store) the HIL_ACTUATOR_CONTROLS for ``time_us``.

        ``injections``: MAV_CMD_INJECT_FAILURE (unit, type, instance) to forward to the SITL,
        packed as COMMAND_LONG to its component into the same datagram (and so into the
        stored answer: a resend carries them again, and the SITL applies them once)."""
        mode = MODE_CUSTOM | (ARMED_FLAG if armed else 0)
        mav = self.mav
        # packed in compiled code: pymavlink's bytes (tests/unit/test_hil_frames.py; the simulator link is
        # never signed, PROTOCOL.md)
        n = F.pack_answer(self._tx, self._payload, time_us, np.ascontiguousarray(motor_cmd, dtype=np.float64),
                          bool(armed), mode, LOCKSTEP_FLAG, mav.seq, mav.srcSystem, mav.srcComponent)
        self.send_answer(time_us, n, injections)

    def send_answer(self, time_us: int, n: int, injections: Sequence[tuple[int, int, int]] = ()) -> None:
        """Send (and store) the HIL_ACTUATOR_CONTROLS of ``n`` bytes packed in the send buffer (``pack_answer``,
        with the codec's sequence number), and the ``injections`` after it (see :meth:`answer`)."""
        mav = self.mav
        buf = self._tx[:n].tobytes()
        advance_seq(mav)
        for unit, ftype, instance in injections:
            buf += pack_frame(mav, mav.command_long_encode(SYSTEM_ID, SITL_COMPONENT_ID, INJECT_FAILURE_CMD, 0,
                                                           float(unit), float(ftype), float(instance), 0, 0, 0, 0))
        self._answers[time_us] = buf
        while len(self._answers) > 64:
            self._answers.popitem(last=False)
        self._send(buf)

    def _send(self, buf: bytes) -> None:
        if self.peer is None:
            return
        try:
            self.sock.sendto(buf, self.peer)
        except OSError:
            pass  # the SITL resends; nothing to do
