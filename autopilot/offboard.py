"""Offboard setpoints in every PX4 form, turned into what the Table I law flies (issue 18).

Pure: no sockets, no clocks. The link has decoded and validated the MAVLink
message (``autopilot.gcs.offboard_decode``) into an
:class:`~autopilot.gcs.interface.OffboardSetpoint` in local NED (body frames
already rotated by the heading); the commander calls
:meth:`OffboardTracker.step` once per tick in OFFBOARD.

Which law each form flies:

* **position** (per axis): the setpoint is the law's position setpoint; a
  velocity given with it is the law's velocity feed-forward.
* **velocity** (an axis with velocity but no position): the position
  setpoint moves with the commanded velocity, ``p_sp += v·dt``, held within a
  leash (``OFB_LEASH_XY``, ``OFB_LEASH_Z``) of the estimate, and ``v`` is the
  law's velocity feed-forward. The default leash 0 keeps the setpoint on the
  estimate, so the nested-saturation chains act on the velocity error alone
  (the law's steady state is then ``v = v_d`` exactly, as PX4's velocity
  control); a leash L > 0 gives the setpoint up to L m of position memory
  (drift is pulled back) at the price of a speed offset of about L/3 m/s
  while the leash binds (the chain's equilibrium ``ė = -e/3``).
* **acceleration** alone on an axis: the velocity integrates it (bounded by
  MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_*), then as above. With a position or
  velocity on the same axis it is accepted and not used: the law's setpoint
  has no acceleration input.
* **yaw** is the heading setpoint; **yaw rate** alone moves it at that rate.
* **attitude + thrust** (SET_ATTITUDE_TARGET with a quaternion): the inner
  loop alone. Roll and pitch are the law's angle setpoints (its manual-axis
  chain), yaw the heading setpoint, the normalised thrust the collective
  thrust (``MPC_THR_HOVER`` hovers, as PX4's scripts assume); thrust ignored
  holds the altitude.
* **body rates + thrust**: the angle setpoints move with the commanded body
  rates (through the Euler kinematics), bounded by MAN_TILT_MAX; the yaw rate
  is the law's yaw-rate setpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.params import ParamDef
from autopilot.vehicle_status import OffboardSetpoint
from mav6.atmosphere import GRAVITY_M_S2
from mav6.kernel_math import euler_rates
from mav6.quat import quat_to_euler, wrap_pi

OFFBOARD_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("OFB_LEASH_XY", 0.0, 0.0, 20.0, "m",
             "Offboard velocity setpoints: how far the moving position setpoint may lead the estimate "
             "(0: pure velocity tracking, as PX4)"),
    ParamDef("OFB_LEASH_Z", 0.0, 0.0, 10.0, "m", "Offboard velocity setpoints: the same, vertically"),
    # PX4's name and range: what a PX4 script's normalised thrust means here
    ParamDef("MPC_THR_HOVER", 0.5, 0.1, 0.8, "",
             "Offboard attitude/rate setpoints: the normalised thrust that hovers (thrust = value/this x m.g)"),
)


@dataclass(frozen=True)
class OffboardOutput:
    """What the law flies this tick (N = 1, plain floats and (3,) arrays)."""

    pos_ned_m: np.ndarray  # (3,)
    vel_ned_m_s: np.ndarray  # (3,) feed-forward
    yaw_rad: float
    tilt_rad: tuple[float, float] | None = None  # (roll, pitch) angle setpoints: the inner loop alone
    yaw_rate_rad_s: float | None = None  # yaw-rate setpoint (body-rate form)
    thrust_n: float | None = None  # collective thrust (attitude / rate forms with a thrust)


class OffboardTracker:
    """The moving setpoint of the velocity, acceleration and rate forms (state between ticks)."""

    def __init__(self) -> None:
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.yaw = 0.0
        self.tilt = [0.0, 0.0]
        self._rates = False  # the last tick flew the body-rate form

    def reset(self, pos_ned_m, yaw_rad: float, roll_rad: float = 0.0, pitch_rad: float = 0.0) -> None:
        """Start from here (entering OFFBOARD): no jump in any setpoint."""
        self.pos = np.array(pos_ned_m, dtype=float)
        self.vel = np.zeros(3)
        self.yaw = float(yaw_rad)
        self.tilt = [float(roll_rad), float(pitch_rad)]

    def step(self, sp: OffboardSetpoint, est_pos, est_euler, dt_s: float, params) -> OffboardOutput:
        """The law's setpoint for this tick from the latest offboard setpoint."""
        roll, pitch, _ = (float(v) for v in est_euler)
        if sp.q_ned_frd is not None or sp.body_rates_frd_rad_s is not None:
            return self._attitude(sp, est_pos, roll, pitch, dt_s, params)
        self._rates = False
        pos = np.array(sp.pos_ned_m, dtype=float)
        vel = np.array(sp.vel_ned_m_s if sp.vel_ned_m_s is not None else (math.nan,) * 3, dtype=float)
        acc = np.array(sp.acc_ned_m_s2 if sp.acc_ned_m_s2 is not None else (math.nan,) * 3, dtype=float)
        est = np.asarray(est_pos, dtype=float)
        v_max = (params["MPC_XY_VEL_MAX"],) * 2 + (max(params["MPC_Z_VEL_MAX_UP"], params["MPC_Z_VEL_MAX_DN"]),)
        leash = (params["OFB_LEASH_XY"],) * 2 + (params["OFB_LEASH_Z"],)
        ff = np.zeros(3)
        for i in range(3):
            if math.isfinite(pos[i]):
                self.pos[i] = pos[i]
                self.vel[i] = vel[i] if math.isfinite(vel[i]) else 0.0
                ff[i] = self.vel[i]
                continue
            if math.isfinite(vel[i]):
                self.vel[i] = vel[i]
            elif math.isfinite(acc[i]):
                self.vel[i] = min(max(self.vel[i] + acc[i] * dt_s, -v_max[i]), v_max[i])
            else:  # the link refuses such a setpoint; hold the axis if one gets here
                self.vel[i] = 0.0
            self.pos[i] = min(max(self.pos[i] + self.vel[i] * dt_s, est[i] - leash[i]), est[i] + leash[i])
            ff[i] = self.vel[i]
        if math.isfinite(sp.yaw_rad):
            self.yaw = float(sp.yaw_rad)
        elif math.isfinite(sp.yaw_rate_rad_s):
            self.yaw = float(wrap_pi(self.yaw + sp.yaw_rate_rad_s * dt_s))
        return OffboardOutput(self.pos.copy(), ff, self.yaw)

    def _attitude(self, sp: OffboardSetpoint, est_pos, roll: float, pitch: float, dt_s: float,
                  params) -> OffboardOutput:
        tilt_max = math.radians(params["MAN_TILT_MAX"])
        yaw_rate = None
        if sp.q_ned_frd is not None:
            r, p, y = quat_to_euler(np.asarray(sp.q_ned_frd, dtype=float)).tolist()
            self.tilt = [r, p]
            self.yaw = y
        else:
            wx, wy, wz = sp.body_rates_frd_rad_s
            if not self._rates:  # the rate form starts from the attitude the vehicle has now
                self.tilt = [roll, pitch]
            phi, theta = self.tilt
            # ZYX Euler kinematics: body rates → (φ̇, θ̇); ψ̇ goes to the law's yaw-rate setpoint (θ stays
            # within MAN_TILT_MAX, far from the singular 90°)
            phi_dot, theta_dot, yaw_rate = euler_rates(wx, wy, wz, math.sin(phi), math.cos(phi), math.sin(theta),
                                                       math.cos(theta))
            self.tilt = [phi + phi_dot * dt_s, theta + theta_dot * dt_s]
        self._rates = sp.q_ned_frd is None
        self.tilt = [min(max(a, -tilt_max), tilt_max) for a in self.tilt]
        thrust = None
        if math.isfinite(sp.thrust):
            hover_n = params["MDL_MASS"] * GRAVITY_M_S2
            thrust = min(max(sp.thrust, 0.0), 1.0) / params["MPC_THR_HOVER"] * hover_n
        # thrust not given: the altitude loop holds self.pos[2], the height where the form began
        self.pos[:2] = np.asarray(est_pos, dtype=float)[:2]  # x/y loops are replaced by the angle setpoints
        return OffboardOutput(self.pos.copy(), np.zeros(3), self.yaw, (self.tilt[0], self.tilt[1]), yaw_rate, thrust)


__all__ = ["OFFBOARD_PARAMS", "OffboardOutput", "OffboardTracker"]
