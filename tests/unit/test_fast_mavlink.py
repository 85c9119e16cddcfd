"""mav6.link.fast_mavlink agrees with pymavlink, its reference, byte for byte and value for value.
It returns None (so the caller uses pymavlink) for anything that is not a clean fast-path
datagram, and it never raises."""

from __future__ import annotations

import io
import math
import struct
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from mav6.link import fast_mavlink as fm
from mav6.link.mavlink_io import MAX_ITEMS_PER_DATAGRAM, new_codec, parse_datagram

INT_RANGES = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1), "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
}
MESSAGES = list(fm.FAST_MESSAGES)


def message_class(name: str) -> type[mavlink.MAVLink_message]:
    return getattr(mavlink, f"MAVLink_{name.lower()}_message")


def pym_encode(mav: mavlink.MAVLink, name: str, fields: tuple[Any, ...]) -> bytes:
    return getattr(mav, f"{name.lower()}_encode")(*fields).pack(mav)


def scalar(ftype: str) -> st.SearchStrategy[Any]:
    if ftype == "float":  # float32 values, zero (trailing zero bytes) and both signs made likely
        return st.sampled_from([0.0, -0.0, 1.0, -1.5]) | st.floats(width=32)
    if ftype == "double":
        return st.just(0.0) | st.floats()
    lo, hi = INT_RANGES[ftype]
    return st.sampled_from([0, lo, hi]) | st.integers(lo, hi)


def fields_of(name: str) -> st.SearchStrategy[tuple[Any, ...]]:
    """Values for every field of ``name`` in XML order (``*_encode`` order), arrays as lists."""
    cls = message_class(name)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    parts = []
    for f, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[f]
        elem = scalar(ftype)
        if n:  # arrays ending in zeros make the truncation eat into them
            parts.append(st.lists(elem, min_size=n, max_size=n) | st.just([0] * n if ftype != "float" else [0.0] * n))
        else:
            parts.append(elem)
    return st.tuples(*parts)


message_and_fields = st.sampled_from(MESSAGES).flatmap(lambda n: st.tuples(st.just(n), fields_of(n)))
header = st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255))  # seq, sysid, compid


def codec(seq: int, sysid: int, compid: int) -> mavlink.MAVLink:
    mav = new_codec(sysid, compid)
    mav.seq = seq
    return mav


def same_value(a: Any, b: Any) -> bool:
    """Equal and of the same type; floats bit for bit (NaN equals NaN, 0.0 is not -0.0)."""
    if isinstance(b, list):
        return type(a) is list and len(a) == len(b) and all(same_value(x, y) for x, y in zip(a, b, strict=True))
    if type(a) is not type(b):
        return False
    if isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or struct.pack("<d", a) == struct.pack("<d", b)
    return a == b


def assert_same_messages(fast: list[Any] | None, ref: list[Any]) -> None:
    assert fast is not None
    assert len(fast) == len(ref)
    for x, y in zip(fast, ref, strict=True):
        assert x.get_type() == y.get_type()
        assert x.get_msgId() == y.get_msgId()
        assert (x.get_seq(), x.get_srcSystem(), x.get_srcComponent()) == (
            y.get_seq(), y.get_srcSystem(), y.get_srcComponent())
        assert x.get_fieldnames() == y.get_fieldnames()
        for f in y.get_fieldnames():
            assert same_value(getattr(x, f), getattr(y, f)), (y.get_type(), f, getattr(x, f), getattr(y, f))


def frame_v2(msgid: int, payload: bytes, crc_extra: int, seq: int = 0, sysid: int = 1, compid: int = 1,
             incompat: int = 0) -> bytes:
    """A hand-made MAVLink 2 frame (for ids or lengths pymavlink would never send)."""
    body = bytes([len(payload), incompat, 0, seq, sysid, compid]) + msgid.to_bytes(3, "little") + payload
    return b"\xfd" + body + struct.pack("<H", mavlink._x25crc_slow(body + bytes([crc_extra])).crc)


