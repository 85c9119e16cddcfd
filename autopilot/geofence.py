"""Geofence and rally points: the plans of MISSION_TYPE_FENCE and MISSION_TYPE_RALLY (issue 18).

Pure: no sockets, no pymavlink. Items are :class:`autopilot.mission.MissionItem`
as uploaded (lat/lon degE7). The commander checks the estimate against the
fence each tick (GF_ACTION on a breach) and RTL flies to the closest of home
and the rally points, as PX4's RTL_TYPE 0.

Fence items (common.xml):

* NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION: ``param1`` vertices in a
  row form one polygon (``param2`` is an inclusion group); at least 3, and its
  edges must not cross each other;
* NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION: centre, ``param1`` radius > 0 m;
* NAV_FENCE_RETURN_POINT: kept and downloaded back (PX4's multicopter does not
  fly to it either).

Semantics, as MAVLink defines them: inclusion areas of one group are a
union and the groups an intersection (the vehicle must be inside at least
one area of every inclusion group); it must be outside every exclusion area.
Altitude limits stay with GF_MAX_VER_DIST.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autopilot.mission import MavFrame, MissionItem, MissionResult
from mav6.geo import GeoOrigin, lla_to_ned


class FenceCmd(enum.IntEnum):
    RETURN_POINT = 5000
    POLYGON_INCLUSION = 5001
    POLYGON_EXCLUSION = 5002
    CIRCLE_INCLUSION = 5003
    CIRCLE_EXCLUSION = 5004


RALLY_POINT = 5100
GLOBAL_FRAMES = frozenset({MavFrame.GLOBAL, MavFrame.GLOBAL_INT, MavFrame.GLOBAL_RELATIVE_ALT,
                           MavFrame.GLOBAL_RELATIVE_ALT_INT})
MAX_FENCE_ITEMS = 500


@dataclass(frozen=True)
class PlanIssue:
    code: MissionResult
    text: str  # one sentence for the STATUSTEXT


def _ne(items: Sequence[MissionItem]) -> np.ndarray:
    """(n, 2) north/east metres of the items about the first (a local projection: fences are small)."""
    lat0 = items[0].lat_deg
    k = math.radians(1.0) * 6_371_000.0
    return np.array([[(it.lat_deg - lat0) * k, (it.lon_deg - items[0].lon_deg) * k * math.cos(math.radians(lat0))]
                     for it in items])


def _segments_cross(p1, p2, p3, p4) -> bool:
    def orient(a, b, c) -> float:
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    d1, d2 = orient(p3, p4, p1), orient(p3, p4, p2)
    d3, d4 = orient(p1, p2, p3), orient(p1, p2, p4)
    return ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and 0 not in (d1, d2, d3, d4)


def self_crossing(vertices_ne: np.ndarray) -> bool:
    """Do two non-adjacent edges of the closed polygon cross?"""
    n = len(vertices_ne)
    edges = [(vertices_ne[i], vertices_ne[(i + 1) % n]) for i in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # adjacent edges share a vertex
            if _segments_cross(*edges[i], *edges[j]):
                return True
    return False


def check_fence(items: Sequence[MissionItem]) -> PlanIssue | None:
    """None when the fence plan is one this vehicle can honour, else the MISSION_ACK error and why."""
    if len(items) > MAX_FENCE_ITEMS:
        return PlanIssue(MissionResult.NO_SPACE, f"Fence: at most {MAX_FENCE_ITEMS} items")
    i = 0
    while i < len(items):
        it = items[i]
        if it.command not in tuple(FenceCmd):
            return PlanIssue(MissionResult.UNSUPPORTED, f"Fence: item {i} ({it.command}) is not a fence item")
        if it.frame not in GLOBAL_FRAMES:
            return PlanIssue(MissionResult.UNSUPPORTED_FRAME, f"Fence: item {i} frame {it.frame} is not global")
        if it.command in (FenceCmd.POLYGON_INCLUSION, FenceCmd.POLYGON_EXCLUSION):
            count = it.param1
            if not (math.isfinite(count) and count == int(count) and count >= 3):
                return PlanIssue(MissionResult.INVALID_PARAM1,
                                 f"Fence: polygon at item {i} has {count:g} vertices (min 3)")
            n = int(count)
            poly = items[i:i + n]
            if len(poly) < n or any(p.command != it.command or p.param1 != count for p in poly):
                return PlanIssue(MissionResult.INVALID_PARAM1,
                                 f"Fence: polygon at item {i} lacks some of its {n} vertices")
            if self_crossing(_ne(poly)):
                return PlanIssue(MissionResult.INVALID, f"Fence: polygon at item {i} crosses itself")
            i += n
            continue
        if it.command in (FenceCmd.CIRCLE_INCLUSION, FenceCmd.CIRCLE_EXCLUSION) \
                and not (math.isfinite(it.param1) and it.param1 > 0):
            return PlanIssue(MissionResult.INVALID_PARAM1, f"Fence: circle at item {i} has radius {it.param1:g}")
        i += 1
    return None


def check_rally(items: Sequence[MissionItem]) -> PlanIssue | None:
    for i, it in enumerate(items):
        if it.command != RALLY_POINT:
            return PlanIssue(MissionResult.UNSUPPORTED, f"Rally: item {i} is not a rally point")
        if it.frame not in GLOBAL_FRAMES:
            return PlanIssue(MissionResult.UNSUPPORTED_FRAME, f"Rally: item {i} frame {it.frame} is not global")
    return None


@dataclass(frozen=True)
class _Area:
    inclusion: bool
    group: int
    polygon_ne: np.ndarray | None  # (n, 2) in the local NED frame
    centre_ne: np.ndarray | None
    radius_m: float

    def contains(self, ne: np.ndarray) -> bool:
        if self.polygon_ne is None:
            return float(np.hypot(*(ne - self.centre_ne))) <= self.radius_m
        x, y = ne
        inside = False
        pts = self.polygon_ne
        for k in range(len(pts)):
            (x1, y1), (x2, y2) = pts[k], pts[(k + 1) % len(pts)]
            if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
                inside = not inside
        return inside


class Geofence:
    """The uploaded fence in the local NED frame of ``origin``."""

    def __init__(self, items: Sequence[MissionItem], origin: GeoOrigin) -> None:
        self.areas: list[_Area] = []
        i = 0
        while i < len(items):
            it = items[i]
            if it.command in (FenceCmd.POLYGON_INCLUSION, FenceCmd.POLYGON_EXCLUSION):
                n = int(it.param1)
                pts = np.array([lla_to_ned(origin, p.lat_deg, p.lon_deg, origin.alt_m)[:2] for p in items[i:i + n]])
                self.areas.append(_Area(it.command == FenceCmd.POLYGON_INCLUSION, int(it.param2), pts, None, 0.0))
                i += n
                continue
            if it.command in (FenceCmd.CIRCLE_INCLUSION, FenceCmd.CIRCLE_EXCLUSION):
                c = lla_to_ned(origin, it.lat_deg, it.lon_deg, origin.alt_m)[:2]
                self.areas.append(_Area(it.command == FenceCmd.CIRCLE_INCLUSION, int(it.param2), None, c,
                                        float(it.param1)))
            i += 1

    def breached(self, pos_ned_m) -> bool:
        ne = np.asarray(pos_ned_m, dtype=float)[:2]
        groups: dict[int, bool] = {}
        for a in self.areas:
            if a.inclusion:
                groups[a.group] = groups.get(a.group, False) or a.contains(ne)
            elif a.contains(ne):
                return True
        return not all(groups.values())

    def contains_point(self, pos_ned_m) -> bool:
        return not self.breached(pos_ned_m)


__all__ = ["RALLY_POINT", "FenceCmd", "Geofence", "PlanIssue", "check_fence", "check_rally", "self_crossing"]
