"""Seeded bad input for every socket of the stack (tests/integration/test_fuzz.py, unit fuzz tests).

:class:`Fuzzer` makes datagrams of these classes, one drawn at random per
datagram (``KINDS``):

- ``garbage``: random bytes, 0-280 long;
- ``oversized``: random bytes, 281 bytes to 64 KiB, sometimes seeded with
  MAVLink start markers or packed minimal frames (the parser's worst case);
- ``truncated``: a valid frame cut short;
- ``bad_crc``: a valid frame with a flipped bit in its payload or checksum;
- ``unknown_id``: a well-formed MAVLink 2 frame of an id the dialect lacks,
  its checksum computed as for a real one;
- ``valid``: a frame with a good checksum of a message drawn by the port's
  ``valid`` strategy (any message type, absurd field values: NaN, ±inf,
  extremes), as MAVLink 2, MAVLink 1, or MAVLink 2 with a random signature;
- ``multi``: several valid frames and garbage in one datagram.

Which valid messages are fair for a port depends on the port: on the
simulator sockets anything goes (the sender is not the peer), on the
ground-station sockets only what a vehicle must ignore or refuse without
changing its flight (:func:`harmless_gcs_message`).
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

M = mavlink
KINDS = ("garbage", "oversized", "truncated", "bad_crc", "unknown_id", "valid", "multi")
MAX_UDP = 65507
_INT_RANGES = {
    "int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
    "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}
ALL_CLASSES = sorted(M.mavlink_map.values(), key=lambda c: c.id)
# commands a ground station may send that change the vehicle (never sent at the flying vehicle)
ACTING_COMMANDS = frozenset({
    M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_DO_CHANGE_SPEED,
    M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_CMD_MISSION_START, M.MAV_CMD_INJECT_FAILURE,
    M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_SET_MESSAGE_INTERVAL,
})


class Fuzzer:
    def __init__(self, seed: int, valid: Callable[[Fuzzer], M.MAVLink_message] | None = None) -> None:
        self.rng = random.Random(seed)
        self.valid = valid or any_message
        self.enc = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.counts = dict.fromkeys(KINDS, 0)

    # --- field values ---------------------------------------------------------------
    def number(self, ftype: str) -> float | int:
        r = self.rng
        if ftype in ("float", "double"):
            return r.choice([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 3e-39,
                             r.uniform(-1e6, 1e6), r.uniform(-2.0, 2.0)])
        lo, hi = _INT_RANGES[ftype]
        return r.choice([lo, hi, 0, 1, r.randint(lo, hi)])

    def field(self, ftype: str, n: int):
        if ftype == "char":
            size = max(n, 1)
            return bytes(self.rng.choice(b"ABCXYZ_019\xff\x80 ") for _ in range(self.rng.randint(0, size)))
        if n:
            return [self.number(ftype) for _ in range(n)]
        return self.number(ftype)

    def message(self, cls, **fixed) -> M.MAVLink_message:
        """A ``cls`` message with every field random (absurd values included), some fixed."""
        args = [fixed[name] if name in fixed else self.field(t, n)
                for name, t, n in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths, strict=True)]
        return cls(*args)

    # --- frames -------------------------------------------------------------------------
    def frame(self, msg: M.MAVLink_message) -> bytes:
        r, enc = self.rng, self.enc
        enc.srcSystem, enc.srcComponent = r.choice([255, 0, 1, 42, r.randint(0, 255)]), r.randint(0, 255)
        if enc.srcSystem == 1 and enc.srcComponent == 1:
            enc.srcComponent = 190  # not the vehicle's own identity (the links skip their echo)
        enc.seq = r.randint(0, 255)
        style = r.random()
        try:
            if style < 0.15 and msg.id < 256:
                return msg.pack(enc, force_mavlink1=True)
            if style < 0.3:
                enc.signing.secret_key = bytes(r.getrandbits(8) for _ in range(32))
                enc.signing.sign_outgoing, enc.signing.link_id = True, r.randint(0, 255)
                enc.signing.timestamp = r.randint(0, 2**48 - 1)
                try:
                    return msg.pack(enc)
                finally:
                    enc.signing.sign_outgoing, enc.signing.secret_key = False, None
            return msg.pack(enc)
        except (struct.error, OverflowError, ValueError, TypeError):
            return self.garbage()  # a field pymavlink cannot pack: no frame, send noise instead

    def garbage(self, lo: int = 0, hi: int = 280) -> bytes:
        return self.rng.randbytes(self.rng.randint(lo, hi))

    def oversized(self) -> bytes:
        r = self.rng
        n = r.choice([281, 1024, 4096, r.randint(281, MAX_UDP), MAX_UDP])
        style = r.random()
        if style < 0.5:
            return r.randbytes(n)
        if style < 0.7:
            return (bytes([r.choice([0xFD, 0xFE])]) + r.randbytes(2)) * (n // 3)
        if style < 0.85:
            unit = self.frame(self.valid(self))
            return unit * max(1, n // max(len(unit), 1))
        return bytes([0xFE, 0, 0, 0, 0, 0, 0, 0]) * (n // 8)  # minimal v1 frames (bad CRC)

    def unknown_id(self) -> bytes:
        r = self.rng
        while True:
            msg_id = r.randint(0, 2**24 - 1)
            if msg_id not in M.mavlink_map:
                break
        payload = r.randbytes(r.randint(1, 255))
        header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, r.randint(0, 255), 255, 190,
                             msg_id & 0xFFFF, msg_id >> 16)
        crc = M.x25crc(header[1:] + payload)
        crc.accumulate(bytes([r.randint(0, 255)]))  # a CRC_EXTRA nobody knows: looks right
        return header + payload + struct.pack("<H", crc.crc)

    def datagram(self) -> bytes:
        r = self.rng
        kind = r.choice(KINDS)
        self.counts[kind] += 1
        if kind == "garbage":
            return self.garbage()
        if kind == "oversized":
            return self.oversized()
        if kind == "unknown_id":
            return self.unknown_id()
        if kind == "multi":
            parts = [self.frame(self.valid(self)) if r.random() < 0.7 else self.garbage(0, 40)
                     for _ in range(r.randint(2, 8))]
            return b"".join(parts)
        frame = self.frame(self.valid(self))
        if kind == "truncated":
            return frame[:r.randint(0, max(len(frame) - 1, 0))]
        if kind == "bad_crc":
            b = bytearray(frame)
            if not b:
                return frame
            i = r.randint(10 if len(b) > 12 else 0, len(b) - 1)
            b[i] ^= 1 << r.randint(0, 7)
            return bytes(b)
        return frame


# --- what is fair on each port -------------------------------------------------------------

def any_message(fz: Fuzzer) -> M.MAVLink_message:
    """Any message of the dialect; a third of them the simulator link's own types."""
    r = fz.rng
    if r.random() < 0.35:
        cls = r.choice([M.MAVLink_hil_sensor_message, M.MAVLink_hil_gps_message,
                        M.MAVLink_hil_state_quaternion_message, M.MAVLink_hil_actuator_controls_message,
                        M.MAVLink_battery_status_message, M.MAVLink_heartbeat_message])
        return fz.message(cls)
    return fz.message(r.choice(ALL_CLASSES))


