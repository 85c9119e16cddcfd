"""Several vehicles on one QGroundControl port, as PX4's multi-vehicle SITL (issue 18).

``gcs_tools stack --count 3`` (its ``start_stack``): instance N is system id
N+1, and every vehicle sends its ground-station link to the first
instance's QGroundControl port from its own local port (18570+N). One
pymavlink socket stands for QGroundControl: it sees three systems, uploads
each its own mission (targeted by system id: the other two must ignore
it), arms each and follows each to its own waypoint and landing.
"""

from __future__ import annotations

import math
import os
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from gcs_tools.stack import start_stack, stop_stack  # noqa: E402
from mav6.geo import GeoOrigin  # noqa: E402
from mav6.link.ports import Ports  # noqa: E402
from tests.gcs_tools_support import run_tool  # noqa: E402
from tests.integration.harness import waypoint, widen_receive_buffer  # noqa: E402

M = mavutil.mavlink
COUNT = 3
PX4_MAIN_AUTO, PX4_SUB_MISSION = 4, 4
LEG_M = 6.0  # each vehicle flies LEG_M its own way: north, east, south
DIRECTIONS = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0)]
MISSION_SIM_S = 120.0  # simulated seconds from the last arm for all three missions (each takes ~30)
STALL_WALL_S = 60.0  # wall seconds a vehicle's clock may stand still before the test calls it wedged


def free_base(count: int) -> int:
    for n in range(20 + (os.getpid() % 40) * 5, 247 - count):  # system ids N+1 stay within 1..250
        if all(Ports(n + k).free() for k in range(count)):
            return n
    raise RuntimeError("no free run of instances")


