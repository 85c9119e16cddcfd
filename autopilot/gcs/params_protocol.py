"""The MAVLink parameter protocol over the one ParamRegistry.

Bytewise encoding (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, as PX4):
an INT32 travels as its own four bytes in the float field. Every PARAM_SET
of a known name is answered by PARAM_VALUE, carrying the old value when
refused (wrong type, NaN, out of range); an unknown name is ignored (a
STATUSTEXT says so) and never creates a parameter. PARAM_REQUEST_LIST is
answered paced: a token bucket limits the burst per tick and the rate.

Limit: pymavlink carries the float field as a Python float (a double), and the
float32→double conversion sets the quiet bit of a signalling NaN, so INT32
values whose bytes form one (-8388607..-4194305 and 2139095041..2143289343)
do not survive the wire. No parameter should have such values in range.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.interface import Severity, VehicleInterface
from autopilot.gcs.transport import Address
from autopilot.params import ParamError

M = mavlink
LIST_BURST = 25  # at most this many PARAM_VALUE per tick ...
LIST_RATE_PER_S = 1000.0  # ... and on average this many per second

_INT_FORMATS = {
    M.MAV_PARAM_TYPE_UINT8: "<B", M.MAV_PARAM_TYPE_INT8: "<b",
    M.MAV_PARAM_TYPE_UINT16: "<H", M.MAV_PARAM_TYPE_INT16: "<h",
    M.MAV_PARAM_TYPE_UINT32: "<I", M.MAV_PARAM_TYPE_INT32: "<i",
}


def encode_param_value(value: float, kind: str) -> tuple[float, int]:
    """(float field, MAV_PARAM_TYPE) of a registry value, bytewise for ints."""
    if kind == "int":
        return struct.unpack("<f", struct.pack("<i", int(value)))[0], M.MAV_PARAM_TYPE_INT32
    return float(value), M.MAV_PARAM_TYPE_REAL32


def decode_param_value(wire: float, param_type: int) -> float | None:
    """The value a PARAM_SET carries, or None for an unknown type."""
    if param_type == M.MAV_PARAM_TYPE_REAL32:
        return float(wire)
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return None
    raw = struct.pack("<f", wire)
    return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])


def param_id_text(raw: bytes | str) -> str:
    """PARAM_*.param_id (16 chars, NUL padded unless exactly 16) → str."""
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", errors="replace")
    return raw.split("\0", 1)[0]


class ParamServer:
    """Answers PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET for one link."""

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
        self._pending: deque[int] = deque()  # indices still to send for a list request
        self._pending_to: Address | None = None
        self._tokens = float(LIST_BURST)
        self._last_wall_s: float | None = None
        self.changed: list[str] = []  # names set over this link, for the other links to echo

    @property
    def listing(self) -> bool:
        return bool(self._pending)

    def param_value(self, name: str) -> mavlink.MAVLink_message:
        reg = self._vehicle.params
        wire, ptype = encode_param_value(reg[name], reg.definition(name).kind)
        return self._mav.param_value_encode(name.encode("ascii"), wire, ptype, len(reg), reg.index(name))

    # --- handlers -----------------------------------------------------------
    def handle_request_list(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        self._pending = deque(range(len(self._vehicle.params)))  # a new request restarts the list
        self._pending_to = sender

    def handle_request_read(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        reg = self._vehicle.params
        if msg.param_index >= 0:
            if msg.param_index >= len(reg):
                return
            name = reg.name_at(msg.param_index)
        else:
            name = param_id_text(msg.param_id)
            if name not in reg:
                return  # as PX4: no answer for an unknown name
        self._send(self.param_value(name), sender)

    def handle_set(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        reg = self._vehicle.params
        name = param_id_text(msg.param_id)
        if name not in reg:
            self._statustext(Severity.WARNING, f"Parameter {name} does not exist: set ignored")
            return
        kind = reg.definition(name).kind
        wanted_type = M.MAV_PARAM_TYPE_INT32 if kind == "int" else M.MAV_PARAM_TYPE_REAL32
        int_types = set(_INT_FORMATS)
        type_ok = msg.param_type == wanted_type or (kind == "int" and msg.param_type in int_types)
        value = decode_param_value(msg.param_value, msg.param_type) if type_ok else None
        if value is None:
            self._statustext(Severity.WARNING, f"{name}: wrong type {msg.param_type}, it is {kind}: set refused")
        elif math.isnan(value):
            self._statustext(Severity.WARNING, f"{name}: NaN refused")
        else:
            old = reg[name]
            try:
                reg.set(name, value)
            except ParamError as e:
                self._statustext(Severity.WARNING, f"{e} (set refused)")
            else:
                if reg[name] != old:
                    self._vehicle.on_param_changed(name)
                    self.changed.append(name)
        self._send(self.param_value(name), None)  # every set of a known name is echoed, to all

    # --- paced list -----------------------------------------------------------
    @property
    def busy(self) -> bool:
        """A list is being sent (paced by :meth:`tick`)."""
        return bool(self._pending)

    def tick(self, now_wall_s: float) -> None:
        if not self._pending:  # nothing to pace: the bucket is refilled (and capped) when a list starts
            return
        if self._last_wall_s is not None:
            self._tokens = min(float(LIST_BURST),
                               self._tokens + max(0.0, now_wall_s - self._last_wall_s) * LIST_RATE_PER_S)
        self._last_wall_s = now_wall_s
        reg = self._vehicle.params
        while self._pending and self._tokens >= 1.0:
            self._tokens -= 1.0
            self._send(self.param_value(reg.name_at(self._pending.popleft())), self._pending_to)

    def take_changed(self) -> list[str]:
        out, self.changed = self.changed, []
        return out
