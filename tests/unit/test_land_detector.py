"""The land detector (autopilot/land_detector.py) with injected time: every condition, the trigger time."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.land_detector import LandDetector, LandDetectorInputs
from autopilot.registry import build_registry

HOVER_N = 20.0


@pytest.fixture
def params():
    return build_registry()


def _inputs(vel=(0.0, 0.0, 0.0), thrust_n=0.5 * HOVER_N, wants_down=True, blind=False) -> LandDetectorInputs:
    return LandDetectorInputs(np.array(vel, dtype=float), thrust_n, HOVER_N, wants_down, blind)


def _flying() -> LandDetector:
    d = LandDetector()
    d.took_off()
    return d


def _run(d, x, params, t0_us=0, seconds=2.0, dt_us=20_000):
    """Ticks from t0 for ``seconds``; the time of the tick the landing was detected, or None."""
    t = t0_us
    while t <= t0_us + seconds * 1e6:
        if d.update(x, t, params):
            return t
        t += dt_us
    return None


def test_boots_landed_and_took_off_clears_it():
    d = LandDetector()
    assert d.landed
    d.took_off()
    assert not d.landed


def test_landed_after_lndmc_trig_time_of_calm_low_thrust_and_a_setpoint_below(params):
    d = _flying()
    t = _run(d, _inputs(), params)
    assert t == pytest.approx(params["LNDMC_TRIG_TIME"] * 1e6, abs=1)  # first candidate at t = 0
    assert d.landed and d.landed_since_us == t
    assert not d.update(_inputs(), t + 20_000, params)  # reported once


@pytest.mark.parametrize("broken", [
    dict(vel=(0.0, 0.0, 0.3)),  # above LNDMC_Z_VEL_MAX 0.25
    dict(vel=(0.4, 0.4, 0.0)),  # above LNDMC_XY_VEL_MAX 0.5
    dict(thrust_n=0.9 * HOVER_N),  # above 85 % of hover: holding itself up
    dict(wants_down=False),  # the setpoint is not below
])
def test_each_condition_is_needed(params, broken):
    assert _run(_flying(), _inputs(**broken), params, seconds=5.0) is None


def test_a_broken_condition_restarts_the_trigger_time(params):
    d = _flying()
    assert _run(d, _inputs(), params, seconds=0.9) is None
    assert not d.update(_inputs(vel=(0.0, 0.0, 1.0)), 920_000, params)  # a bounce
    t = _run(d, _inputs(), params, t0_us=940_000)
    assert t == pytest.approx(940_000 + params["LNDMC_TRIG_TIME"] * 1e6, abs=1)


def test_without_a_position_the_horizontal_speed_is_not_judged(params):
    assert _run(_flying(), _inputs(vel=(3.0, 0.0, 0.0), blind=True), params) is not None


def test_trigger_time_is_the_parameter(params):
    params.set("LNDMC_TRIG_TIME", 3.0)
    d = _flying()
    assert _run(d, _inputs(), params, seconds=2.9) is None
    assert d.update(_inputs(), 3_000_000, params)


def test_ground_contact_is_a_descent_the_ground_stops_and_never_a_hover(params):
    """PX4's ground-contact stage (the motor-failure detector holds during it): still vertically while asked
    down, from the first tick when the setpoint descends at the landing speed; not a pilot's hover, nor a
    descent that is still moving, nor a landing that has been confirmed."""
    land_speed = params["MPC_LAND_SPEED"]

    def contact(**kw) -> bool:
        d = _flying()
        d.update(LandDetectorInputs(**{"vel_ned_m_s": np.zeros(3), "thrust_n": HOVER_N, "hover_thrust_n": HOVER_N,
                                       "wants_down": False, **kw}), 0, params)
        return d.ground_contact

    assert contact(descending=True)  # touchdown: the setpoint still descends at land speed, the vehicle stopped
    assert contact(wants_down=True)  # the setpoint below it by more than the margin
    assert not contact()  # a hover: nothing asks it down
    assert not contact(descending=True, vel_ned_m_s=np.array([0.0, 0.0, 0.9 * land_speed]))  # still descending
    # a manual (or offboard) thrust always "wants down": at hover thrust it is flying, below 85 % it is not
    assert not contact(wants_down=True, direct_thrust=True)
    assert contact(wants_down=True, direct_thrust=True, thrust_n=0.5 * HOVER_N)
    # the horizontal speed does not end it: after a jolt the estimate settles while the vehicle stands
    assert contact(descending=True, vel_ned_m_s=np.array([0.8, 0.0, 0.0]))
    d = _flying()
    assert _run(d, _inputs(), params) is not None and not d.ground_contact  # landed: nothing flies to hold
    d.took_off()
    assert not d.ground_contact
