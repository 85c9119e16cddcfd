"""The estimator's vectorised geodesy: the WGS-84 radii at each vehicle's origin.

The same formula as :attr:`mav6.geo.GeoOrigin.radii_m` (flat Earth about the origin), over an
``(N,)`` batch of origins; ``tests/unit/test_estimation.py`` checks that both agree. (The numpy
quaternion helpers that were here served only the estimator before its kernels: gone with the
frozen reference, issue 15.)
"""

from __future__ import annotations

import numpy as np

from mav6.geo import WGS84_A_M, WGS84_E2

__all__ = ["geo_radii_m"]


def geo_radii_m(lat_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(meridian radius, prime-vertical radius·cos(lat)) in m/rad at ``lat_deg`` ``(N,)``;
    the same formula as :attr:`mav6.geo.GeoOrigin.radii_m`, vectorised."""
    lat = np.radians(lat_deg)
    s2 = np.sin(lat) ** 2
    r_n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s2)
    r_m = r_n * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s2)
    return r_m, r_n * np.cos(lat)
