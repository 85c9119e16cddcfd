"""The paper's reference flight, end to end: real SITL and autopilot processes over
real UDP in lockstep, driven by pymavlink as a PX4 offboard client.

From rest on the ground at home, take off and go to (x, y, h, ψ) = (15, 20, 30, 0).
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.integration.harness import FlightRecord, Stack

TARGET_NED = np.array([15.0, 20.0, -30.0])


def fly(tmp_path, params=None) -> FlightRecord:
    stack = Stack(tmp_path, params=params, duration_s=80.0)
    stack.record = {"NAMED_VALUE_INT", "STATUSTEXT"}
    try:
        origin = stack.offboard_goto(*TARGET_NED, 0.0)
    finally:
        sitl_err, ap_err = stack.close()
    assert stack.sitl.returncode == 0, sitl_err
    rec = FlightRecord.load(stack.truth_log, stack.ap_log, origin)
    rec.heard = stack.records  # what the ground station received, in order
    return rec


@pytest.fixture(scope="module")
def nominal(tmp_path_factory):
    return fly(tmp_path_factory.mktemp("nominal"))


def test_reference_flight_arrives_and_holds(nominal):
    rec = nominal
    t_arrive = rec.arrival(TARGET_NED)
    dist = np.linalg.norm(rec.truth_pos - TARGET_NED, axis=1)
    print(f"\nreference flight: arrival {t_arrive} s after arming (within 0.5 m, tilt < 2°)")
    assert t_arrive is not None and t_arrive <= 60.0
    # then holds within 0.5 m for 10 s
    i_arrive = np.searchsorted(rec.t_s, rec.t_s[rec.arm_index] + t_arrive)
    hold = dist[i_arrive:i_arrive + 2500]
    assert len(hold) == 2500 and hold.max() < 0.5, f"worst hold error {hold.max():.2f} m"
    print(f"hold: worst error {hold.max():.3f} m over 10 s")


def test_phases_begin_in_table_one_order(nominal):
    ph = nominal.phase
    first = [int(np.argmax(ph >= p)) for p in (1, 2, 3, 4)]
    assert all(ph[f] >= p for f, p in zip(first, (1, 2, 3, 4), strict=True))
    assert first == sorted(first)  # 2 and 3 may begin together: the yaw error starts at zero
    assert first[0] < first[2] < first[3]
    assert ph[first[0] - 1] == 0  # phase 0 until take-off
    print(f"phases begin at t = {[round(float(nominal.t_s[i]), 2) for i in first]} s")


def test_every_phase_is_reported_in_order(nominal):
    """At heading 0 the yaw error is settled when phase 2 begins: phases 2 and 3 begin in the
    same tick, and both are still reported, in order, by PHASE and by STATUSTEXT."""
    stream = [m.value for m in nominal.heard if m.get_type() == "NAMED_VALUE_INT" and m.name == "PHASE"]
    phases = [v for i, v in enumerate(stream) if v != 0 and (i == 0 or v != stream[i - 1])]  # the changes
    texts = [m.text for m in nominal.heard if m.get_type() == "STATUSTEXT" and m.text.startswith("Table I")]
    print(f"\nPHASE {phases}; {texts}")
    assert phases[:4] == [1, 2, 3, 4]
    assert [t.split(":")[0] for t in texts[:4]] == [f"Table I phase {p}" for p in (1, 2, 3, 4)]
    assert "already settled" in texts[1]  # phase 2 began and ended in the tick phase 3 began


def test_estimation_error_under_03_m_and_1_deg_rms(nominal):
    rec = nominal
    i0 = rec.arm_index
    pos_err = np.linalg.norm(rec.est_pos[i0:] - rec.truth_pos[i0:], axis=1)
    att_err = rec.attitude_error_deg()[i0:]
    pos_rms = float(np.sqrt(np.mean(pos_err**2)))
    att_rms = float(np.sqrt(np.mean(att_err**2)))
    print(f"\nestimation error RMS: position {pos_rms:.3f} m, attitude {att_rms:.3f}°")
    assert pos_rms < 0.3 and att_rms < 1.0

# A wrong model (MDL_MASS 10 % off) flies in process through the same pipeline: test_batch_envelope.py.