def sitl_datagram(mav: mavlink.MAVLink) -> bytes:
    """One lockstep tick of the SITL: HEARTBEAT, HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION, BATTERY_STATUS."""
    return (mav.heartbeat_encode(0, 8, 0, 0, 4).pack(mav)
            + mav.hil_sensor_encode(123_456_789, 0.12, -0.3, -9.81, 0.01, -0.02, 0.003, 0.21, 0.01, 0.42,
                                    1013.25, 0.0, 488.2, 21.5, 0x1A3F, 0).pack(mav)
            + mav.hil_gps_encode(1_767_225_600_123_456_789, 3, 473_977_420, 85_455_940, 488_200, 80, 120, 152, 120,
                                 -90, 3, 32_500, 12, 0, 0).pack(mav)
            + mav.hil_state_quaternion_encode(123_456_789, [0.99, 0.01, -0.02, 0.1], 0.01, -0.02, 0.003,
                                              473_977_420, 85_455_940, 488_200, 120, -90, 3, 0, 0, 12, -20,
                                              -1000).pack(mav)
            + mav.battery_status_encode(0, 0, 1, 32767, [4100] * 6 + [65535] * 4, 1234, 100, -1, 80).pack(mav))


# --- CRC --------------------------------------------------------------------------------------

@given(st.binary(max_size=300), st.integers(0, 255))
def test_crc_is_pymavlink_x25crc(data, crc_extra):
    buf = data + bytes([crc_extra])
    want = mavlink._x25crc_slow(buf).crc  # pymavlink's pure-Python CRC-16/MCRF4XX
    assert mavlink.x25crc(buf).crc == want
    assert fm.mcrf4xx(buf) == want
    # the identity the codec inlines: reflect the bytes, crc_hqx from 0xFFFF, reflect the result
    reflected = fm.crc_hqx(buf.translate(fm._REFLECT), 0xFFFF)
    assert int(f"{reflected:016b}"[::-1], 2) == want


@given(st.binary(max_size=100), st.binary(max_size=100))
def test_crc_continues_from_a_previous_value(a, b):
    assert fm.mcrf4xx(b, fm.mcrf4xx(a)) == fm.mcrf4xx(a + b)


# --- encode -----------------------------------------------------------------------------------

@given(message_and_fields, header)
def test_encode_is_pymavlink_pack_byte_for_byte(msg, hdr):
    name, fields = msg
    mav_fast, mav_ref = codec(*hdr), codec(*hdr)
    try:
        want = pym_encode(mav_ref, name, fields)
    except (struct.error, OverflowError) as e:  # pymavlink refuses it: so must the fast path
        with pytest.raises(type(e)):
            fm.encode(mav_fast, name, *fields)
        return
    assert fm.encode(mav_fast, name, *fields) == want
    assert fm.encode(mav_fast, message_class(name).id, *fields) == want
    assert mav_fast.seq == mav_ref.seq == hdr[0]  # pack() uses mav.seq and leaves it


@given(st.sampled_from(MESSAGES), st.data())
def test_encode_rounds_doubles_like_pymavlink(name, data):
    """Python floats that are not float32 values round the same way (both go through struct 'f')."""
    cls = message_class(name)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    as_double = st.floats(-3.4e38, 3.4e38)
    fields = []
    for f, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        elem = as_double if ftype == "float" else scalar(ftype)
        n = lengths[f]
        fields.append(data.draw(st.lists(elem, min_size=n, max_size=n) if n else elem))
    mav = codec(7, 1, 200)
    assert fm.encode(mav, name, *fields) == pym_encode(mav, name, tuple(fields))


