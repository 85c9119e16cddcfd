"""The real stack (``python -m sitl`` + ``python -m autopilot``) driven over real UDP.

A :class:`Stack` starts both processes on a free instance (their own port
set), with both CSV logs on unless the test says it never reads them
(``logs=False``: formatting the two per-tick logs costs a flight ~10 % of its time),
and gives a pymavlink client on the ground-station port. Flights run in lockstep at ``--speed max``; tests
judge them on the logs, which share the simulated clock, so nothing
depends on wall-clock timing.
"""

from __future__ import annotations

import math
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from mav6.geo import GeoOrigin, lla_to_ned, ned_to_lla  # noqa: E402
from mav6.link.ports import Ports  # noqa: E402
from mav6.quat import dcm_from_euler  # noqa: E402
from mav6.vehicle import load_vehicle  # noqa: E402
from sitl.log import read_log  # noqa: E402
from tests.support import free_instance, start, stop  # noqa: E402

M = mavutil.mavlink
PX4_MAIN_OFFBOARD = 6
POSITION_AND_YAW_MASK = 0b0000_1001_1111_1000  # use x, y, z and yaw of SET_POSITION_TARGET_LOCAL_NED


RECEIVE_BUFFER_BYTES = 4 << 20


def widen_receive_buffer(master) -> None:
    """Ask for a 4 MiB receive buffer on a pymavlink UDP link (Linux caps it at net.core.rmem_max):
    with the default ~200 kB a test process starved of CPU for half a second under load loses
    datagrams, and with them one-off messages such as MISSION_ITEM_REACHED."""
    master.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)


