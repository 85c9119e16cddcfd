"""PX4's flight-mode encoding on the wire (px4_custom_mode.h).

HEARTBEAT.custom_mode is a little-endian union: byte 2 the main mode, byte 3
the sub mode, i.e. ``main << 16 | sub << 24``. base_mode carries
CUSTOM_MODE_ENABLED (| SAFETY_ARMED when armed). Names are the ones
pymavlink's ``mavutil.mode_string_v10`` prints for a PX4 heartbeat and that
``master.set_mode(name)`` accepts (its ``px4_map``), so scripts can say
``set_mode('POSCTL')``.
"""

from __future__ import annotations

import enum

from autopilot.gcs.interface import FlightMode


class Px4MainMode(enum.IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4AutoSubMode(enum.IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    RTGS = 7
    FOLLOW_TARGET = 8
    PRECLAND = 9


# MAV_MODE_FLAG bits (common.xml)
MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MODE_FLAG_TEST_ENABLED = 2
MODE_FLAG_AUTO_ENABLED = 4
MODE_FLAG_GUIDED_ENABLED = 8
MODE_FLAG_STABILIZE_ENABLED = 16
MODE_FLAG_HIL_ENABLED = 32
MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MODE_FLAG_SAFETY_ARMED = 128

_ENCODING: dict[FlightMode, tuple[int, int]] = {
    FlightMode.MANUAL: (Px4MainMode.MANUAL, 0),
    FlightMode.STABILIZED: (Px4MainMode.STABILIZED, 0),
    FlightMode.ALTCTL: (Px4MainMode.ALTCTL, 0),
    FlightMode.POSCTL: (Px4MainMode.POSCTL, 0),
    FlightMode.AUTO_TAKEOFF: (Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF),
    FlightMode.AUTO_LOITER: (Px4MainMode.AUTO, Px4AutoSubMode.LOITER),
    FlightMode.AUTO_MISSION: (Px4MainMode.AUTO, Px4AutoSubMode.MISSION),
    FlightMode.AUTO_RTL: (Px4MainMode.AUTO, Px4AutoSubMode.RTL),
    FlightMode.AUTO_LAND: (Px4MainMode.AUTO, Px4AutoSubMode.LAND),
    FlightMode.OFFBOARD: (Px4MainMode.OFFBOARD, 0),
    FlightMode.AUTO_FOLLOW_TARGET: (Px4MainMode.AUTO, Px4AutoSubMode.FOLLOW_TARGET),
}
_DECODING = {v: k for k, v in _ENCODING.items()}

# The names pymavlink prints (mavutil.interpret_px4_mode) and set_mode takes.
MAVUTIL_NAMES: dict[FlightMode, str] = {
    FlightMode.MANUAL: "MANUAL",
    FlightMode.STABILIZED: "STABILIZED",
    FlightMode.ALTCTL: "ALTCTL",
    FlightMode.POSCTL: "POSCTL",
    FlightMode.AUTO_TAKEOFF: "TAKEOFF",
    FlightMode.AUTO_LOITER: "LOITER",
    FlightMode.AUTO_MISSION: "MISSION",
    FlightMode.AUTO_RTL: "RTL",
    FlightMode.AUTO_LAND: "LAND",
    FlightMode.OFFBOARD: "OFFBOARD",
    FlightMode.AUTO_FOLLOW_TARGET: "FOLLOWME",
}
# The names QGroundControl's PX4 plugin shows.
QGC_NAMES: dict[FlightMode, str] = {
    FlightMode.MANUAL: "Manual",
    FlightMode.STABILIZED: "Stabilized",
    FlightMode.ALTCTL: "Altitude",
    FlightMode.POSCTL: "Position",
    FlightMode.AUTO_TAKEOFF: "Takeoff",
    FlightMode.AUTO_LOITER: "Hold",
    FlightMode.AUTO_MISSION: "Mission",
    FlightMode.AUTO_RTL: "Return",
    FlightMode.AUTO_LAND: "Land",
    FlightMode.OFFBOARD: "Offboard",
    FlightMode.AUTO_FOLLOW_TARGET: "Follow Me",
}


def main_sub(mode: FlightMode) -> tuple[int, int]:
    """(main mode, sub mode) numbers of ``mode``."""
    main, sub = _ENCODING[mode]
    return int(main), int(sub)


def encode_custom_mode(mode: FlightMode) -> int:
    """HEARTBEAT.custom_mode of ``mode``."""
    main, sub = _ENCODING[mode]
    return (int(main) << 16) | (int(sub) << 24)


def encode_base_mode(armed: bool) -> int:
    """HEARTBEAT.base_mode (PROTOCOL.md: CUSTOM_MODE_ENABLED | SAFETY_ARMED when armed)."""
    return MODE_FLAG_CUSTOM_MODE_ENABLED | (MODE_FLAG_SAFETY_ARMED if armed else 0)


def decode_main_sub(main: int, sub: int) -> FlightMode | None:
    """The FlightMode of PX4 (main, sub) numbers, or None if we have no such mode.

    As PX4 does, an AUTO sub mode of 0 is not a mode; a non-AUTO main mode
    ignores the sub mode except POSCTL's (1 = orbit, which we do not have).
    """
    if main == Px4MainMode.AUTO:
        return _DECODING.get((main, sub))
    if main == Px4MainMode.POSCTL and sub != 0:
        return None
    return _DECODING.get((main, 0))


def decode_custom_mode(custom_mode: int) -> FlightMode | None:
    """The FlightMode of a HEARTBEAT / SET_MODE custom_mode, or None."""
    return decode_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


def decode_base_mode_only(base_mode: int) -> FlightMode | None:
    """A mode asked for by base_mode flags alone (no CUSTOM_MODE_ENABLED), as PX4 maps them."""
    if base_mode & MODE_FLAG_AUTO_ENABLED:
        return FlightMode.AUTO_MISSION
    if base_mode & MODE_FLAG_GUIDED_ENABLED:
        return FlightMode.AUTO_LOITER
    if base_mode & MODE_FLAG_STABILIZE_ENABLED:
        return FlightMode.STABILIZED
    if base_mode & MODE_FLAG_MANUAL_INPUT_ENABLED:
        return FlightMode.MANUAL
    return None


def decode_set_mode(base_mode: int, custom_main: int, custom_sub: int) -> FlightMode | None:
    """DO_SET_MODE (param1 base, param2 main, param3 sub) → FlightMode, or None."""
    if base_mode & MODE_FLAG_CUSTOM_MODE_ENABLED:
        return decode_main_sub(custom_main, custom_sub)
    return decode_base_mode_only(base_mode)


def mode_name(mode: FlightMode) -> str:
    """The name pymavlink prints for ``mode``."""
    return MAVUTIL_NAMES[mode]


def mode_from_name(name: str) -> FlightMode | None:
    """FlightMode from a pymavlink name ('POSCTL', 'LOITER', …) or enum name ('AUTO_LOITER')."""
    key = name.strip().upper().replace(".", "_")
    for mode, n in MAVUTIL_NAMES.items():
        if key in (n, mode.name):
            return mode
    return None
