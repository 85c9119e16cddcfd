"""The envelope campaign (gcs_tools batch --envelope), small: the defaults arrive and hold in the
whole envelope where the paper's law does not, on the same seeded draws."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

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