class Stack:
    def __init__(self, tmp_path: Path, sitl_args: tuple[str, ...] = (), autopilot_args: tuple[str, ...] = (),
                 params: dict[str, float] | None = None, duration_s: float = 80.0, connect: bool = True,
                 params_file: Path | None = None, speed: str = "max", logs: bool = True) -> None:
        self.tmp = tmp_path
        self.instance = free_instance()
        self.ports = Ports(self.instance)
        self.truth_log = tmp_path / f"truth{self.instance}.csv"
        self.ap_log = tmp_path / f"autopilot{self.instance}.csv"
        self.params_file = params_file or tmp_path / f"params{self.instance}.txt"
        if params_file is None:
            # System id 1 on any instance, as a user's MAV_SYS_ID would pin it: these tests address
            # system 1 (the default, instance + 1, is the multi-vehicle test's, test_multi_vehicle.py).
            params = {"MAV_SYS_ID": 1, **(params or {})}
        if params:
            self.params_file.write_text("".join(f"{k} {v}\n" for k, v in params.items()))
        self.ulog_dir = tmp_path / f"ulog{self.instance}"  # per-flight ULogs stay in the test's folder
        ap_log = ("--log", str(self.ap_log)) if logs else ()
        self.autopilot = start("autopilot", "-i", str(self.instance), *ap_log,
                               "--params", str(self.params_file), "--log-dir", str(self.ulog_dir), *autopilot_args)
        self.master = None
        if connect:
            self.master = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.ports.gcs_remote}",
                                                     source_system=255, source_component=190)
            widen_receive_buffer(self.master)
        truth_log = ("--log", str(self.truth_log)) if logs else ()
        self.sitl = start("sitl", "-i", str(self.instance), "--speed", speed, "--duration", str(duration_s),
                          *truth_log, *sitl_args)
        self.last = {}
        self.t_sim_s = 0.0  # latest simulated time seen on the ground-station link
        self.record: set[str] = set()  # message types pump() keeps in self.records, in arrival order
        self.records: list = []

    def close(self) -> tuple[str, str]:
        _, sitl_err = stop(self.sitl)
        _, ap_err = stop(self.autopilot)
        if self.master is not None:
            self.master.close()
        return sitl_err, ap_err

    # --- client side ---------------------------------------------------------------
    def pump(self, timeout_s: float = 0.05):
        """Receive one message (or None); keep the latest of each type."""
        m = self.master.recv_match(blocking=True, timeout=timeout_s)
        if m is not None and m.get_srcSystem() == 1:
            self.last[m.get_type()] = m
            if hasattr(m, "time_boot_ms"):  # the autopilot's boot time counts simulated time
                self.t_sim_s = max(self.t_sim_s, m.time_boot_ms * 1e-3)
            if m.get_type() in self.record:
                self.records.append(m)
        return m

    def recorded(self, type_: str) -> list:
        return [m for m in self.records if m.get_type() == type_]

    def wait(self, type_: str, cond=lambda m: True, timeout_s: float = 20.0, each=None):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if each is not None:
                each()
            m = self.pump()
            if m is not None and m.get_type() == type_ and cond(m):
                return m
            if self.sitl.poll() is not None:
                break
        raise AssertionError(f"no {type_} within {timeout_s} s")

    def command(self, cmd: int, *params: float, each=None, timeout_s: float = 5.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.master.mav.command_long_send(1, 1, cmd, 0, *p)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout_s, each)
        return ack.result

    def send_position_target(self, x: float, y: float, z: float, yaw: float = 0.0) -> None:
        self.master.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, POSITION_AND_YAW_MASK, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0)

    def offboard_goto(self, x: float, y: float, z: float, yaw=0.0) -> GeoOrigin:
        """PX4's offboard sequence: stream a setpoint, switch to OFFBOARD, arm (retried until
        the vehicle is ready), then keep streaming until the SITL's run ends. Returns the
        local frame's origin (GPS_GLOBAL_ORIGIN). ``yaw`` (rad) may be a function of the
        simulated time seen on the link."""
        stream_period_s = 0.1
        state = {"next": 0.0, "sent": 0}

        def stream():
            now = time.monotonic()
            if now >= state["next"]:
                self.send_position_target(x, y, z, yaw(self.t_sim_s) if callable(yaw) else yaw)
                state["next"] = now + stream_period_s
                state["sent"] += 1

        self.wait("HEARTBEAT", timeout_s=30.0)  # now pymavlink knows where the autopilot is
        while state["sent"] < 5:  # PX4 wants the stream running before OFFBOARD is entered
            stream()
            self.pump()
        assert self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD,
                            each=stream) == M.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 60.0
        while self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, each=stream) != M.MAV_RESULT_ACCEPTED:
            assert time.monotonic() < deadline, "the vehicle never became ready to arm"
            # retried at the next ATTITUDE (20 Hz of wall time): streams are paced on the wall clock, and
            # at --speed max the next SYS_STATUS (1 Hz) came 6-13 simulated seconds later, so the flight
            # armed anywhere between 2 and 15 s and test_envelope's gust at 50 s sometimes met it still
            # on its way (0.55-8.8 m from the point where it asked < 0.5)
            self.wait("ATTITUDE", each=stream)
        origin = self.origin(each=stream)
        while self.sitl.poll() is None:
            stream()
            self.pump()
        return origin

    # --- PX4-style client helpers (shared by the ground-station tests) ------------------
    def wait_mode(self, name: str, armed: bool | None = None, timeout_s: float = 20.0, each=None):
        """The next HEARTBEAT whose mode pymavlink names ``name`` (and armed state, if given)."""
        def ok(m) -> bool:
            if m.get_srcComponent() != 1 or mavutil.mode_string_v10(m) != name:
                return False
            return armed is None or bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) == armed
        return self.wait("HEARTBEAT", ok, timeout_s, each)

    def arm_when_ready(self, each=None, timeout_s: float = 60.0) -> None:
        """Arm, retried once a SYS_STATUS (a simulated second) until the pre-arm checks pass."""
        deadline = time.monotonic() + timeout_s
        while self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, each=each) != M.MAV_RESULT_ACCEPTED:
            assert time.monotonic() < deadline, "the vehicle never became ready to arm"
            self.wait("SYS_STATUS", each=each)

    def set_param(self, name: str, value: float, timeout_s: float = 5.0) -> float:
        """PARAM_SET (float) and the echoed PARAM_VALUE's value."""
        self.master.mav.param_set_send(1, 1, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
        return self.wait("PARAM_VALUE", lambda m: m.param_id == name, timeout_s).param_value

    def upload_mission(self, items: list[tuple], timeout_s: float = 10.0):
        """Upload ``items`` (MISSION_ITEM_INT fields after seq: frame, command, current, autocontinue,
        p1..p4, x, y, z) as QGroundControl does; returns the final MISSION_ACK."""
        self.master.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.pump()
            if m is None:
                continue
            if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and m.mission_type == 0:
                self.master.mav.mission_item_int_send(1, 1, m.seq, *items[m.seq], M.MAV_MISSION_TYPE_MISSION)
            elif m.get_type() == "MISSION_ACK" and m.mission_type == 0:
                return m
        raise AssertionError("mission upload: no MISSION_ACK")

    def download_mission(self, mission_type: int = M.MAV_MISSION_TYPE_MISSION, timeout_s: float = 5.0) -> list:
        """MISSION_REQUEST_LIST → COUNT → each MISSION_REQUEST_INT → MISSION_ACK (QGC's download)."""
        self.master.mav.mission_request_list_send(1, 1, mission_type)
        count = self.wait("MISSION_COUNT", lambda m: m.mission_type == mission_type, timeout_s).count
        items = []
        for seq in range(count):
            self.master.mav.mission_request_int_send(1, 1, seq, mission_type)
            items.append(self.wait("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s and m.mission_type == mission_type,
                                   timeout_s))
        self.master.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mission_type)
        return items

    def home(self, timeout_s: float = 30.0) -> GeoOrigin:
        m = self.wait("HOME_POSITION", timeout_s=timeout_s)
        return GeoOrigin(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)

    def drive(self, step=None, heartbeat_until_s: float = float("inf")) -> list[tuple[float, str]]:
        """Pump messages until the SITL's run ends, calling ``step(t_sim_s)`` each time round;
        send a GCS HEARTBEAT every wall second while simulated time < ``heartbeat_until_s``.
        Returns the STATUSTEXTs with the simulated time they arrived."""
        texts: list[tuple[float, str]] = []
        t_sim, next_hb = 0.0, 0.0
        while self.sitl.poll() is None:
            now = time.monotonic()
            if t_sim < heartbeat_until_s and now >= next_hb:
                self.master.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb = now + 1.0
            m = self.pump(0.02)
            if m is not None:
                if hasattr(m, "time_boot_ms"):
                    t_sim = max(t_sim, m.time_boot_ms * 1e-3)
                if m.get_type() == "STATUSTEXT":
                    texts.append((t_sim, m.text))
            if step is not None:
                step(t_sim)
        return texts

    def origin(self, each=None) -> GeoOrigin:
        self.master.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                          M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0)
        m = self.wait("GPS_GLOBAL_ORIGIN", each=each)
        return GeoOrigin(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)


