"""SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT and SET_ATTITUDE_TARGET → :class:`OffboardSetpoint`.

PX4's type_mask semantics (common.xml POSITION_TARGET_TYPEMASK and
ATTITUDE_TARGET_TYPEMASK): a set bit ignores that field. Position,
velocity and acceleration combine per axis; each of x, y, z must have at
least one of them. Yaw and yaw rate are optional (yaw wins when both come).
Frames: LOCAL_NED; LOCAL_OFFSET_NED (position relative to the vehicle);
BODY_NED, BODY_OFFSET_NED and BODY_FRD (relative to the vehicle, rotated
by its heading, as PX4 does for a multicopter); the global frames by
latitude/longitude (AMSL or above home).

A setpoint that makes no sense is refused, never half-used: the functions
return the reason (one sentence of at most 50 characters, one STATUSTEXT;
setpoint messages have no ACK). Force setpoints and terrain frames are not supported (PX4's
multicopter does not take them either).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.interface import OffboardSetpoint

M = mavlink
AXES = "xyz"
_POS_BITS = (M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE,
             M.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_VEL_BITS = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE, M.POSITION_TARGET_TYPEMASK_VY_IGNORE,
             M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_ACC_BITS = (M.POSITION_TARGET_TYPEMASK_AX_IGNORE, M.POSITION_TARGET_TYPEMASK_AY_IGNORE,
             M.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_FORCE = M.POSITION_TARGET_TYPEMASK_FORCE_SET
_YAW = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
_YAW_RATE = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
LOCAL_FRAMES = frozenset({M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                          M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD})
BODY_FRAMES = frozenset({M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD})
GLOBAL_AMSL = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT})
GLOBAL_REL = frozenset({M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
QUAT_NORM_TOL = 0.1
ATTITUDE_THRUST_BODY_SET = 32  # common.xml's ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET (newer than our pymavlink)


def _group(values, bits, mask: int) -> tuple[float, float, float]:
    return tuple(float(v) if not mask & b else math.nan for v, b in zip(values, bits, strict=True))


def _check_mask(msg, mask: int) -> str | None:
    if mask & _FORCE:
        return "Offboard: force setpoints are not supported"
    for i in range(3):
        if mask & _POS_BITS[i] and mask & _VEL_BITS[i] and mask & _ACC_BITS[i]:
            return f"Offboard: type_mask 0x{mask:04x} gives {AXES[i]} no setpoint"
    names = (("x", "y", "z"), ("vx", "vy", "vz"), ("afx", "afy", "afz"))
    for bits, fields in zip((_POS_BITS, _VEL_BITS, _ACC_BITS), names, strict=True):
        for b, f in zip(bits, fields, strict=True):
            if not mask & b and not math.isfinite(getattr(msg, f)):
                return f"Offboard: {f} is not a number"
    for b, f in ((_YAW, "yaw"), (_YAW_RATE, "yaw_rate")):
        if not mask & b and not math.isfinite(getattr(msg, f)):
            return f"Offboard: {f} is not a number"
    return None


def _or_none(v: tuple[float, float, float]) -> tuple[float, float, float] | None:
    """None for a vector the type_mask ignores whole (the setpoint's "not given")."""
    return None if all(math.isnan(x) for x in v) else v


def _rotate(v, yaw: float) -> tuple[float, float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


def _nan_add(a, b) -> tuple[float, float, float]:
    return tuple(x + y for x, y in zip(a, b, strict=True))


def decode_local(msg, here_ned_m, yaw_rad: float, now_wall_s: float) -> OffboardSetpoint | str:
    """SET_POSITION_TARGET_LOCAL_NED → setpoint about home, or the reason it is refused."""
    frame, mask = msg.coordinate_frame, msg.type_mask
    if frame not in LOCAL_FRAMES:
        return f"Offboard: frame {frame} is not a local frame"
    why = _check_mask(msg, mask)
    if why:
        return why
    pos = _group((msg.x, msg.y, msg.z), _POS_BITS, mask)
    vel = _group((msg.vx, msg.vy, msg.vz), _VEL_BITS, mask)
    acc = _group((msg.afx, msg.afy, msg.afz), _ACC_BITS, mask)
    if frame in BODY_FRAMES:
        pos, vel, acc = _rotate(pos, yaw_rad), _rotate(vel, yaw_rad), _rotate(acc, yaw_rad)
    if frame != M.MAV_FRAME_LOCAL_NED:  # offsets from where the vehicle is
        pos = _nan_add(pos, tuple(float(v) for v in here_ned_m))
    return OffboardSetpoint(pos, float(msg.yaw) if not mask & _YAW else math.nan, _or_none(vel), now_wall_s,
                            _or_none(acc), float(msg.yaw_rate) if not mask & _YAW_RATE else math.nan)


def decode_global(msg, home, now_wall_s: float) -> OffboardSetpoint | str:
    """SET_POSITION_TARGET_GLOBAL_INT → setpoint about home (``home``: HomePosition), or the reason."""
    from mav6.geo import GeoOrigin, lla_to_ned

    if home is None:
        return "Offboard: global setpoint before home is set"
    frame, mask = msg.coordinate_frame, msg.type_mask
    if frame in GLOBAL_AMSL:
        alt_amsl = msg.alt
    elif frame in GLOBAL_REL:
        alt_amsl = home.alt_amsl_m + msg.alt
    else:
        return f"Offboard: frame {frame} is not a global frame"
    check = _GlobalFields(msg)
    why = _check_mask(check, mask)
    if why:
        return why
    origin = GeoOrigin(home.lat_deg, home.lon_deg, home.alt_amsl_m)
    ned = lla_to_ned(origin, msg.lat_int / 1e7, msg.lon_int / 1e7, alt_amsl) + np.asarray(home.pos_ned_m)
    pos = _group([float(v) for v in ned], _POS_BITS, mask)
    return OffboardSetpoint(pos, float(msg.yaw) if not mask & _YAW else math.nan,
                            _or_none(_group((msg.vx, msg.vy, msg.vz), _VEL_BITS, mask)), now_wall_s,
                            _or_none(_group((msg.afx, msg.afy, msg.afz), _ACC_BITS, mask)),
                            float(msg.yaw_rate) if not mask & _YAW_RATE else math.nan)


class _GlobalFields:
    """The global message seen with the local message's field names (x, y, z), for the checks."""

    def __init__(self, msg) -> None:
        self._m = msg
        self.x, self.y, self.z = float(msg.lat_int), float(msg.lon_int), float(msg.alt)

    def __getattr__(self, name):
        return getattr(self._m, name)


def decode_attitude(msg, now_wall_s: float) -> OffboardSetpoint | str:
    """SET_ATTITUDE_TARGET → attitude or body-rate setpoint with thrust, or the reason it is refused."""
    mask = msg.type_mask
    att_ignored = bool(mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
    rate_bits = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE, M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
                 M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
    q = rates = None
    if not att_ignored:
        q = tuple(float(v) for v in msg.q)
        norm = math.sqrt(sum(v * v for v in q)) if all(math.isfinite(v) for v in q) else math.nan
        if not (abs(norm - 1.0) < QUAT_NORM_TOL):
            return "Offboard: attitude q is not a unit quaternion"
        q = tuple(v / norm for v in q)
    else:
        given = [not mask & b for b in rate_bits]
        if not any(given):
            return "Offboard: type_mask ignores attitude and rates"
        if not all(given):
            return "Offboard: type_mask gives only some body rates"
        rates = (float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate))
        if not all(math.isfinite(v) for v in rates):
            return "Offboard: a body rate is not a number"
    thrust = math.nan
    if not mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
        thrust = float(msg.thrust)
        body = getattr(msg, "thrust_body", None)
        if mask & ATTITUDE_THRUST_BODY_SET and body is not None:
            thrust = -float(body[2])  # normalised body thrust, FRD: up is -z
        if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            return f"Offboard: thrust {thrust:g} is outside 0..1"
    return OffboardSetpoint((math.nan,) * 3, math.nan, None, now_wall_s, q_ned_frd=q, body_rates_frd_rad_s=rates,
                            thrust=thrust)


__all__ = ["decode_attitude", "decode_global", "decode_local"]
