"""Allocator: effectiveness matrix against MODEL.md, pseudo-inverse structure,
motion checks, saturation priority (property tests against an LP) and motor loss."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from autopilot.allocation import WRENCH_TX, WRENCH_TY, WRENCH_TZ, WRENCH_U, Allocator
from autopilot.control.law import G_M_S2
from mav6.vehicle import load_vehicle

VEHICLE = load_vehicle()
ROTORS = VEHICLE.rotors
N_ROT = len(ROTORS)
ARM, K, B_DRAG, OMEGA_MAX = 0.30, 6.0e-6, 9.6e-8, 1100.0
MASS = 1.6
ALLOC = Allocator(ROTORS, ARM, K, B_DRAG, 1.0, OMEGA_MAX)
F_MAX = K * OMEGA_MAX**2
M1, M2, M3, M4, M5, M6 = range(N_ROT)  # MODEL.md's motor names, in the vehicle file's order
PAIRS = [(M1, M2), (M3, M4), (M5, M6)]  # (top, bottom): front-right, rear, front-left


def alloc(u, tq, al=ALLOC, available=None):
    return al.allocate(np.atleast_1d(np.asarray(u, float)), np.atleast_2d(np.asarray(tq, float)), available)


def test_rotor_table_is_the_model_layout():
    assert N_ROT == 6
    assert [r.spin for r in ROTORS] == [1, -1, 1, -1, 1, -1]
    assert [r.layer for r in ROTORS] == ["top", "bottom"] * 3


def test_effectiveness_matches_model_formulas():
    l2, l3, l1 = ARM, ARM / 2, ARM * math.sqrt(3) / 2
    f = np.random.default_rng(0).uniform(0, F_MAX, N_ROT)
    u, tx, ty, tz = ALLOC.B @ f
    assert u == pytest.approx(f.sum())
    assert tx == pytest.approx(l1 * (f[M5] + f[M6] - f[M1] - f[M2]))
    assert ty == pytest.approx(l3 * (f[M1] + f[M2] + f[M5] + f[M6]) - l2 * (f[M3] + f[M4]))
    w2 = f / K  # ω² with η = 1
    assert tz == pytest.approx(B_DRAG * (w2[M2] + w2[M4] + w2[M6] - w2[M1] - w2[M3] - w2[M5]))


def test_lower_efficiency_in_effectiveness():
    al = Allocator(ROTORS, ARM, K, B_DRAG, 0.8, OMEGA_MAX)
    np.testing.assert_allclose(al.f_max_n, [F_MAX, 0.8 * F_MAX] * 3)
    # yaw per newton of a bottom rotor is b/(η·k): its ω² per newton is larger
    np.testing.assert_allclose(al.B[WRENCH_TZ], [-B_DRAG / K, B_DRAG / (0.8 * K)] * 3)
    np.testing.assert_allclose(al.B @ al.pinv, np.eye(4), atol=1e-12)


def test_pinv_is_right_inverse_and_pair_structure():
    np.testing.assert_allclose(ALLOC.B @ ALLOC.pinv, np.eye(4), atol=1e-12)
    p = ALLOC.pinv
    for top, bot in PAIRS:
        # (u, τx, τy) set the pair sum, shared equally; τz splits inside the pair
        np.testing.assert_allclose(p[top, [WRENCH_U, WRENCH_TX, WRENCH_TY]],
                                   p[bot, [WRENCH_U, WRENCH_TX, WRENCH_TY]], atol=1e-12)
        assert p[top, WRENCH_TZ] == pytest.approx(-p[bot, WRENCH_TZ])
        assert p[top, WRENCH_TZ] < 0  # top rotors spin CW: more of them yaws the nose left
    np.testing.assert_allclose(p[:, WRENCH_TZ], p[M1, WRENCH_TZ] * np.array([1, -1] * 3))


def test_hover_gives_equal_commands():
    res = alloc(MASS * G_M_S2, [0, 0, 0])
    np.testing.assert_allclose(res.rotor_thrust_n, MASS * G_M_S2 / N_ROT)
    np.testing.assert_allclose(res.command, math.sqrt(MASS * G_M_S2 / N_ROT / F_MAX))
    assert not (res.yaw_limited | res.thrust_limited | res.tilt_limited).any()


def test_pure_yaw_changes_split_not_sum():
    hover = alloc(MASS * G_M_S2, [0, 0, 0]).rotor_thrust_n[0]
    yawed = alloc(MASS * G_M_S2, [0, 0, 0.1]).rotor_thrust_n[0]
    for top, bot in PAIRS:
        assert yawed[top] + yawed[bot] == pytest.approx(hover[top] + hover[bot])
        assert yawed[bot] > yawed[top]  # nose right (+τz): more CCW (bottom) rotor
    np.testing.assert_allclose(ALLOC.wrench(yawed[None])[0], [MASS * G_M_S2, 0, 0, 0.1], atol=1e-12)


def test_motion_checks_from_model():
    hover = alloc(MASS * G_M_S2, [0, 0, 0]).rotor_thrust_n[0]
    nose_up = alloc(MASS * G_M_S2, [0, 0.05, 0]).rotor_thrust_n[0] - hover
    assert np.all(nose_up[[M1, M2, M5, M6]] > 0) and np.all(nose_up[[M3, M4]] < 0)
    nose_down = alloc(MASS * G_M_S2, [0, -0.05, 0]).rotor_thrust_n[0] - hover
    assert np.all(nose_down[[M3, M4]] > 0)  # more thrust on M3/M4 pitches the nose down
    roll_right = alloc(MASS * G_M_S2, [0.05, 0, 0]).rotor_thrust_n[0] - hover
    assert np.all(roll_right[[M5, M6]] > 0) and np.all(roll_right[[M1, M2]] < 0)
    np.testing.assert_allclose(roll_right[[M3, M4]], 0.0, atol=1e-12)


# --- saturation ------------------------------------------------------------------------

def lp_feasible(rows, target, al=ALLOC, available=None):
    """Is there f ∈ [0, f_max] (0 where unavailable) with B[rows] f = target? (an LP)"""
    hi = al.f_max_n if available is None else np.where(available, al.f_max_n, 0.0)
    res = linprog(np.zeros(al.n_rotors), A_eq=al.B[rows], b_eq=target,
                  bounds=list(zip(np.zeros(al.n_rotors), hi, strict=True)), method="highs")
    return res.status == 0


def check_result(res, u, tq, al=ALLOC, available=None, thrust_optimal=True):
    """Bounds, consistency and priority. ``thrust_optimal``: u is met whenever (u, τx, τy)
    is feasible (true for the full coaxial layout, where yaw = 0 with equal splits is
    the most permissive choice; with a rotor out the pseudo-inverse's yaw-free base is
    not always, so u may shift more than strictly needed)."""
    f = res.rotor_thrust_n[0]
    assert np.all(f >= 0) and np.all(f <= al.f_max_n + 1e-12)
    assert np.all((res.command >= 0) & (res.command <= 1))
    np.testing.assert_allclose(al.wrench(f[None])[0], np.r_[res.thrust_n, res.torque_frd_n_m[0]], atol=1e-9)
    tilt_rows, want_tilt = [WRENCH_TX, WRENCH_TY], np.asarray(tq[:2])
    if lp_feasible(tilt_rows, want_tilt, al, available):
        np.testing.assert_allclose(res.torque_frd_n_m[0, :2], want_tilt, atol=1e-7)
        assert not res.tilt_limited[0]
        if thrust_optimal and lp_feasible([WRENCH_U] + tilt_rows, np.r_[u, want_tilt], al, available):
            assert res.thrust_n[0] == pytest.approx(u, abs=1e-7)
            assert not res.thrust_limited[0]
    else:
        assert res.tilt_limited[0] and res.tilt_scale[0] < 1
    # yaw only gives way: same sign, never more than asked
    tz = res.torque_frd_n_m[0, 2]
    assert tz * tq[2] >= -1e-12 and abs(tz) <= abs(tq[2]) + 1e-9


@settings(max_examples=300, deadline=None)
@given(u=st.floats(0.0, 60.0), tx=st.floats(-3.0, 3.0), ty=st.floats(-3.0, 3.0), tz=st.floats(-1.0, 1.0))
def test_saturation_priority_property(u, tx, ty, tz):
    tq = [tx, ty, tz]
    res = alloc(u, tq)
    check_result(res, u, tq)
    # for the coaxial layout, the margin-weighted yaw split is optimal: a feasible
    # demand is met in full
    if lp_feasible(slice(None), [u, tx, ty, tz]):
        # atol: the LP decides feasibility to ~1e-9 of f_max; near u = 0 that leaves µN of slack
        np.testing.assert_allclose(np.r_[res.thrust_n, res.torque_frd_n_m[0]], [u, tx, ty, tz], atol=1e-6)


def test_saturation_cases():
    mg = MASS * G_M_S2
    # huge yaw at hover: yaw gives way, nothing else moves
    res = alloc(mg, [0.02, -0.03, 5.0])
    assert res.yaw_limited[0] and not res.thrust_limited[0] and not res.tilt_limited[0]
    np.testing.assert_allclose(res.torque_frd_n_m[0, :2], [0.02, -0.03])
    assert 0 < res.torque_frd_n_m[0, 2] < 5.0 and res.yaw_scale[0] < 1
    # too much thrust: shifted to the largest that keeps roll and pitch
    res = alloc(100.0, [0.2, 0.0, 0.0])
    assert res.thrust_limited[0] and not res.tilt_limited[0]
    assert res.torque_frd_n_m[0, 0] == pytest.approx(0.2)
    assert res.thrust_n[0] < N_ROT * F_MAX
    # negative thrust asked: 0 is the nearest feasible
    res = alloc(-5.0, [0, 0, 0])
    assert res.thrust_n[0] == pytest.approx(0.0) and res.thrust_limited[0]
    # impossible roll: scaled as a last resort, direction kept
    res = alloc(mg, [10.0, 5.0, 0.0])
    assert res.tilt_limited[0] and 0 < res.tilt_scale[0] < 1
    tx, ty = res.torque_frd_n_m[0, :2]
    assert ty / tx == pytest.approx(0.5, rel=1e-6)
    assert not lp_feasible([WRENCH_TX, WRENCH_TY], [tx * 1.001, ty * 1.001])  # it took all there was


def test_batch_equals_rows():
    rng = np.random.default_rng(3)
    n = 64
    u = rng.uniform(0, 50, n)
    tq = rng.normal(0, [0.5, 0.5, 0.2], (n, 3))
    avail = np.ones((n, N_ROT), bool)
    avail[::3, M1] = False
    avail[1::5, M4] = False
    batch = ALLOC.allocate(u, tq, avail)
    for i in range(0, n, 7):
        one = ALLOC.allocate(u[i:i + 1], tq[i:i + 1], avail[i:i + 1])
        np.testing.assert_allclose(batch.rotor_thrust_n[i], one.rotor_thrust_n[0], atol=1e-12)
        assert batch.yaw_limited[i] == one.yaw_limited[0]


# --- motor loss ------------------------------------------------------------------------

def test_one_motor_out_hover():
    avail = np.ones((1, N_ROT), bool)
    avail[0, M1] = False
    res = alloc(MASS * G_M_S2, [0, 0, 0], available=avail)
    assert res.command[0, M1] == 0.0
    # the partner carries the pair: f2 = m·g/3, and the wrench is met
    assert res.rotor_thrust_n[0, M2] == pytest.approx(MASS * G_M_S2 / 3)
    np.testing.assert_allclose(ALLOC.wrench(res.rotor_thrust_n)[0], [MASS * G_M_S2, 0, 0, 0], atol=1e-9)
    assert not (res.yaw_limited | res.thrust_limited | res.tilt_limited).any()
    # the reduced pseudo-inverse is cached per pattern
    code = int(avail[0].astype(np.int64) @ ALLOC._bits)
    assert ALLOC._pattern_pinv(code) is ALLOC._pattern_pinv(code)


@settings(max_examples=150, deadline=None)
@given(out=st.integers(0, N_ROT - 1), u=st.floats(5.0, 25.0),
       tx=st.floats(-0.3, 0.3), ty=st.floats(-0.3, 0.3), tz=st.floats(-0.05, 0.05))
def test_one_motor_out_property(out, u, tx, ty, tz):
    avail = np.ones((1, N_ROT), bool)
    avail[0, out] = False
    res = alloc(u, [tx, ty, tz], available=avail)
    assert res.rotor_thrust_n[0, out] == 0.0
    check_result(res, u, [tx, ty, tz], available=avail[0], thrust_optimal=False)


def test_one_motor_out_small_demands_met_exactly():
    rng = np.random.default_rng(5)
    for out in range(N_ROT):
        avail = np.ones((20, N_ROT), bool)
        avail[:, out] = False
        u = rng.uniform(12.0, 18.0, 20)
        tq = rng.normal(0, [0.05, 0.05, 0.01], (20, 3))
        res = ALLOC.allocate(u, tq, avail)
        reduced = ALLOC.B[:, avail[0]]
        np.testing.assert_allclose(res.rotor_thrust_n[:, avail[0]] @ reduced.T, np.c_[u, tq], atol=1e-9)
