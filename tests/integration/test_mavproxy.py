"""MAVProxy (its PyPI package, headless) as a ground station against the real stack:
connect, list parameters (its FTP request refused at once), load waypoints, change mode, arm and fly.

MAVProxy reads commands on its standard input; the test writes one command at a
time and waits for the line MAVProxy prints in answer (no fixed sleeps).
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

from autopilot.registry import build_registry
from sitl.log import read_log
from tests.integration.harness import Stack

MAVPROXY = str(Path(sys.executable).with_name("mavproxy.py"))
WAYPOINTS = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t5\t1
2\t0\t3\t16\t0\t0\t0\t0\t47.397800\t8.545700\t5\t1
3\t0\t3\t21\t0\t0\t0\t0\t47.397800\t8.545700\t0\t1
"""


class MavProxy:
    def __init__(self, port: int, workdir: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--nowait",
             f"--state-basedir={workdir}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
            cwd=workdir, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        self._mark = 0
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def expect(self, text: str, timeout_s: float = 30.0) -> str:
        """The first line containing ``text`` printed since the last command was sent."""
        for line in self.seen[self._mark:]:
            if text in line:
                return line
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                continue
            self.seen.append(line)
            if text in line:
                return line
        raise AssertionError(f"MAVProxy never printed {text!r}; last lines: {self.seen[-15:]}")

    def send(self, command: str) -> None:
        self._mark = len(self.seen)
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.wait(5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()


def test_mavproxy_lists_params_loads_waypoints_changes_mode_arms_and_flies(tmp_path):
    wp = tmp_path / "mission.txt"
    wp.write_text(WAYPOINTS)
    stack = Stack(tmp_path, duration_s=300.0, connect=False)  # a bound: the test ends when the vehicle has landed
    mp = MavProxy(stack.ports.gcs_remote, tmp_path)
    try:
        mp.expect("online system 1")
        n_params = len(build_registry())
        mp.expect(f"Received {n_params} parameters", timeout_s=60)
        mp.expect("Home set", timeout_s=60)  # (before or after the parameters: both looked for from the start)
        # MAVProxy asks for its parameters by MAVLink FTP first: refused at once, not left to its ~12 s
        # FTP timeout (autopilot.gcs.ftp_protocol), and an empty, read-only file system otherwise
        assert not [line for line in mp.seen if "FTP: request timed out" in line], mp.seen
        mp.send("ftp list /")
        mp.expect("Total size 0.00 kByte")
        mp.send("ftp get /fs/microsd/log.ulg")
        mp.expect("ftp open failed")
        mp.send("param show MIS_TAKEOFF_ALT")
        assert mp.expect("MIS_TAKEOFF_ALT").split()[-1] in ("2.5", "2.500000")
        mp.send(f"wp load {wp}")
        mp.expect("Loaded 4 waypoints")  # MAVProxy counts the home line too, and sends it as item 0
        mp.expect("Sent all 4 waypoints")
        mp.expect("MISSION_ACK: TYPE_MISSION: ACCEPTED")
        # MAVProxy 1.8.75's `mode NAME` packs PX4's (base, main, sub) mode tuple into one float
        # field and fails before sending anything, so PX4 users of MAVProxy switch modes with
        # its generic `long` command: DO_SET_MODE, custom mode enabled, PX4 main mode, sub mode.
        mp.send("long DO_SET_MODE 1 3 0")  # POSCTL
        mp.expect("Mode Position")
        mp.send("long DO_SET_MODE 1 4 3")  # AUTO.LOITER
        mp.expect("Mode Hold")
        mp.send("long DO_SET_MODE 1 4 4")  # AUTO.MISSION
        mp.expect("Mode Mission")
        mp.send("arm throttle")
        mp.expect("Armed")
        mp.expect("Mission finished", timeout_s=120)
        mp.expect("Disarmed after landing", timeout_s=120)
    finally:
        mp.close()
        stack.close()
    truth = read_log(stack.truth_log)
    assert -truth["z_m"].min() > 4.0  # it flew the mission at 5 m
    assert truth["on_ground"][-1] == 1.0
