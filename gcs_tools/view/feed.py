"""The live feed: the autopilot's ground-station link and the SITL's truth side stream.

The viewer only listens on the GCS (or API) port: it sends no HEARTBEAT
(so the autopilot never counts it as a ground station whose loss would
trigger a failsafe) and no command. What it does send, to the address the
autopilot's datagrams come from, is the mission download (MISSION_REQUEST_LIST,
MISSION_REQUEST_INT, MISSION_ACK), which reads and changes nothing. To the
SITL it sends one small datagram a second to keep its truth lease
(``sitl/truth_stream.py``); if no SITL answers there, the page simply shows no
truth.
"""

from __future__ import annotations

import errno
import select
import socket
import time

from gcs_tools.connect import ToolError
from gcs_tools.view.replay import mavlink  # pymavlink's common dialect, MAVLink 2 (set up there)
from gcs_tools.view.state import FlightState
from mav6.link.mavlink_io import new_codec, parse_datagram
from mav6.link.ports import AUTOPILOT_COMPONENT_ID

VIEWER_SYSID, VIEWER_COMPID = 255, 191
TRUTH_HELLO_S = 1.0  # wall clock between lease renewals (the SITL's lease is 3 s)
MISSION_RETRY_S = 2.0


def _bind_udp(host: str, port: int, what: str) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        if e.errno == errno.EADDRINUSE:
            raise ToolError(f"UDP port {port} ({what}) is already in use by another program (QGroundControl? "
                            "gcs_tools goto?): close it, or view another port with --api / --connect") from None
        raise ToolError(f"cannot listen on UDP {host}:{port}: {e.strerror}") from None
    s.setblocking(False)
    return s


class LiveFeed:
    def __init__(self, host: str, port: int, truth_addr: tuple[str, int] | None) -> None:
        self.url = f"udpin:{host}:{port}"
        self.gcs = _bind_udp(host, port, "the vehicle's ground-station link")
        self.truth = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if truth_addr else None
        if self.truth is not None:
            self.truth.bind(("127.0.0.1", 0))
            self.truth.setblocking(False)
        self.truth_addr = truth_addr
        self.mav = new_codec(VIEWER_SYSID, VIEWER_COMPID)
        self.vehicle_addr: tuple[str, int] | None = None
        self.system_id: int | None = None
        self._next_hello = 0.0
        self._next_mission = 0.0
        self.last_heard = 0.0
        self.on_phase_change = None  # called right after a message that changed the Table I phase
        self._acked: int | None = None  # the mission count whose download was acknowledged

    def close(self) -> None:
        self.gcs.close()
        if self.truth is not None:
            self.truth.close()

    def wait_vehicle(self, state: FlightState, timeout_s: float) -> None:
        """Until the autopilot's first HEARTBEAT, else one sentence."""
        deadline = time.monotonic() + timeout_s
        others = 0
        while time.monotonic() < deadline:
            others += self.poll(state, 0.2)
            if self.system_id is not None:
                return
        if others:
            raise ToolError(f"messages arrive on {self.url} but no vehicle HEARTBEAT within {timeout_s:g} s: "
                            "is that a vehicle's port?")
        raise ToolError(f"no heartbeat on {self.url} within {timeout_s:g} s: is the stack running "
                        "(gcs_tools stack) with the same -i?")

    def poll(self, state: FlightState, timeout_s: float) -> int:
        """Take what has arrived (waiting up to ``timeout_s``); the number of messages read on the GCS port."""
        now = time.monotonic()
        if self.truth is not None and now >= self._next_hello:
            self._next_hello = now + TRUTH_HELLO_S
            try:
                self.truth.sendto(b"\x00", self.truth_addr)  # any datagram keeps the lease
            except OSError:
                pass  # no SITL there (yet): no truth on the page
        socks = [self.gcs] + ([self.truth] if self.truth is not None else [])
        ready, _, _ = select.select(socks, [], [], timeout_s)
        n = 0
        for s in ready:
            while True:
                try:
                    data, addr = s.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # ICMP from a port nobody listens on: nothing to read
                    break
                for m in parse_datagram(self.mav, data):
                    if s is self.gcs:
                        n += 1
                        if self.system_id is None and m.get_type() == "HEARTBEAT" \
                                and m.get_srcComponent() == AUTOPILOT_COMPONENT_ID \
                                and m.type != mavlink.MAV_TYPE_GCS:
                            self.system_id, self.vehicle_addr = m.get_srcSystem(), addr
                        if m.get_srcSystem() != self.system_id:
                            continue
                        self.last_heard = time.monotonic()
                    changes = len(state.phase_changes)
                    state.ingest(m)
                    if len(state.phase_changes) != changes and self.on_phase_change is not None:
                        self.on_phase_change()  # drawn at once: a phase can be shorter than a frame
        if self.vehicle_addr is not None:
            self._mission_download(state)
        return n

    def _send(self, msg) -> None:
        try:
            self.gcs.sendto(msg.pack(self.mav), self.vehicle_addr)
            self.mav.seq = (self.mav.seq + 1) % 256
        except OSError:
            pass

    def _mission_download(self, state: FlightState) -> None:
        """The mission protocol's download, one request at a time, retried; read-only."""
        now = time.monotonic()
        if now < self._next_mission:
            return
        tgt = (self.system_id, AUTOPILOT_COMPONENT_ID)
        if state.mission_count is None:
            self._send(self.mav.mission_request_list_encode(*tgt, 0))
            self._next_mission = now + MISSION_RETRY_S
            return
        missing = state.missing_mission_items()
        if missing:
            self._send(self.mav.mission_request_int_encode(*tgt, missing[0], 0))
            self._next_mission = now + 0.2
        elif state.mission_count and self._acked != state.mission_count:
            self._send(self.mav.mission_ack_encode(*tgt, mavlink.MAV_MISSION_ACCEPTED, 0))
            self._acked = state.mission_count
            self._next_mission = now + MISSION_RETRY_S
