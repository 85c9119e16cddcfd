"""``--estimator truth``: the SITL's ground truth (HIL_STATE_QUATERNION) as the estimate.

For debugging the law without the estimator in the loop; never the default
(STYLE.md §6). The NED origin is the first truth position, as the real
estimator takes the first GPS fixes.
"""

from __future__ import annotations

import numpy as np

from autopilot.hil_link import TruthSample
from autopilot.messages import EstimatedState
from mav6.geo import GeoOrigin, lla_to_ned
from mav6.quat import quat_to_euler


class TruthEstimator:
    def __init__(self) -> None:
        self.origin: GeoOrigin | None = None
        self._last: EstimatedState | None = None
        self._prev_vel: np.ndarray | None = None
        self._prev_t_us = 0

    def update(self, truth: TruthSample) -> None:
        if self.origin is None:
            self.origin = GeoOrigin(truth.lat_deg, truth.lon_deg, truth.alt_amsl_m)
        pos = lla_to_ned(self.origin, truth.lat_deg, truth.lon_deg, truth.alt_amsl_m)
        vel = truth.vel_ned_m_s
        dt = (truth.time_us - self._prev_t_us) * 1e-6
        acc = (vel - self._prev_vel) / dt if self._prev_vel is not None and dt > 0 else np.zeros(3)
        self._prev_vel, self._prev_t_us = vel, truth.time_us
        q = truth.q_ned_frd
        ok = np.ones(1, dtype=bool)
        self._last = EstimatedState(
            time_us=truth.time_us, pos_ned_m=pos[None, :], vel_ned_m_s=vel[None, :], q_ned_frd=q[None, :],
            euler_rad=quat_to_euler(q)[None, :], omega_frd_rad_s=truth.omega_frd_rad_s[None, :],
            accel_ned_m_s2=acc[None, :], gyro_bias_frd_rad_s=np.zeros((1, 3)),
            attitude_ok=ok, velocity_ok=ok, position_ok=ok, heading_ok=ok)

    def state(self) -> EstimatedState | None:
        return self._last
