"""gcs_tools against the real stack (its own ``stack`` code, at real-time speed: nothing here flies):
parameters, mission transfer, refused commands, recording, and ``stack`` itself."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from gcs_tools.mission import read_mission, same_items  # noqa: E402
from gcs_tools.params import read_file  # noqa: E402
from gcs_tools.stack import start_stack, stop_stack  # noqa: E402
from tests.gcs_tools_support import one_sentence_error, run_tool  # noqa: E402
from tests.support import ROOT, free_instance  # noqa: E402
from tests.unit.test_gcs_tools_files import GOOD, plan  # noqa: E402


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    n = free_instance()
    params = tmp_path_factory.mktemp("stack") / "params.txt"
    members = start_stack(1, n, "1", extra_autopilot=["--params", str(params)], quiet=True)
    yield str(n)
    stop_stack(members)


def test_params_save_load_diff(stack, tmp_path):
    saved = tmp_path / "saved.params"
    r = run_tool("params", "save", str(saved), "-i", stack)
    assert r.returncode == 0 and "saved" in r.stdout, r.stderr
    before = read_file(saved)
    assert before["MPC_XY_CRUISE"][0] == 5.0 and len(before) > 50
    r = run_tool("params", "set", "MPC_XY_CRUISE", "3.5", "-i", stack)
    assert r.stdout.strip() == "MPC_XY_CRUISE = 3.5 (was 5.0)", r.stderr
    r = run_tool("params", "diff", "-i", stack)
    assert "MPC_XY_CRUISE" in r.stdout and "default 5.0" in r.stdout
    r = run_tool("params", "load", str(saved), "-i", stack)
    assert "MPC_XY_CRUISE = 5.0 (was 3.5)" in r.stdout and "1 changed" in r.stdout, r.stderr
    run_tool("params", "save", str(tmp_path / "again.params"), "-i", stack)
    assert read_file(tmp_path / "again.params") == before  # saved → loaded → equal
    r = run_tool("params", "diff", "--against", str(saved), "-i", stack)
    assert r.stdout.strip().startswith("0 of ")
    assert run_tool("params", "get", "MPC_XY_CRUISE", "-i", stack).stdout.strip() == "MPC_XY_CRUISE = 5.0"


def test_params_errors(stack):
    err = one_sentence_error(run_tool("params", "set", "MDL_MASS", "99", "-i", stack))
    assert "MDL_MASS=99 is outside its range" in err
    err = one_sentence_error(run_tool("params", "get", "NO_SUCH_PARAM", "-i", stack))
    assert "no parameter named NO_SUCH_PARAM" in err


@pytest.mark.parametrize("first, second", [(".plan", ".waypoints"), (".waypoints", ".plan")])
def test_mission_round_trips_through_the_vehicle(stack, tmp_path, first, second):
    import json

    from gcs_tools.mission import write_mission

    src = tmp_path / "src.plan"
    src.write_text(json.dumps(plan(GOOD)))
    f1 = tmp_path / f"m{first}"
    write_mission(f1, read_mission(src).items, read_mission(src).home)
    r = run_tool("mission", "upload", str(f1), "-i", stack)
    assert r.stdout.strip() == f"uploaded 3 items from {f1}", r.stderr
    back = tmp_path / f"back{first}"
    r = run_tool("mission", "download", str(back), "-i", stack)
    assert r.stdout.strip() == f"downloaded 3 items to {back}", r.stderr
    assert same_items(read_mission(back).items, read_mission(f1).items)
    other = tmp_path / f"other{second}"  # and across formats
    run_tool("mission", "download", str(other), "-i", stack)
    assert same_items(read_mission(other).items, read_mission(f1).items)
    assert run_tool("mission", "clear", "-i", stack).stdout.strip() == "mission cleared"
    run_tool("mission", "download", str(tmp_path / "empty.plan"), "-i", stack)
    assert read_mission(tmp_path / "empty.plan").items == []


def test_refused_command_gives_the_vehicles_reason(stack):
    err = one_sentence_error(run_tool("land", "-i", stack))
    assert err == "gcs_tools: error: the vehicle refused LAND (DENIED): Land refused: not flying"
    err = one_sentence_error(run_tool("mode", "MISSION", "-i", stack))  # the mission was cleared
    assert "the vehicle refused mode MISSION (DENIED): Mission refused: no mission uploaded" in err


def test_log_records_a_tlog_and_csv_on_the_api_port(stack, tmp_path):
    tlog, csv = tmp_path / "rec.tlog", tmp_path / "rec.csv"
    r = run_tool("log", str(tlog), "--csv", str(csv), "--api", "--duration", "2", "-i", stack)
    assert r.returncode == 0 and "recorded" in r.stdout, r.stderr
    mlog = mavutil.mavlink_connection(str(tlog))
    types = set()
    while (m := mlog.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "SYS_STATUS", "NAMED_VALUE_INT"} <= types
    header = csv.read_text().splitlines()[0].split(",")
    assert header[:3] == ["wall_s", "time_s", "msg"] and "ATTITUDE.roll" in header and "NAMED_VALUE_INT.PHASE" in header
    rows = csv.read_text().splitlines()[1:]
    assert float(rows[-1].split(",")[1]) - float(rows[0].split(",")[1]) >= 1.9


def test_port_in_use_is_one_sentence(stack):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", 14550 + int(stack)))  # as QGroundControl would
        err = one_sentence_error(run_tool("params", "get", "MDL_MASS", "-i", stack, "--timeout", "1"))
    assert "is already in use by another program" in err


# --- stack ----------------------------------------------------------------------
def _start_stack_cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "gcs_tools", "stack", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))


def _children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def test_stack_serves_and_stops_cleanly_on_ctrl_c():
    n = str(free_instance())
    proc = _start_stack_cli("-i", n)
    try:
        first = proc.stdout.readline()
        assert f"QGroundControl on UDP {14550 + int(n)}" in first
        assert f"MAVSDK udpin://0.0.0.0:{14540 + int(n)}" in first
        assert proc.stdout.readline().strip() == "Ctrl-C stops the stack."
        kids = _children(proc.pid)
        assert len(kids) == 2
        r = run_tool("params", "get", "MDL_MASS", "-i", n)
        assert r.stdout.strip() == "MDL_MASS = 1.6", r.stderr
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopping the stack" in err and "autopilot: stopped" in err and "sitl: stopped" in err
    assert all(not Path(f"/proc/{k}").exists() or "zombie" in Path(f"/proc/{k}/status").read_text() for k in kids)


def test_stack_returns_the_dead_members_error():
    n = str(free_instance())
    proc = _start_stack_cli("-i", n)
    try:
        proc.stdout.readline()
        sitl = next(k for k in _children(proc.pid) if "sitl" in Path(f"/proc/{k}/cmdline").read_text())
        os.kill(sitl, signal.SIGKILL)
        _, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1 and f"gcs_tools: error: sitl {n} was killed by SIGKILL" in err
    proc = _start_stack_cli("-i", n, "--vehicle", "/nonexistent/vehicle.toml")
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "stopped (exit 2)" in err and "/nonexistent/vehicle.toml" in err
