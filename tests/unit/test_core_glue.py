"""FlightCore.step's compiled glue by its rules: setpoint jumps, recovery damping, motor commands.

(These replaced a frozen copy of the numpy core the kernels replaced: README "Design notes", one
definition per formula.)
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.core import FlightCore
from autopilot.messages import EstimatedState
from autopilot.registry import build_registry
from mav6.quat import quat_from_euler
from mav6.vehicle import load_vehicle
from sitl.faults import FaultSchedule, parse_spec
from tests.inprocess import fly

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


def test_recovery_damping_follows_a_declared_failure_for_its_time():
    """A motor stopped in flight (in process: the real physics, estimator and detector): from the tick the
    detector declares it, for FD_REC_TIME, the torque asked of the allocator is the law's minus
    I·FD_REC_DAMP·ω (I the model's inertia, ω the estimated body rate); before and after, it is the law's."""
    rec_time_s, damp, t_fail_s = 0.3, 10.0, 6.0
    steps = []  # per tick: time, law torque, torque asked, estimated body rate, a failure newly declared

    def record(sim, fp):  # wraps the core's run and finish once, at the first tick
        if "finish" in vars(fp.core):
            return
        real_run, real_finish = fp.core.run, fp.core.finish
        flown = []

        def run(est, *args, **kwargs):
            flown.append(est)
            return real_run(est, *args, **kwargs)

        def finish(*args, **kwargs):
            out, est = real_finish(*args, **kwargs), flown.pop()
            steps.append((int(est.time_us), out.law.torque_frd_n_m[0].copy(), out.alloc.torque_asked_frd_n_m[0].copy(),
                          np.array(est.omega_frd_rad_s[0]), bool(out.motor_health.newly_failed.any())))
            return out

        fp.core.run, fp.core.finish = run, finish  # the pipeline calls the instance's run and finish

    fly(t_fail_s + 1.5, (0.0, 0.0, -10.0), FaultSchedule(parse_spec(f"t={t_fail_s} motor=2 thrust=0", N_ROTORS)),
        {"FD_REC_TIME": rec_time_s, "FD_REC_DAMP": damp, "COM_ACT_FAIL_ACT": 0}, each=record)
    declared = [i for i, s in enumerate(steps) if s[4]]
    assert len(declared) == 1 and steps[declared[0]][0] > t_fail_s * 1e6  # once, after the stop
    t_declared = steps[declared[0]][0]
    inertia = _core(1).law.gains.inertia_diag_kg_m2
    damped = 0
    for t_us, law, asked, omega, _ in steps:
        if t_declared <= t_us < t_declared + rec_time_s * 1e6:
            np.testing.assert_allclose(asked, law - inertia * damp * omega, rtol=1e-12, atol=1e-15)
            damped += 1
        else:
            np.testing.assert_array_equal(asked, law, err_msg=f"t = {t_us} us")
    assert damped == int(round(rec_time_s / DT_S))


def test_a_decision_prepared_once_flies_its_ticks_as_one_prepared_each_tick():
    """Between two of the commanders' decisions (COM_RATE_HZ) the pipeline runs the core again with the same
    decision, prepared once, and finishes only the steps whose output someone reads: the motor commands
    and the state the steps leave are those of preparing and finishing at every tick, bit for bit."""
    n = 2
    flying = armed = np.ones(n, dtype=bool)

    def sp_of(k):  # a new decision every fifth tick
        d = k // 5
        return _sp(np.tile([0.3 * d, -0.2 * d, -10.0 + 0.1 * d], (n, 1)), np.full(n, 0.02 * d))

    def est(k):
        return _est(n, TICK_US * (k + 1), euler=(0.01 * k, -0.02, 0.1), omega=(0.0, 0.03 * k, 0.0), z=-10.0 + 0.05 * k)

    each, once = _core(n), _core(n)
    decisions = {}
    for k in range(20):
        want = each.step(est(k), sp_of(k), flying, armed, DT_S)  # a new (equal) decision object each tick
        sp = decisions.setdefault(k // 5, sp_of(k))  # the same object for five ticks
        if k % 5 == 0:
            once.prepare(sp, flying, armed)
        got_cmd = once.run(est(k), sp, flying, armed, DT_S).copy()
        np.testing.assert_array_equal(got_cmd, want.motor_cmd, err_msg=f"tick {k}")
        if k % 5 == 4:  # finished only at the decisions' last ticks
            got = once.finish()
            np.testing.assert_array_equal(got.law.thrust_n, want.law.thrust_n)
            np.testing.assert_array_equal(got.phase, want.phase)
    assert not np.array_equal(sp_of(0).pos_ned_m, sp_of(19).pos_ned_m)


def test_prepare_run_finish_flies_as_step_and_a_stale_preparation_is_not_used():
    """Four ways to fly the same ten ticks give the same numbers bit for bit: step(); prepare() then
    run() then finish(); run() then finish() with no prepare(); and a prepare() made for a decision that
    is then not flown (the next tick's setpoint) or made before configure() (new gains and allocator):
    run() prepares again in those cases instead of flying stale arguments."""
    n = 3
    flying = armed = np.ones(n, dtype=bool)
    base = build_registry().values()
    params = {**base, "CTL_AZ1": 2.5, "MDL_K": base["MDL_K"] * 1.1}  # new gains and a new allocator

    def decision(k):
        return _sp(np.tile([0.5 * k, -0.2 * k, -10.0 + 0.1 * k], (n, 1)), np.full(n, 0.01 * k))

    def est(k):
        return _est(n, TICK_US * (k + 1), euler=(0.01 * k, -0.02, 0.1), omega=(0.0, 0.03 * k, 0.0), z=-10.0 + 0.05 * k)

    def fly_ticks(way):
        core = _core(n)
        outs = []
        for k in range(10):
            sp = decision(k)
            if k == 6 and way != "stale":
                core.configure(params)
            if way == "step":
                out = core.step(est(k), sp, flying, armed, DT_S)
            else:
                if way == "prepared":
                    core.prepare(sp, flying, armed)
                elif way == "stale" and k != 6:
                    core.prepare(decision(k + 1), flying, armed)  # another decision than the one flown
                elif way == "stale":
                    core.prepare(sp, flying, armed)  # the right decision, then new gains before the run
                    core.configure(params)
                core.run(est(k), sp, flying, armed, DT_S)
                out = core.finish()
            outs.append((out.motor_cmd.copy(), out.phase.copy(), out.law.thrust_n.copy(),
                         out.law.torque_frd_n_m.copy(), out.motor_health.effectiveness.copy()))
        return outs

    reference = fly_ticks("step")
    assert not np.array_equal(reference[5][0], reference[7][0])  # the setpoints and gains do move the motors
    for way in ("prepared", "unprepared", "stale"):
        for k, (got, want) in enumerate(zip(fly_ticks(way), reference, strict=True)):
            for g, w in zip(got, want, strict=True):
                np.testing.assert_array_equal(g, w, err_msg=f"{way}, tick {k}")


def test_a_steps_outputs_keep_their_values_through_the_next_step():
    """The kernel writes two preallocated sets of output arrays in turn: the output of a step is
    untouched by the step after it (which reads it as its state, and the commander and the log read it
    in between), and the step after that writes the same arrays again."""
    n = 2
    core = _core(n)
    flying = armed = np.ones(n, dtype=bool)
    outs, copies = [], []
    for k in range(3):
        out = core.step(_est(n, TICK_US * (k + 1), euler=(0.02 * k, -0.01, 0.05 * k), omega=(0.0, 0.04 * k, 0.0)),
                        _sp(np.tile([0.3 * k, 0.0, -10.0 + 0.2 * k], (n, 1)), np.full(n, 0.1 * k)), flying, armed, DT_S)
        outs.append(out)
        copies.append((out.motor_cmd.copy(), out.law.thrust_n.copy(), out.law.torque_frd_n_m.copy(), out.phase.copy(),
                       out.motor_health.effectiveness.copy(), out.motor_health.failed.copy()))
        if k >= 1:  # the previous step's output, after this step ran
            prev, kept = outs[k - 1], copies[k - 1]
            assert prev.motor_cmd is not out.motor_cmd and prev.law.thrust_n is not out.law.thrust_n
            assert prev.motor_health.effectiveness is not core.detector.h  # (a copy of the latched state)
            for got, want in zip((prev.motor_cmd, prev.law.thrust_n, prev.law.torque_frd_n_m, prev.phase,
                                  prev.motor_health.effectiveness, prev.motor_health.failed), kept, strict=True):
                np.testing.assert_array_equal(got, want)
    assert outs[2].motor_cmd is outs[0].motor_cmd  # two sets, in turn
    assert not np.array_equal(copies[0][2], copies[1][2])  # (the steps did differ)


def test_the_core_kernels_field_numbers_are_their_tables_order():
    """``_core_step`` finds each array by its number in its arena's table (F_*, I_*, B_*): each number is
    its field's position, and every field of the core's arrays has one."""
    import autopilot.core as core_module

    for prefix, fields in (("F_", core_module.F_FIELDS), ("I_", core_module.I_FIELDS), ("B_", core_module.B_FIELDS)):
        for k, (name, _) in enumerate(fields):
            assert getattr(core_module, prefix + name.upper()) == k, name
    names = {name for fields in (core_module.F_FIELDS, core_module.I_FIELDS, core_module.B_FIELDS)
             for name, _ in fields}
    assert set(core_module.SLOTTED) <= names


def test_the_law_detector_and_allocator_show_the_state_the_core_writes():
    """Their state and constants are views of the core's arenas, also after configure() (new gains and a
    new allocator): what a step writes is what they show, and the kernel flies their current constants."""
    core = _core(1)
    flying = armed = np.ones(1, dtype=bool)
    params = {**build_registry().values(), "MDL_K": build_registry().values()["MDL_K"] * 1.1}
    for k in range(4):
        if k == 2:
            core.configure(params)
        out = core.step(_est(1, TICK_US * (k + 1), euler=(0.02, 0.0, 0.0), omega=(0.1, 0.0, 0.0)),
                        _sp([[0.0, 0.0, -10.0]], [0.0]), flying, armed, DT_S)
        np.testing.assert_array_equal(core.law.prev_thrust_n, out.law.thrust_n)
        np.testing.assert_array_equal(core.law.prev_omega_frd_rad_s, [[0.1, 0.0, 0.0]])
        np.testing.assert_array_equal(core.phases.phase, out.phase)
        for arr in (core.law.alt_int_n, core.law._k, core.detector._rotor_w, core.detector._k, core.detector.h,
                    core.allocator._pu, core.allocator.f_max_n):
            assert any(np.shares_memory(arr, a.buffer) for a in (core._f, core._i, core._b))
    np.testing.assert_allclose(core.allocator.f_max_n, core.allocator.k_i * params["MDL_OMEGA_MAX"] ** 2)
