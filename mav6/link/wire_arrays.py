"""MAVLink 2 frames packed from and parsed into arrays, inside compiled code.

``mav6.link.fast_mavlink`` made the per-tick frames cheap in Python (``struct`` and a C CRC),
but each frame still costs a dozen Python calls and objects. Here the same frames are written
by numba functions into a preallocated ``uint8`` buffer, so a side's whole tick (physics,
sensors and its datagram) can be one compiled call (issue 14). The bytes are pymavlink's:
tests/unit/test_wire_arrays.py compares every frame with ``mav.<msg>_encode(...).pack(mav)``.

Nothing about the dialect is typed a second time: each field's byte offset in the payload,
each payload's size, message id and CRC_EXTRA are read from pymavlink's generated classes when
this module is imported (:func:`layout`). Numba freezes them into the kernels as constants.

A kernel writes a field through a view of the payload at its offset
(``payload[o:o + 4].view(np.float32)[0] = x``: one typed store, and numba compiles no helper per
call site); :func:`put_frame` trims the payload's trailing zeros as MAVLink 2 (and pymavlink,
which keeps at least one byte) does, and adds the header and the CRC.
Frames here are unsigned; a link that signs goes through pymavlink (the callers check).
"""

from __future__ import annotations

import re
import struct

import numba
import numpy as np
from pymavlink.dialects.v20 import common as mavlink

MAGIC_V2 = 0xFD
HEADER_LEN = 10  # magic, len, incompat flags, compat flags, seq, sysid, compid, msgid (3 bytes)
CRC_LEN = 2
MAX_PAYLOAD = 255


class Layout:
    """Where each field of one message sits in its payload, from pymavlink's class."""

    def __init__(self, name: str) -> None:
        cls = getattr(mavlink, f"MAVLink_{name.lower()}_message")
        tokens = re.findall(r"(\d*)([a-zA-Z?])", cls.unpacker.format.lstrip("<"))
        self.name, self.msgid, self.crc_extra = name, int(cls.id), int(cls.crc_extra)
        self.fields: dict[str, tuple[int, str, int]] = {}
        offset = 0
        for field, (count, code) in zip(cls.ordered_fieldnames, tokens, strict=True):
            n = int(count) if count else 1
            self.fields[field] = (offset, code, n)
            offset += struct.calcsize("<" + code) * n
        self.size = offset

    def at(self, field: str, code: str) -> int:
        """The byte offset of ``field``, checked to be of struct type ``code`` (what the kernel writes)."""
        offset, actual, _ = self.fields[field]
        if actual != code:
            raise TypeError(f"{self.name}.{field} is {actual!r} in pymavlink, the kernel writes {code!r}")
        if offset % struct.calcsize(code):  # (an extension field may sit anywhere: not written by a view)
            raise TypeError(f"{self.name}.{field} at byte {offset} is not aligned for a typed view")
        return offset


    def table(self, fields: list[str]) -> tuple[np.ndarray, np.ndarray]:
        """(offsets, codes) of ``fields`` (``name`` or ``name[i]`` for an array's element), for
        :func:`put_fields`: code 0 is a float32, else the integer's size in bytes."""
        offsets, codes = [], []
        for f in fields:
            name, _, index = f.partition("[")
            offset, code, count = self.fields[name]
            i = int(index[:-1]) if index else 0
            if not 0 <= i < count or code not in "fBbHhIiQq":
                raise TypeError(f"{self.name}.{f}: not a field the kernels write")
            size = struct.calcsize(code)
            offsets.append(offset + i * size)
            codes.append(0 if code == "f" else size)
        return np.array(offsets, dtype=np.int64), np.array(codes, dtype=np.int64)


@numba.njit(cache=True)
def put_fields(payload, size, offsets, codes, values):
    """A payload of ``size`` bytes: zeros, then ``values[k]`` at ``offsets[k]`` as ``codes[k]`` says
    (:meth:`Layout.table`): a float32 (rounded to nearest, as ``struct`` does), or a little-endian
    two's-complement integer of that many bytes (the value is a whole number, exact in a float64).
    One loop over a table, not one store per field written out: numba then compiles a few lines
    whatever the message."""
    for i in range(size):
        payload[i] = 0
    for k in range(offsets.shape[0]):
        o = offsets[k]
        if codes[k] == 0:
            payload[o:o + 4].view(np.float32)[0] = values[k]
        else:
            x = np.int64(values[k])
            for i in range(codes[k]):
                payload[o + i] = (x >> (8 * i)) & 0xFF