def waypoint(home: GeoOrigin, north_m: float, east_m: float, alt_rel_m: float, command: int = M.MAV_CMD_NAV_WAYPOINT,
             p1: float = 0.0, p2: float = 0.0, p3: float = 0.0, p4: float = math.nan) -> tuple:
    """A MISSION_ITEM_INT (fields after seq) at a point of home's NED frame, altitude above home."""
    lat, lon, _ = ned_to_lla(home, np.array([north_m, east_m, 0.0]))
    return (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1, p1, p2, p3, p4,
            int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), alt_rel_m)


def do_item(command: int, p1: float = 0.0, p2: float = 0.0, p3: float = 0.0, p4: float = 0.0) -> tuple:
    """A MISSION_ITEM_INT without a position (DO_CHANGE_SPEED, NAV_DELAY, RTL)."""
    return (M.MAV_FRAME_MISSION, command, 0, 1, p1, p2, p3, p4, 0, 0, 0.0)


@dataclass
class FlightRecord:
    """Both logs of one flight on one clock, truth expressed in the autopilot's local frame."""

    t_s: np.ndarray
    truth_pos: np.ndarray  # (T, 3) in the autopilot's NED frame
    truth_euler: np.ndarray  # (T, 3)
    est_pos: np.ndarray
    est_euler: np.ndarray
    phase: np.ndarray
    armed: np.ndarray
    ap_log: Path | None = None

    @classmethod
    def load(cls, truth_csv: Path, ap_csv: Path, origin: GeoOrigin) -> FlightRecord:
        tr = read_log(truth_csv)
        ap = read_log(ap_csv)
        n = min(len(tr["time_s"]), len(ap["time_s"]))
        assert np.array_equal(tr["time_s"][:n], ap["time_s"][:n]), "the two logs must share the clock"
        home = load_vehicle().home
        lat, lon, alt = ned_to_lla(GeoOrigin(home.lat_deg, home.lon_deg, home.alt_amsl_m),
                                   np.stack([tr["x_m"], tr["y_m"], tr["z_m"]], axis=1)[:n])
        truth_pos = lla_to_ned(origin, lat, lon, alt)
        return cls(
            t_s=tr["time_s"][:n], truth_pos=truth_pos,
            truth_euler=np.stack([tr["roll_rad"], tr["pitch_rad"], tr["yaw_rad"]], axis=1)[:n],
            est_pos=np.stack([ap["x_m"], ap["y_m"], ap["z_m"]], axis=1)[:n],
            est_euler=np.stack([ap["roll_rad"], ap["pitch_rad"], ap["yaw_rad"]], axis=1)[:n],
            phase=ap["phase"][:n].astype(int), armed=ap["armed"][:n] > 0.5, ap_log=ap_csv)

    @property
    def arm_index(self) -> int:
        return int(np.argmax(self.armed))

    def attitude_error_deg(self) -> np.ndarray:
        """Angle of the rotation between estimated and true attitude, per tick."""
        r_t = dcm_from_euler(*self.truth_euler.T)
        r_e = dcm_from_euler(*self.est_euler.T)
        cos = (np.einsum("nij,nij->n", r_t, r_e) - 1.0) / 2.0
        return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))

    def arrival(self, target_ned: np.ndarray, radius_m: float = 0.5, tilt_deg: float = 2.0) -> float | None:
        """Simulated seconds from arming until within ``radius_m`` with |φ|, |θ| < ``tilt_deg``."""
        i0 = self.arm_index
        dist = np.linalg.norm(self.truth_pos - target_ned, axis=1)
        tilt = np.degrees(np.max(np.abs(self.truth_euler[:, :2]), axis=1))
        ok = np.flatnonzero((dist[i0:] < radius_m) & (tilt[i0:] < tilt_deg))
        return None if ok.size == 0 else float(self.t_s[i0 + ok[0]] - self.t_s[i0])


__all__ = ["Stack", "FlightRecord", "waypoint", "do_item", "widen_receive_buffer"]
