"""The navigator: one small class per automatic mode (PX4's navigator module).

- ``base``: the shared setpoint (:class:`NavSetpoint`), the context of one instant
  (:class:`NavContext`: estimate, time, armed/landed, home) and :class:`NavigatorMode`;
- ``navigator``: :class:`Navigator`, the state the modes share and the setpoint helpers
  (hold here, approach a goal at the cruise speed, descend);
- ``takeoff``, ``loiter`` (Hold and DO_REPOSITION), ``orbit`` (DO_ORBIT, flown in Hold),
  ``land``, ``rtl``, ``mission`` (the mission executor, with DO items and
  MISSION_ITEM_REACHED) and ``follow`` (follow-me, flying ``autopilot.follow_target``):
  one mode each.

The commander (``autopilot.commander``) says which mode is active and builds the
context; nothing here arms, chooses a mode or reads a clock. To add a mode, write a
:class:`NavigatorMode` and register it in :attr:`Navigator.modes`.
"""

from autopilot.navigator.base import NAVIGATOR_PARAMS, NavContext, NavigatorMode, NavSetpoint
from autopilot.navigator.navigator import Navigator
from autopilot.navigator.rtl import RtlStage

__all__ = ["NAVIGATOR_PARAMS", "NavContext", "NavSetpoint", "Navigator", "NavigatorMode", "RtlStage"]
