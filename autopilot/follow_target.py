"""Follow-me (PX4's AUTO.FOLLOW_TARGET), pure: target fixes and the estimate in, a setpoint out.

No sockets, no clocks, no parameter look-ups of its own: the commander hands
each FOLLOW_TARGET fix over (already in the local NED frame, stamped with the
simulated time of the tick it arrived in and its wall-clock arrival time) and
calls :meth:`FollowTarget.step` once per tick with both clocks and the
parameters. Which law it flies:

* **target estimate**: each fix is blended with the estimate predicted to its
  time (``p = RS·p_pred + (1 - RS)·p_fix``, FLW_TGT_RS = 0 takes every fix as
  it is, as PX4's "lower values increase the responsiveness"); the target's
  velocity is the fix's own when FOLLOW_TARGET says it has one
  (est_capabilities bit VEL), else the difference of fixes at least
  ``VEL_BASELINE_S`` apart (fixes that arrive close together, as a fast
  simulation bunches them, would give spikes), blended the same way.
  Between fixes the target is dead-reckoned on that velocity.
* **where to be**: on a circle of radius FLW_TGT_DST about the target, at the
  orbit angle ``course + FLW_TGT_FA`` (PX4's convention: 0° in front of the
  target's course, 90° its right, 180° behind, the default). The course is the
  direction of the target's velocity while it moves faster than
  ``COURSE_MIN_SPEED_M_S``; before it ever moved, it is the course that keeps
  the vehicle where it is about the target (no jump on entering). The orbit
  angle turns to its goal at no more than FLW_TGT_MAX_VEL of tangential speed.
* **height**: FLW_TGT_HT above home (FLW_TGT_ALT_M 0; 1, terrain-relative, is
  the same here: the simulated ground is flat at home's height) or above the
  target's own altitude (2).
* **the law's setpoint**: that point (Table I's position setpoint), with the
  target's velocity plus the orbit's tangential velocity as its velocity
  feed-forward, and the heading that faces the target.
* **no fresh fix** (none for ``TARGET_TIMEOUT_S`` of wall clock; MAVSDK repeats
  its last fix every second): :meth:`step` returns None and the vehicle holds
  where it is, as PX4 does; following resumes with the next fix.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from autopilot.params import ParamDef
from mav6.quat import wrap_pi

# PX4's names, defaults, ranges and units (flight_mode_manager/tasks/AutoFollowTarget), the ones
# MAVSDK's follow_me plugin reads on connection and sets in set_config
FOLLOW_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("FLW_TGT_HT", 8.0, 8.0, 1000.0, "m",
             "Follow-me: height above home (FLW_TGT_ALT_M 0/1) or above the target (2)"),
    ParamDef("FLW_TGT_DST", 8.0, 1.0, 1000.0, "m", "Follow-me: horizontal distance from the target"),
    ParamDef("FLW_TGT_FA", 180.0, -180.0, 180.0, "deg",
             "Follow-me: angle from the target's course, clockwise: 0 in front, 90 right, 180 behind"),
    ParamDef("FLW_TGT_RS", 0.1, 0.0, 1.0, "",
             "Follow-me: weight of the prediction against each new fix (0: every fix as it is)"),
    ParamDef("FLW_TGT_ALT_M", 0, 0, 2, "",
             "Follow-me altitude mode: 0 height above home, 1 above terrain (flat here: as 0), "
             "2 above the target's altitude", "int"),
    ParamDef("FLW_TGT_MAX_VEL", 5.0, 0.0, 20.0, "m/s",
             "Follow-me: the fastest tangential speed round the target when the follow angle changes"),
)

TARGET_TIMEOUT_S = 2.0  # wall clock: no fix for this long and the vehicle holds
COURSE_MIN_SPEED_M_S = 0.5  # below this the target's course is kept, not re-estimated from noise
VEL_BASELINE_S = 0.5  # simulated time between the two fixes a velocity is taken from
TARGET_MAX_DIST_M = 10_000.0  # a fix further than this from home is refused (a bad fix, not a target)


class FollowState(enum.Enum):
    WAITING = "waiting for the target"  # no fix yet since the mode began
    FOLLOWING = "following"
    LOST = "target lost"  # fixes stopped: holding


@dataclass(frozen=True)
class TargetFix:
    """One FOLLOW_TARGET fix in the local frame. ``vel_ned_m_s`` None: the message gives no velocity."""

    pos_ned_m: tuple[float, float, float]  # z NaN: no altitude given
    vel_ned_m_s: tuple[float, float, float] | None
    time_s: float  # simulated time of the tick it arrived in
    received_wall_s: float


@dataclass(frozen=True)
class FollowSetpoint:
    """What the law flies this tick."""

    pos_ned_m: np.ndarray  # (3,)
    vel_ned_m_s: np.ndarray  # (3,) feed-forward
    yaw_rad: float
    target_ned_m: np.ndarray  # (3,) the target's estimated position now (z NaN if unknown)


def _wrap(a: float) -> float:
    """``a`` (rad) wrapped to (-π, π], as a plain float."""
    return float(wrap_pi(a))


class FollowTarget:
    """The target estimate and the follow geometry (state between ticks). See the module docstring."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the target (entering the mode): the next fix starts the estimate afresh."""
        self._pos: np.ndarray | None = None  # filtered target position at self._time_s
        self._vel = np.zeros(3)
        self._time_s = 0.0
        self._wall_s = -math.inf
        self._anchor: tuple[np.ndarray, float] | None = None  # (fix as it came, its time): velocity baseline
        self._course: float | None = None
        self._angle: float | None = None  # orbit angle of the setpoint about the target (0 = north of it)
        self.state = FollowState.WAITING

    def add_fix(self, fix: TargetFix, params) -> None:
        """Blend one fix into the target estimate."""
        pos = np.array(fix.pos_ned_m, dtype=float)
        vel = None if fix.vel_ned_m_s is None else np.array(fix.vel_ned_m_s, dtype=float)
        fresh = self.fresh(fix.received_wall_s)
        if not fresh:  # the first fix, or the first after a loss: taken as it is
            self._pos, self._vel, self._anchor = pos, vel if vel is not None else np.zeros(3), (pos, fix.time_s)
            self._time_s, self._wall_s = fix.time_s, fix.received_wall_s
            return
        rs = float(params["FLW_TGT_RS"])
        dt = fix.time_s - self._time_s
        pred = self._pos + self._vel * max(dt, 0.0)
        if not math.isfinite(pos[2]):
            pos[2] = pred[2]
        if vel is None:
            a_pos, a_time = self._anchor
            if fix.time_s - a_time >= VEL_BASELINE_S:
                vel = (pos - a_pos) / (fix.time_s - a_time)
                self._anchor = (pos, fix.time_s)
        if vel is not None:
            self._vel = rs * self._vel + (1.0 - rs) * np.nan_to_num(vel)
        self._pos = rs * pred + (1.0 - rs) * pos
        self._time_s, self._wall_s = fix.time_s, fix.received_wall_s

    def fresh(self, now_wall_s: float) -> bool:
        return self._pos is not None and now_wall_s - self._wall_s <= TARGET_TIMEOUT_S

    def target_now(self, now_s: float) -> np.ndarray | None:
        """The target dead-reckoned to ``now_s`` (None before the first fix)."""
        if self._pos is None:
            return None
        return self._pos + self._vel * min(max(now_s - self._time_s, 0.0), TARGET_TIMEOUT_S)

    def step(self, now_s: float, now_wall_s: float, dt_s: float, est_pos_ned_m, home_ned_m,
             params) -> FollowSetpoint | None:
        """The setpoint for this tick, or None to hold (no fresh fix); ``state`` says which."""
        if not self.fresh(now_wall_s):
            if self.state == FollowState.FOLLOWING:
                self.state = FollowState.LOST
            return None
        self.state = FollowState.FOLLOWING
        target = self.target_now(now_s)
        est = np.asarray(est_pos_ned_m, dtype=float)
        dist = float(params["FLW_TGT_DST"])
        fa = math.radians(float(params["FLW_TGT_FA"]))
        if self._angle is None:  # begin where the vehicle is about the target
            d = est[:2] - target[:2]
            self._angle = math.atan2(d[1], d[0]) if np.hypot(*d) > 1e-3 else _wrap(math.pi + fa)
        speed = float(np.hypot(*self._vel[:2]))
        if speed > COURSE_MIN_SPEED_M_S:
            self._course = math.atan2(self._vel[1], self._vel[0])
        elif self._course is None:
            self._course = _wrap(self._angle - fa)  # a target that never moved: stay where the vehicle is
        # the orbit angle turns to its goal at no more than FLW_TGT_MAX_VEL along the circle
        err = _wrap(self._course + fa - self._angle)
        rate_max = float(params["FLW_TGT_MAX_VEL"]) / max(dist, 1.0)
        turn = min(max(err, -rate_max * dt_s), rate_max * dt_s)
        self._angle = _wrap(self._angle + turn)
        rate = turn / dt_s if dt_s > 0 else 0.0
        c, s = math.cos(self._angle), math.sin(self._angle)
        pos = np.array([target[0] + dist * c, target[1] + dist * s, 0.0])
        vel = np.array([self._vel[0] - dist * rate * s, self._vel[1] + dist * rate * c, 0.0])
        height = float(params["FLW_TGT_HT"])
        if int(params["FLW_TGT_ALT_M"]) == 2 and math.isfinite(target[2]):
            pos[2], vel[2] = target[2] - height, self._vel[2]
        else:
            pos[2] = float(home_ned_m[2]) - height
        return FollowSetpoint(pos, vel, _wrap(self._angle + math.pi), target)


__all__ = ["COURSE_MIN_SPEED_M_S", "FOLLOW_PARAMS", "FollowSetpoint", "FollowState", "FollowTarget",
           "TARGET_MAX_DIST_M", "TARGET_TIMEOUT_S", "TargetFix", "VEL_BASELINE_S"]