def test_an_all_zero_payload_keeps_one_byte():
    mav = codec(0, 0, 0)
    frame = fm.encode(mav, "HEARTBEAT", 0, 0, 0, 0, 0, 0)
    assert frame == mav.heartbeat_encode(0, 0, 0, 0, 0, 0).pack(mav)
    assert frame[1] == 1 and frame[10] == 0 and len(frame) == 13


def test_omitted_fields_take_the_encode_defaults():
    mav = codec(3, 1, 200)
    # mavlink_version=3 is a default of heartbeat_encode only (not of the message class)
    assert fm.encode(mav, "HEARTBEAT", 2, 8, 0, 0, 4) == mav.heartbeat_encode(2, 8, 0, 0, 4).pack(mav)
    volts = [4000] * 10
    assert (fm.encode(mav, "BATTERY_STATUS", 0, 0, 1, 300, volts, 12, 34, 56, 78)
            == mav.battery_status_encode(0, 0, 1, 300, volts, 12, 34, 56, 78).pack(mav))
    assert (fm.encode(mav, "BATTERY_STATUS", 0, 0, 1, 300, volts, 12, 34, 56, 78, 9, 1, [1, 2, 3, 4])
            == mav.battery_status_encode(0, 0, 1, 300, volts, 12, 34, 56, 78, 9, 1, [1, 2, 3, 4]).pack(mav))
    with pytest.raises(TypeError):
        fm.encode(mav, "HEARTBEAT", 2, 8, 0, 0)
    with pytest.raises(TypeError):
        fm.encode(mav, "HEARTBEAT", 2, 8, 0, 0, 4, 3, 1)


def test_encode_takes_numpy_and_tuple_arrays():
    np = pytest.importorskip("numpy")
    mav = codec(0, 1, 1)
    q = np.array([0.5, -0.5, 0.5, -0.5])
    fields = (1, q, 0.1, 0.2, 0.3, 1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9)
    assert fm.encode(mav, "HIL_STATE_QUATERNION", *fields) == pym_encode(mav, "HIL_STATE_QUATERNION", fields)
    controls = tuple(np.linspace(0, 1, 16, dtype=np.float32))
    assert (fm.encode(mav, "HIL_ACTUATOR_CONTROLS", 5, controls, 129, 1)
            == mav.hil_actuator_controls_encode(5, controls, 129, 1).pack(mav))


@given(st.lists(st.tuples(message_and_fields, st.booleans()), min_size=1, max_size=8), header)
def test_fast_and_pymavlink_frames_interleave_on_one_link(plan, hdr):
    """One MAVLink object writes some frames with ``send`` (which advances seq) and some
    with the fast encoder (advancing seq after it as ``send`` does): the stream equals the
    one written by pymavlink alone."""
    seq, sysid, compid = hdr
    mixed_out, ref_out = io.BytesIO(), io.BytesIO()
    mixed = mavlink.MAVLink(mixed_out, sysid, compid)
    ref = mavlink.MAVLink(ref_out, sysid, compid)
    mixed.seq = ref.seq = seq
    for (name, fields), fast in plan:
        try:
            msg = getattr(ref, f"{name.lower()}_encode")(*fields)
            ref.send(msg)
        except (struct.error, OverflowError):
            continue
        if fast:
            mixed_out.write(fm.encode(mixed, name, *fields))
            mixed.seq = (mixed.seq + 1) % 256
        else:
            mixed.send(getattr(mixed, f"{name.lower()}_encode")(*fields))
        assert mixed.seq == ref.seq
    assert mixed_out.getvalue() == ref_out.getvalue()


def signing_codec() -> mavlink.MAVLink:
    mav = new_codec(1, 200)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.link_id = 3
    mav.signing.timestamp = 1_000_000
    mav.signing.sign_outgoing = True
    return mav


def test_a_signing_link_is_encoded_by_pymavlink():
    fast, ref = signing_codec(), signing_codec()
    args = (1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1000.0, 0.0, 10.0, 20.0, 0x1FFF, 0)
    for _ in range(3):
        frame = fm.encode(fast, "HIL_SENSOR", *args)
        assert frame == ref.hil_sensor_encode(*args).pack(ref)
        assert frame[2] == mavlink.MAVLINK_IFLAG_SIGNED
    assert fast.signing.timestamp == ref.signing.timestamp == 1_000_003


