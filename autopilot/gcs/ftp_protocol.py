"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) for a vehicle that has no files to offer.

Why answer at all: ground stations try FTP before the older protocols. MAVProxy asks for its
parameters as the file ``@PARAM/param.pck`` first, and a vehicle that never answers costs it the
FTP timeout: its parameter list started 13 s after connecting (2026-12-18, MAVProxy 1.8), against
about 1 s once the request is refused. PX4 answers every FTP request, and a file it does not have
gets a NAK "FileNotFound", on which the client falls back at once.

This vehicle serves its parameters, missions and logs through PARAM_*, MISSION_* and LOG_*, and
has no file system to show. So it answers as a server with an empty, read-only one
(https://mavlink.io/en/services/ftp.html): the root lists as empty (EOF), every path is not found,
there is never an open session, and nothing can be created. It does not claim
MAV_PROTOCOL_CAPABILITY_FTP in AUTOPILOT_VERSION: there is nothing to fetch.

Pure: a request payload in, the reply payload out (the link sends it back to the sender). A reply
depends on the request alone, so a repeated request (a client's retry) gets the same reply, as the
protocol asks.
"""

from __future__ import annotations

import struct

PAYLOAD_LEN = 251  # FILE_TRANSFER_PROTOCOL.payload
_HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, padding, offset
HEADER_LEN = _HEADER.size  # 12
DATA_MAX = PAYLOAD_LEN - HEADER_LEN  # 239

# opcodes (MAV_FTP_OPCODE)
NONE, TERMINATE_SESSION, RESET_SESSIONS, LIST_DIRECTORY, OPEN_FILE_RO, READ_FILE, CREATE_FILE, WRITE_FILE, \
    REMOVE_FILE, CREATE_DIRECTORY, REMOVE_DIRECTORY, OPEN_FILE_WO, TRUNCATE_FILE, RENAME, CALC_FILE_CRC32, \
    BURST_READ_FILE = range(16)
ACK, NAK = 128, 129

# NAK error codes (MAV_FTP_ERR), the reply's data[0]
ERR_FAIL, ERR_FAIL_ERRNO, ERR_INVALID_DATA_SIZE, ERR_INVALID_SESSION, ERR_NO_SESSIONS_AVAILABLE, ERR_EOF, \
    ERR_UNKNOWN_COMMAND, ERR_FILE_EXISTS, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = range(1, 11)

_ROOTS = ("", "/", ".")

# what each request gets from an empty, read-only file system with no open session
_SESSION_OPS = frozenset({TERMINATE_SESSION, READ_FILE, WRITE_FILE, BURST_READ_FILE})  # need an open session
_PATH_OPS = frozenset({OPEN_FILE_RO, REMOVE_FILE, REMOVE_DIRECTORY, TRUNCATE_FILE, RENAME, CALC_FILE_CRC32})
_CREATE_OPS = frozenset({CREATE_FILE, CREATE_DIRECTORY, OPEN_FILE_WO})  # read-only: nothing is created


def reply(request: bytes | bytearray | list[int]) -> bytes:
    """The reply payload (``PAYLOAD_LEN`` bytes) to one request payload; never raises.

    ACK for None and ResetSessions; for the rest a NAK whose data[0] says why: ListDirectory of the
    root is EOF (empty) and of any other path FileNotFound; a path is never found; a session is
    never open (TerminateSession too: there is none to end); creating is FileProtected; an opcode
    outside the protocol is UnknownCommand; a request too short for its header is InvalidDataSize.
    """
    raw = bytes(bytearray(request))[:PAYLOAD_LEN]
    if len(raw) < HEADER_LEN:
        seq, opcode = (int.from_bytes(raw[:2], "little") if len(raw) >= 2 else 0), (raw[3] if len(raw) > 3 else 0)
        return _nak(seq, 0, opcode, ERR_INVALID_DATA_SIZE)
    seq, session, opcode, size, _req, _burst, _pad, _offset = _HEADER.unpack_from(raw)
    if opcode in (NONE, RESET_SESSIONS):
        return _payload(seq, session, ACK, opcode, b"")
    if opcode == LIST_DIRECTORY:
        path = raw[HEADER_LEN:HEADER_LEN + min(size, DATA_MAX)].split(b"\0", 1)[0].decode("utf-8", "replace")
        return _nak(seq, session, opcode, ERR_EOF if path.strip() in _ROOTS else ERR_FILE_NOT_FOUND)
    if opcode in _SESSION_OPS:
        return _nak(seq, session, opcode, ERR_INVALID_SESSION)
    if opcode in _PATH_OPS:
        return _nak(seq, session, opcode, ERR_FILE_NOT_FOUND)
    if opcode in _CREATE_OPS:
        return _nak(seq, session, opcode, ERR_FILE_PROTECTED)
    return _nak(seq, session, opcode, ERR_UNKNOWN_COMMAND)


def parse_reply(payload: bytes | bytearray | list[int]) -> tuple[int, int, int, int, bytes]:
    """(seq, opcode, req_opcode, size, data) of a reply payload (for tests and tools)."""
    raw = bytes(bytearray(payload))
    seq, _session, opcode, size, req_opcode, _burst, _pad, _offset = _HEADER.unpack_from(raw)
    return seq, opcode, req_opcode, size, raw[HEADER_LEN:HEADER_LEN + size]


def request(seq: int, opcode: int, path: str = "", session: int = 0, offset: int = 0, size: int | None = None) -> bytes:
    """A request payload (for tests and tools): ``path`` as its data."""
    data = path.encode()[:DATA_MAX]
    n = len(data) if size is None else size
    return (_HEADER.pack(seq % 65536, session, opcode, n, 0, 0, 0, offset) + data).ljust(PAYLOAD_LEN, b"\0")


def _nak(seq: int, session: int, req_opcode: int, error: int) -> bytes:
    return _payload(seq, session, NAK, req_opcode, bytes([error]))


def _payload(seq: int, session: int, opcode: int, req_opcode: int, data: bytes) -> bytes:
    # the reply's sequence number is the request's plus one (wrapping), as the protocol asks
    head = _HEADER.pack((seq + 1) % 65536, session, opcode, len(data), req_opcode, 0, 0, 0)
    return (head + data).ljust(PAYLOAD_LEN, b"\0")


__all__ = ["ACK", "NAK", "PAYLOAD_LEN", "parse_reply", "reply", "request"]
