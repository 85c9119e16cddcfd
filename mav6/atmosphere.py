"""International Standard Atmosphere (troposphere, below 11 km).

The SITL's barometer reads pressure from altitude with ``pressure_hpa``; the
autopilot turns it back with ``altitude_m``. Both use these constants.
"""

from __future__ import annotations

import math

import numpy as np

SEA_LEVEL_PRESSURE_HPA = 1013.25
SEA_LEVEL_TEMPERATURE_K = 288.15
LAPSE_RATE_K_M = 0.0065
GAS_CONSTANT_J_KG_K = 287.05287
GRAVITY_M_S2 = 9.80665
_EXPONENT = GRAVITY_M_S2 / (GAS_CONSTANT_J_KG_K * LAPSE_RATE_K_M)  # ≈ 5.2559


def temperature_k(alt_amsl_m):
    return SEA_LEVEL_TEMPERATURE_K - LAPSE_RATE_K_M * np.asarray(alt_amsl_m, dtype=float)


def pressure_hpa(alt_amsl_m):
    """Static pressure in hPa at an altitude above mean sea level in m."""
    return SEA_LEVEL_PRESSURE_HPA * (temperature_k(alt_amsl_m) / SEA_LEVEL_TEMPERATURE_K) ** _EXPONENT


def altitude_m(pressure_hpa_value):
    """Pressure altitude in m AMSL of a static pressure in hPa (inverse of ``pressure_hpa``)."""
    ratio = np.asarray(pressure_hpa_value, dtype=float) / SEA_LEVEL_PRESSURE_HPA
    return (SEA_LEVEL_TEMPERATURE_K / LAPSE_RATE_K_M) * (1.0 - ratio ** (1.0 / _EXPONENT))


def altitude_m_float(pressure_hpa_value: float) -> float:
    """:func:`altitude_m` of one pressure, in Python floats: the same operations on the same doubles (C's
    ``pow`` for both), so the same number; about a twentieth of numpy's five calls on a one-element array,
    which the estimator paid at every barometer sample. A negative or NaN pressure gives NaN, as numpy's
    (Python's power of a negative float would be a complex number)."""
    ratio = pressure_hpa_value / SEA_LEVEL_PRESSURE_HPA
    if not ratio >= 0.0:
        return math.nan
    return (SEA_LEVEL_TEMPERATURE_K / LAPSE_RATE_K_M) * (1.0 - ratio ** (1.0 / _EXPONENT))
