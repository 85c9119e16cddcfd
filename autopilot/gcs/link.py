"""One MAVLink link to ground stations: :class:`GcsLink`, and :class:`GcsLinkSet`.

Single-threaded and non-blocking. The runner calls, between simulator steps::

    links = GcsLinkSet.for_instance(vehicle, Ports(instance))   # GCS + API links
    ...
    links.poll(now_wall_s)   # read and handle every pending datagram
    links.tick(now_wall_s)   # send due streams, vehicle events, paced lists
    # links.filenos() for select()

``GcsLinkSet.tick`` drains ``vehicle.drain_events()`` once and gives the
events to every link (STATUSTEXT, MISSION_ITEM_REACHED reach every ground
station); a parameter set on one link is echoed on the others too.
Nothing that arrives on the wire can raise out of ``poll``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterable, Mapping, Sequence

from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs import ftp_protocol
from autopilot.gcs.commands import CommandHandler, args_from_command_int, args_from_command_long
from autopilot.gcs.follow_decode import decode_follow_target
from autopilot.gcs.interface import (
    RC_CHANNEL_COUNT,
    CommandOutcome,
    MavResult,
    MissionCurrentChangedEvent,
    MissionItemReachedEvent,
    OffboardSetpoint,
    PhaseBeganEvent,
    RcOverride,
    Severity,
    StatusTextEvent,
    StickSource,
    Telemetry,
    VehicleEvent,
    VehicleInterface,
)
from autopilot.gcs.log_protocol import LogServer
from autopilot.gcs.mission_protocol import MissionServer
from autopilot.gcs.offboard_decode import decode_attitude, decode_global, decode_local
from autopilot.gcs.params_protocol import ParamServer
from autopilot.gcs.px4_modes import decode_custom_mode, decode_set_mode
from autopilot.gcs.streams import MessageBuilder, StreamSchedule
from autopilot.gcs.transport import Address, LinkError, UdpMavlink, parse_udp_address
from autopilot.rc import ManualControlGate, manual_control_channels
from mav6.link.ports import Ports

M = mavlink
log = logging.getLogger(__name__)
UINT16_MAX = 0xFFFF
STATUSTEXT_LEN = 50
_OFFBOARD_WARN_INTERVAL_S = 5.0
_REFUSED_WARN_INTERVAL_S = 5.0
COALESCE_S = 0.02  # wall: the most a service waits for the next tick's (GcsLinkSet.coalesce_s)
# wall: how often a link compares the snapshot for changes when nothing else is due. 50 ms: the default streams
# are due at multiples of 50 ms (20 Hz at most), so a service goes 20 times a second and each compares too; at
# 10 ms the check alone made one at every decision of the flight (50 a second at --speed 1), ~8 ms of CPU a
# second more with a ground station (2026-12-25). A phase or axis-mode change is told within 50 ms; a mode or
# arming change by command or failsafe comes with its event and goes at once, as before.
CHANGE_CHECK_S = 0.05
# "MANUAL_CONTROL ignored: <counts>": once a burst of bad input has had this long to arrive (so one
# line sums it up), and then at most every _MANUAL_REJECT_WARN_INTERVAL_S while it goes on
_MANUAL_REJECT_GATHER_S = 1.0
_MANUAL_REJECT_WARN_INTERVAL_S = 5.0

# With a signing key (README "Signing"), these need a good signature: everything that can change
# the vehicle. Read-only PARAM_REQUEST_LIST/READ and HEARTBEAT are taken unsigned (a keyless client
# may watch), but only a signed GCS HEARTBEAT counts for the ground-station-loss failsafe. A
# handler added to the dispatch table is signed-only unless it is listed in _UNSIGNED_OK.
# FILE_TRANSFER_PROTOCOL too, while its server only refuses (autopilot.gcs.ftp_protocol: nothing to read,
# nothing can be written): a keyless MAVProxy then falls back to PARAM_REQUEST_LIST at once.
_UNSIGNED_OK = frozenset({M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
                          M.MAVLINK_MSG_ID_PARAM_REQUEST_READ, M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL})
_SIGNED_ONLY_EXTRA = frozenset({  # not handled today; refused unsigned all the same
    M.MAVLINK_MSG_ID_SETUP_SIGNING, M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_PARTIAL_LIST, M.MAVLINK_MSG_ID_MISSION_WRITE_PARTIAL_LIST,
    M.MAVLINK_MSG_ID_PARAM_EXT_SET, M.MAVLINK_MSG_ID_SET_HOME_POSITION, M.MAVLINK_MSG_ID_SET_GPS_GLOBAL_ORIGIN,
})


__all__ = ["GcsLink", "GcsLinkSet", "LinkError", "decode_rc_override"]


def decode_rc_override(msg: mavlink.MAVLink_message) -> tuple[int | None, ...]:
    """RC_CHANNELS_OVERRIDE → 18 values: None = unchanged/ignored, 0 = released, else µs.

    common.xml: on channels 1-8, UINT16_MAX ignores the field and 0 releases
    it; on 9-18, 0 and UINT16_MAX ignore it and UINT16_MAX-1 releases it."""
    out: list[int | None] = []
    for i in range(RC_CHANNEL_COUNT):
        v = int(getattr(msg, f"chan{i + 1}_raw", 0))
        if i < 8:
            out.append(None if v == UINT16_MAX else v)
        elif v in (0, UINT16_MAX):
            out.append(None)
        else:
            out.append(0 if v == UINT16_MAX - 1 else v)
    return tuple(out)


def split_statustext(text: str) -> list[bytes]:
    """UTF-8 chunks of at most 50 bytes, split between characters."""
    chunks: list[bytes] = []
    cur = b""
    for ch in text:
        b = ch.encode("utf-8")
        if len(cur) + len(b) > STATUSTEXT_LEN:
            chunks.append(cur)
            cur = b""
        cur += b
    chunks.append(cur)
    return chunks


class GcsLink:
    """The autopilot's MAVLink endpoint for one ground-station port."""

    def __init__(
        self,
        vehicle: VehicleInterface,
        local: str | Address,
        remote: str | Address,
        stream_rates_hz: Mapping[int | str, float] | None = None,
        sysid: int = 1,
        compid: int = 1,
        name: str = "gcs",
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        mavlink_instance: int | None = None,
        log_store=None,
    ) -> None:
        self.name = name
        # this link's MANUAL_CONTROL is PX4's SOURCE_MAVLINK_<instance> (COM_RC_IN_MODE tells them apart);
        # by default the API link is instance 1, any other instance 0
        if mavlink_instance is None:
            mavlink_instance = 1 if name == "api" else 0
        self.stick_source = StickSource(StickSource.MAVLINK_0 + min(max(mavlink_instance, 0), 1))
        self.manual_gate = ManualControlGate()
        self._last_manual_warn_wall_s = -math.inf
        self._manual_warn_due_wall_s: float | None = None
        self.vehicle = vehicle
        self.sysid = sysid
        self.compid = compid
        local_addr = parse_udp_address(local) if isinstance(local, str) else local
        remote_addr = parse_udp_address(remote) if isinstance(remote, str) else remote
        self.schedule = StreamSchedule(stream_rates_hz)
        self.udp = UdpMavlink(local_addr, remote_addr, sysid, compid, signing_key, signing_link_id,
                              accept_unsigned=lambda msg_id: msg_id not in self._signed_only)
        self._last_refused_warn_wall_s = -math.inf
        self.mav = self.udp.mav
        self.builder = MessageBuilder(self.mav, vehicle)
        self._now_wall_s = 0.0
        self.params = ParamServer(self.mav, vehicle, self._send, self.statustext)
        self.missions = MissionServer(self.mav, vehicle, self._send, self.statustext)
        self.logs = LogServer(self.mav, log_store, self._send, self.statustext, lambda: vehicle.telemetry().armed)
        self.commands = CommandHandler(vehicle, self.schedule, self.builder, self._send_list, lambda: self._now_wall_s)
        self._statustext_id = 0
        self._last_identity: tuple[object, ...] | None = None  # (mode, armed)
        self._next_change_check_wall_s = -math.inf
        self._last_change_key: tuple[object, ...] | None = None  # the vehicle's change_key() when last compared
        self._last_phase: int | None = None
        self._last_axmode: int | None = None
        self._last_mission: tuple[int, int, bool] | None = None
        self._offboard_warned: dict[str, float] = {}
        self.handler_errors = 0
        self._dispatch = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            M.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            M.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            M.MAVLINK_MSG_ID_SET_MODE: self._on_set_mode,
            M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._targeted(self.params.handle_request_list),
            M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._targeted(self.params.handle_request_read),
            M.MAVLINK_MSG_ID_PARAM_SET: self._targeted(self.params.handle_set),
            M.MAVLINK_MSG_ID_MISSION_COUNT: self._targeted(
                lambda m, a: self.missions.handle_count(m, a, self._now_wall_s)),
            M.MAVLINK_MSG_ID_MISSION_ITEM_INT: self._targeted(
                lambda m, a: self.missions.handle_item(m, a, self._now_wall_s, is_int=True)),
            M.MAVLINK_MSG_ID_MISSION_ITEM: self._targeted(
                lambda m, a: self.missions.handle_item(m, a, self._now_wall_s, is_int=False)),
            M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._targeted(self.missions.handle_request_list),
            M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self._targeted(
                lambda m, a: self.missions.handle_request(m, a, is_int=True)),
            M.MAVLINK_MSG_ID_MISSION_REQUEST: self._targeted(
                lambda m, a: self.missions.handle_request(m, a, is_int=False)),
            M.MAVLINK_MSG_ID_MISSION_ACK: self._targeted(self.missions.handle_ack),
            M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._targeted(self.missions.handle_clear_all),
            M.MAVLINK_MSG_ID_MISSION_SET_CURRENT: self._targeted(self._on_mission_set_current),
            M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: self._targeted(self._on_position_target_local),
            M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: self._targeted(self._on_position_target_global),
            M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: self._targeted(self._on_attitude_target),
            M.MAVLINK_MSG_ID_FOLLOW_TARGET: self._on_follow_target,  # no target fields: every vehicle hears it
            M.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE: self._on_rc_override,
            M.MAVLINK_MSG_ID_MANUAL_CONTROL: self._on_manual_control,
            M.MAVLINK_MSG_ID_LOG_REQUEST_LIST: self._targeted(self.logs.handle_request_list),
            M.MAVLINK_MSG_ID_LOG_REQUEST_DATA: self._targeted(self.logs.handle_request_data),
            M.MAVLINK_MSG_ID_LOG_REQUEST_END: self._targeted(self.logs.handle_request_end),
            M.MAVLINK_MSG_ID_LOG_ERASE: self._targeted(self.logs.handle_erase),
            M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: self._targeted(self._on_ftp),
            M.MAVLINK_MSG_ID_PING: self._on_ping,
        }
        self._signed_only = (frozenset(self._dispatch) - _UNSIGNED_OK) | _SIGNED_ONLY_EXTRA

    # --- plumbing -------------------------------------------------------------
    def fileno(self) -> int:
        return self.udp.fileno()

    def close(self) -> None:
        self.udp.close()

    @property
    def local_address(self) -> Address:
        return self.udp.sock.getsockname()

    def _send(self, msg: mavlink.MAVLink_message, to: Address | None = None) -> None:
        self.udp.send(msg, to)

    def _send_list(self, msgs: Sequence[mavlink.MAVLink_message]) -> None:
        for m in msgs:
            self.udp.send(m)

    def statustext(self, severity: Severity, text: str) -> None:
        """Send a STATUSTEXT to every destination, chunked when longer than 50 bytes."""
        chunks = split_statustext(text)
        if len(chunks) == 1:
            self._send(self.mav.statustext_encode(int(severity), chunks[0], 0, 0))
            return
        self._statustext_id = self._statustext_id % UINT16_MAX + 1
        for i, c in enumerate(chunks):
            self._send(self.mav.statustext_encode(int(severity), c, self._statustext_id, i))

    def _targeted(self, handler):
        """Wrap a handler: only messages for our system and (component or broadcast)."""
        def run(msg: mavlink.MAVLink_message, sender: Address) -> None:
            if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, self.compid):
                return
            handler(msg, sender)
        return run

    # --- receive ----------------------------------------------------------------
    def poll(self, now_wall_s: float) -> int:
        """Handle every pending datagram; returns the number of messages handled."""
        self._now_wall_s = now_wall_s
        n = 0
        for msg, sender in self.udp.receive():
            if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
                continue  # our own echo
            handler = self._dispatch.get(msg.get_msgId())
            if handler is None:
                continue
            n += 1
            try:
                handler(msg, sender)
            except Exception:  # a handler bug must not stop the link; it is logged, not shown
                self.handler_errors += 1
                log.exception("%s link: error handling %s", self.name, msg.get_type())
        if self.udp.refused:
            self._warn_refused(self.udp.refused)
            self.udp.refused.clear()
        return n

    def _warn_refused(self, msg_ids: list[int]) -> None:
        """Signing is on and unsigned (or wrongly signed) commands came in: dropped, and said so
        at most once per ``_REFUSED_WARN_INTERVAL_S`` of wall time."""
        if self._now_wall_s - self._last_refused_warn_wall_s < _REFUSED_WARN_INTERVAL_S:
            return
        self._last_refused_warn_wall_s = self._now_wall_s
        cls = M.mavlink_map.get(msg_ids[0])
        name = cls.msgname if cls is not None else str(msg_ids[0])
        self.statustext(Severity.WARNING, f"Unsigned message refused: {name}")

    def _on_heartbeat(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        # with signing on, an unsigned heartbeat (anyone's) must not mask a ground-station loss
        if msg.type == M.MAV_TYPE_GCS and (not self.udp.signing or self.udp.is_signed(msg)):
            self.vehicle.gcs_heartbeat(self._now_wall_s)

    def _ack(self, command: int, outcome: CommandOutcome, msg: mavlink.MAVLink_message, to: Address) -> None:
        self._send(self.mav.command_ack_encode(command, int(outcome.result), 0, 0,
                                               msg.get_srcSystem(), msg.get_srcComponent()), to)
        if outcome.result not in (MavResult.ACCEPTED, MavResult.IN_PROGRESS) and outcome.reason:
            self.statustext(outcome.severity, outcome.reason)

    def _command_targeted(self, msg: mavlink.MAVLink_message) -> bool:
        return msg.target_system in (0, self.sysid) and msg.target_component in (0, self.compid)

    def _on_command_long(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        if not self._command_targeted(msg):
            return
        self._run_command(args_from_command_long(msg), msg, sender)

    def _on_command_int(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        if not self._command_targeted(msg):
            return
        if not self.commands.supported(msg.command):
            self._ack(msg.command, CommandOutcome(MavResult.UNSUPPORTED), msg, sender)
            return
        home = self.vehicle.telemetry().home
        args = args_from_command_int(msg, home.alt_amsl_m if home is not None else None)
        if args is None:
            self._ack(msg.command, CommandOutcome(MavResult.UNSUPPORTED, f"Command {msg.command}: frame "
                                                  f"{msg.frame} is not supported"), msg, sender)
            return
        self._run_command(args, msg, sender)

    def _run_command(self, args, msg: mavlink.MAVLink_message, sender: Address) -> None:
        outcome, after = self.commands.run(args)
        self._ack(args.command, outcome, msg, sender)
        for m in after:
            self._send(m, sender)

    def _on_set_mode(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        if msg.target_system != self.sysid:
            return
        if msg.base_mode & 1:
            mode = decode_custom_mode(msg.custom_mode)
        else:
            mode = decode_set_mode(msg.base_mode, 0, 0)
        if mode is None:
            self.statustext(Severity.WARNING, f"Flight mode 0x{msg.custom_mode:08x} is not available")
            return
        outcome = self.vehicle.set_mode(mode)
        if not outcome.accepted and outcome.reason:
            self.statustext(outcome.severity, outcome.reason)

    def _on_ping(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        """A ping request (both targets 0; MAVSDK sends one every few seconds) is answered to its sender
        with its own time and sequence, as PX4 does (https://mavlink.io/en/services/ping.html); a ping
        with targets is somebody's answer, not ours to answer."""
        if msg.target_system == 0 and msg.target_component == 0:
            self._send(self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()),
                       sender)

    def _on_ftp(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        """MAVLink FTP: the reply of a server with an empty, read-only file system (ftp_protocol)."""
        self._send(self.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                          ftp_protocol.reply(msg.payload)), sender)

    def _on_mission_set_current(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        self.missions.handle_set_current(msg, sender)
        self._send_mission_current(self.vehicle.telemetry())

    def _warn_offboard(self, text: str) -> None:
        """Each reason at most once per _OFFBOARD_WARN_INTERVAL_S (a refused stream comes at 20 Hz)."""
        if self._now_wall_s - self._offboard_warned.get(text, -math.inf) >= _OFFBOARD_WARN_INTERVAL_S:
            self._offboard_warned[text] = self._now_wall_s
            self.statustext(Severity.WARNING, text)

    def _offboard(self, decoded: OffboardSetpoint | str) -> None:
        """Store a decoded setpoint (any PX4 form), or say why it was refused (offboard_decode)."""
        if isinstance(decoded, str):
            self._warn_offboard(decoded)
            return
        self.vehicle.set_offboard_target(decoded)

    def _on_position_target_local(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        tel = self.vehicle.telemetry()
        self._offboard(decode_local(msg, tel.pos_ned_m, tel.euler_rad[2], self._now_wall_s))

    def _on_position_target_global(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        self._offboard(decode_global(msg, self.vehicle.telemetry().home, self._now_wall_s))

    def _on_attitude_target(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        self._offboard(decode_attitude(msg, self._now_wall_s))

    def _on_follow_target(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        fix = decode_follow_target(msg, self._now_wall_s)
        outcome = self.vehicle.follow_target(fix) if not isinstance(fix, str) else CommandOutcome.denied(fix)
        if not outcome.accepted and outcome.reason:
            self._warn_offboard(outcome.reason)  # a refused stream comes at the sender's rate: said every 5 s

    def _on_rc_override(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        if msg.target_system != self.sysid:
            return  # overrides only for this system id (PROTOCOL.md "RC")
        self.vehicle.rc_override(RcOverride(decode_rc_override(msg), self._now_wall_s))

    def _on_manual_control(self, msg: mavlink.MAVLink_message, sender: Address) -> None:
        """MANUAL_CONTROL as a stick source (autopilot.rc): checked, mapped onto the RC channels.
        An ignored one is counted by reason and summed up in a STATUSTEXT (``_warn_manual_rejected``)."""
        ext = int(getattr(msg, "enabled_extensions", 0) or 0)
        aux = tuple(int(getattr(msg, f"aux{i}", 0) or 0) for i in range(1, 7))
        x, y, z, r = int(msg.x), int(msg.y), int(msg.z), int(msg.r)
        if self.manual_gate.check(msg.target, self.sysid, x, y, z, r, ext, aux, self._now_wall_s) is not None:
            self._warn_manual_rejected()
            return
        self.vehicle.rc_override(RcOverride(manual_control_channels(x, y, z, r, ext, aux), self._now_wall_s,
                                            self.stick_source, int(msg.buttons)))

    def _warn_manual_rejected(self) -> None:
        if self._manual_warn_due_wall_s is None:
            self._manual_warn_due_wall_s = max(self._now_wall_s + _MANUAL_REJECT_GATHER_S,
                                               self._last_manual_warn_wall_s + _MANUAL_REJECT_WARN_INTERVAL_S)

    def _send_manual_rejected(self) -> None:
        due = self._manual_warn_due_wall_s
        if due is None or self._now_wall_s < due:
            return
        self._manual_warn_due_wall_s = None
        self._last_manual_warn_wall_s = self._now_wall_s
        for count in self.manual_gate.summary():  # one line a reason, each within one STATUSTEXT
            self.statustext(Severity.WARNING, f"MANUAL_CONTROL ignored: {count}")

    # --- send -------------------------------------------------------------------
    def _send_mission_current(self, tel: Telemetry) -> None:
        self._send(self.builder.mission_current(tel))
        self.schedule.postpone(M.MAVLINK_MSG_ID_MISSION_CURRENT, self._now_wall_s)

    def handle_events(self, events: Iterable[VehicleEvent]) -> None:
        for ev in events:
            if isinstance(ev, StatusTextEvent):
                self.statustext(ev.severity, ev.text)
            elif isinstance(ev, MissionItemReachedEvent):
                self._send(self.mav.mission_item_reached_encode(ev.seq))
            elif isinstance(ev, MissionCurrentChangedEvent):
                # each item the vehicle made current, in order, even one it left within the same service
                # (a DO item is done in a tick); then the current state again in this service
                tel = self.vehicle.telemetry()
                self._send(self.builder.mission_current(dataclasses.replace(
                    tel, mission_seq=ev.seq, mission_finished=tel.mission_finished and ev.seq == tel.mission_seq)))
                self._last_mission = None
            elif isinstance(ev, PhaseBeganEvent):  # PHASE at once, each phase in order (none skipped)
                self._send(self.builder.phase_value(self.vehicle.telemetry().time_boot_ms, ev.phase))
                self._last_phase = ev.phase

    def echo_params(self, names: Iterable[str]) -> None:
        """PARAM_VALUE for parameters changed through another link."""
        for n in names:
            self._send(self.params.param_value(n))

    def tick(self, now_wall_s: float, events: Iterable[VehicleEvent] | None = None) -> None:
        """Send due streams, change-triggered messages, events and paced lists.

        ``events`` None: this link drains the vehicle's events itself (a single
        link); GcsLinkSet drains once and passes them to every link."""
        self.udp.begin_batch()  # what this service sends goes several frames to a datagram (transport)
        try:
            self._service(now_wall_s, events)
        finally:
            self.udp.flush()

    def _service(self, now_wall_s: float, events: Iterable[VehicleEvent] | None) -> None:
        self._now_wall_s = now_wall_s
        if events is None:
            events = self.vehicle.drain_events()
        events = list(events)
        due = self.schedule.due(now_wall_s)
        if due and not self.udp.listening():  # nobody has bound the port we send to: the HEARTBEAT alone
            due = [mid for mid in due if mid == M.MAVLINK_MSG_ID_HEARTBEAT]
        # Between streams, a service costs a few µs: every CHANGE_CHECK_S the vehicle's change_key (mode,
        # arming, phase, axis modes, mission) is compared, and the snapshot is built only when a stream is
        # due, an event came or that key changed (a mode or arming change by command comes with its
        # STATUSTEXT event, so its HEARTBEAT confirmation still goes at once). At --speed 1 building the
        # snapshot at every check was a third of the links' cost.
        if due or events or now_wall_s >= self._next_change_check_wall_s:
            self._next_change_check_wall_s = now_wall_s + CHANGE_CHECK_S
            self.handle_events(events)
            key = self.vehicle.change_key()
            if due or events or key != self._last_change_key:
                self._last_change_key = key
                self._send_changes_and_streams(self.vehicle.telemetry(), due, now_wall_s)
        self.params.tick(now_wall_s)
        self.missions.tick(now_wall_s)
        self._send_manual_rejected()
        self.logs.tick()

    def next_service_wall_s(self) -> float:
        """When this link next has something to do (wall; -inf: at once): a paced list or log transfer, a stream
        due, the change check (only while somebody listens: to nobody only the HEARTBEAT goes), a mission
        upload's timeout, the gathered MANUAL_CONTROL warning. What arrives on the socket is handled when it
        arrives (poll), and the runner serves the links after it and whenever the vehicle has events."""
        if self.params.busy or self.logs.busy:
            return -math.inf
        if self.udp.listening():
            t = min(self.schedule.earliest_due_wall_s, self._next_change_check_wall_s)
        else:
            t = self.schedule.next_due_wall_s(M.MAVLINK_MSG_ID_HEARTBEAT)
        t = min(t, self.missions.next_timeout_wall_s())
        return t if self._manual_warn_due_wall_s is None else min(t, self._manual_warn_due_wall_s)

    def _send_changes_and_streams(self, tel: Telemetry, due: list[int], now_wall_s: float) -> None:
        identity = (tel.mode, tel.armed)
        if identity != self._last_identity:
            first = self._last_identity is None
            self._last_identity = identity
            if not first:  # confirm a mode/arming change at once (then 1 Hz again)
                self._send(self.builder.heartbeat(tel))
                self.schedule.postpone(M.MAVLINK_MSG_ID_HEARTBEAT, now_wall_s)
        if tel.phase != self._last_phase or tel.axmode != self._last_axmode:
            if self._last_phase is not None:
                if tel.phase != self._last_phase:
                    self._send(self.builder.phase(tel))
                if tel.axmode != self._last_axmode:
                    self._send(self.builder.axmode(tel))
            self._last_phase, self._last_axmode = tel.phase, tel.axmode
        mission_key = (tel.mission_seq, len(self.vehicle.mission_items()), tel.mission_finished)
        if mission_key != self._last_mission:
            self._last_mission = mission_key
            self._send_mission_current(tel)

        for mid in due:
            for m in self.builder.build(mid, tel):
                self._send(m)


class GcsLinkSet:
    """Every ground-station link of one vehicle, pumped together."""

    def __init__(self, vehicle: VehicleInterface, links: Sequence[GcsLink]) -> None:
        self.vehicle = vehicle
        self.links = list(links)
        # When the links next have something to do (wall, GcsLink.next_service_wall_s): the runner serves them
        # then, not at every turn of its loop (at --speed 1 a service of nothing cost ~30 µs a tick, 2026-12-24)
        self.next_service_wall_s = -math.inf
        # How late a service may be (wall), so that it goes with the next tick's: the runner's compiled loop
        # (autopilot.wire_tick) hands back at each decision, 50 Hz of simulated time, and a service when it
        # is due between two of them cost a hand-back of its own: 77 a second at --speed 1 with a ground
        # station, ~40 % of the autopilot's CPU there (2026-12-25). Half the shortest stream's interval at
        # most, so every stream keeps its rate (due times advance by the interval, not from the send).
        self.coalesce_s = 0.0

    @classmethod
    def for_instance(
        cls,
        vehicle: VehicleInterface,
        ports: Ports,
        host: str = "127.0.0.1",
        remote_host: str = "127.0.0.1",
        gcs_rates_hz: Mapping[int | str, float] | None = None,
        api_rates_hz: Mapping[int | str, float] | None = None,
        sysid: int = 1,
        compid: int = 1,
    ) -> GcsLinkSet:
        """The two links of PROTOCOL.md "Ports": ground station and API/offboard."""
        gcs = GcsLink(vehicle, (host, ports.gcs_local), (remote_host, ports.gcs_remote), gcs_rates_hz,
                      sysid, compid, name="gcs")
        try:
            api = GcsLink(vehicle, (host, ports.api_local), (remote_host, ports.api_remote), api_rates_hz,
                          sysid, compid, name="api")
        except LinkError:
            gcs.close()
            raise
        return cls(vehicle, [gcs, api])

    def filenos(self) -> list[int]:
        return [link.fileno() for link in self.links]

    def poll(self, now_wall_s: float) -> int:
        n = sum(link.poll(now_wall_s) for link in self.links)
        if n:  # what the messages asked for: a list started (-inf), a client appeared (its streams), a set echoed
            if any(link.params.changed for link in self.links):
                self.next_service_wall_s = -math.inf
            else:
                self.next_service_wall_s = min(self.next_service_wall_s,
                                               *(link.next_service_wall_s() for link in self.links))
        return n

    def tick(self, now_wall_s: float) -> None:
        events = self.vehicle.drain_events()
        changed = [link.params.take_changed() for link in self.links]
        if any(changed):  # a parameter set on one link is echoed on the others
            for k, link in enumerate(self.links):
                others = [n for j, names in enumerate(changed) if j != k for n in names]
                if others:
                    link.echo_params(others)
        for link in self.links:
            link.tick(now_wall_s, events)
        self.next_service_wall_s = min(link.next_service_wall_s() for link in self.links)
        self.coalesce_s = min(COALESCE_S, 0.5 * min(link.schedule.shortest_interval_s for link in self.links))

    def close(self) -> None:
        for link in self.links:
            link.close()
