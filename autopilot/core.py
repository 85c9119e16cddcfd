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
from mav6.quat import wrap_pi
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
        d = np.abs(sp.pos_ned_m - prev.pos_ned_m)
        return ((d[:, 2] > c.alt_tol_m) | (d[:, 0] > c.y_tol_m) | (d[:, 1] > c.y_tol_m)
                | (np.abs(wrap_pi(sp.yaw_rad - prev.yaw_rad)) > c.yaw_tol_rad))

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
        if (~armed).any():
            self.detector.reset(~armed)  # a failure stays latched until disarmed
        health = self.detector.update(est.time_us, est.q_ned_frd, est.accel_ned_m_s2, est.omega_frd_rad_s,
                                      self._last_cmd, dt_s, flying)
        torque = out.torque_frd_n_m
        new = health.newly_failed.any(axis=1)
        self._recover_until_us = np.where(new, est.time_us + self._rec_us, self._recover_until_us)
        recovering = flying & (est.time_us < self._recover_until_us)
        if recovering.any() and self._rec_damp > 0:
            damp = self.law.gains.inertia_diag_kg_m2 * self._rec_damp * est.omega_frd_rad_s
            torque = torque - np.where(recovering[:, None], damp, 0.0)
        alloc = self.allocator.allocate(out.thrust_n, torque, available, health.effectiveness)
        self._thrust_limited = alloc.thrust_limited
        grounded = ~flying
        if grounded.any():
            self.law.reset(grounded)  # no integral wind-up on the ground
        self._thrust_n = out.thrust_n
        self._thrust_manual = overrides.thrust_on.copy() if overrides is not None else np.zeros(self.n, bool)
        cmd = np.where(flying[:, None], alloc.command, np.where(armed[:, None], self.idle_cmd, 0.0))
        if available is not None:
            cmd = cmd * available
        self._last_cmd = cmd
        return CoreOutput(cmd, phase, out, alloc, health)
