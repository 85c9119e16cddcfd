"""The envelope campaign (gcs_tools batch --envelope), small: the defaults arrive and hold in the
whole envelope where the paper's law does not, on the same seeded draws."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gcs_tools.batch import BatchConfig, Dispersion, run_batch

ENVELOPE = Dispersion(mass_rel=0.05, inertia_rel=0.05, wind_max_m_s=8.0, turbulence_m_s=1.0, heading_random=True,
                      target_radius_m=50.0)


def test_defaults_fly_the_envelope_and_the_paper_does_not():
    config = BatchConfig(n=60, duration_s=100.0, seed=3, dispersion=ENVELOPE, arrival_radius_m=1.0,
                         arrival_tilt_rad=math.inf, arrival_speed_m_s=0.5, record_every=250)
    robust = run_batch(config)
    paper = run_batch(dataclasses.replace(config, duration_s=60.0, params={"CTL_PAPER": 1}))
    print(f"\nenvelope, 60 flights: defaults {robust.success.mean():.1%} (worst final error "
          f"{robust.final_error_m.max():.2f} m), CTL_PAPER=1 {paper.success.mean():.1%}")
    assert not robust.crashed.any()
    assert robust.success.sum() >= 59  # the full campaign's 99 %, at this size
    assert paper.success.mean() < 0.5
    # the draws were the same: same masses, same winds
    np.testing.assert_array_equal(robust.mass_kg, paper.mass_kg)


TARGET_NED = np.array([15.0, 20.0, -30.0])


def _wind_from(speed_m_s: float, from_deg: float) -> list[float]:
    """NED air velocity of a wind blowing *from* ``from_deg`` (sitl.environment's convention)."""
    a = math.radians(from_deg)
    return [-speed_m_s * math.cos(a), -speed_m_s * math.sin(a), 0.0]


def test_the_reference_flight_at_three_more_headings():
    """30°, 135° and -90° (90° and 180° fly end to end in test_envelope.py): within 0.5 m and 2° of
    tilt within 60 s of arming, at the heading asked."""
    yaws = np.radians([30.0, 135.0, -90.0])
    r = run_batch(BatchConfig(n=3, duration_s=70.0, seed=5, yaw_rad=yaws, record_every=1))
    for i, yaw in enumerate(yaws):
        assert r.arrival_s[i] <= 60.0, f"heading {math.degrees(yaw):g}°: arrival {r.arrival_s[i]}"
        err = np.degrees(np.abs((r.euler_rad[-1, i, 2] - yaw + np.pi) % (2 * np.pi) - np.pi))
        assert err < 2.0 and r.final_error_m[i] < 0.5 and not r.crashed[i]


def test_steady_winds_with_turbulence_are_held():
    """5 m/s from 0°, 180° and 270° (90° flies end to end in test_envelope.py): within 1 m within 50 s
    and held there for the rest of the 60 s; 8 m/s from 45°: within 2 m, never above 30° of tilt."""
    winds = [_wind_from(5.0, d) for d in (0.0, 180.0, 270.0)] + [_wind_from(8.0, 45.0)]
    config = BatchConfig(n=4, duration_s=60.0, seed=6, wind_ned_m_s=tuple(map(tuple, winds)), record_every=25,
                         dispersion=Dispersion(turbulence_m_s=1.0), arrival_radius_m=1.0,
                         arrival_tilt_rad=math.inf, arrival_speed_m_s=math.inf)
    r = run_batch(config)
    dist = np.linalg.norm(r.pos_ned_m - TARGET_NED, axis=2)  # (T, N)
    for i in range(3):
        assert r.arrival_s[i] <= 50.0, f"wind {winds[i]}: arrival {r.arrival_s[i]}"
        after = r.t_s >= r.armed_at_s[i] + r.arrival_s[i]
        assert after.sum() > 25 and dist[after, i].max() < 1.0  # (10 Hz samples: held for over 2.5 s)
    t8 = np.flatnonzero(dist[:, 3] < 2.0)
    assert t8.size and dist[t8[0]:, 3].max() < 2.0
    assert r.worst_tilt_deg[3] < 30.0 and not r.crashed.any()


@pytest.mark.parametrize("mass_kg", [1.76, 1.44])
def test_the_reference_flight_arrives_with_a_ten_percent_mass_error(mass_kg):
    """The autopilot's model 10 % heavy or light (the true mass is 1.6 kg): within 0.5 m and 2° within 60 s."""
    r = run_batch(BatchConfig(n=1, duration_s=70.0, seed=4, params={"MDL_MASS": mass_kg}))
    print(f"\nwith MDL_MASS {mass_kg} kg (true 1.6): arrival {r.arrival_s[0]:.1f} s after arming")
    assert r.arrival_s[0] <= 60.0 and r.final_error_m[0] < 0.5 and not r.crashed[0]
