"""Batched small-matrix kernels for the filter, written for few numpy calls.

Same conventions as :mod:`mav6.quat` (Hamilton, scalar first, ``q_ned_frd``
rotates FRD → NED) and :mod:`mav6.geo` (flat Earth about the origin with the
WGS-84 radii there), but each function is a handful of numpy operations on an
``(N, ...)`` batch, because the per-call overhead of numpy, not arithmetic,
dominates at N = 1. ``tests/unit/test_estimation.py`` checks them against
:mod:`mav6.quat` and :mod:`mav6.geo`.
"""

from __future__ import annotations

import numpy as np

from mav6.geo import WGS84_A_M, WGS84_E2

__all__ = [
    "quat_mul",
    "quat_exp",
    "skew_scaled",
    "geo_radii_m",
    "lla_to_ned",
]

# q ⊗ r = L(q) @ r with L(q)[i, j] = SIGN[i, j] * q[IDX[i, j]]
_QL_IDX = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_QL_SIGN = np.array([[1, -1, -1, -1], [1, 1, -1, 1], [1, 1, 1, -1], [1, -1, 1, 1]], dtype=float)

# skew(v)[i, j] = SIGN[i, j] * v[IDX[i, j]]
_SK_IDX = np.array([[0, 2, 1], [2, 0, 0], [1, 0, 0]])
_SK_SIGN = np.array([[0, -1, 1], [1, 0, -1], [-1, 1, 0]], dtype=float)


def quat_mul(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ r`` of ``(N, 4)`` quaternions → ``(N, 4)``."""
    left = p[:, _QL_IDX]
    left *= _QL_SIGN
    return np.matmul(left, r[:, :, None])[:, :, 0]


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion of rotation vectors ``(N, 3)`` in rad (exact, safe at zero) → ``(N, 4)``."""
    half = 0.5 * rotvec
    angle = np.sqrt(np.einsum("ni,ni->n", half, half))
    out = np.empty((rotvec.shape[0], 4))
    out[:, 0] = np.cos(angle)
    np.multiply(half, np.sinc(angle / np.pi)[:, None], out=out[:, 1:])
    return out


def skew_scaled(v: np.ndarray, scale: float, out: np.ndarray) -> None:
    """Write ``scale * skew(v)`` for ``v`` ``(N, 3)`` into ``out`` ``(N, 3, 3)`` (may be a view)."""
    np.multiply(v[:, _SK_IDX], _SK_SIGN * scale, out=out)


def geo_radii_m(lat_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(meridian radius, prime-vertical radius·cos(lat)) in m/rad at ``lat_deg`` ``(N,)``;
    the same formula as :attr:`mav6.geo.GeoOrigin.radii_m`, vectorised."""
    lat = np.radians(lat_deg)
    s2 = np.sin(lat) ** 2
    r_n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s2)
    r_m = r_n * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s2)
    return r_m, r_n * np.cos(lat)


def lla_to_ned(
    lat0_deg: np.ndarray,
    lon0_deg: np.ndarray,
    alt0_m: np.ndarray,
    r_north_m: np.ndarray,
    r_east_m: np.ndarray,
    lat_deg: np.ndarray,
    lon_deg: np.ndarray,
    alt_amsl_m: np.ndarray,
) -> np.ndarray:
    """Per-vehicle origins ``(N,)`` and fixes ``(N,)`` → NED ``(N, 3)`` in m (as :func:`mav6.geo.lla_to_ned`)."""
    out = np.empty((np.shape(lat_deg)[0], 3))
    out[:, 0] = np.radians(lat_deg - lat0_deg) * r_north_m
    out[:, 1] = np.radians(lon_deg - lon0_deg) * r_east_m
    out[:, 2] = alt0_m - alt_amsl_m
    return out
