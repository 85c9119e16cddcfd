"""Parsing of pymavlink-style UDP addresses given on command lines.

``udpout:HOST:PORT`` (send to), ``udpin:HOST:PORT`` / ``udp:HOST:PORT``
(listen on), or a bare ``HOST:PORT``. Only UDP is used by this project.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass


class AddressError(ValueError):
    pass


@dataclass(frozen=True)
class UdpAddress:
    mode: str  # "out" (we send to it) or "in" (we listen on it)
    host: str
    port: int

    @property
    def sockaddr(self) -> tuple[str, int]:
        return (self.host, self.port)

    def __str__(self) -> str:
        return f"udp{self.mode}:{self.host}:{self.port}"


def parse_udp_url(text: str, default_mode: str = "out") -> UdpAddress:
    """Parse and resolve an address; raises :class:`AddressError` with one sentence."""
    mode = default_mode
    rest = text.strip()
    for prefix, m in (("udpout:", "out"), ("udpin:", "in"), ("udp:", "in"), ("udp://", "in")):
        if rest.startswith(prefix):
            mode, rest = m, rest[len(prefix):]
            break
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise AddressError(f"address {text!r} is not of the form [udpout:|udpin:]HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise AddressError(f"address {text!r}: port {port_text!r} is not a number") from None
    if not 0 < port < 65536:
        raise AddressError(f"address {text!r}: port {port} is outside 1-65535")
    try:
        resolved = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
    except (socket.gaierror, UnicodeError):
        raise AddressError(f"address {text!r}: host {host!r} cannot be resolved") from None
    return UdpAddress(mode, resolved, port)