class Qgc:
    """One socket on the QGroundControl port: every vehicle's messages, kept per system id."""

    def __init__(self, port: int) -> None:
        self.master = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        widen_receive_buffer(self.master)
        self.senders: dict[int, tuple[str, int]] = {}
        self.reached: dict[int, set[int]] = {}
        self.texts: dict[int, list[str]] = {}
        self.max_along: dict[int, float] = {}
        self.dirs: dict[int, tuple[float, float]] = {}
        self.t_sim_s: dict[int, float] = {}  # each vehicle's simulated clock (its time_boot_ms)
        self.t_moved: dict[int, float] = {}  # the wall time it last advanced
        self.complete: set[int] = set()  # MISSION_CURRENT said the last item (2) is done
        self.armed: set[int] = set()  # seen armed ...
        self.disarmed_after: set[int] = set()  # ... and disarmed since
        self._next_hb = 0.0

    def pump(self, timeout_s: float = 0.05):
        now = time.monotonic()
        if now >= self._next_hb:  # a ground station's heartbeat, as QGroundControl's
            self.master.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._next_hb = now + 1.0
        m = self.master.recv_match(blocking=True, timeout=timeout_s)
        if m is None or m.get_srcComponent() != 1:
            return None
        s, t = m.get_srcSystem(), m.get_type()
        if hasattr(m, "time_boot_ms") and m.time_boot_ms * 1e-3 > self.t_sim_s.get(s, -1.0):
            self.t_sim_s[s] = m.time_boot_ms * 1e-3
            self.t_moved[s] = now
        if t == "HEARTBEAT":
            self.senders.setdefault(s, None)
            if m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
                self.armed.add(s)
            elif s in self.armed:
                self.disarmed_after.add(s)
        elif t == "MISSION_CURRENT" and m.seq == 2 and m.mission_state == M.MISSION_STATE_COMPLETE:
            self.complete.add(s)
        elif t == "MISSION_ITEM_REACHED":
            self.reached.setdefault(s, set()).add(m.seq)
        elif t == "STATUSTEXT":
            self.texts.setdefault(s, []).append(m.text)
        elif t == "LOCAL_POSITION_NED" and s in self.dirs:
            d = self.dirs[s]
            self.max_along[s] = max(self.max_along.get(s, -math.inf), m.x * d[0] + m.y * d[1])
        return m

    def wait(self, sysid: int, type_: str, cond=lambda m: True, timeout_s: float = 30.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.pump()
            if m is not None and m.get_srcSystem() == sysid and m.get_type() == type_ and cond(m):
                return m
        raise AssertionError(f"system {sysid}: no {type_} within {timeout_s} s")

    def command(self, sysid: int, cmd: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.master.mav.command_long_send(sysid, 1, cmd, 0, *p)
        return self.wait(sysid, "COMMAND_ACK", lambda m: m.command == cmd, 10.0).result

    def upload(self, sysid: int, items: list[tuple]) -> int:
        self.master.mav.mission_count_send(sysid, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            m = self.pump()
            if m is None or m.get_srcSystem() != sysid:
                continue
            if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and m.mission_type == 0:
                self.master.mav.mission_item_int_send(sysid, 1, m.seq, *items[m.seq], M.MAV_MISSION_TYPE_MISSION)
            elif m.get_type() == "MISSION_ACK" and m.mission_type == 0:
                return m.type
        raise AssertionError(f"system {sysid}: no MISSION_ACK")


def test_three_vehicles_on_one_qgc_port_each_fly_their_own_mission():
    base = free_base(COUNT)
    members = start_stack(COUNT, base, "max", quiet=True)
    qgc = Qgc(Ports(base).gcs_remote)
    sysids = [base + k + 1 for k in range(COUNT)]
    try:
        deadline = time.monotonic() + 60.0
        seen: set[int] = set()
        while seen != set(sysids):
            assert time.monotonic() < deadline, f"heartbeats seen from {sorted(seen)}, wanted {sysids}"
            m = qgc.pump()
            if m is not None and m.get_type() == "HEARTBEAT":
                seen.add(m.get_srcSystem())
        # each vehicle from its own local port (18570+N): the socket's peers are exactly those
        assert {a[1] for a in qgc.master.clients} == {Ports(base + k).gcs_local for k in range(COUNT)}
        for k, s in enumerate(sysids):
            home_msg = qgc.wait(s, "HOME_POSITION", timeout_s=60.0)
            home = GeoOrigin(home_msg.latitude * 1e-7, home_msg.longitude * 1e-7, home_msg.altitude * 1e-3)
            dn, de = DIRECTIONS[k]
            qgc.dirs[s] = (dn, de)
            items = [waypoint(home, 0, 0, 3.0, M.MAV_CMD_NAV_TAKEOFF),
                     waypoint(home, dn * LEG_M, de * LEG_M, 3.0),
                     waypoint(home, dn * LEG_M, de * LEG_M, 0.0, M.MAV_CMD_NAV_LAND)]
            assert qgc.upload(s, items) == M.MAV_MISSION_ACCEPTED
        for s in sysids:
            assert qgc.command(s, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_AUTO,
                               PX4_SUB_MISSION) == M.MAV_RESULT_ACCEPTED
            deadline = time.monotonic() + 60.0
            while qgc.command(s, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != M.MAV_RESULT_ACCEPTED:
                assert time.monotonic() < deadline, f"system {s} never became ready to arm"
                qgc.wait(s, "SYS_STATUS")
        # Judged on the vehicles' simulated clocks, not the wall's: three lockstep pairs share two cores
        # with the other test worker, and how fast their time runs is the machine's business. Only a
        # clock that stands still (a wedged pair) fails on wall time.
        t_armed_s = {s: qgc.t_sim_s[s] for s in sysids}

        def done(s: int) -> bool:
            # On what the vehicle keeps saying (MISSION_CURRENT at 1 Hz, HEARTBEAT): a one-off message
            # (MISSION_ITEM_REACHED, a STATUSTEXT) is lost if this process is starved long enough for the
            # socket's buffer to overflow with three vehicles' streams, as QGroundControl's would be.
            return s in qgc.complete and s in qgc.disarmed_after

        while not all(done(s) for s in sysids):
            for s in (s for s in sysids if not done(s)):  # a vehicle done goes on hovering: its clock runs on
                flown_s = qgc.t_sim_s[s] - t_armed_s[s]
                assert flown_s < MISSION_SIM_S, f"system {s} after {flown_s:.1f} s: items reached {qgc.reached}, " \
                                                f"clocks {qgc.t_sim_s}, said {qgc.texts.get(s, [])}"
                assert time.monotonic() - qgc.t_moved[s] < STALL_WALL_S, f"system {s}'s clock stopped"
            qgc.pump()
        qgc.master.close()
        # gcs_tools addresses one of them by system id on the shared port
        tool = run_tool("params", "get", "MAV_SYS_ID", "-i", str(base), "--sysid", str(sysids[1]), timeout=60.0)
        assert tool.returncode == 0 and tool.stdout.strip() == f"MAV_SYS_ID = {sysids[1]}", tool.stdout + tool.stderr
    finally:
        qgc.master.close()
        stop_stack(members)
    for s in sysids:
        # its own mission: LEG_M its own way, and no item of another's reported
        assert qgc.max_along[s] > LEG_M - 1.5, (s, qgc.max_along)
        assert qgc.reached.get(s, set()) <= {0, 1, 2}, qgc.reached
    # the one-off messages are printed, not judged (see done() above)
    finished = [s for s in sysids if "Mission finished" in qgc.texts.get(s, [])]
    print(f"\nitems reached {qgc.reached}; 'Mission finished' from {finished}")
    assert np.isfinite(list(qgc.max_along.values())).all()
