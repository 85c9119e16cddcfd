"""UDP transport and MAVLink codec of one ground-station link.

The socket is non-blocking and bound to the local address; datagrams go to
the configured remote and, like PX4, also to whichever address last sent us
a packet (so a client on another port works). What a link sends in one
service (its streams, events, paced lists) goes several frames to a datagram
(``begin_batch`` / ``flush``), as PX4 does; answers go at once, one a datagram.
Each datagram is parsed on its own by pymavlink in robust mode (``mav6.link.mavlink_io.parse_frames``): garbage,
truncated frames, wrong CRCs and unknown ids come out as bad data and are
counted, never raised.

Nobody listening: on Linux the socket asks for the ICMP errors its datagrams cause (``IP_RECVERR``).
A destination whose port nobody has bound (QGroundControl not started yet, on this host) answers
"port unreachable"; it is then *refused* (:meth:`UdpMavlink.listening`), and the link sends it only
what is not a stream (HEARTBEAT, command answers, texts) until a datagram to it goes without that
answer, or it sends us one. A passive listener (``udpin:0.0.0.0:14550`` that never sends) has bound
the port, so it gets every stream; a remote host that sends no ICMP back gets them all, as before.

MAVLink 2 signing (README "Signing"), when a key is given: every outgoing
frame is signed, and pymavlink's ``MAVLink.signing`` checks every incoming
one; a frame that is unsigned or wrongly signed is handed to the owner's
``accept_unsigned(msg_id)``, and the ids it refuses are dropped and listed
in :attr:`UdpMavlink.refused`. Only the hashing is pymavlink's; two things
are added around it: the outgoing timestamp never falls behind the wall
clock (10 µs units since 2015-01-01, as the signing spec asks), and a
wrongly signed frame can no longer advance a stream's replay timestamp
(pymavlink records it before checking the signature, so one forged frame
with a far-future timestamp would lock the real ground station out).
"""

from __future__ import annotations

import errno
import socket
import string
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from mav6.link.mavlink_io import is_good, pack_frame, parse_frames

Address = tuple[str, int]

MAX_DATAGRAM_BYTES = 65535
# A batch's datagram stays under an Ethernet payload (1472 bytes of UDP), so a ground station on another
# host gets it unfragmented; a MAVLink 2 frame is at most 280 bytes.
BATCH_BYTES = 1400
MAX_DATAGRAMS_PER_POLL = 1000  # a bound so a flood cannot starve the runner (a datagram costs <= ~2 ms)
SIGNING_KEY_BYTES = 32
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, the signing timestamp's origin
_INVALID_SIGNATURE = "Invalid signature"  # pymavlink's reason on a refused frame
# Linux's IP_RECVERR (not in Python's socket module): the socket's ICMP errors queued with the destination
_IP_RECVERR = getattr(socket, "IP_RECVERR", 11 if sys.platform.startswith("linux") else None)
_MSG_ERRQUEUE = getattr(socket, "MSG_ERRQUEUE", None)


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


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte secret of a key file: 64 hex digits (whitespace ignored) or 32 raw bytes."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise LinkError(f"cannot read the signing key {path}: {e.strerror}") from None
    text = data.decode("ascii", errors="replace").strip()
    if len(text) == 2 * SIGNING_KEY_BYTES and all(c in string.hexdigits for c in text):
        return bytes.fromhex(text)
    if len(data) == SIGNING_KEY_BYTES:
        return data
    raise LinkError(f"signing key {path} must hold {2 * SIGNING_KEY_BYTES} hex digits or "
                    f"{SIGNING_KEY_BYTES} raw bytes, not {len(data)} bytes")


def signing_timestamp_now() -> int:
    """The signing clock: 10 µs units since 2015-01-01 UTC."""
    return int(max(time.time() - SIGNING_EPOCH_UNIX_S, 0.0) * 100_000)


