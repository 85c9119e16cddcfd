"""The SITL's side of the simulator link (PROTOCOL.md "Simulator link").

Encodes one lockstep tick (HIL_SENSOR, HIL_GPS when due, HIL_STATE_QUATERNION,
HEARTBEAT once a simulated second, BATTERY_STATUS of the simulated pack at 10 Hz) as
MAVLink 2 frames from system 1, component 200, all in ONE UDP datagram:
a lost datagram then loses the whole tick, and resending it restores the
tick exactly, so losses can never make the autopilot see a tick without its
GPS fix (the rule "a lost datagram changes nothing"). Decodes
HIL_ACTUATOR_CONTROLS, and the COMMAND_LONG MAV_CMD_INJECT_FAILURE (to
component 200) an autopilot packs into the same datagram to forward a
ground station's failure injection. This is the only SITL module that
imports pymavlink. The per-tick frames go through ``mav6.link.fast_mavlink``
(the same bytes as pymavlink's, a fifth of the cost), anything else
through pymavlink.

Only the autopilot may drive the motors: a datagram whose source is not
the ``--autopilot`` address (resolved IP and port) is counted and dropped
unread, so another program on the network cannot inject an answer for the
current step. Every datagram is parsed on its own and at bounded cost
(``mav6.link.mavlink_io``); an answer with a non-finite control is dropped too.
"""

from __future__ import annotations

import math
import socket

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mav6.atmosphere import GRAVITY_M_S2
from mav6.geo import GeoOrigin
from mav6.link.fast_mavlink import frame as frame_of
from mav6.link.fast_mavlink import parse as parse_tick
from mav6.link.mavlink_io import MAX_DATAGRAMS_PER_READ, new_codec, read_datagram
from mav6.link.ports import SITL_COMPONENT_ID, SYSTEM_ID
from mav6.link.urls import UdpAddress
from mav6.link.waiting import DEFAULT_BUDGET_S, SpinWait
from mav6.records import record
from sitl.sensors import SensorFrame

# fields_updated bits of HIL_SENSOR (common.xml HIL_SENSOR_UPDATED_FLAGS)
ACCEL_BITS = 0b111
GYRO_BITS = 0b111 << 3
MAG_BITS = 0b111 << 6
ABS_PRESSURE_BIT = 1 << 9
PRESSURE_ALT_BIT = 1 << 11
TEMPERATURE_BIT = 1 << 12

HIL_ACTUATOR_LOCKSTEP_FLAG = 1
ARMED_MODE_FLAG = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128

# HIL_GPS carries UNIX time: the simulated clock starts at this fixed instant
# (2026-01-01T00:00:00Z) so that two runs with one seed are bit-identical.
UNIX_EPOCH_START_US = 1_767_225_600_000_000

# HIL_STATE_QUATERNION's acceleration is in mG of specific force
STANDARD_GRAVITY_M_S2 = GRAVITY_M_S2
MILLI_G_M_S2 = GRAVITY_M_S2 * 1e-3  # == 9.80665e-3 exactly


@record
class ActuatorCommand:
    """One decoded HIL_ACTUATOR_CONTROLS."""

    time_us: int
    motor_cmd: np.ndarray  # (n_rotors,) in [0, 1]
    armed: bool
    lockstep: bool
    injections: tuple[tuple[int, int, int], ...] = ()  # INJECT_FAILURE (unit, type, instance) in the datagram


@record
class Truth:
    """Ground truth of one vehicle at a tick (for HIL_STATE_QUATERNION)."""

    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    q_ned_frd: np.ndarray
    omega_frd_rad_s: np.ndarray
    accel_ned_m_s2: np.ndarray


@record
class BatteryReading:
    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining: float  # [0, 1]
    cells: int


def _i16(x: float) -> int:
    return int(max(-32768, min(32767, round(x))))


