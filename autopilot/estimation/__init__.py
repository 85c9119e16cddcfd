"""The autopilot's state estimator: an error-state EKF over a batch of vehicles.

See :mod:`autopilot.estimation.eskf` for the design (IMU as input, delayed GPS
through a state buffer, heading-only magnetometer fusion, origin from the
first good GPS fixes) and :mod:`autopilot.estimation.config` for the
``EKF_*`` parameters.
"""

from autopilot.estimation.config import ESTIMATOR_PARAMS, EstimatorConfig
from autopilot.estimation.eskf import (
    ACCEL_BIAS,
    ATT,
    ERROR_STATE_DIM,
    GYRO_BIAS,
    POS,
    VEL,
    Estimator,
)

__all__ = [
    "ESTIMATOR_PARAMS",
    "EstimatorConfig",
    "Estimator",
    "ERROR_STATE_DIM",
    "POS",
    "VEL",
    "ATT",
    "GYRO_BIAS",
    "ACCEL_BIAS",
]
