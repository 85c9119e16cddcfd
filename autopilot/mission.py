"""The mission model: items as MAVLink defines them, what we can fly, and where.

Pure: no sockets, no pymavlink. The GCS link turns MISSION_ITEM_INT /
MISSION_ITEM into :class:`MissionItem` and back; the commander flies them.
Latitude and longitude are stored as integers in degE7 (MISSION_ITEM_INT's
``x``, ``y``) whatever message carried them; ``z`` is the altitude in metres
in the item's frame (AMSL for GLOBAL frames, above home for RELATIVE_ALT
frames). Frame and command numbers are MAVLink's (common.xml), mirrored here.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mav6.geo import GeoOrigin, lla_to_ned

DEG_E7 = 1e7


class MavFrame(enum.IntEnum):
    """MAV_FRAME values a mission item may use."""

    GLOBAL = 0  # altitude AMSL
    LOCAL_NED = 1
    MISSION = 2  # no position (DO_ commands)
    GLOBAL_RELATIVE_ALT = 3  # altitude above home
    LOCAL_ENU = 4
    GLOBAL_INT = 5  # deprecated duplicate of GLOBAL
    GLOBAL_RELATIVE_ALT_INT = 6  # deprecated duplicate of GLOBAL_RELATIVE_ALT
    GLOBAL_TERRAIN_ALT = 10
    GLOBAL_TERRAIN_ALT_INT = 11


class MavCmd(enum.IntEnum):
    """MAV_CMD values we can fly in a mission."""

    NAV_WAYPOINT = 16
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    NAV_DELAY = 93  # MAVSDK's loiter_time_s: wait param1 seconds where the vehicle is
    DO_CHANGE_SPEED = 178


class MissionResult(enum.IntEnum):
    """MAV_MISSION_RESULT (MISSION_ACK.type)."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class MissionType(enum.IntEnum):
    """MAV_MISSION_TYPE."""

    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


GLOBAL_FRAMES = frozenset({MavFrame.GLOBAL, MavFrame.GLOBAL_INT})
RELATIVE_FRAMES = frozenset({MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT})
POSITION_FRAMES = GLOBAL_FRAMES | RELATIVE_FRAMES
SUPPORTED_FRAMES = POSITION_FRAMES | {MavFrame.MISSION}
SUPPORTED_COMMANDS = frozenset(MavCmd)
NAV_WITH_POSITION = frozenset({MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME, MavCmd.NAV_LAND, MavCmd.NAV_TAKEOFF})
# TAKEOFF and LAND accept lat = lon = 0 as "here", as PX4 does.
POSITION_OPTIONAL = frozenset({MavCmd.NAV_LAND, MavCmd.NAV_TAKEOFF})
MAX_MISSION_ITEMS = 500  # what we are willing to store (MISSION_COUNT above: NO_SPACE)

ALT_REL_RANGE_M = (-100.0, 2000.0)  # altitude above home we accept in an item
ALT_AMSL_RANGE_M = (-500.0, 9000.0)
SPEED_MAX_M_S = 50.0  # DO_CHANGE_SPEED above this is refused


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it.

    ``x``/``y``: latitude/longitude in degE7 (ints); ``z``: altitude in m in
    ``frame``. ``param1..4`` as the command defines (NaN = unset, as MAVLink).
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MissionType.MISSION

    @property
    def lat_deg(self) -> float:
        return self.x / DEG_E7

    @property
    def lon_deg(self) -> float:
        return self.y / DEG_E7

    @property
    def has_position(self) -> bool:
        """True when x/y/z name a place the vehicle should fly to."""
        if self.command not in NAV_WITH_POSITION:
            return False
        return not (self.command in POSITION_OPTIONAL and self.x == 0 and self.y == 0)


@dataclass(frozen=True)
class MissionIssue:
    """Why an item cannot be flown: the MISSION_ACK code and a sentence for the user."""

    code: MissionResult
    text: str


