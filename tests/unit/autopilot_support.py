"""Invented vehicle states for the commander, navigator and land-detector tests: no sockets, no clocks.

``estimate`` makes an :class:`EstimatedState`; ``context`` a :class:`NavContext`;
``item`` a mission item at a local NED point; :class:`PointMass` flies a
:class:`Commander` with a kinematic vehicle (it moves toward the setpoint at
a bounded speed and stops on the ground at z = 0), so mode sequences can be
flown tick by tick in simulated time.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from autopilot.commander import Commander
from autopilot.gcs.interface import BatteryState, HomePosition, StatusTextEvent
from autopilot.messages import EstimatedState
from autopilot.mission import MavFrame, MissionItem
from autopilot.navigator import NavContext
from autopilot.registry import build_registry
from mav6.atmosphere import GRAVITY_M_S2
from mav6.geo import GeoOrigin, ned_to_lla

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
HOME = HomePosition(ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m, (0.0, 0.0, 0.0))
N_ROTORS = 6


def estimate(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), yaw_rad: float = 0.0, time_us: int = 0,
             position_ok: bool = True, attitude_ok: bool = True, heading_ok: bool = True) -> EstimatedState:
    one = np.array([True])
    return EstimatedState(
        time_us=time_us, pos_ned_m=np.array([pos], dtype=float), vel_ned_m_s=np.array([vel], dtype=float),
        q_ned_frd=np.array([[math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]]),
        euler_rad=np.array([[0.0, 0.0, yaw_rad]]), omega_frd_rad_s=np.zeros((1, 3)),
        accel_ned_m_s2=np.zeros((1, 3)), gyro_bias_frd_rad_s=np.zeros((1, 3)),
        attitude_ok=np.array([attitude_ok]), velocity_ok=one if position_ok else ~one,
        position_ok=np.array([position_ok]), heading_ok=np.array([heading_ok]))


def context(pos=(0.0, 0.0, -10.0), vel=(0.0, 0.0, 0.0), yaw_rad: float = 0.0, time_us: int = 0,
            dt_s: float = 0.02, armed: bool = True, landed: bool = False, params=None, home=HOME,
            rally=(), now_wall_s: float = 0.0) -> NavContext:
    return NavContext(time_us, dt_s, estimate(pos, vel, yaw_rad, time_us), params or build_registry(), armed,
                      landed, ORIGIN, home, tuple(rally), now_wall_s)


def item(seq: int, command: int, ned=None, alt_rel_m: float = 0.0, param1: float = 0.0, param2: float = 0.0,
         param4: float = math.nan) -> MissionItem:
    """A mission item at the local point ``ned`` (north, east; None: no position) and ``alt_rel_m``."""
    if ned is None:
        return MissionItem(seq, int(MavFrame.MISSION), int(command), param1=param1, param2=param2, param4=param4)
    lat, lon, _ = ned_to_lla(ORIGIN, np.array([ned[0], ned[1], 0.0]))
    return MissionItem(seq, int(MavFrame.GLOBAL_RELATIVE_ALT), int(command), param1=param1, param2=param2,
                       param4=param4, x=int(round(float(lat) * 1e7)), y=int(round(float(lon) * 1e7)), z=alt_rel_m)


def texts(events) -> list[str]:
    return [e.text for e in events if isinstance(e, StatusTextEvent)]


class PointMass:
    """A kinematic vehicle for the commander: velocity = gain · (setpoint − position), bounded, while the
    commander says it flies; on the ground (z = 0) otherwise. Thrust: half of hover while the setpoint is
    below the vehicle (descending), hover else. ``dt_s`` of simulated time per tick; ``wall = sim``."""

    def __init__(self, params=None, dt_s: float = 0.02, speed_max_m_s: float = 3.0, gain_1_s: float = 1.5,
                 position_ok: bool = True) -> None:
        self.commander = Commander(params or build_registry(), N_ROTORS)
        self.dt_s = dt_s
        self.speed_max_m_s = speed_max_m_s
        self.gain_1_s = gain_1_s
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.time_us = 0
        self.position_ok = position_ok
        self.battery = BatteryState()
        self.events: list = []
        self.last_events: list = []
        self.decision = None

    @property
    def now_s(self) -> float:
        return self.time_us * 1e-6

    def tick(self) -> None:
        c = self.commander
        self.time_us += int(round(self.dt_s * 1e6))
        est = estimate(self.pos, self.vel, 0.0, self.time_us, position_ok=self.position_ok)
        d = c.on_estimate(est, ORIGIN if self.position_ok or c.origin is None else None, self.time_us,
                          self.now_s, None, self.battery)
        self.decision = d
        hover = c.params["MDL_MASS"] * GRAVITY_M_S2
        if bool(d.flying[0]):
            err = d.setpoint.pos_ned_m[0] - self.pos
            v = self.gain_1_s * err
            speed = float(np.linalg.norm(v))
            self.vel = v if speed <= self.speed_max_m_s else v / speed * self.speed_max_m_s
            thrust = 0.5 * hover if err[2] > 0.3 else hover
        else:
            self.vel = np.zeros(3)
            thrust = 0.0
        self.pos = self.pos + self.vel * self.dt_s
        if self.pos[2] > 0.0:  # the ground
            self.pos[2] = 0.0
            self.vel[2] = 0.0
        c.on_output(SimpleNamespace(
            phase=np.array([4 if bool(d.flying[0]) else 0]), motor_cmd=np.zeros((1, N_ROTORS)),
            law=SimpleNamespace(thrust_n=np.array([thrust]), dist_limited=np.array([False])),
            motor_health=SimpleNamespace(failed=np.zeros((1, N_ROTORS), bool),
                                         effectiveness=np.ones((1, N_ROTORS)))))
        self.last_events = c.drain_events()  # this tick's
        self.events += self.last_events

    def run(self, seconds: float, until=None) -> bool:
        """Tick for ``seconds`` (or until ``until()`` is true: then True)."""
        for _ in range(int(round(seconds / self.dt_s))):
            self.tick()
            if until is not None and until():
                return True
        return until is None

    def texts(self) -> list[str]:
        return texts(self.events)
