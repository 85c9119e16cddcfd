"""UDP transport and MAVLink codec of one ground-station link.

The socket is non-blocking and bound to the local address; datagrams go to
the configured remote and, like PX4, also to whichever address last sent us
a packet (so a client on another port works). Each datagram is parsed on its
own by pymavlink in robust mode: garbage, truncated frames, wrong CRCs and
unknown ids come out as bad data and are counted, never raised.
"""

from __future__ import annotations

import errno
import socket
from collections.abc import Iterator
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

Address = tuple[str, int]

MAX_DATAGRAM_BYTES = 65535
MAX_DATAGRAMS_PER_POLL = 10000  # a bound so a flood cannot starve the runner


class LinkError(RuntimeError):
    """A link could not be set up; the message is one sentence for a user."""


def parse_udp_address(text: str, default_host: str = "127.0.0.1") -> Address:
    """'udpin:0.0.0.0:14550', 'udp:host:port', 'udpout:host:port', 'host:port' or 'port' → (host, port)."""
    t = text.strip()
    for prefix in ("udpin:", "udpout:", "udp:", "udpbcast:"):
        if t.startswith(prefix):
            t = t[len(prefix):]
            break
    host, sep, port = t.rpartition(":")
    if not sep:
        host, port = default_host, t
    try:
        p = int(port)
    except ValueError:
        raise LinkError(f"{text!r} is not a UDP address (host:port)") from None
    if not 0 <= p < 65536:  # 0 binds an ephemeral port
        raise LinkError(f"port {p} in {text!r} is outside 0-65535")
    return (host or default_host, p)


class _NullFile:
    """pymavlink wants a file to write to; the transport sends by itself."""

    def write(self, buf: bytes) -> None:  # pragma: no cover - never called
        pass


@dataclass
class LinkStats:
    datagrams_in: int = 0
    messages_in: int = 0
    bad_data_in: int = 0
    datagrams_out: int = 0
    send_errors: int = 0


class UdpMavlink:
    """One bound UDP socket with a MAVLink 2 encoder and a robust parser."""

    def __init__(self, local: Address, remote: Address, sysid: int, compid: int) -> None:
        self.local = local
        self.remote = remote
        self.last_sender: Address | None = None
        self.stats = LinkStats()
        self.mav = mavlink.MAVLink(_NullFile(), srcSystem=sysid, srcComponent=compid)
        self._parser = mavlink.MAVLink(_NullFile(), srcSystem=sysid, srcComponent=compid)
        self._parser.robust_parsing = True
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(local)
        except OSError as e:
            sock.close()
            if e.errno == errno.EADDRINUSE:
                raise LinkError(f"UDP port {local[1]} on {local[0]} is already in use") from None
            raise LinkError(f"cannot bind UDP {local[0]}:{local[1]}: {e.strerror}") from None
        sock.setblocking(False)
        self.sock = sock

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    # --- receive ------------------------------------------------------------
    def receive(self) -> Iterator[tuple[mavlink.MAVLink_message, Address]]:
        """Every message of every pending datagram, without blocking."""
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on some systems
                continue
            self.stats.datagrams_in += 1
            for msg in self._parse_datagram(data):
                if msg.get_type() == "BAD_DATA":
                    self.stats.bad_data_in += 1
                    continue
                self.stats.messages_in += 1
                self.last_sender = (addr[0], addr[1])
                yield msg, self.last_sender

    def _parse_datagram(self, data: bytes) -> list[mavlink.MAVLink_message]:
        p = self._parser
        # A datagram holds whole frames: never let a truncated one swallow the next datagram.
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False
        try:
            return p.parse_buffer(data) or []
        except Exception:  # robust mode should not raise; a decoder bug must not stop the link
            self.stats.bad_data_in += 1
            return []

    # --- send -----------------------------------------------------------------
    def destinations(self) -> list[Address]:
        if self.last_sender is None or self.last_sender == self.remote:
            return [self.remote]
        return [self.remote, self.last_sender]

    def encode(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(buf)

    def send(self, msg: mavlink.MAVLink_message, to: Address | None = None) -> None:
        """Send to ``to``, or to every destination when None."""
        buf = self.encode(msg)
        for addr in [to] if to is not None else self.destinations():
            try:
                self.sock.sendto(buf, addr)
                self.stats.datagrams_out += 1
            except OSError:  # full buffer, unreachable, refused: UDP drops, so do we
                self.stats.send_errors += 1