# --- decode -----------------------------------------------------------------------------------

@given(st.lists(st.tuples(message_and_fields, header), min_size=1, max_size=8))
def test_decode_gives_the_values_pymavlink_parses(frames):
    data = b""
    for (name, fields), hdr in frames:
        try:
            data += pym_encode(codec(*hdr), name, fields)
        except (struct.error, OverflowError):
            pass
    if not data:
        return
    receiver = new_codec(255, 0)
    assert_same_messages(fm.decode_datagram(receiver, data), parse_datagram(receiver, data))


def test_decode_of_a_sitl_tick():
    mav = codec(42, 1, 200)
    data = sitl_datagram(mav)
    msgs = fm.decode_datagram(new_codec(1, 1), data)
    assert_same_messages(msgs, parse_datagram(new_codec(1, 1), data))
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION",
                                            "BATTERY_STATUS"]
    def f32(v: float) -> float:
        return struct.unpack("<f", struct.pack("<f", v))[0]

    assert msgs[1].xacc == f32(0.12) and type(msgs[1].xacc) is float
    assert msgs[3].attitude_quaternion == [f32(v) for v in (0.99, 0.01, -0.02, 0.1)]
    assert msgs[4].voltages == [4100] * 6 + [65535] * 4 and msgs[4].voltages_ext == [0, 0, 0, 0]
    assert msgs[0].mavlink_version == 3 and msgs[1].id == 0 and msgs[4].type == 1


def test_decode_accepts_bytearray_and_memoryview():
    data = sitl_datagram(codec(0, 1, 200))
    ref = parse_datagram(new_codec(1, 1), data)
    assert_same_messages(fm.decode_datagram(new_codec(1, 1), bytearray(data)), ref)
    assert_same_messages(fm.decode_datagram(new_codec(1, 1), memoryview(data)), ref)


def test_decode_takes_up_to_the_frame_limit():
    one = mavlink.MAVLink_heartbeat_message(2, 8, 0, 0, 4, 3).pack(codec(0, 1, 1))
    assert len(fm.decode_datagram(new_codec(1, 1), one * MAX_ITEMS_PER_DATAGRAM)) == MAX_ITEMS_PER_DATAGRAM
    assert fm.decode_datagram(new_codec(1, 1), one * (MAX_ITEMS_PER_DATAGRAM + 1)) is None