class HilLink:
    """UDP socket plus codec. Sends to the autopilot, reads its answers."""

    def __init__(self, autopilot: UdpAddress, origin: GeoOrigin, bind_port: int = 0,
                 spin_budget_s: float = DEFAULT_BUDGET_S) -> None:
        self.autopilot = autopilot
        self.origin = origin
        self.mav = new_codec(SYSTEM_ID, SITL_COMPONENT_ID)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind(("0.0.0.0", bind_port))
        self.sock.setblocking(False)
        self._fds = [self.sock.fileno()]
        self.waiter = SpinWait(spin_budget_s)
        self.bad_datagrams = 0
        self.foreign_datagrams = 0  # from an address other than the autopilot's: dropped unread
        self._rx = bytearray(65536)  # receive's buffer
        self._radii_origin: GeoOrigin | None = None
        self._radii = (0.0, 0.0)

    def close(self) -> None:
        self.sock.close()

    # --- encode ---------------------------------------------------------------
    def encode_tick(self, frame: SensorFrame, truth: Truth, heartbeat: bool,
                    battery: BatteryReading | None) -> bytes:
        """The datagram of one tick for vehicle 0 of the frame.

        Numbers leave numpy once (``tolist``) and the rest is plain float
        arithmetic, the same IEEE operations the numpy expressions did, so
        the bytes are those of the numpy version (tests/unit/test_sensors_speed.py).
        """
        mav = self.mav
        t = frame.time_us
        ax, ay, az = frame.imu.accel_frd_m_s2[0].tolist()
        gx, gy, gz = frame.imu.gyro_frd_rad_s[0].tolist()
        mx, my, mz = frame.mag_frd_gauss[0].tolist()
        updated = ACCEL_BITS | GYRO_BITS
        if frame.mag_updated:
            updated |= MAG_BITS
        if frame.baro_updated:
            updated |= ABS_PRESSURE_BIT | PRESSURE_ALT_BIT | TEMPERATURE_BIT
        out = bytearray()
        if heartbeat:
            out += frame_of(mav, "HEARTBEAT", mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                            mavlink.MAV_STATE_ACTIVE)
        out += frame_of(
            mav, "HIL_SENSOR", t, ax, ay, az, gx, gy, gz, mx, my, mz, float(frame.pressure_hpa[0]), 0.0,
            float(frame.pressure_alt_m[0]), float(frame.temperature_c[0]), updated, 0)
        gps = frame.gps
        if gps is not None:
            vn, ve, vd = gps.vel_ned_m_s[0].tolist()
            ground_speed = math.sqrt(vn * vn + ve * ve)  # (not hypot: sitl.lockstep_tick computes the same)
            cog = (math.degrees(math.atan2(ve, vn)) % 360.0) * 100 if ground_speed > 0.2 else 65535
            out += frame_of(
                mav, "HIL_GPS", UNIX_EPOCH_START_US + t, gps.fix_type,
                int(round(float(gps.lat_deg[0]) * 1e7)), int(round(float(gps.lon_deg[0]) * 1e7)),
                int(round(float(gps.alt_amsl_m[0]) * 1000)),
                int(round(gps.eph_m * 100)), int(round(gps.epv_m * 100)),  # cm, as PX4 reads them
                int(round(ground_speed * 100)), _i16(vn * 100), _i16(ve * 100), _i16(vd * 100),
                int(cog) % 65536 if cog != 65535 else 65535, gps.satellites, 0, 0)
        # ned_to_lla of one position, in floats: np.degrees(x) is x·(180/π), as math.degrees
        north, east, down = truth.pos_ned_m.tolist()
        r_north, r_east = self._radii_m()
        lat = self.origin.lat_deg + math.degrees(north / r_north)
        lon = self.origin.lon_deg + math.degrees(east / r_east)
        alt = self.origin.alt_m - down
        wx, wy, wz = truth.omega_frd_rad_s.tolist()
        vx, vy, vz = truth.vel_ned_m_s.tolist()
        fx, fy, fz = truth.accel_ned_m_s2.tolist()
        out += frame_of(
            mav, "HIL_STATE_QUATERNION", t, truth.q_ned_frd.tolist(), wx, wy, wz,
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            _i16(vx * 100), _i16(vy * 100), _i16(vz * 100), 0, 0,
            _i16(fx / MILLI_G_M_S2), _i16(fy / MILLI_G_M_S2), _i16((fz - STANDARD_GRAVITY_M_S2) / MILLI_G_M_S2))
        if battery is not None:
            volts = [65535] * 10
            cell_mv = int(min(65534, battery.voltage_v * 1000 / max(battery.cells, 1)))
            for i in range(min(battery.cells, 10)):
                volts[i] = cell_mv
            out += frame_of(
                mav, "BATTERY_STATUS", 0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, volts,
                int(min(32767, battery.current_a * 100)), int(battery.consumed_mah), -1,
                int(round(battery.remaining * 100)))
        return bytes(out)

    def _radii_m(self) -> tuple[float, float]:
        """``origin.radii_m``, computed once per origin (it costs numpy calls every tick otherwise)."""
        if self._radii_origin is not self.origin:
            self._radii_origin, self._radii = self.origin, self.origin.radii_m
        return self._radii

    # --- transport --------------------------------------------------------------
    @property
    def autopilot(self) -> UdpAddress:
        return self._autopilot

    @autopilot.setter
    def autopilot(self, address: UdpAddress) -> None:
        self._autopilot = address
        self._autopilot_addr = address.sockaddr  # (read once, not at every send)

    def send(self, datagram: bytes) -> None:
        try:
            self.sock.sendto(datagram, self._autopilot_addr)
        except (BlockingIOError, ConnectionRefusedError):
            pass  # nobody listening yet, or buffer full: the resend covers it
        except OSError:
            pass

    def from_autopilot(self, addr: tuple[str, int]) -> bool:
        """Is ``addr`` the autopilot's? (Sending to 0.0.0.0 reaches this host: any local IP then.)"""
        if addr[1] != self.autopilot.port:
            return False
        return addr[0] == self.autopilot.host or self.autopilot.host == "0.0.0.0"

    def wait(self, timeout_s: float, spin: bool = False) -> bool:
        """True when an answer is waiting; spins first (``mav6.link.waiting``) when ``spin``."""
        return bool(self.waiter.wait(self._fds, timeout_s, spin))

    def receive(self, until_time_us: int | None = None) -> list[ActuatorCommand]:
        """Every HIL_ACTUATOR_CONTROLS waiting in the socket (others dropped); with ``until_time_us``, the
        ones read up to and including the first answer for that time (the rest stay in the socket for the
        next call: the lockstep loop then does not pay a last ``recvfrom`` that finds nothing, ~4 µs)."""
        out: list[ActuatorCommand] = []
        buf = self._rx
        for n in self.datagrams(buf):
            for cmd in self.decode(bytes(buf[:n])):
                out.append(cmd)
                if cmd.time_us == until_time_us:
                    return out
        return out

    def next_datagram(self, buf: bytearray) -> int | None:
        """The length of the autopilot's next datagram waiting in the socket, read into ``buf``; others
        before it are counted and dropped unread. None when none waits (at most MAX_DATAGRAMS_PER_READ
        are read: a flood of foreign ones cannot hold the loop)."""
        for _ in range(MAX_DATAGRAMS_PER_READ):
            got = read_datagram(self.sock, buf)
            if got is None:
                return None
            if self.from_autopilot(got[1]):
                return got[0]
            self.foreign_datagrams += 1
        return None

    def datagrams(self, buf: bytearray):
        """The lengths of the autopilot's datagrams waiting in the socket, each read into ``buf`` in turn
        (the caller reads it before asking for the next): :meth:`next_datagram` until none waits."""
        for _ in range(MAX_DATAGRAMS_PER_READ):
            n = self.next_datagram(buf)
            if n is None:
                return
            yield n

    def decode(self, data: bytes) -> list[ActuatorCommand]:
        """The HIL_ACTUATOR_CONTROLS of one datagram from the autopilot (anything else, or a non-finite
        control, is counted in ``bad_datagrams`` or dropped), each with the datagram's injections."""
        out: list[ActuatorCommand] = []
        msgs = parse_tick(self.mav, data)  # mav6.link.fast_mavlink, pymavlink for anything else
        if not msgs:
            self.bad_datagrams += 1
        injections = () if len(msgs) < 2 else tuple(  # a forwarded INJECT_FAILURE comes beside the answer
            (int(m.param1), int(m.param2), int(m.param3)) for m in msgs
            if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_INJECT_FAILURE
            and m.target_component == SITL_COMPONENT_ID
            and all(math.isfinite(v) for v in (m.param1, m.param2, m.param3)))
        for msg in msgs:
            if msg.get_type() != "HIL_ACTUATOR_CONTROLS":
                continue
            if not all(map(math.isfinite, msg.controls)):
                self.bad_datagrams += 1
                continue
            controls = np.array(msg.controls, dtype=float)
            out.append(ActuatorCommand(
                time_us=int(msg.time_usec), motor_cmd=controls,
                armed=bool(msg.mode & ARMED_MODE_FLAG), lockstep=bool(msg.flags & HIL_ACTUATOR_LOCKSTEP_FLAG),
                injections=injections,
            ))
        return out
