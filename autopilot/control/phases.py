"""The phases of the paper's Table I as a small vectorised state machine.

Phase 0: not flying (every loop off). 1: altitude. 2: yaw. 3: roll and y.
4: pitch and x. Phase p+1 begins when the goals of phases 1..p are all
settled at once (tolerances are parameters); a phase, once begun, stays
(latches) until :meth:`Phases.restart` (the setpoint changed) sends the
vehicle back to phase 1. Several phases may begin in the same step when
their goals already hold. With ``CTL_PHASED = 0`` every loop is on while
flying and the phase is reported as 4.

The caller calls :meth:`Phases.restart` when it jumps the setpoint, not
when it moves a setpoint smoothly (landing, semi-automatic flight).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numba
import numpy as np

from autopilot.control.law import CHAIN_PITCH_X, CHAIN_ROLL_Y, N_CHAINS, LoopMasks, Setpoint
from autopilot.messages import EstimatedState
from autopilot.params import ParamDef
from mav6.kernel_math import to_heading, wrap_pi

__all__ = [
    "PHASE_OFF", "PHASE_ALT", "PHASE_YAW", "PHASE_ROLL_Y", "PHASE_PITCH_X",
    "PHASE_PARAMS", "PhaseConfig", "Phases",
]

PHASE_OFF = 0
PHASE_ALT = 1
PHASE_YAW = 2
PHASE_ROLL_Y = 3
PHASE_PITCH_X = 4

PHASE_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("CTL_PHASED", 1, 0, 1, "", "1: close the loops in Table I's order; 0: all at once", "int"),
    ParamDef("PH_ALT_TOL", 0.5, 0.01, 50.0, "m", "Altitude error at which phase 1 has settled"),
    ParamDef("PH_VZ_TOL", 0.2, 0.01, 10.0, "m/s", "Vertical speed error at which phase 1 has settled"),
    ParamDef("PH_YAW_TOL", 5.0, 0.1, 180.0, "deg", "Yaw error at which phase 2 has settled"),
    ParamDef("PH_YAWR_TOL", 5.0, 0.1, 360.0, "deg/s", "Yaw rate at which phase 2 has settled"),
    ParamDef("PH_Y_TOL", 0.5, 0.01, 100.0, "m",
             "Lateral error (heading frame: east at heading 0) at which phase 3 has settled"),
    ParamDef("PH_VY_TOL", 0.2, 0.01, 10.0, "m/s",
             "Lateral speed error (heading frame: east at heading 0) at which phase 3 has settled"),
)


@dataclass(frozen=True)
class PhaseConfig:
    """Tolerances of the phases, SI units (build with :meth:`from_params`)."""

    phased: bool
    alt_tol_m: float
    vz_tol_m_s: float
    yaw_tol_rad: float
    yaw_rate_tol_rad_s: float
    y_tol_m: float
    vy_tol_m_s: float

    @staticmethod
    def from_params(params: Mapping[str, float]) -> PhaseConfig:
        return PhaseConfig(
            phased=bool(params["CTL_PHASED"]),
            alt_tol_m=float(params["PH_ALT_TOL"]),
            vz_tol_m_s=float(params["PH_VZ_TOL"]),
            yaw_tol_rad=math.radians(params["PH_YAW_TOL"]),
            yaw_rate_tol_rad_s=math.radians(params["PH_YAWR_TOL"]),
            y_tol_m=float(params["PH_Y_TOL"]),
            vy_tol_m_s=float(params["PH_VY_TOL"]),
        )


class Phases:
    """Table I state machine for N vehicles; ``phase`` (N,) int is its state."""

    def __init__(self, config: PhaseConfig, n: int) -> None:
        self.config = config
        self.phase = np.full(n, PHASE_OFF, dtype=np.int64)

    def restart(self, mask: np.ndarray | None = None) -> None:
        """Back to phase 1 where ``mask`` (N,) is True (all if None), e.g. on a new setpoint.
        Vehicles not flying stay in phase 0 at the next :meth:`update`."""
        low = np.minimum(self.phase, PHASE_ALT)
        self.phase = low if mask is None else np.where(mask, low, self.phase)

    def update(self, est: EstimatedState, sp: Setpoint, flying: np.ndarray) -> tuple[np.ndarray, LoopMasks]:
        """Advance the phases.

        Parameters
        ----------
        est : EstimatedState
            Uses pos_ned_m, vel_ned_m_s, euler_rad (N, 3) and omega_frd_rad_s[:, 2]
            (the body z rate stands for ψ̇: equal when level, close enough for a tolerance).
        sp : Setpoint
        flying : (N,) bool
            False: phase 0 (motors off, every loop off).

        Returns
        -------
        phase : (N,) int
        masks : LoopMasks
        """
        c = self.config
        if not c.phased:
            self.phase = np.where(flying, PHASE_PITCH_X, PHASE_OFF)
            n = flying.shape[0]
            return self.phase, LoopMasks(flying.copy(), flying.copy(),
                                         np.broadcast_to(flying[:, None], (n, N_CHAINS)))
        n = self.phase.shape[0]
        phase = np.empty(n, np.int64)  # a new array: phases handed out earlier keep their values
        masks = LoopMasks(np.empty(n, bool), np.empty(n, bool), np.empty((n, N_CHAINS), bool))
        _phases_kernel(_f64(est.pos_ned_m), _f64(est.vel_ned_m_s), _f64(est.euler_rad), _f64(est.omega_frd_rad_s),
                       _f64(sp.pos_ned_m), _f64(sp.vel_ned_m_s), _f64(sp.yaw_rad),
                       np.ascontiguousarray(flying, dtype=np.bool_), np.ascontiguousarray(self.phase, dtype=np.int64),
                       c.alt_tol_m, c.vz_tol_m_s, c.yaw_tol_rad, c.yaw_rate_tol_rad_s, c.y_tol_m, c.vy_tol_m_s,
                       phase, masks.alt, masks.yaw, masks.lateral)
        self.phase = phase
        return phase, masks


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


@numba.njit(cache=True)
def _phases_kernel(pos, vel, eul, omega, sp_pos, sp_vel, sp_yaw, flying, phase_in, alt_tol, vz_tol, yaw_tol,
                   yaw_rate_tol, y_tol, vy_tol, phase_out, alt_on, yaw_on, lateral_on):
    """The phased branch of :meth:`Phases.update` for each of the N vehicles."""
    for v in range(pos.shape[0]):
        alt_ok = abs(pos[v, 2] - sp_pos[v, 2]) < alt_tol and abs(vel[v, 2] - sp_vel[v, 2]) < vz_tol
        yaw_err = wrap_pi(eul[v, 2] - sp_yaw[v])
        yaw_ok = alt_ok and abs(yaw_err) < yaw_tol and abs(omega[v, 2]) < yaw_rate_tol
        # phase 3's goal is the roll chain's: the heading frame's right (y at ψ = 0), as the law sees it
        cps, sps = math.cos(eul[v, 2]), math.sin(eul[v, 2])
        _, e_r = to_heading(pos[v, 0] - sp_pos[v, 0], pos[v, 1] - sp_pos[v, 1], cps, sps)
        _, ev_r = to_heading(vel[v, 0] - sp_vel[v, 0], vel[v, 1] - sp_vel[v, 1], cps, sps)
        y_ok = yaw_ok and abs(e_r) < y_tol and abs(ev_r) < vy_tol
        reached = PHASE_ALT + int(alt_ok) + int(yaw_ok) + int(y_ok)
        ph = max(max(phase_in[v], PHASE_ALT), reached) if flying[v] else PHASE_OFF
        phase_out[v] = ph
        alt_on[v] = ph >= PHASE_ALT
        yaw_on[v] = ph >= PHASE_YAW
        lateral_on[v, CHAIN_ROLL_Y] = ph >= PHASE_ROLL_Y
        lateral_on[v, CHAIN_PITCH_X] = ph >= PHASE_PITCH_X
