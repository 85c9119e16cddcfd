"""A small fast MAVLink 2 codec for the few messages of every lockstep tick.

Why: pymavlink's generic Python encode and parse cost about 100 µs of the ~350 µs of CPU
a lockstep tick takes. Measured with timeit (best of 7, Python 3.11, pymavlink 2.4.50
already using fastcrc for its CRC): one HIL_SENSOR takes ~3.8 µs through
``hil_sensor_encode(...).pack`` and ~1.2 µs here. The 5-message SITL datagram (HEARTBEAT,
HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION, BATTERY_STATUS) takes ~43 µs through
``mav6.link.mavlink_io.parse_datagram`` and ~7 µs here.

pymavlink stays the reference and the fallback. The wire layout of every message (ids,
field order, struct formats, array lengths, CRC_EXTRA, default values of extension
fields) is read from pymavlink's generated classes when this module is imported; nothing
about the dialect is typed a second time here. :meth:`FastCodec.encode` produces exactly
the bytes of ``mav.<name>_encode(*fields).pack(mav)`` on an unsigned link. On a signing
link it calls pymavlink itself. :meth:`FastCodec.decode_datagram` accepts only clean
unsigned MAVLink 2 frames of its own messages. Anything else (v1, signed, unknown or
foreign ids, bad CRC, garbage, truncation, too many frames) makes it return None, so the
caller hands the whole datagram to ``mav6.link.mavlink_io.parse_datagram``. That function stays
the only place where junk is handled.

The CRC (CRC-16/MCRF4XX, the reflected CRC-CCITT) runs at C speed without a byte loop:
reflecting every input byte (``bytes.translate``), applying ``binascii.crc_hqx`` with
init 0xFFFF and reflecting the 16-bit result gives the same value.
"""

from __future__ import annotations

import inspect
import re
import struct
from binascii import crc_hqx
from collections.abc import Callable, Iterable
from typing import Any, ClassVar

from pymavlink.dialects.v20 import common as mavlink

from mav6.link.mavlink_io import MAX_ITEMS_PER_DATAGRAM, advance_seq, parse_datagram

__all__ = ["DEFAULT_CODEC", "FAST_MESSAGES", "FastCodec", "FastMessage", "decode_datagram", "encode", "frame",
           "mcrf4xx", "parse"]

FAST_MESSAGES: tuple[str, ...] = (
    "HEARTBEAT", "HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION", "BATTERY_STATUS", "HIL_ACTUATOR_CONTROLS",
)

MAGIC_V2 = 0xFD
HEADER_LEN = 10  # magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes LE)
CRC_LEN = 2

# bit-reversal of every byte value: MCRF4XX(data) == reflect16(crc_hqx(reflect8(data), 0xFFFF))
_REFLECT = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
# len, incompat=0, compat=0, seq, sysid, compid: the same "B" fields pymavlink packs (same range errors)
_HEADER = struct.Struct("<BxxBBB")


def mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum) of ``data``, continuing from ``crc``."""
    r = crc_hqx(data.translate(_REFLECT), int.from_bytes(crc.to_bytes(2, "little").translate(_REFLECT), "big"))
    return int.from_bytes(r.to_bytes(2, "big").translate(_REFLECT), "little")


class FastMessage:
    """A decoded message: the attribute names of pymavlink's message object, nothing else.

    Subclassed once per message (with one slot per field). Array fields are lists and
    float fields are the float32 values as Python floats, as pymavlink returns them.
    """

    __slots__ = ("_seq", "_src_system", "_src_component")
    # underscored: a field may be called ``id`` (HIL_SENSOR, BATTERY_STATUS) or ``type``
    _msgname: ClassVar[str] = ""
    _msgid: ClassVar[int] = -1
    _fieldnames: ClassVar[list[str]] = []

    def get_type(self) -> str:
        return self._msgname

    def get_msgId(self) -> int:  # pymavlink's names
        return self._msgid

    def get_srcSystem(self) -> int:
        return self._src_system

    def get_srcComponent(self) -> int:
        return self._src_component

    def get_seq(self) -> int:
        return self._seq

    def get_signed(self) -> bool:
        return False

    def get_fieldnames(self) -> list[str]:
        return self._fieldnames

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"mavpackettype": self._msgname}
        for f in self._fieldnames:
            d[f] = getattr(self, f)
        return d

    def __repr__(self) -> str:
        return f"{self._msgname} {{{', '.join(f'{f} : {getattr(self, f)}' for f in self._fieldnames)}}}"


class _Spec:
    """Everything one message needs on the fast path, derived from its pymavlink class."""

    __slots__ = ("name", "msgid", "nfields", "defaults", "required", "pack", "msgid_bytes", "crc_extra_byte",
                 "make", "decoder", "pymavlink_encode")

    def __init__(self, name: str) -> None:
        cls = getattr(mavlink, f"MAVLink_{name.lower()}_message")
        if cls.msgname != name:
            raise ValueError(f"{name}: pymavlink class is {cls.msgname}")
        fmt = cls.unpacker.format
        tokens = re.findall(r"(\d*)([a-zA-Z?])", fmt.lstrip("<"))
        wire = list(cls.ordered_fieldnames)
        if len(tokens) != len(wire):
            raise ValueError(f"{name}: format {fmt} does not match fields {wire}")
        counts = [int(n) if n else 1 for n, _ in tokens]
        for k, (count, (_, code)) in enumerate(zip(counts, tokens, strict=True)):
            if code in "sc":
                raise ValueError(f"{name}.{wire[k]}: char fields are not supported by the fast path")
            if count != max(cls.array_lengths[k], 1):
                raise ValueError(f"{name}.{wire[k]}: array length {cls.array_lengths[k]} vs format {fmt}")
        xml = list(cls.fieldnames)
        if sorted(xml) != sorted(wire):
            raise ValueError(f"{name}: fieldnames and ordered_fieldnames differ")
        arg = {f: i for i, f in enumerate(xml)}

        # encode arguments: XML order, pymavlink's *_encode signature and its defaults
        # (HEARTBEAT's mavlink_version=3 is a default of heartbeat_encode only, not of the class)
        self.pymavlink_encode = getattr(mavlink.MAVLink, f"{name.lower()}_encode")
        params = list(inspect.signature(self.pymavlink_encode).parameters.values())[1:]
        if [p.name for p in params] != xml:
            raise ValueError(f"{name}: {name.lower()}_encode arguments {[p.name for p in params]} are not {xml}")
        self.defaults = tuple(p.default for p in params if p.default is not inspect.Parameter.empty)
        self.nfields = len(xml)
        self.required = self.nfields - len(self.defaults)

        # payload packing in wire order: arrays are indexed like pymavlink's pack() does
        items: list[str] = []
        for f, count in zip(wire, counts, strict=True):
            i = arg[f]
            items += [f"a[{i}]"] if count == 1 else [f"a[{i}][{j}]" for j in range(count)]
        s = struct.Struct(fmt)
        self.pack = _generate(f"def _f(a):\n    return _pack({', '.join(items)})\n", {"_pack": s.pack})

        # decoding: one slotted class per message and a generated ``make(payload, seq, sysid,
        # compid)`` that unpacks the full-length payload straight into its slots
        clash = [f for f in xml if hasattr(FastMessage, f)]
        if clash:
            raise ValueError(f"{name}: fields {clash} clash with FastMessage attributes")
        msg_cls = type(f"Fast_{name}", (FastMessage,), {
            "__slots__": tuple(xml), "_msgname": name, "_msgid": cls.id, "_fieldnames": xml})
        if sum(c > 1 for c in counts) <= 1:  # one tuple assignment; an array is the starred target (a list)
            targets = ", ".join(f"m.{f}" if c == 1 else f"*m.{f}" for f, c in zip(wire, counts, strict=True))
            assign = f"    {targets}, = _unpack(p)\n"
        else:
            assign, pos = "    v = _unpack(p)\n", 0
            for f, c in zip(wire, counts, strict=True):
                value = f"v[{pos}]" if c == 1 else f"list(v[{pos}:{pos + c}])"
                assign += f"    m.{f} = {value}\n"
                pos += c
        self.make = _generate(
            "def _f(p, seq, sysid, compid):\n    m = _new(_cls)\n"
            "    m._seq = seq\n    m._src_system = sysid\n    m._src_component = compid\n"
            f"{assign}    return m\n", {"_new": object.__new__, "_cls": msg_cls, "_unpack": s.unpack})

        self.name = name
        self.msgid = int(cls.id)
        self.msgid_bytes = self.msgid.to_bytes(3, "little")
        self.crc_extra_byte = bytes([cls.crc_extra])
        # what _decode looks a frame up by: its 3 msgid bytes -> (size, zeros, reflected CRC_EXTRA, make)
        self.decoder = (s.size, bytes(s.size), self.crc_extra_byte.translate(_REFLECT), self.make)

    def complete(self, fields: tuple[Any, ...]) -> tuple[Any, ...]:
        """``fields`` with pymavlink's defaults for omitted trailing (extension) fields."""
        n = len(fields)
        if not self.required <= n <= self.nfields:
            raise TypeError(f"{self.name} takes {self.required} to {self.nfields} fields, got {n}")
        return fields + self.defaults[n - self.required:]


def _generate(src: str, namespace: dict[str, Any]) -> Callable[..., Any]:
    """The function ``_f`` that ``src`` defines (source generated from pymavlink's metadata only)."""
    exec(src, namespace)
    return namespace["_f"]


