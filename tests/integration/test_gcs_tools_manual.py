"""``gcs_tools manual``: a scripted stick session against the real stack, and its errors."""

from __future__ import annotations

import csv
import subprocess
import sys

from tests.integration.harness import Stack
from tests.support import ROOT

SCRIPT = """# take off with --goto, then fly y by hand in semi
14.0 release
1.0  roll_sw=semi
2.0  roll=2000
4.0  roll=1500
"""


def test_scripted_stick_session_moves_y_and_records_it(tmp_path):
    script = tmp_path / "sticks.txt"
    script.write_text(SCRIPT)
    out = tmp_path / "session.csv"
    # at 2x real time, within what the tool's docstring asks of a stick session (a step ends as late as this
    # loaded machine lets the tool fall behind the vehicle's messages, times the speed: at 4x a CI run held
    # the stick 2.68 s)
    stack = Stack(tmp_path, logs=False, autopilot_args=("--goto", "0,0,10"), duration_s=60, connect=False,
                  speed="2")
    try:
        r = subprocess.run([sys.executable, "-m", "gcs_tools", "manual", str(script), "-i", str(stack.instance),
                            "--csv", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=180)
    finally:
        stack.close()
    assert r.returncode == 0, r.stderr
    assert "stick session: 4 steps, 21 s of vehicle time" in r.stdout
    assert "step 3: 2.0  roll=2000" in r.stdout
    rows = list(csv.DictReader(out.open()))
    assert rows
    t = [float(x["time_s"]) for x in rows]
    y = [float(x["y_m"]) for x in rows]
    semi = [x for x in rows if int(x["axmode"]) == 1 << 4]  # roll/y semi, the rest auto
    assert semi, "AXMODE never showed roll/y semi"
    start = next(i for i, x in enumerate(rows) if x["ch1"] == "2000")
    # what the vehicle followed, and for how long (its RC_CHANNELS): the full stick lasted about the step's 2 s
    held = [i for i, x in enumerate(rows) if x["rc1"] == "2000"]
    assert held and held[0] >= start, "the vehicle never showed roll=2000"
    applied_s = t[held[-1]] - t[held[0]]
    assert 1.5 < applied_s < 2.5, applied_s
    moved = y[-1] - y[start - 1]
    print(f"\nstick session: the vehicle held roll=2000 for {applied_s:.2f} s and moved {moved:.2f} m in y")
    # ≈ MAN_SEMI_VXY (2 m/s) × the time the vehicle held the stick
    assert 0.75 * 2.0 * applied_s < moved < 1.25 * 2.0 * applied_s + 1.0, f"moved {moved:.2f} m in {applied_s:.2f} s"
    assert t[-1] - t[0] > 18.0


def test_a_bad_script_is_one_sentence(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("1.0 roll=2000\n2.0 rol=1500\n")
    r = subprocess.run([sys.executable, "-m", "gcs_tools", "manual", str(bad), "-i", "999"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0
    assert r.stderr.strip().splitlines() == [
        f"gcs_tools: error: {bad} line 2: unknown channel 'rol' (sticks: roll, pitch, throttle, yaw; "
        "switches: alt_sw, yaw_sw, roll_sw, pitch_sw)"]
