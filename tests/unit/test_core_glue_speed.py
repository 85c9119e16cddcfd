"""FlightCore.step's compiled glue (setpoint jumps, recovery damping, motor commands) agrees with
the numpy code it replaced: ``ReferenceCore`` below keeps that code of autopilot/core.py verbatim.
Both cores fly the same seeded synthetic inputs (N = 1 and N = 4): setpoint jumps and yaw steps
across ±π, vehicles landing, disarming and taking off, motors made unavailable, and a failure
declared by the detector (forced) so the recovery damping runs. Outputs must be equal (the glue
evaluates the same expressions; to rounding for safety, relative ≤ 1e-9)."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.control import AxisOverrides, LoopMasks, Setpoint
from autopilot.core import CoreOutput, FlightCore
from autopilot.fault_detection import MotorHealth
from autopilot.messages import EstimatedState
from autopilot.registry import build_registry
from mav6.quat import quat_from_euler, wrap_pi
from mav6.vehicle import load_vehicle

RTOL = 1e-9
VEHICLE = load_vehicle()


class ReferenceCore(FlightCore):
    """FlightCore with the numpy ``_jumped`` and ``step`` of autopilot/core.py before the kernels."""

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
        self.law.applied_torque_frd_n_m = torque  # (added with the law's torque-disturbance estimate)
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


def _forced_failure(core: FlightCore, tick_us: int, motor: int) -> None:
    """Make the detector report ``motor`` of vehicle 0 newly failed at ``tick_us`` (once)."""
    update = core.detector.update

    def forced(time_us, *args):
        h = update(time_us, *args)
        if time_us != tick_us:
            return h
        newly = h.newly_failed.copy()
        newly[0, motor] = True
        eff = h.effectiveness.copy()
        eff[0, motor] = 0.5
        return MotorHealth(eff, h.failed | newly, newly, h.loss_estimate)

    core.detector.update = forced


def _close(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype == bool or np.issubdtype(a.dtype, np.integer):
        np.testing.assert_array_equal(a, b, err_msg=what)
    else:
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=1e-300, err_msg=what)


@pytest.mark.parametrize("n", [1, 4])
def test_core_glue_matches_the_numpy_core(n):
    params = build_registry().values()
    new, ref = FlightCore(VEHICLE.rotors, params, n), ReferenceCore(VEHICLE.rotors, params, n)
    for core in (new, ref):
        _forced_failure(core, 4000 * 300, 2)
    rng = np.random.default_rng(3 + n)
    sp_pos = np.tile([0.0, 0.0, -10.0], (n, 1))
    sp_yaw = np.full(n, 3.1)
    ok = np.ones(n, dtype=bool)
    rotors = len(VEHICLE.rotors)
    for k in range(600):
        if k % 97 == 0:  # a jump, sometimes only a small yaw step across ±π
            sp_pos = sp_pos + rng.normal(0.0, 3.0, (n, 3)) * (k % 2)
            sp_yaw = wrap_pi(sp_yaw + rng.normal(0.0, 0.05, n) + (0.0 if k % 3 else 6.2))
        sp_pos = sp_pos + 1e-4 * rng.standard_normal((n, 3))  # smooth motion: no jump
        sp = Setpoint(sp_pos.copy(), 0.1 * rng.standard_normal((n, 3)), sp_yaw.copy())
        eul = rng.normal(0.0, 0.1, (n, 3)) + np.array([0.0, 0.0, 3.0])
        est = EstimatedState(k * 4000, sp_pos + rng.normal(0.0, 0.5, (n, 3)), rng.normal(0.0, 0.5, (n, 3)),
                             quat_from_euler(eul[:, 0], eul[:, 1], eul[:, 2]), eul, rng.normal(0.0, 0.3, (n, 3)),
                             rng.normal(0.0, 0.5, (n, 3)), np.zeros((n, 3)), ok, ok, ok, ok)
        flying = rng.random(n) < (0.97 if k > 20 else 0.0)
        armed = flying | (rng.random(n) < 0.9)
        available = None
        if k % 50 > 40:
            available = np.ones((n, rotors), dtype=bool)
            available[rng.integers(n), rng.integers(rotors)] = False
        force = rng.random((n, 4)) < 0.2 if k % 3 == 0 else None
        no_pos = rng.random(n) < 0.2 if k % 5 == 0 else None
        a = new.step(est, sp, flying, armed, 0.004, None, available, force, no_pos)
        b = ref.step(est, sp, flying, armed, 0.004, None, available, force, no_pos)
        _close(a.motor_cmd, b.motor_cmd, f"motor_cmd at {k}")
        _close(a.phase, b.phase, f"phase at {k}")
        _close(a.alloc.torque_asked_frd_n_m, b.alloc.torque_asked_frd_n_m, f"torque at {k}")
        _close(a.alloc.thrust_limited, b.alloc.thrust_limited, f"thrust_limited at {k}")
        _close(a.motor_health.effectiveness, b.motor_health.effectiveness, f"h at {k}")
        _close(new._recover_until_us, ref._recover_until_us, f"recovery at {k}")
        _close(new.law.alt_int_n, ref.law.alt_int_n, f"alt_int at {k}")
    assert (new._recover_until_us[0] > 0) and (ref._recover_until_us[0] > 0)
