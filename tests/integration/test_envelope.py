"""The whole envelope, end to end: any heading, real wind, gusts, a wind too strong to hold.

Real SITL and autopilot processes over real UDP in lockstep, flown by pymavlink as a PX4
offboard client to the paper's point (15, 20, 30) (harness.Stack). Judged on the two
per-tick logs, which share the simulated clock, and on what the ground station heard.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.integration.harness import FlightRecord, Stack

TARGET_NED = np.array([15.0, 20.0, -30.0])
TICK_S = 0.004
GUST_T_S = 50.0


def fly(tmp_path, yaw=0.0, sitl_args=(), duration_s=70.0, params=None):
    stack = Stack(tmp_path, sitl_args=tuple(sitl_args), duration_s=duration_s, params=params)
    stack.record = {"NAMED_VALUE_INT", "STATUSTEXT"}
    try:
        origin = stack.offboard_goto(*TARGET_NED, yaw)
    finally:
        sitl_err, ap_err = stack.close()
    assert stack.sitl.returncode == 0, sitl_err
    rec = FlightRecord.load(stack.truth_log, stack.ap_log, origin)
    # PHASE goes out at 2 Hz and at once on each change: keep the changes, from take-off on
    stream = [m.value for m in stack.recorded("NAMED_VALUE_INT") if m.name == "PHASE"]
    phases = [v for i, v in enumerate(stream) if v != 0 and (i == 0 or v != stream[i - 1])]
    texts = [m.text for m in stack.recorded("STATUSTEXT")]
    return rec, phases, texts


def heading_error_deg(rec: FlightRecord, yaw_deg: float) -> np.ndarray:
    return np.degrees(np.abs((rec.truth_euler[:, 2] - math.radians(yaw_deg) + np.pi) % (2 * np.pi) - np.pi))


def index_after_arming(rec: FlightRecord, t_s: float) -> int:
    return int(np.searchsorted(rec.t_s, rec.t_s[rec.arm_index] + t_s))


# End to end here: a heading with a NaN heading streamed late (90°), one with a gust (180°); the
# other headings (30°, 135°, -90°) and winds (5 m/s from 0°, 180°, 270°; 8 m/s) fly the same pipeline
# in process, in test_batch_envelope.py (the batch flies the lockstep flight bit for bit).
@pytest.mark.parametrize("yaw_deg", [90.0, 180.0])
def test_reference_flight_at_any_heading(tmp_path, yaw_deg):
    nan_from_s = 50.0 if yaw_deg == 90.0 else math.inf  # then stream a heading of NaN: keep the heading

    def yaw(t_sim_s: float) -> float:
        return math.nan if t_sim_s >= nan_from_s else math.radians(yaw_deg)

    # the flight at 180° also takes a 5 m/s gust from the east for 2 s at t = 50 s, while holding
    gust = ("--fault", f"t={GUST_T_S:g} gust=0,-5,0 for=2") if yaw_deg == 180.0 else ()
    rec, phases, texts = fly(tmp_path, yaw=yaw, sitl_args=gust)
    t_arrive = rec.arrival(TARGET_NED, radius_m=0.5, tilt_deg=2.0)
    print(f"\nheading {yaw_deg:g}°: arrival {t_arrive} s after arming; PHASE reported {phases}")
    assert t_arrive is not None and t_arrive <= 60.0
    i = index_after_arming(rec, t_arrive)
    assert heading_error_deg(rec, yaw_deg)[i] < 2.0
    assert phases[:4] == [1, 2, 3, 4]
    begun = [t for t in texts if t.startswith("Table I phase")]
    assert [int(t.split()[3].rstrip(":")) for t in begun[:4]] == [1, 2, 3, 4], begun
    if math.isfinite(nan_from_s):  # NaN kept the current heading, as PX4 does
        late = rec.t_s > nan_from_s + 5.0
        assert late.any() and heading_error_deg(rec, yaw_deg)[late].max() < 2.0
    if gust:  # back within 1 m within 10 s of the gust's end
        dist = np.linalg.norm(rec.truth_pos - TARGET_NED, axis=1)
        before = (rec.t_s > GUST_T_S - 5.0) & (rec.t_s < GUST_T_S)
        during = (rec.t_s > GUST_T_S) & (rec.t_s < GUST_T_S + 5.0)
        after = rec.t_s >= GUST_T_S + 2.0 + 10.0
        print(f"gust: before {dist[before].max():.2f} m, worst {dist[during].max():.2f} m, "
              f"10 s after {dist[after].max():.2f} m")
        assert dist[before].max() < 0.5
        assert dist[during].max() > dist[before].max()  # the gust did push
        assert after.any() and dist[after].max() < 1.0


@pytest.mark.parametrize("from_deg", [90.0])
def test_five_metre_wind_with_turbulence(tmp_path, from_deg):
    # 60 s of flight: an arrival later than 50 s (still within the 90 s asked) would fail here, stricter
    rec, _, _ = fly(tmp_path, sitl_args=("--wind", f"5,{from_deg:g},1"), duration_s=60.0)
    t_arrive = rec.arrival(TARGET_NED, radius_m=1.0, tilt_deg=90.0)
    dist = np.linalg.norm(rec.truth_pos - TARGET_NED, axis=1)
    print(f"\nwind 5 m/s from {from_deg:g}°: arrival within 1 m {t_arrive} s after arming")
    assert t_arrive is not None and t_arrive <= 90.0
    i = index_after_arming(rec, t_arrive)
    hold = dist[i:i + int(10.0 / TICK_S)]
    assert len(hold) == int(10.0 / TICK_S) and hold.max() < 1.0, f"worst hold error {hold.max():.2f} m"


def test_wind_too_strong_is_said_and_never_flips(tmp_path):
    rec, _, texts = fly(tmp_path, sitl_args=("--wind", "15,270,0"), duration_s=45.0)
    tilt = np.degrees(np.max(np.abs(rec.truth_euler[:, :2]), axis=1))
    print(f"\nwind 15 m/s: worst tilt {tilt.max():.1f}°; texts {texts}")
    assert any(t.startswith("Wind too strong") for t in texts)
    assert tilt.max() < 30.0
    assert rec.truth_pos[rec.arm_index + int(5.0 / TICK_S):, 2].max() < -1.0  # still flying
