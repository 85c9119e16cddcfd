"""The MAVLink mission protocol (upload, download, clear, set current).

Upload: MISSION_COUNT → we request each item (MISSION_REQUEST_INT; MISSION_REQUEST
once the client answers with float MISSION_ITEMs) → MISSION_ACK. An item we
cannot fly ends the upload with a MISSION_ACK error and leaves the old mission
in place; so does a timeout or a new MISSION_COUNT (which restarts the
upload). Items are re-requested after ``ITEM_TIMEOUT_S`` of silence, at most
``MAX_RETRIES`` times. Download is stateless: MISSION_REQUEST_LIST → COUNT,
then each requested item. Fence and rally plans (MISSION_TYPE_FENCE /
_RALLY) travel the same way, validated by ``autopilot.geofence`` (a polygon
of fewer than 3 vertices or crossing itself is refused with its MISSION_ACK
error and reason); the vehicle keeps each plan apart from the mission.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.interface import Severity, VehicleInterface
from autopilot.gcs.transport import Address
from autopilot.geofence import check_fence, check_rally
from autopilot.mission import (
    MAX_MISSION_ITEMS,
    MissionItem,
    MissionResult,
    MissionType,
    check_item,
    check_mission,
    deg_to_e7,
)

M = mavlink
ITEM_TIMEOUT_S = 0.5  # wall clock: re-request an item after this silence
MAX_RETRIES = 5  # then the upload is cancelled


@dataclass
class _Upload:
    client: Address
    client_sys: int
    client_comp: int
    count: int
    mission_type: int
    items: list[MissionItem] = field(default_factory=list)
    use_int: bool = True
    last_activity_wall_s: float = 0.0
    retries: int = 0

    @property
    def next_seq(self) -> int:
        return len(self.items)


def item_from_int(msg: mavlink.MAVLink_message) -> MissionItem:
    return MissionItem(
        seq=msg.seq, frame=msg.frame, command=msg.command, current=msg.current, autocontinue=msg.autocontinue,
        param1=msg.param1, param2=msg.param2, param3=msg.param3, param4=msg.param4,
        x=int(msg.x), y=int(msg.y), z=msg.z, mission_type=msg.mission_type)


def item_from_float(msg: mavlink.MAVLink_message) -> MissionItem:
    """MISSION_ITEM: lat/lon in degrees as floats → degE7 (NaN → 0)."""
    def e7(v: float) -> int:
        return deg_to_e7(v) if math.isfinite(v) else 0

    return MissionItem(
        seq=msg.seq, frame=msg.frame, command=msg.command, current=msg.current, autocontinue=msg.autocontinue,
        param1=msg.param1, param2=msg.param2, param3=msg.param3, param4=msg.param4,
        x=e7(msg.x), y=e7(msg.y), z=msg.z, mission_type=msg.mission_type)


class MissionServer:
    """Mission protocol of one link, over the vehicle's mission storage."""

    def __init__(
        self,
        mav: mavlink.MAVLink,
        vehicle: VehicleInterface,
        send: Callable[[mavlink.MAVLink_message, Address | None], None],
        statustext: Callable[[Severity, str], None],
    ) -> None:
        self._mav = mav
        self._vehicle = vehicle
        self._send = send
        self._statustext = statustext
        self._upload: _Upload | None = None

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    def _ack(self, to: Address, sys: int, comp: int, result: int, mission_type: int) -> None:
        self._send(self._mav.mission_ack_encode(sys, comp, int(result), mission_type), to)

    # --- upload -----------------------------------------------------------------
    def handle_count(self, msg: mavlink.MAVLink_message, sender: Address, now_wall_s: float) -> None:
        sys, comp, mtype = msg.get_srcSystem(), msg.get_srcComponent(), msg.mission_type
        self._upload = None  # a new COUNT abandons any upload in progress (old mission kept)
        if mtype not in (MissionType.MISSION, MissionType.FENCE, MissionType.RALLY):
            self._statustext(Severity.WARNING, f"Mission type {mtype} is not supported")
            self._ack(sender, sys, comp, MissionResult.UNSUPPORTED, mtype)
            return
        if msg.count > MAX_MISSION_ITEMS:
            self._statustext(Severity.WARNING, f"Mission of {msg.count} items refused: at most {MAX_MISSION_ITEMS}")
            self._ack(sender, sys, comp, MissionResult.NO_SPACE, mtype)
            return
        if msg.count == 0:
            self._finish(_Upload(sender, sys, comp, 0, mtype))
            return
        self._upload = _Upload(sender, sys, comp, msg.count, mtype, last_activity_wall_s=now_wall_s)
        self._request_next()

    def _request_next(self) -> None:
        up = self._upload
        assert up is not None
        if up.use_int:
            m = self._mav.mission_request_int_encode(up.client_sys, up.client_comp, up.next_seq, up.mission_type)
        else:
            m = self._mav.mission_request_encode(up.client_sys, up.client_comp, up.next_seq, up.mission_type)
        self._send(m, up.client)

    def handle_item(self, msg: mavlink.MAVLink_message, sender: Address, now_wall_s: float, is_int: bool) -> None:
        up = self._upload
        if up is None or msg.mission_type != up.mission_type or msg.get_srcSystem() != up.client_sys:
            return  # not part of an upload we run
        up.last_activity_wall_s = now_wall_s
        up.retries = 0
        if not is_int:
            up.use_int = False  # the client speaks float MISSION_ITEM: ask it that way
        if msg.seq != up.next_seq:
            self._request_next()  # duplicate or out of order: ask again for the one we need
            return
        item = item_from_int(msg) if is_int else item_from_float(msg)
        issue = check_item(item) if up.mission_type == MissionType.MISSION else None
        if issue is not None:
            self._upload = None
            self._statustext(Severity.WARNING, f"Mission refused: {issue.text}")
            self._ack(up.client, up.client_sys, up.client_comp, issue.code, up.mission_type)
            return
        up.items.append(item)
        if up.next_seq < up.count:
            self._request_next()
        else:
            self._upload = None
            self._finish(up)

    def _finish(self, up: _Upload) -> None:
        if up.mission_type != MissionType.MISSION:
            plan_issue = (check_fence if up.mission_type == MissionType.FENCE else check_rally)(up.items)
            if plan_issue is not None:
                self._statustext(Severity.WARNING, plan_issue.text)
                self._ack(up.client, up.client_sys, up.client_comp, plan_issue.code, up.mission_type)
                return
            outcome = self._vehicle.replace_plan(up.mission_type, list(up.items))
            result = MissionResult.ACCEPTED if outcome.accepted else MissionResult.DENIED
            if not outcome.accepted:
                self._statustext(outcome.severity, outcome.reason or "Plan refused by the vehicle")
            self._ack(up.client, up.client_sys, up.client_comp, result, up.mission_type)
            return
        issue = check_mission(up.items)
        if issue is not None:
            self._statustext(Severity.WARNING, f"Mission refused: {issue.text}")
            self._ack(up.client, up.client_sys, up.client_comp, issue.code, up.mission_type)
            return
        outcome = self._vehicle.replace_mission(list(up.items))
        if not outcome.accepted:
            self._statustext(outcome.severity, outcome.reason or "Mission refused by the vehicle")
            self._ack(up.client, up.client_sys, up.client_comp, MissionResult.DENIED, up.mission_type)
            return
        self._ack(up.client, up.client_sys, up.client_comp, MissionResult.ACCEPTED, up.mission_type)

    def handle_ack(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        up = self._upload
        if up is not None and msg.get_srcSystem() == up.client_sys and msg.mission_type == up.mission_type:
            self._upload = None  # the client cancelled (or gave up) its upload: old mission kept

    def next_timeout_wall_s(self) -> float:
        """When :meth:`tick` next has to act (an upload's item timeout; inf: none in progress)."""
        return math.inf if self._upload is None else self._upload.last_activity_wall_s + ITEM_TIMEOUT_S

    def tick(self, now_wall_s: float) -> None:
        up = self._upload
        if up is None or now_wall_s - up.last_activity_wall_s < ITEM_TIMEOUT_S:
            return
        if up.retries >= MAX_RETRIES:
            self._upload = None
            self._statustext(Severity.WARNING, f"Mission upload timed out at item {up.next_seq}: old mission kept")
            self._ack(up.client, up.client_sys, up.client_comp, MissionResult.OPERATION_CANCELLED, up.mission_type)
            return
        up.retries += 1
        up.last_activity_wall_s = now_wall_s
        self._request_next()

    # --- download -----------------------------------------------------------------
    def handle_request_list(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        mtype = msg.mission_type
        if mtype == MissionType.MISSION:
            count = len(self._vehicle.mission_items())
        elif mtype in (MissionType.FENCE, MissionType.RALLY):
            count = len(self._vehicle.plan_items(mtype))
        else:
            self._ack(sender, msg.get_srcSystem(), msg.get_srcComponent(), MissionResult.UNSUPPORTED, mtype)
            return
        self._send(self._mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), count, mtype), sender)

    def handle_request(self, msg: mavlink.MAVLink_message, sender: Address, is_int: bool) -> None:
        sys, comp, mtype = msg.get_srcSystem(), msg.get_srcComponent(), msg.mission_type
        if self._upload is not None and mtype == self._upload.mission_type:
            return  # a request while we are the receiver makes no sense: ignore
        if mtype == MissionType.MISSION:
            items = self._vehicle.mission_items()
        else:
            items = self._vehicle.plan_items(mtype) if mtype in (MissionType.FENCE, MissionType.RALLY) else []
        if not 0 <= msg.seq < len(items):
            self._ack(sender, sys, comp, MissionResult.INVALID_SEQUENCE, mtype)
            return
        it = items[msg.seq]
        current = 1 if mtype == MissionType.MISSION and it.seq == self._vehicle.mission_current() else 0
        if is_int:
            m = self._mav.mission_item_int_encode(
                sys, comp, it.seq, it.frame, it.command, current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, mtype)
        else:
            m = self._mav.mission_item_encode(
                sys, comp, it.seq, it.frame, it.command, current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.lat_deg, it.lon_deg, it.z, mtype)
        self._send(m, sender)

    # --- clear / set current ----------------------------------------------------------
    def handle_clear_all(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        sys, comp, mtype = msg.get_srcSystem(), msg.get_srcComponent(), msg.mission_type
        result = MissionResult.ACCEPTED
        if mtype in (MissionType.MISSION, MissionType.ALL):
            self._upload = None
            outcome = self._vehicle.replace_mission([])
            if not outcome.accepted:
                self._statustext(outcome.severity, outcome.reason or "Mission clear refused by the vehicle")
                result = MissionResult.DENIED
        for plan in (MissionType.FENCE, MissionType.RALLY):
            if mtype in (plan, MissionType.ALL):
                self._upload = None
                if not self._vehicle.replace_plan(plan, []).accepted:
                    result = MissionResult.DENIED
        self._ack(sender, sys, comp, result, mtype)

    def handle_set_current(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        outcome = self._vehicle.set_mission_current(msg.seq)
        if not outcome.accepted:
            self._statustext(outcome.severity, outcome.reason or f"Mission item {msg.seq} cannot be made current")
        # MISSION_CURRENT follows from the link's change detection (or the 1 Hz stream).
