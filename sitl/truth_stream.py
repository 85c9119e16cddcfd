"""The SITL's truth side stream: ground truth for viewers that ask, never in the way of lockstep.

A viewer (``gcs_tools view``) sends any datagram to UDP 127.0.0.1:19600+N
(``--truth-port``) at least every ``LEASE_S`` seconds of wall-clock time;
while its lease runs, the SITL sends it, at ``rate_hz`` of wall-clock time,
one datagram of MAVLink 2 frames from system 1, component 200:

- LOCAL_POSITION_NED: true position and velocity, NED from the vehicle
  file's home (time_boot_ms = simulated time);
- ATTITUDE_QUATERNION: true attitude (body FRD → NED) and body rates;
- GPS_GLOBAL_ORIGIN: the home that frame starts from (so a viewer can move
  the truth into the autopilot's own local frame);
- WIND_COV: the wind at the vehicle, NED m/s (steady + turbulence + gusts);
- ACTUATOR_OUTPUT_STATUS: each rotor's speed as a fraction of ω_max.

Cost to the lockstep: ``on_tick`` reads the monotonic clock once per tick
and, at most every ``POLL_S``, drains the (non-blocking) socket; with no
viewer that is all it does. With one, it packs five frames ``rate_hz`` times a
wall-clock second (~0.2 ms each time), whatever the simulation speed. Sends
never block (a full socket buffer drops the datagram), and a viewer that goes
away is forgotten when its lease ends, so nothing a viewer does or fails to do
can hold the clock. Nothing here touches the simulation's state, so a flight
is bit-identical with or without viewers (tests/integration/test_view.py).
"""

from __future__ import annotations

import math
import socket
import sys
import time

from mav6.link.mavlink_io import new_codec, pack_frame
from mav6.link.ports import SITL_COMPONENT_ID, SYSTEM_ID

LEASE_S = 3.0  # a viewer unheard for this long (wall clock) gets nothing more
POLL_S = 0.1  # how often (wall clock) the socket is checked for viewers
MAX_VIEWERS = 8


class TruthStream:
    def __init__(self, port: int, rate_hz: float = 30.0, host: str = "127.0.0.1") -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.period_s = 1.0 / rate_hz
        self.viewers: dict[tuple[str, int], float] = {}  # address → wall time last heard
        self.mav = new_codec(SYSTEM_ID, SITL_COMPONENT_ID)
        self._next_poll = 0.0
        self._next_send = 0.0
        self.sent = 0

    def close(self) -> None:
        self.sock.close()

    def _poll(self, now: float) -> None:
        while True:
            try:
                _, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # an ICMP error from a viewer that went away: its lease runs out
                continue
            if addr in self.viewers or len(self.viewers) < MAX_VIEWERS:
                self.viewers[addr] = now
        for addr in [a for a, heard in self.viewers.items() if now - heard > LEASE_S]:
            del self.viewers[addr]

    def next_turn_wall_s(self) -> float:
        """When :meth:`on_tick` next has something to do (time.monotonic): the SITL's compiled loop hands back
        then (``run_lockstep(on_tick_due=)``)."""
        return min(self._next_poll, self._next_send) if self.viewers else self._next_poll

    def on_tick(self, sim) -> None:
        """Called once per lockstep tick, before its sensors are read (``run_lockstep(on_tick=)``)."""
        now = time.monotonic()
        if now >= self._next_poll:
            self._next_poll = now + POLL_S
            self._poll(now)
        if not self.viewers or now < self._next_send:
            return
        self._next_send = now + self.period_s
        try:
            data = self._datagram(sim)
        except Exception as e:  # noqa: BLE001 - a side service must never stop the flight
            print(f"sitl: truth side stream stopped: {e}", file=sys.stderr, flush=True)
            self.viewers.clear()
            self._next_poll = math.inf
            return
        for addr in list(self.viewers):
            try:
                self.sock.sendto(data, addr)
            except (BlockingIOError, InterruptedError):
                pass  # the viewer is behind: this sample is dropped, the clock is not held
            except OSError:
                self.viewers.pop(addr, None)
        self.sent += 1

    def _datagram(self, sim) -> bytes:
        mav, t_ms = self.mav, sim.time_us // 1000
        (x, y, z), (vx, vy, vz) = sim.pos_ned_m[0].tolist(), sim.vel_ned_m_s[0].tolist()
        w, qx, qy, qz = sim.q_ned_frd[0].tolist()
        p, q, r = sim.omega_frd_rad_s[0].tolist()
        wn, we, wd = sim.wind_ned_m_s[0].tolist()
        home = sim.vehicle.home
        rotors = (sim.rotor_omega_rad_s[0] / sim.vehicle.rotor.omega_max_rad_s).tolist()[:32]
        nan = float("nan")
        msgs = [
            mav.local_position_ned_encode(t_ms, x, y, z, vx, vy, vz),
            mav.attitude_quaternion_encode(t_ms, w, qx, qy, qz, p, q, r),
            mav.gps_global_origin_encode(int(round(home.lat_deg * 1e7)), int(round(home.lon_deg * 1e7)),
                                         int(round(home.alt_amsl_m * 1000)), sim.time_us),
            mav.wind_cov_encode(sim.time_us, wn, we, wd, nan, nan, nan, nan, nan),
            mav.actuator_output_status_encode(sim.time_us, (1 << len(rotors)) - 1, rotors + [0.0] * (32 - len(rotors))),
        ]
        return b"".join(pack_frame(mav, m) for m in msgs)

