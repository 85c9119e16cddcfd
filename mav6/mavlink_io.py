"""Link plumbing shared by every MAVLink endpoint of the project.

The only module outside the link code proper that touches pymavlink; it
holds no policy, just the safe way to turn one datagram into messages.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink


def new_codec(system_id: int, component_id: int) -> mavlink.MAVLink:
    """A MAVLink 2 encoder/decoder with robust parsing (bad bytes are skipped, never raised)."""
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    return mav


def parse_datagram(mav: mavlink.MAVLink, data: bytes) -> list:
    """Decode every good message of one UDP datagram.

    Each datagram is parsed on its own (the parser's leftover bytes from a
    truncated earlier datagram are dropped first), so a broken datagram
    can never corrupt the next one. Bad frames (wrong CRC, unknown id,
    garbage) are dropped; nothing here raises.
    """
    mav.buf = bytearray()
    mav.buf_index = 0
    try:
        msgs = mav.parse_buffer(data) or []
    except Exception:  # noqa: BLE001 - the codec may raise on crafted input; drop the datagram
        return []
    return [m for m in msgs if m.get_type() != "BAD_DATA"]
