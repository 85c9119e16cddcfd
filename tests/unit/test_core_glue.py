"""FlightCore.step's compiled glue by its rules: setpoint jumps, recovery damping, motor commands.

(These replaced a frozen copy of the numpy core the kernels replaced: README "Design notes", one
definition per formula.)
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.core import FlightCore
from autopilot.fault_detection import MotorHealth
from autopilot.messages import EstimatedState
from autopilot.registry import build_registry
from mav6.quat import quat_from_euler
from mav6.vehicle import load_vehicle

VEHICLE = load_vehicle()
DT_S, TICK_US = 0.004, 4000
N_ROTORS = len(VEHICLE.rotors)


def _core(n: int, **changes) -> FlightCore:
    params = build_registry().values()
    params.update(changes)
    return FlightCore(VEHICLE.rotors, params, n)


def _est(n: int, time_us: int, euler=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0), z=-10.0) -> EstimatedState:
    eul = np.tile(np.asarray(euler, float), (n, 1))
    ok = np.ones(n, dtype=bool)
    return EstimatedState(time_us, np.tile([0.0, 0.0, z], (n, 1)), np.zeros((n, 3)),
                          quat_from_euler(eul[:, 0], eul[:, 1], eul[:, 2]), eul,
                          np.tile(np.asarray(omega, float), (n, 1)), np.zeros((n, 3)), np.zeros((n, 3)),
                          ok, ok, ok, ok)


def _sp(pos, yaw):
    from autopilot.control import Setpoint

    pos = np.asarray(pos, float)
    return Setpoint(pos, np.zeros_like(pos), np.asarray(yaw, float))


def test_a_setpoint_jump_is_a_step_beyond_the_phase_tolerances():
    """Vehicle by vehicle: the first setpoint always counts as a jump; then a move beyond PH_ALT_TOL
    (z) or PH_Y_TOL (x or y) or a heading change beyond PH_YAW_TOL does, measured across ±π, and a
    smaller move does not."""
    core = _core(6)
    c = core.phases.config
    prev = _sp(np.tile([0.0, 0.0, -10.0], (6, 1)), [3.1, 3.1, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(core._jumped(prev), True)
    core._prev_sp = prev
    pos = prev.pos_ned_m.copy()
    yaw = prev.yaw_rad.copy()
    yaw[0] = -3.1  # 2π − 6.2 = 0.083 rad across ±π: below the 5° tolerance
    yaw[1] = 3.1 - 1.5 * c.yaw_tol_rad
    pos[2, 2] += 1.5 * c.alt_tol_m
    pos[3, 2] += 0.5 * c.alt_tol_m
    pos[4, 0] += 1.5 * c.y_tol_m
    pos[5, 1] -= 0.5 * c.y_tol_m
    assert 2 * math.pi - 6.2 < c.yaw_tol_rad
    np.testing.assert_array_equal(core._jumped(_sp(pos, yaw)), [False, True, True, False, True, False])


def test_motor_commands_follow_flying_armed_and_available():
    """Flying: the allocator's commands; armed on the ground: MOT_SPIN_ARM on every motor; disarmed: 0;
    a motor that is not available: 0 whatever the rest."""
    core = _core(4)
    flying = np.array([True, False, False, True])
    armed = np.array([True, True, False, True])
    available = np.ones((4, N_ROTORS), dtype=bool)
    available[3, 2] = False
    available[1, 0] = False
    out = core.step(_est(4, TICK_US), _sp(np.tile([0.0, 0.0, -10.0], (4, 1)), np.zeros(4)), flying, armed, DT_S,
                    available=available)
    cmd = out.motor_cmd
    np.testing.assert_array_equal(cmd[0], out.alloc.command[0])
    assert 0.0 < cmd[0].min() and cmd[0].max() < 1.0  # hovering: every motor turns, none saturated
    np.testing.assert_array_equal(cmd[1], [0.0] + [core.idle_cmd] * (N_ROTORS - 1))
    np.testing.assert_array_equal(cmd[2], 0.0)
    np.testing.assert_array_equal(cmd[3], out.alloc.command[3] * available[3])
    assert cmd[3, 2] == 0.0


def _force_failure(core: FlightCore, at_us: int, motor: int) -> None:
    """Make the detector report ``motor`` of vehicle 0 newly failed at ``at_us`` (once)."""
    update = core.detector.update

    def forced(time_us, *args):
        h = update(time_us, *args)
        if time_us != at_us:
            return h
        newly = h.newly_failed.copy()
        newly[0, motor] = True
        return MotorHealth(h.effectiveness, h.failed | newly, newly, h.loss_estimate)

    core.detector.update = forced


def test_recovery_damping_follows_a_declared_failure_for_its_time():
    """From the tick a failure is declared, for FD_REC_TIME, a flying vehicle's torque request is the
    law's minus I·FD_REC_DAMP·ω (I the model's inertia); before and after, and in the vehicle without
    a failure, it is the law's."""
    rec_time_s, damp = 0.1, 10.0
    core = _core(2, FD_REC_TIME=rec_time_s, FD_REC_DAMP=damp, FD_ACT_EN=0)  # only the forced declaration
    fail_tick = 10
    _force_failure(core, fail_tick * TICK_US, 2)
    inertia = core.law.gains.inertia_diag_kg_m2
    omega = np.array([0.3, -0.2, 0.1])
    flying = armed = np.ones(2, dtype=bool)
    sp = _sp(np.tile([0.0, 0.0, -10.0], (2, 1)), np.zeros(2))
    rec_ticks = int(round(rec_time_s / DT_S))
    for k in range(1, fail_tick + rec_ticks + 5):
        out = core.step(_est(2, k * TICK_US, euler=(0.05, -0.02, 0.0), omega=omega), sp, flying, armed, DT_S)
        asked, law = out.alloc.torque_asked_frd_n_m, out.law.torque_frd_n_m
        np.testing.assert_array_equal(asked[1], law[1])
        if fail_tick <= k < fail_tick + rec_ticks:
            np.testing.assert_allclose(asked[0], law[0] - inertia * damp * omega, rtol=1e-12, atol=1e-15)
        else:
            np.testing.assert_array_equal(asked[0], law[0], err_msg=f"tick {k}")
