"""The real stack (``python -m sitl`` + ``python -m autopilot``) driven over real UDP.

A :class:`Stack` starts both processes on a free instance (their own port
set), with both logs on, and gives a pymavlink client on the
ground-station port. Flights run in lockstep at ``--speed max``; tests
judge them on the logs, which share the simulated clock, so nothing
depends on wall-clock timing.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from mav6.geo import GeoOrigin, lla_to_ned, ned_to_lla  # noqa: E402
from mav6.ports import Ports  # noqa: E402
from mav6.quat import dcm_from_euler  # noqa: E402
from mav6.vehicle import load_vehicle  # noqa: E402
from sitl.log import read_log  # noqa: E402
from tests.support import free_instance, start, stop  # noqa: E402

M = mavutil.mavlink
PX4_MAIN_OFFBOARD = 6
POSITION_AND_YAW_MASK = 0b0000_1001_1111_1000  # use x, y, z and yaw of SET_POSITION_TARGET_LOCAL_NED


class Stack:
    def __init__(self, tmp_path: Path, sitl_args: tuple[str, ...] = (), autopilot_args: tuple[str, ...] = (),
                 params: dict[str, float] | None = None, duration_s: float = 80.0, connect: bool = True) -> None:
        self.tmp = tmp_path
        self.instance = free_instance()
        self.ports = Ports(self.instance)
        self.truth_log = tmp_path / f"truth{self.instance}.csv"
        self.ap_log = tmp_path / f"autopilot{self.instance}.csv"
        self.params_file = tmp_path / f"params{self.instance}.txt"
        if params:
            self.params_file.write_text("".join(f"{k} {v}\n" for k, v in params.items()))
        self.autopilot = start("autopilot", "-i", str(self.instance), "--log", str(self.ap_log),
                               "--params", str(self.params_file), *autopilot_args)
        self.master = None
        if connect:
            self.master = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.ports.gcs_remote}",
                                                     source_system=255, source_component=190)
        self.sitl = start("sitl", "-i", str(self.instance), "--speed", "max", "--duration", str(duration_s),
                          "--log", str(self.truth_log), *sitl_args)
        self.last = {}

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
        return m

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

    def offboard_goto(self, x: float, y: float, z: float, yaw: float = 0.0) -> GeoOrigin:
        """PX4's offboard sequence: stream a setpoint, switch to OFFBOARD, arm (retried until
        the vehicle is ready), then keep streaming until the SITL's run ends. Returns the
        local frame's origin (GPS_GLOBAL_ORIGIN)."""
        stream_period_s = 0.1
        state = {"next": 0.0, "sent": 0}

        def stream():
            now = time.monotonic()
            if now >= state["next"]:
                self.send_position_target(x, y, z, yaw)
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
            self.wait("SYS_STATUS", each=stream)  # the next report, a simulated second later
        origin = self.origin(each=stream)
        while self.sitl.poll() is None:
            stream()
            self.pump()
        return origin

    def origin(self, each=None) -> GeoOrigin:
        self.master.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                          M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0)
        m = self.wait("GPS_GLOBAL_ORIGIN", each=each)
        return GeoOrigin(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)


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
            phase=ap["phase"][:n].astype(int), armed=ap["armed"][:n] > 0.5)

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


__all__ = ["Stack", "FlightRecord"]
