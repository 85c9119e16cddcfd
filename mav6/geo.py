"""Geodesy: WGS-84 latitude/longitude/altitude ⇄ local NED about home.

A local tangent-plane (flat-Earth) approximation with the WGS-84 meridian and
prime-vertical radii at home. Over the few kilometres a SITL flight covers its
error is millimetres, and both processes use this one function, so the
autopilot's NED is exactly the SITL's NED.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class GeoOrigin:
    """The local NED origin (home): latitude, longitude in degrees, altitude AMSL in m."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    @property
    def radii_m(self) -> tuple[float, float]:
        """(meridian radius, prime-vertical radius × cos(lat)) at home, in m per rad."""
        r_m, r_e = wgs84_radii_m(self.lat_deg)
        return float(r_m), float(r_e)


def wgs84_radii_m(lat_deg):
    """(meridian radius, prime-vertical radius × cos(lat)) in m per rad at ``lat_deg`` (a number, or an
    array for a batch of origins: the estimator's), as numpy values."""
    lat = np.radians(lat_deg)
    s2 = np.sin(lat) ** 2
    r_n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s2)
    r_m = r_n * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s2)
    return r_m, r_n * np.cos(lat)


def ned_to_lla(origin: GeoOrigin, pos_ned_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local NED (…, 3) in m → (lat_deg, lon_deg, alt_amsl_m)."""
    pos = np.asarray(pos_ned_m, dtype=float)
    r_north, r_east = origin.radii_m
    lat = origin.lat_deg + np.degrees(pos[..., 0] / r_north)
    lon = origin.lon_deg + np.degrees(pos[..., 1] / r_east)
    return lat, lon, origin.alt_m - pos[..., 2]


def lla_to_ned(origin: GeoOrigin, lat_deg, lon_deg, alt_amsl_m) -> np.ndarray:
    """(lat_deg, lon_deg, alt_amsl_m) → local NED (…, 3) in m."""
    r_north, r_east = origin.radii_m
    north = np.radians(np.asarray(lat_deg, dtype=float) - origin.lat_deg) * r_north
    east = np.radians(np.asarray(lon_deg, dtype=float) - origin.lon_deg) * r_east
    down = origin.alt_m - np.asarray(alt_amsl_m, dtype=float)
    return np.stack(np.broadcast_arrays(north, east, down), axis=-1)
