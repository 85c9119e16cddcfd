"""AUTO_LAND: descend over where the vehicle is at MPC_LAND_SPEED until the land detector sees it down."""

from __future__ import annotations

from autopilot.navigator.base import NavContext, NavigatorMode
from autopilot.vehicle_status import FlightMode


class Land(NavigatorMode):
    mode = FlightMode.AUTO_LAND

    def on_active(self, ctx: NavContext) -> FlightMode | None:
        self.nav.descend(ctx)
        return None
