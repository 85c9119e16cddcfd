"""The land detector (PX4's land_detector module): on the ground, or flying?

Pure: the commander hands in what it knows each tick (:class:`LandDetectorInputs`)
and the simulated time. Landed when, for LNDMC_TRIG_TIME, the vehicle is still
(vertical speed below LNDMC_Z_VEL_MAX and, with a position estimate, horizontal
below LNDMC_XY_VEL_MAX), the thrust is below 85 % of hover, and the setpoint
asks to go down (or a manual or offboard thrust is flown). The take-off is the
commander's decision (armed, and the setpoint above the vehicle or the throttle
up): it calls :meth:`LandDetector.took_off`.

Before it is landed, a vehicle may be touching down (``ground_contact``, PX4's
stage of that name): still vertically while asked down (a setpoint below it, or one
descending at about the landing speed), and, when the thrust is
the pilot's (or offboard's) rather than an altitude setpoint's, below 85 % of
hover. Until the landing is confirmed the law still flies, but the ground
already carries part of the weight (and in wind one leg first): the
motor-failure detector holds then, or the ground's push reads as a lost rotor.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from autopilot.params import ParamDef
from mav6.records import record

LAND_DETECTOR_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("LNDMC_Z_VEL_MAX", 0.25, 0.05, 2.0, "m/s", "Land detector: vertical speed below this"),
    ParamDef("LNDMC_XY_VEL_MAX", 0.5, 0.05, 5.0, "m/s", "Land detector: horizontal speed below this"),
    ParamDef("LNDMC_TRIG_TIME", 1.0, 0.1, 10.0, "s", "Land detector: conditions held this long"),
)

LOW_THRUST_FRACTION = 0.85  # of the hover thrust: below it the vehicle is not holding itself up


@record
class LandDetectorInputs:
    vel_ned_m_s: np.ndarray | Sequence[float]  # (3,) estimated velocity (the commander's: a list of floats)
    thrust_n: float  # the collective thrust the law asked in the previous tick
    hover_thrust_n: float  # MDL_MASS · g
    wants_down: bool  # the setpoint is below the vehicle, or a manual/offboard thrust is flown
    blind: bool = False  # no position estimate: the horizontal speed drifts, so it is not judged
    direct_thrust: bool = False  # a manual or offboard thrust is flown (wants_down is then always True)
    descending: bool = False  # the setpoint descends at about the landing speed (>= 90 % of MPC_LAND_SPEED)


class LandDetector:
    """``landed`` starts True (a vehicle boots on the ground)."""

    def __init__(self) -> None:
        self.landed = True
        self.landed_since_us = 0
        self.ground_contact = False  # touching down, not yet landed (module docstring)
        self._candidate_since_us: int | None = None

    def took_off(self) -> None:
        self.landed = False
        self.ground_contact = False
        self._candidate_since_us = None

    def update(self, x: LandDetectorInputs, time_us: int, params) -> bool:
        """True in the tick the landing is detected (``landed`` is then True)."""
        if self.landed:
            return False
        v = x.vel_ned_m_s
        low_thrust = x.thrust_n < LOW_THRUST_FRACTION * x.hover_thrust_n
        still = abs(v[2]) < params["LNDMC_Z_VEL_MAX"]
        calm = still and (x.blind or np.hypot(v[0], v[1]) < params["LNDMC_XY_VEL_MAX"])
        # PX4's ground contact: asked down (a setpoint below, or one descending at the landing speed from the
        # first tick of the touchdown) and not moving vertically (a failing rotor makes it fall, it never
        # holds it up). Not the horizontal speed: an estimate still settling after the touchdown's jolt
        # must not end the contact.
        self.ground_contact = still and (x.wants_down or x.descending) and (low_thrust or not x.direct_thrust)
        if not (calm and low_thrust and x.wants_down):
            self._candidate_since_us = None
            return False
        if self._candidate_since_us is None:
            self._candidate_since_us = time_us
            return False
        if time_us - self._candidate_since_us < params["LNDMC_TRIG_TIME"] * 1e6:
            return False
        self.landed = True
        self.landed_since_us = time_us
        self.ground_contact = False  # landed: nothing flies, nothing to hold
        return True


__all__ = ["LAND_DETECTOR_PARAMS", "LandDetector", "LandDetectorInputs"]
