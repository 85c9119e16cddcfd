"""Test support: a pymavlink client talking over real UDP to a GcsLink in this process.

The harness pumps the link (poll + tick) and the client in one loop until the
expected message arrives or a deadline passes: no sleeps stand in for
synchronisation. ``select`` waits for a socket to become readable, a few
milliseconds at most, so the loop does not spin.
"""

from __future__ import annotations

import select
import time
from collections.abc import Callable, Mapping

from pymavlink import mavutil

from autopilot.gcs.fake import FakeVehicle
from autopilot.gcs.link import GcsLink

CLIENT_SYSID = 255
CLIENT_COMPID = 190  # MAV_COMP_ID_MISSIONPLANNER, as ground stations use


def udp_client(port: int = 0) -> mavutil.mavudp:
    """A pymavlink MAVLink 2 client listening on 127.0.0.1:port (0: any free port)."""
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common",
                                   source_system=CLIENT_SYSID, source_component=CLIENT_COMPID)
    c.target_system = 1
    c.target_component = 1
    return c


def client_port(client: mavutil.mavudp) -> int:
    return client.port.getsockname()[1]


def point_client_at(client: mavutil.mavudp, addr: tuple[str, int]) -> None:
    """Make a udpin client send to ``addr`` before it has heard from it."""
    client.last_address = addr
    clients = getattr(client, "clients", None)
    if clients is not None:  # pymavlink >= 2.4.4x keeps a set of peers
        clients.add(addr)
        client.clients_last_alive[addr] = time.time()


class LinkHarness:
    """A FakeVehicle behind a GcsLink, and a pymavlink client that is its remote."""

    def __init__(self, vehicle: FakeVehicle | None = None,
                 rates_hz: Mapping[int | str, float] | None = None, signing_key: bytes | None = None) -> None:
        self.vehicle = vehicle or FakeVehicle()
        self.client = udp_client()
        self.link = GcsLink(self.vehicle, ("127.0.0.1", 0), ("127.0.0.1", client_port(self.client)), rates_hz,
                            signing_key=signing_key)
        point_client_at(self.client, self.link.local_address)
        self.inbox: list = []

    @property
    def mav(self):
        """The client's encoder: ``h.mav.command_long_send(...)``."""
        return self.client.mav

    def send_raw(self, data: bytes) -> None:
        self.client.port.sendto(data, self.link.local_address)

    def pump(self, timeout_s: float = 0.002) -> None:
        """One round: wait briefly for data, then link poll + tick, then read the client."""
        select.select([self.link.fileno(), self.client.port.fileno()], [], [], timeout_s)
        now = time.monotonic()
        self.link.poll(now)
        self.link.tick(now)
        while True:
            m = self.client.recv_msg()
            if m is None:
                break
            if m.get_type() != "BAD_DATA":
                self.inbox.append(m)

    def wait(self, msg_type: str, pred: Callable | None = None, timeout_s: float = 3.0):
        """The first message of ``msg_type`` (matching ``pred``) in the inbox, removed; None on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            for i, m in enumerate(self.inbox):
                if m.get_type() == msg_type and (pred is None or pred(m)):
                    return self.inbox.pop(i)
            if time.monotonic() > deadline:
                return None
            self.pump()

    def collect(self, duration_s: float) -> list:
        """Pump for ``duration_s`` of wall time and return everything received (a rate window)."""
        self.inbox.clear()
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.pump()
        out, self.inbox = self.inbox, []
        return out

    def drop(self, msg_type: str | None = None) -> None:
        """Forget received messages (of one type, or all)."""
        self.inbox = [m for m in self.inbox if msg_type is not None and m.get_type() != msg_type]

    def close(self) -> None:
        self.link.close()
        self.client.close()
