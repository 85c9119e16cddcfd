"""A campaign flies what a user flies: a QGroundControl mission with an RTL, flown by the real
commander through the one tick pipeline, with a motor failure and its action in the same batch.

In process (gcs_tools.batch), no sockets: the same pipeline as the flight process, which
tests/integration/test_batch_agreement.py holds to the lockstep flight bit for bit.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gcs_tools.batch import BatchConfig, Dispersion, run_batch
from gcs_tools.mission import read_mission
from tests.support import ROOT

PLAN = ROOT / "examples" / "out_and_back.plan"  # take off to 8 m, 15 m north, return to launch
FAIL_S = 14.0  # on the way out


@pytest.fixture(scope="module")
def campaign():
    items = tuple(read_mission(PLAN).items)
    config = BatchConfig(n=2, duration_s=75.0, seed=2, commander="real", scenario="mission", mission=items,
                         motor_failures=((1, 0, FAIL_S, 0.0),), params={"COM_ACT_FAIL_ACT": 2})  # 2: land
    return config, run_batch(config)


def test_the_mission_is_flown_out_and_back_and_lands_home(campaign):
    _, r = campaign
    north = r.pos_ned_m[:, 0, 0]
    assert north.max() > 13.0  # it went out to the waypoint 15 m north ...
    assert r.items_reached[0] == 3  # take-off, waypoint, RTL
    assert np.isfinite(r.disarmed_s[0])  # ... came back, landed and disarmed
    assert r.final_error_m[0] < 1.5  # at home
    assert not r.crashed[0] and r.failsafes[0] == ()
    assert np.isnan(r.motor_detected_s[0])
    assert r.end_slack_m == 0.0  # the RTL ends at home itself


def test_the_motor_failure_action_lands_where_it_failed(campaign):
    _, r = campaign
    assert FAIL_S < r.motor_detected_s[1] < FAIL_S + 0.1  # declared within 100 ms
    i_fail = int(np.searchsorted(r.t_s, FAIL_S))
    at_failure = r.pos_ned_m[i_fail, 1]
    end = r.pos_ned_m[-1, 1]
    assert np.isfinite(r.disarmed_s[1]) and not r.crashed[1]  # landed (COM_ACT_FAIL_ACT = 2) and disarmed
    assert abs(end[2]) < 0.05
    # it lands where it is once it has stopped (PX4's land: no return home): at cruise speed that is a few
    # metres on from the failure, short of the waypoint, and not back at home
    assert at_failure[0] < end[0] < at_failure[0] + 8.0 and abs(end[1]) < 1.0
    assert np.hypot(*end[:2]) > 3.0
    assert r.items_reached[1] == 1  # only the take-off: the waypoint and the RTL were abandoned


def test_a_mission_campaign_refuses_what_cannot_be_flown(campaign):
    config, _ = campaign
    with pytest.raises(ValueError, match="real commander"):
        run_batch(replace(config, commander="vectorised"))
    with pytest.raises(ValueError, match="cannot be flown"):
        run_batch(replace(config, mission=(replace(config.mission[0], seq=5),)))
    with pytest.raises(ValueError, match="motor failure"):
        run_batch(replace(config, motor_failures=((7, 0, 1.0, 0.0),)))
    with pytest.raises(ValueError, match="scenario"):
        run_batch(replace(config, scenario="loop-the-loop"))


def test_a_campaign_gives_the_same_flights_on_one_worker_and_on_two():
    """Chunk k flies with seed (campaign seed, k): the number of workers changes nothing."""
    from gcs_tools.batch import Dispersion, run_campaign

    config = BatchConfig(n=5, duration_s=8.0, seed=11, dispersion=Dispersion(mass_rel=0.05, wind_max_m_s=3.0),
                         record_every=50)
    one = run_campaign(config, workers=1, show_progress=False, chunk=2)
    two = run_campaign(config, workers=2, show_progress=False, chunk=2)
    assert one.pos_ned_m.shape[1] == 5
    np.testing.assert_array_equal(one.pos_ned_m, two.pos_ned_m)
    np.testing.assert_array_equal(one.mass_kg, two.mass_kg)
    assert len(set(np.round(one.mass_kg, 9))) == 5  # the chunks' draws are not copies of each other
    assert one.pos_ned_m[-1, :, 2].max() < -2.0  # they flew


def test_landings_in_wind_are_not_taken_for_motor_failures():
    """Eight short missions (take-off, a waypoint, land here) in steady winds up to 6 m/s. At touchdown the
    ground's push on the gear (one leg first in wind, then the levelling) once read as a lost rotor: the
    motor-failure action landed a vehicle already on the ground, 2 flights in these 8 (9 in 24). The land
    detector's ground contact now holds the detector, and the gyro feels the levelling, so the estimate
    does not drift on the ground. (A real failure is still declared within ~15 ms: the test above.)"""
    items = tuple(read_mission(ROOT / "examples" / "short.plan").items)
    d = Dispersion(mass_rel=0.05, inertia_rel=0.05, wind_max_m_s=6.0)
    config = BatchConfig(n=8, duration_s=40.0, seed=0, dispersion=d, scenario="mission", mission=items,
                         commander="real", arrival_tilt_rad=np.inf, arrival_speed_m_s=0.5)
    r = run_batch(config)
    assert np.max(np.linalg.norm(r.wind_ned_m_s, axis=1)) > 4.0  # (the draws give real wind)
    assert np.isnan(r.motor_detected_s).all(), r.motor_detected_s
    assert (r.items_reached == 3).all()  # every landing is the mission's own
    assert np.isfinite(r.disarmed_s).all() and not r.crashed.any()
    assert all(f == () for f in r.failsafes)
    # it lands where it is: on the ground within the waypoint's acceptance radius (NAV_ACC_RAD) of it
    assert r.end_slack_m == 2.0 and r.targets_ned_m[0, 2] == 0.0
    assert r.success.all() and (r.final_error_m > 0.5).any()  # (the slack is needed: they stop short)
