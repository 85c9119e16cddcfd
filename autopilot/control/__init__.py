"""Control law, Table I phases and their parameters (pure math, vectorised over N).

Per control step the runner calls::

    phase, masks = phases.update(est, sp, flying)
    out = law.update(est, sp, masks, dt_s, thrust_limited=last_alloc.thrust_limited)
    alloc = allocator.allocate(out.thrust_n, out.torque_frd_n_m, available)
"""

from autopilot.control.law import (
    G_M_S2,
    LAW_PARAMS,
    MODEL_PARAMS,
    AxisOverrides,
    ControlLaw,
    LawGains,
    LawOutput,
    LoopMasks,
    Setpoint,
)
from autopilot.control.phases import PHASE_PARAMS, PhaseConfig, Phases

CONTROL_PARAMS = MODEL_PARAMS + LAW_PARAMS + PHASE_PARAMS

__all__ = [
    "CONTROL_PARAMS", "G_M_S2", "LAW_PARAMS", "MODEL_PARAMS", "PHASE_PARAMS",
    "AxisOverrides", "ControlLaw", "LawGains", "LawOutput", "LoopMasks", "PhaseConfig", "Phases",
    "Setpoint",
]
