"""The campaign dispersions of the physical kind (issue: campaigns at scale): a centre-of-gravity
offset, the motors' time constant, a sensor-noise scale and a gust, and the energy each flight used.

In process (gcs_tools.batch): the one tick pipeline, the SITL's physics and sensors.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gcs_tools.batch import BatchConfig, Dispersion, run_batch
from mav6.vehicle import load_vehicle

GUST_WINDOW_S = (12.0, 13.0)
GUST_S = 3.0


@pytest.fixture(scope="module")
def pair():
    """Six gotos drawn with every new dispersion on, gusts or not (same seed: the same other draws)."""
    d = Dispersion(mass_rel=0.08, cg_offset_m=0.01, motor_tau_rel=0.2, sensor_noise_scale=(0.5, 2.0),
                   gust_prob=1.0, gust_max_m_s=8.0, gust_window_s=GUST_WINDOW_S, gust_duration_s=GUST_S)
    config = BatchConfig(n=6, duration_s=45.0, seed=5, dispersion=d, record_every=5)
    calm = replace(config, dispersion=replace(d, gust_prob=0.0))
    return run_batch(config), run_batch(calm)


def test_the_drawn_inputs_are_within_their_bounds_and_given_per_flight(pair):
    r, calm = pair
    tau = load_vehicle().rotor.motor_time_constant_s
    assert np.all(np.abs(r.cg_offset_m) <= 0.02) and np.ptp(r.cg_offset_m[:, 0]) > 0
    assert np.all(np.abs(r.motor_tau_s / tau - 1) <= 0.4) and np.ptp(r.motor_tau_s) > 0
    assert np.all((r.noise_scale >= 0.5) & (r.noise_scale <= 2.0))
    assert np.all((r.gust_s >= GUST_WINDOW_S[0]) & (r.gust_s <= GUST_WINDOW_S[1]))
    speed = np.linalg.norm(r.gust_ned_m_s, axis=1)
    assert np.all(speed <= 8.0) and np.all(r.gust_ned_m_s[:, 2] == 0.0)
    assert np.all(np.isnan(calm.gust_s)) and np.all(calm.gust_ned_m_s == 0.0)
    # every other draw is the same with or without gusts
    for f in ("cg_offset_m", "motor_tau_s", "noise_scale", "mass_kg"):
        np.testing.assert_array_equal(getattr(r, f), getattr(calm, f))


def test_a_gust_changes_nothing_before_it_blows_and_pushes_the_vehicle_downwind(pair):
    r, calm = pair
    before = r.t_s < GUST_WINDOW_S[0]
    np.testing.assert_array_equal(r.pos_ned_m[before], calm.pos_ned_m[before])  # bit for bit
    for v in range(r.config.n):
        during = (r.t_s >= r.gust_s[v]) & (r.t_s <= r.gust_s[v] + GUST_S)
        push = (r.pos_ned_m[during, v] - calm.pos_ned_m[during, v])[:, :2] @ r.gust_ned_m_s[v, :2]
        if np.linalg.norm(r.gust_ned_m_s[v]) > 2.0:
            assert push.max() > 0.0, v  # displaced along the gust, not against it
    assert not r.crashed.any() and np.all(np.isfinite(r.arrival_s))  # the law rides it out


def test_the_energy_used_grows_with_the_mass_carried(pair):
    r, _ = pair
    assert np.all(r.energy_wh > 0)
    # hover power grows as m^1.5: over ±16 % of mass the ordering holds (noise, CG and motor lag aside)
    assert np.corrcoef(r.mass_kg, r.energy_wh)[0, 1] > 0.9, (r.mass_kg, r.energy_wh)
    # and its size: a 45 s flight of a 1.6 kg hexarotor draws a few Wh (hundreds of watts)
    assert np.all((r.energy_wh > 1.0) & (r.energy_wh < 6.0)), r.energy_wh  # ~260 W seen
