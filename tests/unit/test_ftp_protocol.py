"""MAVLink FTP answered as an empty, read-only file system (autopilot.gcs.ftp_protocol): the pure
reply function, then over a real GcsLink with a pymavlink client, signed link or not."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs import ftp_protocol as ftp
from autopilot.gcs.testing import LinkHarness

M = mavlink


@pytest.mark.parametrize(("opcode", "path", "code"), [
    (ftp.LIST_DIRECTORY, "/", ftp.ERR_EOF),  # the root is there, and empty
    (ftp.LIST_DIRECTORY, "", ftp.ERR_EOF),
    (ftp.LIST_DIRECTORY, "/fs/microsd", ftp.ERR_FILE_NOT_FOUND),
    (ftp.OPEN_FILE_RO, "@PARAM/param.pck?withdefaults=1", ftp.ERR_FILE_NOT_FOUND),  # MAVProxy's first ask
    (ftp.CALC_FILE_CRC32, "/a.txt", ftp.ERR_FILE_NOT_FOUND),
    (ftp.REMOVE_FILE, "/a.txt", ftp.ERR_FILE_NOT_FOUND),
    (ftp.RENAME, "/a\0/b", ftp.ERR_FILE_NOT_FOUND),
    (ftp.READ_FILE, "", ftp.ERR_INVALID_SESSION),  # no session is ever open
    (ftp.BURST_READ_FILE, "", ftp.ERR_INVALID_SESSION),
    (ftp.WRITE_FILE, "data", ftp.ERR_INVALID_SESSION),
    (ftp.TERMINATE_SESSION, "", ftp.ERR_INVALID_SESSION),
    (ftp.CREATE_FILE, "/new.txt", ftp.ERR_FILE_PROTECTED),  # read-only
    (ftp.OPEN_FILE_WO, "/new.txt", ftp.ERR_FILE_PROTECTED),
    (ftp.CREATE_DIRECTORY, "/d", ftp.ERR_FILE_PROTECTED),
    (16, "/", ftp.ERR_UNKNOWN_COMMAND),  # not in the protocol (MAVProxy's ListDirectoryWithTime)
    (200, "", ftp.ERR_UNKNOWN_COMMAND),
])
def test_each_request_gets_its_nak(opcode, path, code):
    seq, op, req, size, data = ftp.parse_reply(ftp.reply(ftp.request(41, opcode, path)))
    assert (seq, op, req, size, data) == (42, ftp.NAK, opcode, 1, bytes([code]))


@pytest.mark.parametrize("opcode", [ftp.NONE, ftp.RESET_SESSIONS])
def test_none_and_reset_sessions_are_acked(opcode):
    assert ftp.parse_reply(ftp.reply(ftp.request(7, opcode))) == (8, ftp.ACK, opcode, 0, b"")


def test_sequence_wraps_and_a_retry_gets_the_same_reply():
    first = ftp.reply(ftp.request(65535, ftp.OPEN_FILE_RO, "/x"))
    assert ftp.parse_reply(first)[0] == 0
    assert ftp.reply(ftp.request(65535, ftp.OPEN_FILE_RO, "/x")) == first  # the protocol's resend rule


@given(st.binary(max_size=300))
def test_any_payload_gets_a_reply_and_never_raises(raw):
    out = ftp.reply(raw)
    assert len(out) == ftp.PAYLOAD_LEN
    _, op, _, size, data = ftp.parse_reply(out)
    assert op in (ftp.ACK, ftp.NAK) and size == len(data) and size <= 1


def test_a_short_request_is_invalid_data_size():
    assert ftp.parse_reply(ftp.reply(b"\x05\x00\x00\x04"))[1:] == (ftp.NAK, ftp.OPEN_FILE_RO, 1,
                                                                  bytes([ftp.ERR_INVALID_DATA_SIZE]))


def _ftp_reply(h: LinkHarness, payload: bytes, target_system: int = 1):
    h.mav.file_transfer_protocol_send(0, target_system, 1, payload)
    return h.wait("FILE_TRANSFER_PROTOCOL", timeout_s=3.0)


def test_a_ground_station_gets_the_nak_over_the_link():
    h = LinkHarness()
    try:
        msg = _ftp_reply(h, ftp.request(3, ftp.OPEN_FILE_RO, "@PARAM/param.pck"))
        assert msg is not None
        assert (msg.target_system, msg.target_component) == (h.mav.srcSystem, h.mav.srcComponent)  # to the asker
        assert ftp.parse_reply(msg.payload) == (4, ftp.NAK, ftp.OPEN_FILE_RO, 1, bytes([ftp.ERR_FILE_NOT_FOUND]))
        assert _ftp_reply(h, ftp.request(5, ftp.OPEN_FILE_RO, "/x"), target_system=9) is None  # not ours: silence
    finally:
        h.close()


def test_a_keyless_client_gets_the_nak_on_a_signed_link_too():
    h = LinkHarness(signing_key=bytes(range(32)))
    try:
        msg = _ftp_reply(h, ftp.request(3, ftp.OPEN_FILE_RO, "@PARAM/param.pck"))  # h.mav does not sign
        assert msg is not None and ftp.parse_reply(msg.payload)[1] == ftp.NAK
    finally:
        h.close()
