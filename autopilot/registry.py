"""The autopilot's one parameter registry, collected from every module's ``PARAMS``."""

from __future__ import annotations

from autopilot.commander import COMMANDER_PARAMS
from autopilot.control import CONTROL_PARAMS
from autopilot.core import CORE_PARAMS
from autopilot.estimation import ESTIMATOR_PARAMS
from autopilot.follow_target import FOLLOW_PARAMS
from autopilot.gcs.px4_params import GCS_PX4_PARAMS
from autopilot.offboard import OFFBOARD_PARAMS
from autopilot.params import ParamDef, ParamRegistry
from autopilot.pipeline import PIPELINE_PARAMS
from autopilot.rc import RC_PARAMS

ALL_PARAMS: tuple[ParamDef, ...] = (
    CONTROL_PARAMS + CORE_PARAMS + ESTIMATOR_PARAMS + COMMANDER_PARAMS + RC_PARAMS + GCS_PX4_PARAMS
    + OFFBOARD_PARAMS + FOLLOW_PARAMS + PIPELINE_PARAMS  # (new ones last: the others keep their indices)
)


def build_registry() -> ParamRegistry:
    from autopilot.control.law import law_stability_reason

    return ParamRegistry(ALL_PARAMS, checks=(law_stability_reason,))
