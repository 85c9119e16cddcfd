"""AUTO_MISSION: the mission executor (PX4's navigator Mission), item by item.

Each item is begun once (its goal set), approached, and when done reported
with MISSION_ITEM_REACHED; the next item becomes current (MISSION_CURRENT).
DO_CHANGE_SPEED acts and is done at once; NAV_RETURN_TO_LAUNCH is done at
once and hands over to RTL; NAV_LAND flies over its point at the current
height, descends, and is done at touchdown; a waypoint (param1 hold, param2
acceptance radius), NAV_LOITER_TIME and NAV_DELAY hold param1 seconds once
there. After the last item the vehicle holds at its target.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from autopilot.mission import MavCmd, MissionItem, item_alt_amsl_m
from autopilot.navigator.base import NavContext, NavigatorMode
from autopilot.vehicle_status import FlightMode, MissionCurrentChangedEvent, MissionItemReachedEvent
from mav6.geo import lla_to_ned

_DONE_AT_ONCE = frozenset({MavCmd.DO_CHANGE_SPEED, MavCmd.NAV_RETURN_TO_LAUNCH})
_HOLDS = frozenset({MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME, MavCmd.NAV_DELAY})  # param1: seconds there
_HEADING_ITEMS = frozenset({MavCmd.NAV_WAYPOINT, MavCmd.NAV_TAKEOFF})  # param4: yaw, degrees


class MissionExecutor(NavigatorMode):
    mode = FlightMode.AUTO_MISSION

    def __init__(self, nav) -> None:
        super().__init__(nav)
        self.items: list[MissionItem] = []
        self.seq = 0  # the current item
        self.finished = False
        self._item_active = False  # the current item has been begun
        self._hold_since_us: int | None = None  # when the vehicle first was at the current item

    # --- the mission and its current item -----------------------------------------------
    def replace(self, items: Sequence[MissionItem]) -> None:
        """A new mission (PX4 accepts one in flight too): it starts from item 0, announced."""
        self.items = list(items)
        self.seq = -1  # so the restart announces item 0
        self.restart(0)

    def restart(self, seq: int) -> None:
        """Make ``seq`` current, not yet begun (MISSION_CURRENT when it changes)."""
        self.finished = False
        self._item_active = False
        self._hold_since_us = None
        self.nav.goal = None
        if seq != self.seq:
            self.seq = seq
            self.nav.emit(MissionCurrentChangedEvent(seq))

    # --- flying it -------------------------------------------------------------------
    def on_active(self, ctx: NavContext) -> FlightMode | None:
        """Fly the current item; report it reached and move on."""
        if not ctx.armed or ctx.origin is None:
            return None
        nav = self.nav
        if self.finished or self.seq >= len(self.items):
            nav.approach_step(ctx)  # finished: hold at the last target (each item is reported once)
            return None
        item = self.items[self.seq]
        if not self._item_active:
            self._begin_item(ctx, item)
            self._item_active = True
        nav.approach_step(ctx)
        if item.command == MavCmd.NAV_LAND:
            if nav.goal is not None and not ctx.landed:
                self._land_step(ctx)
        elif self._arrived(ctx, item) and self._hold_since_us is None:
            self._hold_since_us = ctx.time_us
        if not self._item_done(ctx, item):
            return None
        nav.emit(MissionItemReachedEvent(self.seq))
        self._item_active = False
        self._hold_since_us = None
        if item.command == MavCmd.NAV_RETURN_TO_LAUNCH:
            return FlightMode.AUTO_RTL
        if self.seq + 1 < len(self.items):
            self.seq += 1
            nav.emit(MissionCurrentChangedEvent(self.seq))
        else:
            self.finished = True
            nav.say("Mission finished")
        return None

    def item_target(self, ctx: NavContext, item: MissionItem) -> np.ndarray:
        """The item's NED position; an item without lat/lon means "here" at its altitude."""
        origin = ctx.origin
        home_alt = ctx.home.alt_amsl_m if ctx.home is not None else origin.alt_m
        alt = item_alt_amsl_m(item, home_alt)
        here = ctx.pos()
        if item.has_position:
            return lla_to_ned(origin, item.lat_deg, item.lon_deg, alt)
        down = origin.alt_m - alt
        return np.array([here[0], here[1], down])

    def _begin_item(self, ctx: NavContext, item: MissionItem) -> None:
        nav = self.nav
        cmd = item.command
        nav.landing = False
        if cmd == MavCmd.DO_CHANGE_SPEED:
            speed = item.param2
            nav.cruise_speed_m_s = math.nan if speed == -1 else float(speed)
            return
        if cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
            return
        if cmd == MavCmd.NAV_DELAY:  # wait where the vehicle is going (MAVSDK's loiter_time_s)
            nav.goal = (nav.sp.pos_ned_m.copy(), nav.sp.yaw_rad) if nav.goal is None else nav.goal
            return
        target = self.item_target(ctx, item)
        if cmd == MavCmd.NAV_TAKEOFF:
            here = ctx.pos()
            target[:2] = here[:2]
            if not ctx.landed:  # PX4: a takeoff item flown in the air is reached at once
                target = here
        if cmd == MavCmd.NAV_LAND:
            target[2] = ctx.pos()[2]  # fly there at this height first, then descend
        # A first waypoint flown from the ground needs no implicit takeoff: Table I
        # closes the altitude loop first, so the vehicle climbs before it moves.
        yaw = math.radians(item.param4) if cmd in _HEADING_ITEMS and math.isfinite(item.param4) \
            else nav.sp.yaw_rad
        nav.goal = (target, yaw)

    def _land_step(self, ctx: NavContext) -> None:
        """A NAV_LAND item: once over its point (or already descending), descend where the setpoint is."""
        nav = self.nav
        target = nav.goal[0]
        if nav.landing or ctx.reached(np.array([target[0], target[1], ctx.pos()[2]])):
            nav.descend(ctx)
            nav.goal = (nav.sp.pos_ned_m.copy(), nav.sp.yaw_rad)

    def _arrived(self, ctx: NavContext, item: MissionItem) -> bool:
        """Is the vehicle at a position item's goal (within its acceptance radius and NAV_ALT_TOL)?"""
        cmd = item.command
        if cmd in _DONE_AT_ONCE or cmd == MavCmd.NAV_LAND or self.nav.goal is None:
            return False
        target = self.nav.goal[0]
        radius = item.param2 if cmd == MavCmd.NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 > 0 \
            else ctx.params["NAV_ACC_RAD"]
        p = ctx.pos()
        return bool(np.hypot(*(p[:2] - target[:2])) < radius
                    and abs(p[2] - target[2]) < ctx.params["NAV_ALT_TOL"])

    def _item_done(self, ctx: NavContext, item: MissionItem) -> bool:
        """Is the current item done? A check only: it changes nothing."""
        cmd = item.command
        if cmd in _DONE_AT_ONCE:
            return True
        if self.nav.goal is None:
            return False
        if cmd == MavCmd.NAV_LAND:
            return ctx.landed
        if not self._arrived(ctx, item) or self._hold_since_us is None:
            return False
        hold_s = item.param1 if cmd in _HOLDS else 0.0
        return ctx.time_us - self._hold_since_us >= hold_s * 1e6