def _is_number(v: float) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def check_item(item: MissionItem) -> MissionIssue | None:
    """The first reason ``item`` cannot be flown, or None if it can."""
    name = f"mission item {item.seq}"
    try:
        cmd = MavCmd(item.command)
    except ValueError:
        return MissionIssue(MissionResult.UNSUPPORTED, f"{name}: command {item.command} is not supported")
    if item.frame not in SUPPORTED_FRAMES:
        return MissionIssue(MissionResult.UNSUPPORTED_FRAME, f"{name}: frame {item.frame} is not supported")
    label = f"{name} ({cmd.name})"

    if cmd == MavCmd.DO_CHANGE_SPEED:
        speed = item.param2
        if not _is_number(speed) or (speed != -1 and not (0 < speed <= SPEED_MAX_M_S)):
            return MissionIssue(MissionResult.INVALID_PARAM2, f"{label}: speed {speed} m/s out of (0, {SPEED_MAX_M_S}]")
        if _is_number(item.param1) and int(item.param1) in (2, 3):
            return MissionIssue(MissionResult.INVALID_PARAM1, f"{label}: climb/descent speed is not supported")
        return None
    if cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
        return None
    if cmd == MavCmd.NAV_DELAY:
        if not _is_number(item.param1) or item.param1 < 0:
            return MissionIssue(MissionResult.INVALID_PARAM1,
                                f"{label}: only a delay in seconds (>= 0) is supported, not a time of day")
        return None

    # Navigation commands with a position.
    if cmd == MavCmd.NAV_WAYPOINT:
        if not _is_number(item.param1) or item.param1 < 0:
            return MissionIssue(MissionResult.INVALID_PARAM1, f"{label}: hold time {item.param1} s must be >= 0")
        if math.isfinite(item.param2) and item.param2 < 0:
            return MissionIssue(MissionResult.INVALID_PARAM2, f"{label}: acceptance radius must be >= 0")
    if cmd == MavCmd.NAV_LOITER_TIME and (not _is_number(item.param1) or item.param1 < 0):
        return MissionIssue(MissionResult.INVALID_PARAM1, f"{label}: loiter time {item.param1} s must be >= 0")
    if item.frame not in POSITION_FRAMES:
        return MissionIssue(MissionResult.UNSUPPORTED_FRAME, f"{label}: needs a global frame, not {item.frame}")
    if item.has_position:
        if not (-90 * DEG_E7 <= item.x <= 90 * DEG_E7) or item.x == 0 and item.y == 0:
            return MissionIssue(MissionResult.INVALID_PARAM5_X, f"{label}: latitude {item.lat_deg} out of range")
        if not (-180 * DEG_E7 <= item.y <= 180 * DEG_E7):
            return MissionIssue(MissionResult.INVALID_PARAM6_Y, f"{label}: longitude {item.lon_deg} out of range")
    lo, hi = ALT_REL_RANGE_M if item.frame in RELATIVE_FRAMES else ALT_AMSL_RANGE_M
    if not _is_number(item.z) or not (lo <= item.z <= hi):
        return MissionIssue(MissionResult.INVALID_PARAM7, f"{label}: altitude {item.z} m out of [{lo:g}, {hi:g}]")
    return None


def check_mission(items: Sequence[MissionItem]) -> MissionIssue | None:
    """The first reason the mission cannot be flown, or None."""
    if len(items) > MAX_MISSION_ITEMS:
        return MissionIssue(MissionResult.NO_SPACE, f"mission has {len(items)} items, at most {MAX_MISSION_ITEMS}")
    for i, item in enumerate(items):
        if item.seq != i:
            return MissionIssue(MissionResult.INVALID_SEQUENCE, f"mission item {i} has seq {item.seq}")
        issue = check_item(item)
        if issue is not None:
            return issue
    return None


def validate_mission(items: Sequence[MissionItem]) -> list[str]:
    """Every reason the mission cannot be flown, each naming the item ([] = flyable)."""
    errors: list[str] = []
    if len(items) > MAX_MISSION_ITEMS:
        errors.append(f"mission has {len(items)} items, at most {MAX_MISSION_ITEMS}")
    for i, item in enumerate(items):
        if item.seq != i:
            errors.append(f"mission item {i} has seq {item.seq}")
        issue = check_item(item)
        if issue is not None:
            errors.append(issue.text)
    return errors


def item_alt_amsl_m(item: MissionItem, home_alt_amsl_m: float) -> float:
    """The item's altitude above mean sea level (m)."""
    if item.frame in RELATIVE_FRAMES:
        return home_alt_amsl_m + item.z
    return float(item.z)


def item_alt_rel_m(item: MissionItem, home_alt_amsl_m: float) -> float:
    """The item's altitude above home (m)."""
    return item_alt_amsl_m(item, home_alt_amsl_m) - home_alt_amsl_m


def item_pos_ned_m(item: MissionItem, home: GeoOrigin) -> np.ndarray:
    """The item's position in the local NED about ``home``, shape (3,), m.

    Raises ValueError for an item without a position (DO_ commands, RTL, or
    TAKEOFF/LAND with lat = lon = 0 meaning "here": use the vehicle's own
    north/east then, with :func:`item_alt_rel_m` for the height)."""
    if not item.has_position:
        raise ValueError(f"mission item {item.seq} has no position")
    return lla_to_ned(home, item.lat_deg, item.lon_deg, item_alt_amsl_m(item, home.alt_m))


def deg_to_e7(deg: float) -> int:
    """Degrees → degE7 integer (rounded), as MISSION_ITEM_INT carries them."""
    return int(round(deg * DEG_E7))
