"""The flight core: Table I phases, control law and allocation for N vehicles.

Pure: the runner (or a batch) hands it the estimate, the setpoint and what
the commander decided (who is flying, which motors are usable); it returns
motor commands. The same object serves the flight process (N = 1) and a
batch of N vehicles.

A setpoint *jump* larger than the phase tolerances (a new goto, the next
waypoint) restarts Table I's sequence for that vehicle; a setpoint that
moves smoothly (a landing descent, a semi-automatic stick, a streamed
trajectory) does not, so its loops stay closed.

Motor failures (:mod:`autopilot.fault_detection`): each step the detector
compares the previous step's commands with the wrench the estimate shows;
the allocator then uses its per-rotor effectiveness, so a weak rotor is
driven harder and a stopped one is left out (its partner and the other
pairs take its share). ``CoreOutput.motor_health`` tells the commander.
For ``FD_REC_TIME`` after a failure is declared, a body-rate damping torque
``-I·FD_REC_DAMP·ω`` is added to the law's torque: the paper's nested law
may command only ~2 rad/s² (its outer saturation), while the motor lag
(the partner spins up in ~30 ms) lets a lost rotor's torque build ~0.8 rad/s
of body rate first; the law alone would take ~0.5 s and ~15° to stop it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numba
import numpy as np

from autopilot.allocation import AllocationResult, Allocator
from autopilot.control import (
    G_M_S2,
    AxisOverrides,
    ControlLaw,
    LawGains,
    LawOutput,
    LoopMasks,
    PhaseConfig,
    Phases,
    Setpoint,
)
from autopilot.fault_detection import FD_PARAMS, DetectorConfig, MotorFailureDetector, MotorHealth
from autopilot.messages import EstimatedState
from autopilot.params import ParamDef
from mav6.kernel_math import wrap_pi
from mav6.vehicle import RotorSpec

CORE_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("MOT_SPIN_ARM", 0.10, 0.0, 0.3, "", "Motor command while armed on the ground (idle spin)"),
    ParamDef("FD_REC_DAMP", 10.0, 0.0, 100.0, "1/s",
             "Body-rate damping added after a motor failure is declared (0: none)"),
    ParamDef("FD_REC_TIME", 2.0, 0.0, 30.0, "s", "How long the recovery damping stays after a motor failure"),
) + FD_PARAMS


@dataclass(frozen=True)
class CoreOutput:
    motor_cmd: np.ndarray  # (N, n) in [0, 1]
    phase: np.ndarray  # (N,) Table I phase, 0 when not flying
    law: LawOutput
    alloc: AllocationResult
    motor_health: MotorHealth


class FlightCore:
    def __init__(self, rotors: tuple[RotorSpec, ...], params: Mapping[str, float], n: int = 1) -> None:
        self.rotors, self.n = tuple(rotors), n
        self.law = ControlLaw(LawGains.from_params(params, self.rotors), n)
        self.phases = Phases(PhaseConfig.from_params(params), n)
        self.allocator = Allocator.from_params(self.rotors, params)
        self.idle_cmd = float(params["MOT_SPIN_ARM"])
        self._prev_sp: Setpoint | None = None
        self._thrust_limited = np.zeros(n, dtype=bool)
        self._thrust_n = np.zeros(n)
        self._thrust_manual = np.zeros(n, dtype=bool)
        self.detector = MotorFailureDetector(self.allocator, float(params["MDL_OMEGA_MAX"]),
                                             DetectorConfig.from_params(params), n)
        self._last_cmd = np.zeros((n, self.allocator.n_rotors))
        self._recover_until_us = np.full(n, -1, dtype=np.int64)
        self._rec_damp = float(params["FD_REC_DAMP"])
        self._rec_us = int(round(params["FD_REC_TIME"] * 1e6))
        self._all_avail = np.ones((1, self.allocator.n_rotors), dtype=np.bool_)

    def configure(self, params: Mapping[str, float]) -> None:
        """Rebuild gains, tolerances and the allocator after a parameter change (in flight too)."""
        self.law.set_gains(LawGains.from_params(params, self.rotors))
        self.phases.config = PhaseConfig.from_params(params)
        self.allocator = Allocator.from_params(self.rotors, params)
        self.idle_cmd = float(params["MOT_SPIN_ARM"])
        self.detector.configure(self.allocator, float(params["MDL_OMEGA_MAX"]), DetectorConfig.from_params(params))
        self._rec_damp = float(params["FD_REC_DAMP"])
        self._rec_us = int(round(params["FD_REC_TIME"] * 1e6))

    def _bumpless_thrust(self, est: EstimatedState, sp: Setpoint, overrides: AxisOverrides | None) -> None:
        """Where the altitude leaves manual thrust for the law, preset the law's integral so
        that its first thrust equals the pilot's last one (within the integral's bound)."""
        now_manual = overrides.thrust_on if overrides is not None else np.zeros(self.n, bool)
        leaving = self._thrust_manual & ~now_manual
        if not leaving.any():
            return
        g = self.law.gains
        eul = est.euler_rad
        tilt_cos = np.maximum(np.cos(eul[:, 0]) * np.cos(eul[:, 1]), g.tilt_cos_min)
        d1_wanted = self._thrust_n * tilt_cos - g.mass_kg * G_M_S2
        ez = est.pos_ned_m[:, 2] - sp.pos_ned_m[:, 2]
        evz = est.vel_ned_m_s[:, 2] - sp.vel_ned_m_s[:, 2]
        preset = np.clip(d1_wanted - g.az1_n_s_m * evz - g.az2_n_m * ez, -g.az_i_max_n, g.az_i_max_n)
        self.law.alt_int_n = np.where(leaving, preset, self.law.alt_int_n)

    def _jumped(self, sp: Setpoint) -> np.ndarray:
        prev = self._prev_sp
        if prev is None:
            return np.ones(self.n, dtype=bool)
        c = self.phases.config
        out = np.empty(self.n, dtype=np.bool_)
        _jump_kernel(_f64(sp.pos_ned_m), _f64(prev.pos_ned_m), _f64(sp.yaw_rad), _f64(prev.yaw_rad),
                     float(c.alt_tol_m), float(c.y_tol_m), float(c.yaw_tol_rad), out)
        return out

    def step(self, est: EstimatedState, sp: Setpoint, flying: np.ndarray, armed: np.ndarray, dt_s: float,
             overrides: AxisOverrides | None = None, available: np.ndarray | None = None,
             force_loops: np.ndarray | None = None, no_position: np.ndarray | None = None) -> CoreOutput:
        """One control step.

        Parameters
        ----------
        flying : (N,) bool — the law flies (else motors idle when armed, off when not).
        armed : (N,) bool
        available : (N, n) bool, motors the allocator may use (None = all).
        force_loops : (N, 4) bool, axes (altitude, yaw, roll/y, pitch/x) whose loops stay closed
            whatever the phase: the semi-automatic axes, whose coordinate the pilot flies.
        no_position : (N,) bool, vehicles without a horizontal position estimate: their x/y
            loops stay open (attitude held level), whatever the phase.
        """
        jumped = self._jumped(sp)
        if jumped.any():
            self.phases.restart(jumped)
        self._prev_sp = sp
        phase, masks = self.phases.update(est, sp, flying)
        if force_loops is not None:
            f = force_loops & flying[:, None]
            masks = LoopMasks(masks.alt, masks.yaw | f[:, 1], masks.lateral | f[:, 2:4])
        if no_position is not None and no_position.any():
            masks = LoopMasks(masks.alt, masks.yaw, masks.lateral & ~no_position[:, None])
        self._bumpless_thrust(est, sp, overrides)
        out = self.law.update(est, sp, masks, dt_s, thrust_limited=self._thrust_limited, overrides=overrides)
        if not armed.all():
            self.detector.reset(~armed)  # a failure stays latched until disarmed
        health = self.detector.update(est.time_us, est.q_ned_frd, est.accel_ned_m_s2, est.omega_frd_rad_s,
                                      self._last_cmd, dt_s, flying)
        # recovery damping after a newly declared failure (into a new array: the law output is kept)
        flying_b, armed_b = _bool(flying), _bool(armed)
        torque = np.empty((self.n, 3))
        _recovery_kernel(_bool(health.newly_failed), int(est.time_us), self._rec_us, flying_b,
                         self._recover_until_us, self._rec_damp, _f64(self.law.gains.inertia_diag_kg_m2),
                         _f64(est.omega_frd_rad_s), _f64(out.torque_frd_n_m), torque)
        self.law.applied_torque_frd_n_m = torque  # what the angular disturbance estimate compares next tick
        alloc = self.allocator.allocate(out.thrust_n, torque, available, health.effectiveness)
        self._thrust_limited = alloc.thrust_limited
        if not flying_b.all():
            self.law.reset(~flying_b)  # no integral wind-up on the ground
        self._thrust_n = out.thrust_n
        self._thrust_manual = overrides.thrust_on.copy() if overrides is not None else np.zeros(self.n, bool)
        cmd = np.empty(alloc.command.shape)
        _command_kernel(flying_b, armed_b, _f64(alloc.command), self.idle_cmd,
                        available is not None, self._all_avail if available is None else _bool(available), cmd)
        self._last_cmd = cmd
        return CoreOutput(cmd, phase, out, alloc, health)


def _f64(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (no copy when it already is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


def _bool(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.bool_)


@numba.njit(cache=True)
def _jump_kernel(sp_pos, prev_pos, sp_yaw, prev_yaw, alt_tol, y_tol, yaw_tol, out):
    """:meth:`FlightCore._jumped` per vehicle: a setpoint step beyond the phase tolerances
    (heading difference wrapped to (-π, π])."""
    for v in range(out.shape[0]):
        d_yaw = wrap_pi(sp_yaw[v] - prev_yaw[v])
        out[v] = (abs(sp_pos[v, 2] - prev_pos[v, 2]) > alt_tol or abs(sp_pos[v, 0] - prev_pos[v, 0]) > y_tol
                  or abs(sp_pos[v, 1] - prev_pos[v, 1]) > y_tol or abs(d_yaw) > yaw_tol)


@numba.njit(cache=True)
def _recovery_kernel(newly_failed, time_us, rec_us, flying, recover_until_us, rec_damp, inertia, omega, torque,
                     torque_out):
    """Start the recovery window where a failure was just declared (``recover_until_us`` in place)
    and subtract the damping torque ``I·FD_REC_DAMP·ω`` from ``torque`` while it lasts."""
    for v in range(flying.shape[0]):
        for i in range(newly_failed.shape[1]):
            if newly_failed[v, i]:
                recover_until_us[v] = time_us + rec_us
        damp = flying[v] and time_us < recover_until_us[v] and rec_damp > 0
        for j in range(3):
            torque_out[v, j] = torque[v, j] - inertia[j] * rec_damp * omega[v, j] if damp else torque[v, j]


@numba.njit(cache=True)
def _command_kernel(flying, armed, alloc_cmd, idle_cmd, use_avail, available, cmd_out):
    """Motor commands: the allocator's when flying, idle spin when armed on the ground, else 0;
    unavailable motors 0."""
    for v in range(flying.shape[0]):
        for i in range(cmd_out.shape[1]):
            c = alloc_cmd[v, i] if flying[v] else (idle_cmd if armed[v] else 0.0)
            cmd_out[v, i] = c * available[v, i] if use_avail else c
