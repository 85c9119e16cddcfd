"""What the simulator link's wire does to the numbers, without the wire.

HIL_SENSOR carries float32 fields; HIL_GPS carries degE7 latitude and
longitude, mm altitude, cm/s velocities and cm accuracies; HIL_ACTUATOR_CONTROLS
carries float32 commands. A batch run (no sockets) that applies these same
roundings sees exactly the numbers a lockstep MAVLink run sees, so the two
agree bit for bit (tests/unit/test_hil_wire.py pins this module to a real
pymavlink encode/decode, so the two cannot drift apart).

Vectorised over N; pure (no pymavlink here).
"""

from __future__ import annotations

import numpy as np


def f32(x):
    """Round to float32 and back, as a float32 MAVLink field does."""
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _fixed(x, scale: float, unscale: float, lo: int, hi: int):
    """A value sent as round(x·scale) in an integer field and read back ×unscale (the
    receiver's own literal: 1e-7 is not exactly 1/1e7 in binary)."""
    return np.clip(np.round(np.asarray(x, dtype=np.float64) * scale), lo, hi) * unscale


def deg_e7(deg):
    return _fixed(deg, 1e7, 1e-7, -(2**31), 2**31 - 1)


def gps_alt_m(alt_m):
    return _fixed(alt_m, 1000.0, 1e-3, -(2**31), 2**31 - 1)


def gps_vel_m_s(v_m_s):
    return _fixed(v_m_s, 100.0, 0.01, -32768, 32767)


def gps_accuracy_m(acc_m):
    return _fixed(acc_m, 100.0, 0.01, 0, 65535)
