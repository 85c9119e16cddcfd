"""Motor failure detection and reallocation (autopilot/fault_detection.py, allocation with effectiveness).

The closed-loop checks fly the real physics, sensors, estimator and core in one process
(tests/inprocess.py): hover at 10 m, then one rotor stops or loses half its thrust.
"""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.allocation import Allocator
from mav6.quat import quat_to_euler
from mav6.vehicle import load_vehicle
from sitl.faults import FaultSchedule, parse_spec
from tests.inprocess import fly

VEHICLE = load_vehicle()
R = VEHICLE.rotor
ALLOC = Allocator(VEHICLE.rotors, VEHICLE.body.arm_length_m, R.thrust_coeff_n_s2, R.drag_coeff_n_m_s2,
                  R.lower_efficiency, R.omega_max_rad_s)
HOVER_N = VEHICLE.body.mass_kg * 9.80665
T_FAIL = 12.0


@pytest.mark.parametrize("h1", [1.0, 0.5, 0.2])
def test_scaled_effectiveness_delivers_the_wrench(h1):
    h = np.array([[h1, 1, 1, 1, 1, 1.0]])
    res = ALLOC.allocate(np.array([HOVER_N]), np.array([[0.02, -0.01, 0.005]]), effectiveness=h)
    delivered = (ALLOC.B * h) @ res.rotor_thrust_n[0]
    np.testing.assert_allclose(delivered, [HOVER_N, 0.02, -0.01, 0.005], atol=1e-9)
    np.testing.assert_allclose(res.torque_frd_n_m[0], [0.02, -0.01, 0.005], atol=1e-9)
    assert not res.tilt_limited[0]


def test_a_dead_rotor_in_the_effectiveness_is_an_unavailable_one():
    h = np.array([[0.0, 1, 1, 1, 1, 1]])
    a = ALLOC.allocate(np.array([HOVER_N]), np.zeros((1, 3)), effectiveness=h)
    b = ALLOC.allocate(np.array([HOVER_N]), np.zeros((1, 3)), available=h > 0)
    np.testing.assert_array_equal(a.command, b.command)
    assert a.command[0, 0] == 0.0


def _flight(spec: str | None, t_end: float = T_FAIL + 3.0, goto=(0.0, 0.0, -10.0)):
    sched = FaultSchedule(parse_spec(f"t={T_FAIL} {spec}", 6)) if spec else None
    rows, fp, events = fly(t_end, goto, sched, {"COM_ACT_FAIL_ACT": 1})
    return rows, fp, [getattr(e, "text", "") for e in events]


@pytest.mark.parametrize("motor, thrust", [(1, 0.0), (2, 0.0), (4, 0.5), (5, 0.5)])
def test_detects_isolates_and_holds(motor, thrust):
    rows, fp, texts = _flight(f"motor={motor} thrust={thrust}")
    det = fp.core.detector
    assert det.failed[0].tolist() == [i == motor - 1 for i in range(6)]
    assert det.h[0, motor - 1] == pytest.approx(thrust, abs=0.05)
    assert any(t.startswith(f"Motor {motor} failure detected") for t in texts)
    t = rows[:, 0]
    i = np.searchsorted(t, T_FAIL)
    tilt = np.degrees(np.abs(np.array([quat_to_euler(q)[:2] for q in rows[i:, 4:8]])).max())
    dz = np.abs(rows[i:, 3] - rows[i, 3]).max()
    assert tilt < 15.0 and dz < 2.0, (tilt, dz)


def test_no_false_alarm_in_the_reference_flight():
    rows, fp, texts = _flight(None, t_end=35.0, goto=(15.0, 20.0, -30.0))
    assert not fp.core.detector.failed.any()
    assert not any("failure" in t for t in texts)
