"""Failsafes: which condition fired and what to do, PX4's parameters and semantics.

Pure: the commander fills a :class:`FailsafeInputs` each tick and applies the
:class:`Trigger` s that come back (a STATUSTEXT and an action). Each
condition fires once when it starts and re-arms when it clears, so an
action is never re-issued every tick, and a pilot can take over afterwards.

- ground-station link lost (no GCS HEARTBEAT for COM_DL_LOSS_T): NAV_DLL_ACT
  0 none, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm (= terminate in the air);
- offboard setpoints lost (in OFFBOARD, for COM_OF_LOSS_T): COM_OBL_RC_ACT
  0-2 hold (no sticks), 3 return, 4 land, 5 hold, 6 terminate, 7 disarm;
- RC overrides lost (COM_RC_LOSS_T): semi/manual axes back to auto, then
  NAV_RCL_ACT as NAV_DLL_ACT (handled in the commander with the sticks);
- position estimate lost (GPS): hold attitude and altitude, land;
- battery below BAT_LOW_THR: warn; below BAT_CRIT_THR: COM_LOW_BAT_ACT 2 land,
  3 return; below BAT_EMERGEN_THR: land (for 2 and 3);
- geofence, GF_MAX_HOR_DIST / GF_MAX_VER_DIST from home (0 = no limit), or
  outside the uploaded fence (polygons and circles, ``autopilot.geofence``):
  GF_ACTION 1 warn, 2 hold, 3 return, 4 terminate (motors off), 5 land.

Link timeouts count wall-clock time (a ground station's packets arrive on
the wall clock); the others act on the simulated state.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from autopilot.params import ParamDef
from autopilot.vehicle_status import FlightMode, Severity
from mav6.records import record

# PX4's failsafe action enum (NAV_RCL_ACT, NAV_DLL_ACT): 4 is not one of its values.
PX4_FAILSAFE_ACTIONS = (0, 1, 2, 3, 5, 6)


def _int(name: str, default: int, lo: int, hi: int, unit: str, text: str, values=None, why: str = "") -> ParamDef:
    return ParamDef(name, default, lo, hi, unit, text, "int", values, None, why)


# PX4's names, numbering and ranges. Ground stations read them too: autopilot.gcs.px4_params lists them.
NAV_RCL_ACT = _int("NAV_RCL_ACT", 1, 0, 6, "",
                   "Action on RC loss in flight: 0 axes to auto only, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm",
                   PX4_FAILSAFE_ACTIONS, "4 is not one of PX4's actions")
DATALINK_PARAMS: tuple[ParamDef, ...] = (
    _int("NAV_DLL_ACT", 0, 0, 6, "",
         "Action on ground-station link loss: 0 none, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm",
         PX4_FAILSAFE_ACTIONS, "4 is not one of PX4's actions"),
    _int("COM_DL_LOSS_T", 10, 5, 300, "s", "Ground-station link (heartbeat) loss timeout"),
    ParamDef("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "Offboard setpoint loss timeout"),
    _int("COM_OBL_RC_ACT", 5, 0, 7, "",
         "Action on offboard loss: 0-2 (position, altitude, manual: no sticks, so) hold, 3 return, 4 land, "
         "5 hold, 6 terminate, 7 disarm"),
)
GEOFENCE_PARAMS: tuple[ParamDef, ...] = (
    _int("GF_ACTION", 1, 0, 5, "",
         "Geofence breach action: 0 none, 1 warning, 2 hold, 3 return, 4 terminate (motors off), 5 land"),
    ParamDef("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "m", "Maximum horizontal distance from home: 0 = no limit"),
    ParamDef("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "m", "Maximum altitude above home: 0 = no limit"),
)
BATTERY_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("BAT_LOW_THR", 0.15, 0.12, 0.5, "", "Low battery: remaining fraction that warns"),
    ParamDef("BAT_CRIT_THR", 0.07, 0.05, 0.5, "", "Critical battery: remaining fraction that triggers COM_LOW_BAT_ACT"),
    ParamDef("BAT_EMERGEN_THR", 0.05, 0.03, 0.5, "", "Emergency battery: remaining fraction that lands at once"),
    _int("COM_LOW_BAT_ACT", 0, 0, 3, "",
         "Low battery action: 0 warning, 2 land at critical, 3 return at critical and land at emergency",
         (0, 2, 3), "1 is not one of PX4's actions"),
)
FAILSAFE_PARAMS: tuple[ParamDef, ...] = (NAV_RCL_ACT, *DATALINK_PARAMS, *GEOFENCE_PARAMS, *BATTERY_PARAMS)


class Action(enum.Enum):
    WARN = "warn"
    HOLD = "hold"
    RETURN = "return"
    LAND = "land"
    LAND_BLIND = "land without position"  # GPS lost: level attitude, hold altitude rate, descend
    TERMINATE = "terminate"


@record
class FailsafeInputs:
    armed: bool
    flying: bool
    mode: FlightMode
    now_wall_s: float
    gcs_heartbeat_wall_s: float  # -inf when never heard
    offboard_setpoint_wall_s: float  # -inf when never received
    position_ok: bool
    battery_remaining: float  # [0, 1], NaN unknown
    dist_from_home_m: float
    alt_above_home_m: float
    fence_breached: bool = False  # outside the uploaded fence (autopilot.geofence)


@dataclass(frozen=True)
class Trigger:
    name: str
    action: Action
    text: str
    severity: Severity = Severity.CRITICAL


# PX4's numbering. 6 (disarm / lockdown) in the air stops the motors: the same as terminate here.
_DLL_ACTIONS = {1: Action.HOLD, 2: Action.RETURN, 3: Action.LAND, 5: Action.TERMINATE, 6: Action.TERMINATE}
RCL_ACTIONS = _DLL_ACTIONS  # NAV_RCL_ACT has NAV_DLL_ACT's values (applied in the commander, with the sticks)
# 0-2 are PX4's pilot modes (position, altitude, manual); the sticks travel on the ground-station link, so
# without them PX4's fallback applies: hold.
_OBL_ACTIONS = {0: Action.HOLD, 1: Action.HOLD, 2: Action.HOLD, 3: Action.RETURN, 4: Action.LAND,
                5: Action.HOLD, 6: Action.TERMINATE, 7: Action.TERMINATE}
_OFFBOARD = FlightMode.OFFBOARD  # (compared with ``is``, per tick: autopilot.commander says why)
_GF_ACTIONS = {1: Action.WARN, 2: Action.HOLD, 3: Action.RETURN, 4: Action.TERMINATE, 5: Action.LAND}


class Failsafes:
    def __init__(self) -> None:
        self._active: set[str] = set()
        self.fired: list[str] = []  # every trigger's name, in order (a campaign's record of what fired)

    def _edge(self, name: str, condition: bool) -> bool:
        """True once when ``condition`` starts holding; re-armed when it stops."""
        if not condition:
            self._active.discard(name)
            return False
        if name in self._active:
            return False
        self._active.add(name)
        return True

    def active(self, name: str) -> bool:
        return name in self._active

    def clear(self, name: str) -> None:
        """Re-arm a condition (e.g. after a new fence is uploaded)."""
        self._active.discard(name)

    def update(self, x: FailsafeInputs, p) -> list[Trigger]:
        """Conditions that started this tick (``p``: the parameter registry, or its ``table``)."""
        out: list[Trigger] = []
        airborne = x.armed and x.flying
        # the conditions first: most ticks none holds and none was active, and then nothing is to do
        lost = airborne and math.isfinite(x.gcs_heartbeat_wall_s) \
            and x.now_wall_s - x.gcs_heartbeat_wall_s > p["COM_DL_LOSS_T"]
        of_lost = airborne and x.mode is _OFFBOARD \
            and x.now_wall_s - x.offboard_setpoint_wall_s > p["COM_OF_LOSS_T"]
        pos_lost = airborne and not x.position_ok
        r = x.battery_remaining
        battery = math.isfinite(r) and x.armed  # (the battery's edges are judged only then)
        bat_low = battery and r < p["BAT_LOW_THR"]
        bat_crit = battery and r < p["BAT_CRIT_THR"]
        bat_emerg = battery and r < p["BAT_EMERGEN_THR"]
        gf = int(p["GF_ACTION"])
        h_max, v_max = p["GF_MAX_HOR_DIST"], p["GF_MAX_VER_DIST"]
        breach = airborne and gf != 0 and ((h_max > 0 and x.dist_from_home_m > h_max)
                                           or (v_max > 0 and x.alt_above_home_m > v_max) or x.fence_breached)
        if not (self._active or lost or of_lost or pos_lost or bat_low or bat_crit or bat_emerg or breach):
            return out

        dll = p["NAV_DLL_ACT"]
        if self._edge("gcs", lost) and dll in _DLL_ACTIONS:
            out.append(Trigger("gcs", _DLL_ACTIONS[int(dll)], "Failsafe: ground station link lost"))

        if self._edge("offboard", of_lost):
            out.append(Trigger("offboard", _OBL_ACTIONS.get(int(p["COM_OBL_RC_ACT"]), Action.HOLD),
                               "Failsafe: offboard setpoints lost"))

        if self._edge("position", pos_lost):
            out.append(Trigger("position", Action.LAND_BLIND, "Failsafe: position lost, landing"))

        if battery:
            act = int(p["COM_LOW_BAT_ACT"])
            if self._edge("bat_low", bat_low):
                out.append(Trigger("bat_low", Action.WARN, f"Low battery: {100 * r:.0f}% left", Severity.WARNING))
            if self._edge("bat_crit", bat_crit):
                action = {2: Action.LAND, 3: Action.RETURN}.get(act, Action.WARN)
                out.append(Trigger("bat_crit", action if airborne else Action.WARN,
                                   f"Critical battery: {100 * r:.0f}% left"))
            if self._edge("bat_emerg", bat_emerg):
                action = Action.LAND if act in (2, 3) else Action.WARN
                out.append(Trigger("bat_emerg", action if airborne else Action.WARN,
                                   f"Emergency battery: {100 * r:.0f}% left", Severity.EMERGENCY))

        if self._edge("geofence", breach) and gf in _GF_ACTIONS:
            out.append(Trigger("geofence", _GF_ACTIONS[gf], "Geofence breached"))
        if out:
            self.fired.extend(t.name for t in out)
        return out