def layout(name: str) -> Layout:
    return Layout(name)


@numba.njit(cache=True, inline="always")
def mcrf4xx_update(crc, byte):
    """One byte into MAVLink's X.25 checksum (CRC-16/MCRF4XX), as pymavlink's ``x25crc``."""
    tmp = (byte ^ (crc & 0xFF)) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


@numba.njit(cache=True)
def put_frame(out, pos, payload, size, seq, sysid, compid, msgid, crc_extra):
    """Frame ``payload[:size]`` into ``out`` at ``pos``; returns the position after the frame.

    The payload's trailing zero bytes are dropped (at least one byte stays, as pymavlink keeps).
    ``seq`` is the frame's sequence number (the caller advances it).
    """
    n = size
    while n > 1 and payload[n - 1] == 0:
        n -= 1
    out[pos] = MAGIC_V2
    out[pos + 1] = n
    out[pos + 2] = 0
    out[pos + 3] = 0
    out[pos + 4] = seq & 0xFF
    out[pos + 5] = sysid
    out[pos + 6] = compid
    out[pos + 7] = msgid & 0xFF
    out[pos + 8] = (msgid >> 8) & 0xFF
    out[pos + 9] = (msgid >> 16) & 0xFF
    for i in range(n):
        out[pos + HEADER_LEN + i] = payload[i]
    crc = 0xFFFF
    for i in range(pos + 1, pos + HEADER_LEN + n):
        crc = mcrf4xx_update(crc, out[i])
    crc = mcrf4xx_update(crc, crc_extra)
    end = pos + HEADER_LEN + n
    out[end] = crc & 0xFF
    out[end + 1] = crc >> 8
    return end + CRC_LEN


@numba.njit(cache=True)
def frame_msgid(data, pos, n):
    """The message id of the unsigned MAVLink 2 frame header at ``data[pos:n]``, else -1 (too short, not
    MAVLink 2, or incompatibility flags set: signed)."""
    if n - pos < HEADER_LEN + CRC_LEN or data[pos] != MAGIC_V2 or data[pos + 2] != 0:
        return -1
    return np.int64(data[pos + 7]) | (np.int64(data[pos + 8]) << 8) | (np.int64(data[pos + 9]) << 16)


@numba.njit(cache=True)
def frame_at(data, pos, n, msgid, crc_extra, size, payload):
    """The position after the clean frame of ``msgid`` at ``data[pos:n]``, else -1.

    Clean: unsigned MAVLink 2 (no incompatibility flags), a payload no longer than the
    message's ``size``, within ``n``, and a good CRC. The payload is copied into ``payload``
    and zero-extended to ``size`` (MAVLink 2's trimmed trailing zeros). Anything else is the
    caller's slow path (pymavlink).
    """
    if frame_msgid(data, pos, n) != msgid:
        return -1
    mlen = np.int64(data[pos + 1])
    end = pos + HEADER_LEN + mlen
    if mlen > size or end + CRC_LEN > n:
        return -1
    crc = 0xFFFF
    for i in range(pos + 1, end):
        crc = mcrf4xx_update(crc, data[i])
    crc = mcrf4xx_update(crc, crc_extra)
    if (np.int64(data[end]) | (np.int64(data[end + 1]) << 8)) != crc:
        return -1
    for i in range(mlen):
        payload[i] = data[pos + HEADER_LEN + i]
    for i in range(mlen, size):
        payload[i] = 0
    return end + CRC_LEN


@numba.njit(cache=True)
def frame_payload(data, n, msgid, crc_extra, size, payload):
    """True when ``data[:n]`` is exactly one clean frame of ``msgid`` (:func:`frame_at`, nothing after
    it); its payload is then in ``payload``."""
    return frame_at(data, 0, n, msgid, crc_extra, size, payload) == n


__all__ = ["CRC_LEN", "HEADER_LEN", "Layout", "MAGIC_V2", "MAX_PAYLOAD", "frame_at", "frame_msgid", "frame_payload",
           "layout", "mcrf4xx_update", "put_fields", "put_frame"]
