"""FOLLOW_TARGET (follow-me) decoded into a :class:`~autopilot.gcs.interface.FollowTargetFix`, or the reason
it cannot be one.

lat/lon travel as int32 degE7, so a sender's NaN arrives as whatever its cast
made of it (INT32_MIN from MAVSDK on x86, INT32_MAX as MAVLink's "unknown"):
any value beyond ±90° / ±180° is refused, with the reason. The altitude is
a float: NaN means "not given". The velocity is used only when
est_capabilities says the sender estimates it (bit 1, VEL) and it is finite.
"""

from __future__ import annotations

import math

from autopilot.gcs.interface import FollowTargetFix

EST_CAP_VEL = 1 << 1  # FOLLOW_TARGET.est_capabilities: POS = bit 0, VEL = 1, ACCEL = 2, ATT + RATES = 3


def decode_follow_target(msg, now_wall_s: float) -> FollowTargetFix | str:
    """The fix of a FOLLOW_TARGET message, or why it was refused (one sentence for a STATUSTEXT)."""
    if not -900_000_000 <= msg.lat <= 900_000_000:
        return f"Follow target: latitude {msg.lat} invalid"
    if not -1_800_000_000 <= msg.lon <= 1_800_000_000:
        return f"Follow target: longitude {msg.lon} invalid"
    alt = float(msg.alt)
    vel = tuple(float(v) for v in msg.vel)
    use_vel = msg.est_capabilities & EST_CAP_VEL and all(math.isfinite(v) for v in vel)
    return FollowTargetFix(msg.lat * 1e-7, msg.lon * 1e-7, alt if math.isfinite(alt) else math.nan,
                           vel if use_vel else None, now_wall_s)


__all__ = ["EST_CAP_VEL", "decode_follow_target"]