class FastCodec:
    """Encoder and datagram decoder for ``messages`` (names of the pymavlink ``common`` dialect)."""

    def __init__(self, messages: Iterable[str] = FAST_MESSAGES) -> None:
        specs = [_Spec(n) for n in messages]
        self.messages: tuple[str, ...] = tuple(s.name for s in specs)
        self._by_key: dict[str | int, _Spec] = {}
        for s in specs:
            self._by_key[s.name] = s
            self._by_key[s.msgid] = s
        self._decoders: dict[bytes, tuple[int, bytes, bytes, Callable[..., FastMessage]]] = {
            s.msgid_bytes: s.decoder for s in specs}

    def encode(self, mav: mavlink.MAVLink, msg: str | int, *fields: Any) -> bytes:
        """The frame ``mav.<msg>_encode(*fields).pack(mav)`` would give, byte for byte.

        ``msg`` is a message name or id of this codec. Fields are in XML order (the
        ``*_encode`` arguments; arrays as sequences; omitted extension fields take
        pymavlink's defaults). Like ``pack()``, this uses ``mav.seq``, ``mav.srcSystem``
        and ``mav.srcComponent`` and does NOT advance ``mav.seq`` (pymavlink advances it
        only in ``MAVLink.send``). On a link that signs, pymavlink encodes the message.
        """
        spec = self._by_key[msg]
        if mav.signing.sign_outgoing:
            return spec.pymavlink_encode(mav, *fields).pack(mav)
        if len(fields) != spec.nfields:
            fields = spec.complete(fields)
        # MAVLink 2 drops trailing zero bytes of the payload; pymavlink keeps at least one
        payload = spec.pack(fields).rstrip(b"\x00") or b"\x00"
        body = _HEADER.pack(len(payload), mav.seq, mav.srcSystem, mav.srcComponent) + spec.msgid_bytes + payload
        crc = crc_hqx((body + spec.crc_extra_byte).translate(_REFLECT), 0xFFFF)
        return b"\xfd" + body + crc.to_bytes(2, "big").translate(_REFLECT)

    def frame(self, mav: mavlink.MAVLink, msg: str | int, *fields: Any) -> bytes:
        """:meth:`encode`, then advance ``mav.seq`` as ``MAVLink.send`` does: the link's next frame."""
        out = self.encode(mav, msg, *fields)
        advance_seq(mav)
        return out

    def decode_datagram(self, mav: mavlink.MAVLink, data: bytes) -> list[Any] | None:
        """The messages of a datagram of clean fast-path frames, else None (never raises).

        None means "use ``mav6.link.mavlink_io.parse_datagram`` for the whole datagram". That
        happens for an empty datagram, any frame that is not unsigned MAVLink 2 of a
        message of this codec with a good CRC and a payload no longer than the message,
        bytes outside frames, a truncated frame, more than ``MAX_ITEMS_PER_DATAGRAM``
        frames, and a ``mav`` that holds a signing key (pymavlink decides whether it
        accepts unsigned frames). Items are :class:`FastMessage` objects.
        """
        try:
            if mav.signing.secret_key is not None:
                return None
            if type(data) is not bytes:
                data = bytes(data)
            return self._decode(data)
        except Exception:  # noqa: BLE001 - the fast path never raises: the caller falls back
            return None

    def _decode(self, data: bytes) -> list[Any] | None:
        # The CRC is checked on the bit-reflected datagram (one translate for all frames):
        # there crc_hqx(frame[1:-2] + CRC_EXTRA) must equal the two CRC bytes read big-endian.
        r = data.translate(_REFLECT)
        decoders = self._decoders
        out: list[Any] = []
        n = len(data)
        pos = 0
        while pos < n:
            if len(out) >= MAX_ITEMS_PER_DATAGRAM:
                return None
            if n - pos < HEADER_LEN + CRC_LEN or data[pos] != MAGIC_V2 or data[pos + 2]:
                return None
            mlen = data[pos + 1]
            end = pos + HEADER_LEN + mlen + CRC_LEN
            decoder = decoders.get(data[pos + 7:pos + 10])
            if decoder is None or end > n:
                return None
            size, zeros, crc_extra, make = decoder
            if mlen > size or crc_hqx(r[pos + 1:end - 2] + crc_extra, 0xFFFF) != (r[end - 2] << 8 | r[end - 1]):
                return None
            payload = data[pos + HEADER_LEN:end - CRC_LEN]
            if mlen < size:
                payload += zeros[mlen:]
            out.append(make(payload, data[pos + 4], data[pos + 5], data[pos + 6]))
            pos = end
        return out or None


DEFAULT_CODEC = FastCodec()
encode = DEFAULT_CODEC.encode
frame = DEFAULT_CODEC.frame


def parse(mav: mavlink.MAVLink, data: bytes) -> list[Any]:
    """The good messages of one datagram: the fast path, else ``mav6.link.mavlink_io.parse_datagram``
    (pymavlink, bounded, never raises) for the whole datagram."""
    return DEFAULT_CODEC.decode_datagram(mav, data) or parse_datagram(mav, data)
decode_datagram = DEFAULT_CODEC.decode_datagram