class _Parser(mavlink.MAVLink):
    """pymavlink's codec, but a frame whose signature fails leaves the stream's timestamp alone."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        stamps = self.signing.stream_timestamps
        key = (msgbuf[-13], srcSystem, srcComponent)
        before = stamps.get(key)
        ok = super().check_signature(msgbuf, srcSystem, srcComponent)
        if not ok:
            if before is None:
                stamps.pop(key, None)
            else:
                stamps[key] = before
        return ok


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
    refused_in: int = 0  # unsigned or wrongly signed frames refused by the signing policy


class UdpMavlink:
    """One bound UDP socket with a MAVLink 2 encoder and a robust parser.

    ``signing_key`` (32 bytes) turns signing on: outgoing frames are signed
    with ``link_id``, and an incoming frame without a good signature is
    accepted only when ``accept_unsigned(msg_id)`` says so (default: never).
    """

    def __init__(self, local: Address, remote: Address, sysid: int, compid: int,
                 signing_key: bytes | None = None, link_id: int = 0,
                 accept_unsigned: Callable[[int], bool] = lambda msg_id: False) -> None:
        self.local = local
        self.remote = remote
        self.last_sender: Address | None = None
        self._batch: dict[Address, bytearray] | None = None  # begin_batch .. flush
        self.stats = LinkStats()
        self.mav = mavlink.MAVLink(_NullFile(), srcSystem=sysid, srcComponent=compid)
        self._parser = _Parser(_NullFile(), srcSystem=sysid, srcComponent=compid)
        self._parser.robust_parsing = True
        self.signing = signing_key is not None
        self.refused: list[int] = []  # ids of refused frames since the owner last cleared it
        if signing_key is not None:
            if len(signing_key) != SIGNING_KEY_BYTES:
                raise LinkError(f"a signing key has {SIGNING_KEY_BYTES} bytes, not {len(signing_key)}")
            now = signing_timestamp_now()
            out = self.mav.signing
            out.secret_key, out.link_id, out.sign_outgoing, out.timestamp = bytes(signing_key), link_id, True, now
            inp = self._parser.signing
            inp.secret_key, inp.link_id, inp.timestamp = bytes(signing_key), link_id, now

            def unsigned(_mav: mavlink.MAVLink, msg_id: int) -> bool:
                if accept_unsigned(msg_id):
                    return True
                self.refused.append(msg_id)
                return False

            inp.allow_unsigned_callback = unsigned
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
        self._refused: set[Address] = set()  # destinations that answered "port unreachable"
        self._recverr = False
        if _IP_RECVERR is not None and _MSG_ERRQUEUE is not None:
            try:
                sock.setsockopt(socket.IPPROTO_IP, _IP_RECVERR, 1)
                self._recverr = True
            except OSError:  # not this system's: every destination counts as listening
                pass

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    # --- receive ------------------------------------------------------------
    def receive(self) -> Iterator[tuple[mavlink.MAVLink_message, Address]]:
        """Every message of every pending datagram, without blocking."""
        self._drain_errors()  # (a queued ICMP error makes the socket readable too)
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on some systems
                self._drain_errors()
                continue
            self.stats.datagrams_in += 1
            if self._refused:
                self._refused.discard((addr[0], addr[1]))  # it sends: it listens
            if self.signing:  # a new stream must be at most a minute behind now, not behind our start
                self._parser.signing.timestamp = max(self._parser.signing.timestamp, signing_timestamp_now())
            for msg in self._parse_datagram(data):
                if not is_good(msg):
                    if getattr(msg, "reason", None) == _INVALID_SIGNATURE:
                        self.stats.refused_in += 1
                    else:
                        self.stats.bad_data_in += 1
                    continue
                self.stats.messages_in += 1
                self.last_sender = (addr[0], addr[1])
                yield msg, self.last_sender

    def _parse_datagram(self, data: bytes) -> list[mavlink.MAVLink_message]:
        # A datagram holds whole frames: never let a truncated one swallow the next datagram.
        return parse_frames(self._parser, data)

    @staticmethod
    def is_signed(msg: mavlink.MAVLink_message) -> bool:
        """True when the frame carried a signature that checked out against our key."""
        return bool(getattr(msg, "_signed", False))

    # --- send -----------------------------------------------------------------
    def destinations(self) -> list[Address]:
        if self.last_sender is None or self.last_sender == self.remote:
            return [self.remote]
        return [self.remote, self.last_sender]

    def listening(self) -> bool:
        """Is anybody listening at one of our destinations? False when every one has answered our datagrams
        with "port unreachable" (module docstring): the link then sends no streams but the HEARTBEAT."""
        if not self._refused:
            return True
        return any(a not in self._refused for a in self.destinations())

    def _drain_errors(self) -> None:
        """Read the socket's queued ICMP errors: a "port unreachable" marks its destination refused."""
        if not self._recverr:
            return
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                _, anc, _, addr = self.sock.recvmsg(1, 256, _MSG_ERRQUEUE)
            except OSError:  # (BlockingIOError: the queue is empty)
                return
            # struct sock_extended_err begins with ee_errno (u32)
            code = next((int.from_bytes(data[:4], sys.byteorder) for level, kind, data in anc
                         if level == socket.IPPROTO_IP and kind == _IP_RECVERR and len(data) >= 4), None)
            if code == errno.ECONNREFUSED and addr:
                self._refused.add((addr[0], addr[1]))

    def encode(self, msg: mavlink.MAVLink_message) -> bytes:
        if self.signing:
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, signing_timestamp_now())
        return bytes(pack_frame(self.mav, msg))

    def begin_batch(self) -> None:
        """Until :meth:`flush`, frames sent are packed several to a datagram per destination (up to
        :data:`BATCH_BYTES`), as PX4 packs its streams: a link's service then costs the ground
        station one wake-up, not one per message, and this process one ``sendto`` per destination."""
        if self._batch is None:
            self._batch = {}

    def flush(self) -> None:
        """Send what :meth:`begin_batch` held, and send frames one a datagram again."""
        batch, self._batch = self._batch, None
        for addr, frames in (batch or {}).items():
            if frames:
                self._send_datagram(bytes(frames), addr)

    def send(self, msg: mavlink.MAVLink_message, to: Address | None = None) -> None:
        """Send to ``to``, or to every destination when None (held for the batch's datagram, if one is open)."""
        buf = self.encode(msg)
        batch = self._batch
        for addr in [to] if to is not None else self.destinations():
            if batch is None:
                self._send_datagram(buf, addr)
                continue
            frames = batch.setdefault(addr, bytearray())  # the frames held for addr, back to back
            if frames and len(frames) + len(buf) > BATCH_BYTES:
                self._send_datagram(bytes(frames), addr)
                frames.clear()
            frames += buf

    def _send_datagram(self, buf: bytes, addr: Address) -> None:
        # a refused destination is tried again with every datagram it still gets (a HEARTBEAT a second):
        # without a new refusal right after it (loopback answers at once), it counts as listening again
        probing = addr in self._refused
        if probing:
            self._refused.discard(addr)
        for attempt in (0, 1):
            try:
                self.sock.sendto(buf, addr)
                self.stats.datagrams_out += 1
                break
            except ConnectionRefusedError:  # an earlier datagram's ICMP error, reported on this call
                self._drain_errors()
                if attempt:
                    self.stats.send_errors += 1
            except OSError:  # full buffer, unreachable: UDP drops, so do we
                self.stats.send_errors += 1
                break
        if probing:
            self._drain_errors()
