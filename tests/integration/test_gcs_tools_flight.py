"""gcs_tools flying the real stack in lockstep at --speed max: demo (the paper's scenario, log, plot),
goto and mission run, each checked on its printed output and its files."""

from __future__ import annotations

import json
import os
import re

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from gcs_tools.plot import figure5, load_flight, path_figure  # noqa: E402
from gcs_tools.stack import start_stack, stop_stack  # noqa: E402
from tests.gcs_tools_support import run_tool  # noqa: E402
from tests.support import free_instance  # noqa: E402
from tests.unit.test_gcs_tools_files import plan, simple  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    r = run_tool("demo", "--out", str(out), "-i", str(free_instance()), timeout=150)
    assert r.returncode == 0, r.stderr
    return out, r.stdout


def test_demo_flies_the_reference_flight(demo):
    out, stdout = demo
    arrival = float(re.search(r"arrival: ([\d.]+) s after arming", stdout).group(1))
    err = float(re.search(r"final error: ([\d.]+) m", stdout).group(1))
    tilt = float(re.search(r"max tilt: ([\d.]+)°", stdout).group(1))
    assert 15 < arrival < 60 and err < 0.5 and tilt < 10
    assert "vehicle: Table I phase 1: altitude" in stdout and "phases began: 1 at" in stdout
    for name in ("flight.tlog", "flight.csv", "autopilot.csv", "fig5.png", "path.png"):
        assert (out / name).stat().st_size > 1000, name
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == PNG_MAGIC


def test_demo_tlog_reads_back_with_the_flight(demo):
    out, _ = demo
    mlog = mavutil.mavlink_connection(str(out / "flight.tlog"))
    seen: dict[str, int] = {}
    phases, armed = set(), False
    while (m := mlog.recv_match()) is not None:
        t = m.get_type()
        seen[t] = seen.get(t, 0) + 1
        if t == "NAMED_VALUE_INT" and m.name == "PHASE":
            phases.add(m.value)
        if t == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type != mavutil.mavlink.MAV_TYPE_GCS:
            armed |= bool(m.base_mode & 128)
        if t == "LOCAL_POSITION_NED":
            last_pos = (m.x, m.y, m.z)
    for t in ("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_ACK",
              "STATUSTEXT"):
        assert seen.get(t, 0) > 0, t
    assert armed and {1, 4} <= phases
    assert np.linalg.norm(np.subtract(last_pos, (15, 20, -30))) < 0.5


@pytest.mark.parametrize("log", ["autopilot.csv", "flight.tlog"])
def test_plot_is_figure_5(demo, log):
    out, _ = demo
    fd = load_flight(out / log)
    fig = figure5(fd)
    axes = fig.axes
    assert len(axes) == 6
    assert [a.get_ylabel() for a in axes] == ["x (m)", "φ roll (deg)", "y (m)", "θ pitch (deg)", "h (m)",
                                              "ψ yaw (deg)"]
    assert all(a.get_xlabel() == "t (s)" for a in axes[-2:])
    labels = {line.get_label() for a in axes for line in a.get_lines()}
    for name in ("x", "y", "h", "φ", "θ", "ψ"):
        assert name in labels and f"{name} setpoint" in labels
    h_ax = axes[4]
    h_sp = next(line for line in h_ax.get_lines() if line.get_label() == "h setpoint")
    assert np.isclose(h_sp.get_ydata(), 30.0, atol=1e-6).any()  # the goto setpoint (then Hold: where it is)
    h_line = next(line for line in h_ax.get_lines() if line.get_label() == "h")
    assert abs(h_line.get_ydata()[-1] - 30.0) < 0.5
    marks = [line for line in axes[0].get_lines() if line.get_label().startswith("phase ")]
    assert [m.get_label() for m in marks][:1] == ["phase 1"] and "phase 4" in {m.get_label() for m in marks}
    t1 = marks[0].get_xdata()[0]
    assert t1 == pytest.approx(fd.phase_changes[0][0])
    pfig = path_figure(fd)
    assert [a.get_title() for a in pfig.axes] == ["top-down", "3-D"]
    r = run_tool("plot", str(out / log), "-o", str(out / f"{log}.png"), "--path", str(out / f"{log}_path.png"))
    assert r.returncode == 0 and "phases 1 at" in r.stdout, r.stderr
    assert (out / f"{log}.png").read_bytes()[:8] == PNG_MAGIC


@pytest.fixture(scope="module")
def flying_stack():
    n = free_instance()
    members = start_stack(1, n, "max", quiet=True)
    yield str(n)
    stop_stack(members)


def test_goto_then_mission_run(flying_stack, tmp_path):
    n = flying_stack
    r = run_tool("goto", "2", "3", "4", "--hold", "1", "-i", n, "--tlog", str(tmp_path / "g.tlog"),
                 "--csv", str(tmp_path / "g.csv"))
    assert r.returncode == 0, r.stderr
    assert "armed in OFFBOARD, flying to x 2 m, y 3 m, h 4 m" in r.stdout and "vehicle: Mode Hold" in r.stdout
    assert re.search(r"arrival: [\d.]+ s after arming", r.stdout) and "recorded" in r.stdout
    assert float(re.search(r"final error: ([\d.]+) m", r.stdout).group(1)) < 0.5
    assert load_flight(tmp_path / "g.csv").t_pos.size > 10  # the tool's CSV plots too
    # then a mission from where it hovers: up, east 10 m, land there
    mission = tmp_path / "m.plan"
    mission.write_text(json.dumps(plan([simple(22, 3, [0, 0, 0, None, 0, 0, 6]),
                                        simple(16, 3, [0, 0, 0, None, 47.397742, 8.545727, 6]),
                                        simple(21, 3, [0, 0, 0, None, 0, 0, 0])])))
    r = run_tool("mission", "run", str(mission), "-i", n, timeout=150)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "uploaded 3 items" in out and "item 1 (NAV_WAYPOINT) current" in out
    assert "item 2 reached" in out and "landed and disarmed" in out
    assert out.index("item 0 reached") < out.index("item 1 reached") < out.index("item 2 reached")