def test_a_codec_of_other_messages():
    codec_ = fm.FastCodec(["HEARTBEAT", "COMMAND_LONG"])
    mav = codec(9, 1, 190)
    fields = (1, 200, mavlink.MAV_CMD_INJECT_FAILURE, 0, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    frame = codec_.encode(mav, "COMMAND_LONG", *fields)
    assert frame == mav.command_long_encode(*fields).pack(mav)
    assert_same_messages(codec_.decode_datagram(mav, frame), parse_datagram(mav, frame))
    assert codec_.decode_datagram(mav, fm.encode(mav, "HIL_SENSOR", *([0] * 16))) is None
    with pytest.raises(ValueError):
        fm.FastCodec(["STATUSTEXT"])  # char[] fields are not on the fast path


# --- fallback: None for anything but clean fast-path frames, never an exception --------------

def good() -> bytes:
    return sitl_datagram(codec(5, 1, 200))


def command_long(mav: mavlink.MAVLink) -> bytes:
    return mav.command_long_encode(1, 200, mavlink.MAV_CMD_INJECT_FAILURE, 0, 1, 2, 0, 0, 0, 0, 0).pack(mav)


@pytest.mark.parametrize("case", [
    "empty", "v1", "signed", "command_long", "unknown_id", "long_payload", "incompat", "junk_prefix", "short_tail",
])
def test_decode_returns_none_for(case):
    mav = codec(5, 1, 200)
    hs = mav.hil_sensor_encode(1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1000.0, 0.0, 10.0, 20.0, 7, 0)
    data = {
        "empty": b"",
        "v1": good() + hs.pack(mav, force_mavlink1=True),
        "signed": good() + hs.pack(signing_codec()),
        "command_long": good() + command_long(mav),
        "unknown_id": good() + frame_v2(0xABCDEF, b"\x01\x02", 0),
        # longer than HEARTBEAT with a good CRC: pymavlink decodes it (dropping the byte), we do not
        "long_payload": frame_v2(0, bytes(range(1, 11)), message_class("HEARTBEAT").crc_extra),
        "incompat": frame_v2(0, bytes(range(1, 10)), message_class("HEARTBEAT").crc_extra, incompat=0x02),
        "junk_prefix": b"\x00" + good(),
        "short_tail": good() + b"\xfd\x09",
    }[case]
    assert fm.decode_datagram(new_codec(1, 1), data) is None


def test_decode_returns_none_for_a_receiver_that_checks_signatures():
    receiver = new_codec(1, 1)
    receiver.signing.secret_key = bytes(32)
    assert fm.decode_datagram(receiver, good()) is None


@pytest.mark.parametrize("bad", [None, "text", 12345, [0xFD, 0]])
def test_decode_never_raises_on_a_wrong_type(bad):
    assert fm.decode_datagram(new_codec(1, 1), bad) is None


def test_every_truncation_falls_back():
    data = good()
    boundaries = {0}
    for m in parse_datagram(new_codec(1, 1), data):
        boundaries.add(max(boundaries) + len(m.get_msgbuf()))
    assert max(boundaries) == len(data)
    for cut in range(1, len(data)):
        got = fm.decode_datagram(new_codec(1, 1), data[:cut])
        if cut in boundaries:
            assert got is not None and len(got) == sorted(boundaries).index(cut)
        else:
            assert got is None, cut


@given(st.data())
def test_a_changed_byte_falls_back(data):
    frames = good()
    hs_start = 12 + frames[1]  # the HIL_SENSOR frame follows the HEARTBEAT
    hs_end = hs_start + 12 + frames[hs_start + 1]
    i = data.draw(st.integers(hs_start, hs_end - 1))
    new = data.draw(st.integers(0, 255).filter(lambda b: b != frames[i]))
    corrupted = frames[:i] + bytes([new]) + frames[i + 1:]
    got = fm.decode_datagram(new_codec(1, 1), corrupted)
    if i - hs_start in (1, 7, 8, 9):  # length or id: the frame boundary or CRC_EXTRA moves, CRC not certain
        if got is not None:
            assert_same_messages(got, parse_datagram(new_codec(1, 1), corrupted))
    else:  # magic, flags, seq, ids, payload, CRC: a burst of <= 16 bits, which the CRC always detects
        assert got is None


@given(st.binary(max_size=400))
def test_garbage_never_raises_and_agrees_with_pymavlink(data):
    got = fm.decode_datagram(new_codec(1, 1), data)
    if got is not None:
        assert_same_messages(got, parse_datagram(new_codec(1, 1), data))


@given(st.binary(min_size=1, max_size=40), st.binary(min_size=1, max_size=11))
def test_junk_around_good_frames_falls_back(prefix, suffix):
    receiver = new_codec(1, 1)
    if prefix[0] != 0xFD:
        assert fm.decode_datagram(receiver, prefix + good()) is None
    assert fm.decode_datagram(receiver, good() + suffix) is None  # too short to be a frame
    mixed = good() + command_long(codec(0, 1, 1)) + good()
    assert fm.decode_datagram(receiver, mixed) is None
    assert len(parse_datagram(receiver, mixed)) == 11  # the fallback still reads all of it