def harmless_gcs_message(param_names: list[str]) -> Callable[[Fuzzer], M.MAVLink_message]:
    """A ground-station message a vehicle must ignore or refuse: for another system, of a type
    it does not handle, an unsupported command, a parameter set to NaN/inf/out of range or of an
    unknown name, a mode that does not exist, a setpoint that is not finite, a mission message
    out of any transaction. None of them may change a flight."""
    handled = {M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT,
               M.MAVLINK_MSG_ID_SET_MODE, M.MAVLINK_MSG_ID_PARAM_SET, M.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE,
               M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
               M.MAVLINK_MSG_ID_MANUAL_CONTROL}  # a stick source (bad ones: test_manual_control.py)
    handled |= {c.id for c in ALL_CLASSES if c.msgname.startswith(("MISSION_", "PARAM_"))}
    unhandled = [c for c in ALL_CLASSES if c.id not in handled]
    targeted = [c for c in ALL_CLASSES if c.id in handled and "target_system" in c.fieldnames]

    def make(fz: Fuzzer) -> M.MAVLink_message:
        r = fz.rng
        pick = r.random()
        nan = r.choice([math.nan, math.inf, -math.inf])
        if pick < 0.25:
            return fz.message(r.choice(unhandled))
        if pick < 0.45:  # anything at all, but for another system
            return fz.message(r.choice(targeted), target_system=r.randint(2, 255))
        if pick < 0.5:
            return fz.message(M.MAVLink_heartbeat_message, type=r.choice([0, 1, 2, 13, 27, 255]))
        if pick < 0.6:
            while True:
                cmd = r.randint(0, 65535)
                if cmd not in ACTING_COMMANDS:
                    break
            cls = r.choice([M.MAVLink_command_long_message, M.MAVLink_command_int_message])
            return fz.message(cls, target_system=r.choice([0, 1]), target_component=r.choice([0, 1]), command=cmd)
        if pick < 0.7:
            name = r.choice(param_names + ["NO_SUCH_PARAM", "", "X" * 16])
            value = r.choice([nan, 1e30, -1e30])
            return M.MAVLink_param_set_message(1, r.choice([0, 1]), name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        if pick < 0.75:
            return fz.message(M.MAVLink_param_request_read_message, target_system=1, target_component=1,
                              param_index=r.choice([-1, 32767, -32768, 9999]))
        if pick < 0.8:
            main = r.randint(9, 255)
            return M.MAVLink_set_mode_message(1, 1 | r.randint(0, 255), main << 16 | r.randint(0, 255) << 24)
        if pick < 0.87:
            m = fz.message(M.MAVLink_set_position_target_local_ned_message, target_system=1, target_component=1,
                           x=nan, type_mask=0)
            return m
        if pick < 0.9:
            return fz.message(M.MAVLink_set_position_target_global_int_message, target_system=1,
                              target_component=1, coordinate_frame=r.choice([0, 1, 7, 99]), alt=nan, type_mask=0)
        if pick < 0.95:  # mission messages outside any transaction of ours
            cls = r.choice([M.MAVLink_mission_item_int_message, M.MAVLink_mission_item_message,
                            M.MAVLink_mission_ack_message, M.MAVLink_mission_request_int_message,
                            M.MAVLink_mission_request_message])
            return fz.message(cls, target_system=1, target_component=1)
        return fz.message(M.MAVLink_rc_channels_override_message, target_system=r.choice([0, 2, 255]))

    return make
