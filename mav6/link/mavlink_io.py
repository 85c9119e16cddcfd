"""Link plumbing shared by every MAVLink endpoint of the project.

The only module outside the link code proper that touches pymavlink; it
holds no policy, just the safe way to turn one datagram into messages.

What a datagram can cost is bounded: at most ``MAX_ITEMS_PER_DATAGRAM``
frames or runs of garbage are decoded from one datagram and the rest is
dropped. A legitimate datagram holds one frame (a ground station) or one
lockstep tick of five; a crafted 64 KiB datagram of minimal v1 frames
would otherwise cost 20 000 decodes (about 0.2 s of CPU) each.
"""

from __future__ import annotations

import socket

from pymavlink.dialects.v20 import common as mavlink

MAX_ITEMS_PER_DATAGRAM = 64
MAX_DATAGRAMS_PER_READ = 1000  # a flood cannot keep a reader reading: the rest waits in the socket


def new_codec(system_id: int, component_id: int) -> mavlink.MAVLink:
    """A MAVLink 2 encoder/decoder with robust parsing (bad bytes are skipped, never raised)."""
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    return mav


def read_datagram(sock: socket.socket, buf: bytearray) -> tuple[int, tuple] | None:
    """(length, sender) of the next datagram waiting in the non-blocking ``sock``, read into ``buf``; None
    when the socket is empty or reports an error (e.g. an earlier datagram's ICMP port unreachable). The
    lockstep loops call it in a plain loop, at most MAX_DATAGRAMS_PER_READ times a turn (a generator
    started and closed each tick cost ~1 µs more)."""
    try:
        return sock.recvfrom_into(buf)
    except OSError:  # (BlockingIOError, InterruptedError: nothing more now)
        return None


def advance_seq(mav: mavlink.MAVLink) -> None:
    """Move the link to its next sequence number, as ``MAVLink.send`` does (``pack()`` never does)."""
    mav.seq = (mav.seq + 1) % 256


def pack_frame(mav: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> bytes:
    """``msg`` packed as the link's next frame: its bytes, then the sequence number advanced."""
    out = msg.pack(mav)
    advance_seq(mav)
    return out


def is_good(msg: mavlink.MAVLink_message) -> bool:
    """False for pymavlink's BAD_DATA (garbage, wrong CRC, refused signature) and for a frame
    of an id the dialect does not know (pymavlink returns those unchecked: no CRC_EXTRA)."""
    return not isinstance(msg, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown))


def parse_frames(mav: mavlink.MAVLink, data: bytes) -> list:
    """Every item of one UDP datagram, good or bad, at most ``MAX_ITEMS_PER_DATAGRAM``.

    Each datagram is parsed on its own (the parser's leftover bytes from a
    truncated earlier datagram are dropped first), so a broken datagram
    can never corrupt the next one. Nothing here raises: a decoder
    exception on crafted input ends the datagram.
    """
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False
    out: list = []
    try:
        m = mav.parse_char(data)
        while m is not None:
            out.append(m)
            if len(out) >= MAX_ITEMS_PER_DATAGRAM:
                break
            m = mav.parse_char(b"")
    except Exception:  # noqa: BLE001 - the codec may raise on crafted input; drop the rest
        pass
    mav.buf = bytearray()
    mav.buf_index = 0
    return out


def parse_datagram(mav: mavlink.MAVLink, data: bytes) -> list:
    """Decode every good message of one UDP datagram (see :func:`parse_frames`).

    Bad frames (wrong CRC, unknown id, garbage) are dropped; nothing here raises.
    """
    return [m for m in parse_frames(mav, data) if is_good(m)]
