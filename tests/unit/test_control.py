"""Control law and Table I phases: closed-form values, linearisation, feedback
linearisation against the Lagrangian, and ideal closed-loop reference flights."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from autopilot.control import (
    CONTROL_PARAMS,
    AxisOverrides,
    ControlLaw,
    LawGains,
    LoopMasks,
    PhaseConfig,
    Phases,
    Setpoint,
)
from autopilot.control.law import G_M_S2
from autopilot.control.phases import PHASE_ALT, PHASE_OFF, PHASE_PITCH_X, PHASE_ROLL_Y, PHASE_YAW
from autopilot.messages import EstimatedState
from autopilot.params import ParamRegistry
from mav6.vehicle import load_vehicle

sys.path.insert(0, str(Path(__file__).resolve().parent))
from closed_loop_model import default_params, fly  # noqa: E402

VEHICLE = load_vehicle()
LEVELS = np.array([2.0, 1.0, 0.5, 0.25])
TARGET_NED_M = (15.0, 20.0, -30.0)  # (x, y, h) = (15, 20, 30): the paper's §V flight


def make_state(pos=(0, 0, 0), vel=(0, 0, 0), euler=(0, 0, 0), omega=(0, 0, 0), n=1) -> EstimatedState:
    arrs = [np.atleast_2d(np.asarray(a, float)) for a in (pos, vel, euler, omega)]
    n = max([n] + [a.shape[0] for a in arrs])
    pos, vel, euler, omega = (np.broadcast_to(a, (n, 3)).copy() for a in arrs)
    ok = np.ones(n, bool)
    return EstimatedState(0, pos, vel, np.tile([1.0, 0, 0, 0], (n, 1)), euler, omega,
                          np.zeros((n, 3)), np.zeros((n, 3)), ok, ok, ok, ok)


def make_sp(pos=(0, 0, 0), vel=(0, 0, 0), yaw=0.0, n=1) -> Setpoint:
    return Setpoint(np.tile(np.asarray(pos, float), (n, 1)), np.tile(np.asarray(vel, float), (n, 1)),
                    np.full(n, float(yaw)))


def make_law(n=1, **changes) -> ControlLaw:
    """The law with the paper's hand-checkable structure: no disturbance estimate and no x/y
    integral unless asked (make_state's accelerations are not those of its attitudes)."""
    return ControlLaw(LawGains.from_params(default_params(**{"CTL_DOB_T": 0.0, "CTL_XY_I": 0.0, **changes}),
                                           VEHICLE.rotors), n)


def tau_tilde(law, est, sp, masks=None):
    n = est.pos_ned_m.shape[0]
    return law.update(est, sp, masks or LoopMasks.all_on(n), 0.004).tau_tilde


# --- parameters -----------------------------------------------------------------------

def test_params_register_and_model_defaults_match_vehicle_file():
    reg = ParamRegistry(CONTROL_PARAMS)  # no duplicate, every name ≤ 16 chars (ParamDef checks)
    b, r = VEHICLE.body, VEHICLE.rotor
    assert reg["MDL_MASS"] == b.mass_kg
    assert [reg["MDL_IXX"], reg["MDL_IYY"], reg["MDL_IZZ"]] == list(np.diag(b.inertia_kg_m2))
    assert reg["MDL_ARM"] == b.arm_length_m
    assert reg["MDL_K"] == r.thrust_coeff_n_s2 and reg["MDL_B"] == r.drag_coeff_n_m_s2
    assert reg["MDL_ETA"] == r.lower_efficiency and reg["MDL_OMEGA_MAX"] == r.omega_max_rad_s
    gains = LawGains.from_params(reg, VEHICLE.rotors)
    assert gains.thrust_max_n == pytest.approx(6 * 6.0e-6 * 1100.0**2)


# --- σ and the nested laws, by hand ------------------------------------------------------

def roll_chain(law, angle, rate, pos_over_g, vel_over_g):
    """τ̃φ of the law (level pitch, heading 0, so φ̇ = p exactly) for a roll angle, its rate and the
    east position and velocity errors over g: the roll chain of MODEL.md eq. 43 alone."""
    est = make_state(pos=(0, pos_over_g * G_M_S2, 0), vel=(0, vel_over_g * G_M_S2, 0), euler=(angle, 0, 0),
                     omega=(rate, 0, 0))
    return tau_tilde(law, est, make_sp())[0, 0]


def test_nested_saturation_hand_values():
    law = make_law()  # the paper's levels σ1..σ4 = (2, 1, 0.5, 0.25), λ = 1
    # Linear region: a=0.01, r=0.02, p=0.005, v=0.001.
    #   σ4 arg = r + 3a + 3v + p = 0.02 + 0.03 + 0.003 + 0.005 = 0.058
    #   σ3 arg = 2a + r + v + σ4 = 0.02 + 0.02 + 0.001 + 0.058 = 0.099
    #   σ2 arg = a + r + σ3 = 0.01 + 0.02 + 0.099 = 0.129
    #   σ1 arg = r + σ2 = 0.149  →  τ = -0.149  (= -(4r + 6a + 4v + p))
    assert roll_chain(law, 0.01, 0.02, 0.005, 0.001) == pytest.approx(-0.149)
    # Level, at rest, 20 m west of the target: p = e_y/g = -20/9.80665 = -2.039
    #   σ4 = -0.25, σ3 = σ(-0.25) = -0.25, σ2 = -0.25, τ = +0.25 (roll right → east)
    assert roll_chain(law, 0.0, 0.0, -20.0 / G_M_S2, 0.0) == pytest.approx(0.25)
    # Deep saturation: a=0.3, r=1.5: σ4 = σ(2.4)=0.25, σ3 = σ(0.6+1.5+0.25)=0.5,
    #   σ2 = σ(0.3+1.5+0.5)=1, σ1 = σ(1.5+1)=2  →  τ = -2, the outer σ1 reported saturated
    assert roll_chain(law, 0.3, 1.5, 0.0, 0.0) == pytest.approx(-2.0)
    out = law.update(make_state(euler=(0.3, 0, 0), omega=(1.5, 0, 0)), make_sp(), LoopMasks.all_on(1), 0.004)
    assert out.chain_saturated[0, 0] and not out.chain_saturated[0, 1]
    # Each level is the row's own: halving CTL_ROLL_SAT1 halves the deep-saturation answer.
    half = make_law(CTL_ROLL_SAT1=1.0, CTL_ROLL_SAT2=0.5, CTL_ROLL_SAT3=0.25, CTL_ROLL_SAT4=0.125)
    assert roll_chain(half, 0.3, 1.5, 0.0, 0.0) == pytest.approx(-1.0)


def test_law_chains_signs_and_masks():
    law = make_law()
    sp = make_sp(TARGET_NED_M)
    est = make_state(pos=(0, 0, -30))  # level at the target altitude, 15 m south, 20 m west
    tt = tau_tilde(law, est, sp)[0]
    # roll right (+φ̈) to go east (ÿ = +gφ); nose down (-θ̈) to go north (ẍ = -gθ)
    assert tt[0] == pytest.approx(0.25) and tt[1] == pytest.approx(-0.25)
    # Hand value with both chains in the linear region, pitch/x fed -e_x (eq. 47):
    est = make_state(pos=(0.01, -0.02, 0), vel=(0.003, 0.001, 0), euler=(0.01, -0.02, 0),
                     omega=(0.02, 0.01, 0))
    tt = tau_tilde(law, est, make_sp())[0]
    phid, thetad = euler_rates(est.euler_rad[0], est.omega_frd_rad_s[0])[:2]
    g = G_M_S2
    assert tt[0] == pytest.approx(-(4 * phid + 6 * 0.01 + 4 * 0.001 / g - 0.02 / g), rel=1e-9)
    assert tt[1] == pytest.approx(-(4 * thetad + 6 * -0.02 - 4 * 0.003 / g - 0.01 / g), rel=1e-9)
    # Translational loops off, the paper's way (CTL_HOLD_VEL = 0): the axes only level themselves.
    off = LoopMasks(np.ones(1, bool), np.ones(1, bool), np.zeros((1, 2), bool))
    tt = tau_tilde(make_law(CTL_HOLD_VEL=0), est, make_sp(), off)[0]
    assert tt[0] == pytest.approx(-(4 * phid + 6 * 0.01), rel=1e-9)
    assert tt[1] == pytest.approx(-(4 * thetad + 6 * -0.02), rel=1e-9)
    # With the default CTL_HOLD_VEL = 1 they keep their velocity term (4·ė/g), not the position one.
    tt = tau_tilde(law, est, make_sp(), off)[0]
    assert tt[0] == pytest.approx(-(4 * phid + 6 * 0.01 + 4 * 0.001 / g), rel=1e-9)
    assert tt[1] == pytest.approx(-(4 * thetad + 6 * -0.02 - 4 * 0.003 / g), rel=1e-9)


def test_feed_forward_velocity_setpoint():
    law = make_law()
    est = make_state(vel=(1.0, -2.0, 0.5))
    a = tau_tilde(law, est, make_sp(vel=(1.0, -2.0, 0.5)))
    np.testing.assert_allclose(a, 0.0, atol=1e-15)  # moving with the setpoint: no error
    out = law.update(est, make_sp(vel=(1.0, -2.0, 0.5)), LoopMasks.all_on(1), 0.004)
    assert out.thrust_n[0] == pytest.approx(1.6 * G_M_S2)


# --- altitude and yaw -------------------------------------------------------------------

def test_altitude_law_hand_values():
    law = make_law(CTL_AZ_I=0.0)
    mg = 1.6 * G_M_S2
    # 2 m below the target, at rest: d1 = -a_z2·(h - h_d) = -3.6·(-2) = 7.2 N
    out = law.update(make_state(pos=(0, 0, -3)), make_sp((0, 0, -5)), LoopMasks.all_on(1), 0.004)
    assert out.d1_n[0] == pytest.approx(7.2) and out.thrust_n[0] == pytest.approx(mg + 7.2)
    # climbing at 1 m/s (v_z = -1) at the target: d1 = -a_z1·ḣ = -4.8 N
    out = law.update(make_state(pos=(0, 0, -5), vel=(0, 0, -1)), make_sp((0, 0, -5)),
                     LoopMasks.all_on(1), 0.004)
    assert out.d1_n[0] == pytest.approx(-4.8)
    # tilt compensation: u = m·g / (cosθ cosφ); below CTL_TILT_CMIN the divisor is clamped
    out = law.update(make_state(euler=(0.2, 0.1, 0.0)), make_sp(), LoopMasks.all_on(1), 0.004)
    assert out.thrust_n[0] == pytest.approx(mg / (math.cos(0.2) * math.cos(0.1)))
    out = law.update(make_state(euler=(1.2, 0.5, 0.0)), make_sp(), LoopMasks.all_on(1), 0.004)
    assert out.thrust_n[0] == pytest.approx(mg / 0.5)
    # d1 bound: 10 m below → a_z2·10 = 36 N > CTL_D1_MAX = 8 N
    out = law.update(make_state(pos=(0, 0, 5)), make_sp(), LoopMasks.all_on(1), 0.004)
    assert out.d1_n[0] == pytest.approx(8.0) and out.d1_limited[0]
    # u bounded to [0, u_max]
    law2 = make_law(CTL_D1_MAX=200.0, CTL_AZ_I=0.0)
    out = law2.update(make_state(pos=(0, 0, 100)), make_sp(), LoopMasks.all_on(1), 0.004)
    assert out.thrust_n[0] == pytest.approx(law2.gains.thrust_max_n) and out.thrust_clamped[0]
    out = law2.update(make_state(pos=(0, 0, -100)), make_sp(), LoopMasks.all_on(1), 0.004)
    assert out.thrust_n[0] == 0.0


def test_altitude_integral_sign_freeze_and_clamp():
    law = make_law(n=3, CTL_AZ_I=1.0, CTL_AZ_I_MAX=5.0)
    est = make_state(pos=(0, 0, -4.9), n=3)  # 0.1 m below the target, at rest
    sp = make_sp((0, 0, -5), n=3)
    limited = np.array([False, True, False])
    for _ in range(100):
        law.update(est, sp, LoopMasks.all_on(3), 0.01, thrust_limited=limited)
    # -a_zI ∫(h - h_d) dt = -1·(-0.1)·1 s = +0.1 N (more thrust); frozen where limited
    np.testing.assert_allclose(law.alt_int_n, [0.1, 0.0, 0.1])
    for _ in range(10000):
        law.update(est, sp, LoopMasks.all_on(3), 0.01)
    np.testing.assert_allclose(law.alt_int_n, 5.0)  # clamped
    law.reset(np.array([True, False, False]))
    np.testing.assert_allclose(law.alt_int_n, [0.0, 5.0, 5.0])
    # no integration while the climb rate is large (a climb is not an offset)
    law.reset()
    law.update(make_state(pos=(0, 0, -4.9), vel=(0, 0, -1.0), n=3), sp, LoopMasks.all_on(3), 0.01)
    np.testing.assert_array_equal(law.alt_int_n, 0.0)
    # CTL_AZ_I = 0 is the paper's PD law: nothing integrates
    pd = make_law(CTL_AZ_I=0.0)
    for _ in range(10):
        pd.update(make_state(pos=(0, 0, -4.9)), make_sp((0, 0, -5)), LoopMasks.all_on(1), 0.01)
    assert pd.alt_int_n[0] == 0.0


def test_yaw_law_wraps_and_phase_mask():
    law = make_law()
    # ψ = 3.0, ψ_d = -3.0: error 6.0 wraps to 6 - 2π = -0.2832; τ̃ψ = -4·(-0.2832) = +1.133
    tt = tau_tilde(law, make_state(euler=(0, 0, 3.0)), make_sp(yaw=-3.0))[0]
    assert tt[2] == pytest.approx(-4.0 * (6.0 - 2 * math.pi))
    # with a yaw rate: τ̃ψ = -a_ψ1·ψ̇ - a_ψ2·e = -4·0.5 - 4·0.1 = -2.4 (level: ψ̇ = r)
    tt = tau_tilde(law, make_state(euler=(0, 0, 0.1), omega=(0, 0, 0.5)), make_sp())[0]
    assert tt[2] == pytest.approx(-2.4)
    # before phase 2: rate damping only
    masks = LoopMasks(np.ones(1, bool), np.zeros(1, bool), np.zeros((1, 2), bool))
    tt = tau_tilde(law, make_state(euler=(0, 0, 0.1), omega=(0, 0, 0.5)), make_sp(), masks)[0]
    assert tt[2] == pytest.approx(-2.0)


def test_not_flying_gives_no_thrust_or_torque():
    law = make_law()
    masks = LoopMasks(np.zeros(1, bool), np.zeros(1, bool), np.zeros((1, 2), bool))
    out = law.update(make_state(euler=(0.1, 0, 0)), make_sp((0, 0, -5)), masks, 0.004)
    assert out.thrust_n[0] == 0.0 and np.all(out.torque_frd_n_m == 0.0)


def test_overrides_angle_rate_thrust():
    law = make_law()
    n = 1
    ov = AxisOverrides(tilt_sp_rad=np.array([[0.05, -0.03]]), tilt_on=np.array([[True, True]]),
                       yaw_rate_sp_rad_s=np.array([0.2]), yaw_rate_on=np.array([True]),
                       thrust_n=np.array([12.0]), thrust_on=np.array([True]))
    est = make_state(pos=(5, 5, -3), euler=(0.04, -0.01, 1.0), omega=(0.0, 0.0, 0.1))
    out = law.update(est, make_sp(yaw=0.0), LoopMasks.all_on(n), 0.004, overrides=ov)
    phid, thetad, psid = euler_rates(est.euler_rad[0], est.omega_frd_rad_s[0])
    # angle mode: linearised PD φ̈ = -4φ̇ - 6(φ - φ_d); position ignored
    assert out.tau_tilde[0, 0] == pytest.approx(-(4 * phid + 6 * (0.04 - 0.05)), rel=1e-9)
    assert out.tau_tilde[0, 1] == pytest.approx(-(4 * thetad + 6 * (-0.01 + 0.03)), rel=1e-9)
    assert out.tau_tilde[0, 2] == pytest.approx(-4.0 * (psid - 0.2))
    assert out.thrust_n[0] == 12.0


# --- linearisation: the chains' poles ---------------------------------------------------

def char_poly(a: np.ndarray) -> np.ndarray:
    """Characteristic polynomial coefficients (Faddeev–LeVerrier), highest power first."""
    n = a.shape[0]
    coeffs = [1.0]
    m = np.zeros_like(a)
    for k in range(1, n + 1):
        m = a @ m + coeffs[-1] * np.eye(n)
        coeffs.append(-np.trace(a @ m) / k)
    return np.array(coeffs)


def chain_jacobian(law: ControlLaw, axis: str) -> np.ndarray:
    """Jacobian at hover of [pos, vel, angle, rate] with the small-angle chain
    (ÿ = gφ, ẍ = -gθ, angle'' = τ̃) closed by the law."""
    pos_i, ang_i, sign = (1, 0, 1.0) if axis == "y" else (0, 1, -1.0)

    def f(x):
        pos, vel, euler, omega = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
        pos[pos_i], vel[pos_i], euler[ang_i], omega[ang_i] = x
        tt = tau_tilde(law, make_state(pos, vel, euler, omega), make_sp())[0]
        return np.array([x[1], sign * G_M_S2 * x[2], x[3], tt[ang_i]])

    h = 1e-6
    return np.column_stack([(f(h * e) - f(-h * e)) / (2 * h) for e in np.eye(4)])


@pytest.mark.parametrize("axis", ["y", "x"])
@pytest.mark.parametrize("lam", [1.0, 2.0])
def test_chain_poles(axis, lam):
    law = make_law(CTL_TSCALE=lam)
    coeffs = char_poly(chain_jacobian(law, axis))
    # (s + λ)⁴ = s⁴ + 4λ s³ + 6λ² s² + 4λ³ s + λ⁴
    np.testing.assert_allclose(coeffs, [1, 4 * lam, 6 * lam**2, 4 * lam**3, lam**4], rtol=1e-6)


# --- feedback linearisation -------------------------------------------------------------
# The law's body torque is checked against expressions written here, apart from the kernel:
# ω = W(η)·η̇ (ZYX), so ω̇ = W·η̈ + Ẇ·η̇, and the rigid body I·ω̇ + ω × I·ω = τ then has η̈ = τ̃.

def w_matrix(euler):
    phi, theta = euler[0], euler[1]
    return np.array([[1, 0, -math.sin(theta)],
                     [0, math.cos(phi), math.sin(phi) * math.cos(theta)],
                     [0, -math.sin(phi), math.cos(phi) * math.cos(theta)]])


def euler_rates(euler, omega):
    """η̇ = W(η)⁻¹·ω of one state (the test's oracle: a linear solve, not the law's closed form)."""
    return np.linalg.solve(w_matrix(euler), omega)


def random_law_states(seed, n=20, **changes):
    """A law over n random attitudes and rates (nothing else: position, velocity at the setpoint), one
    update, and its states: (law, est, out)."""
    rng = np.random.default_rng(seed)
    euler = rng.uniform([-0.8, -0.8, -math.pi], [0.8, 0.8, math.pi], (n, 3))
    omega = rng.normal(0, 1.0, (n, 3))
    pos = np.c_[rng.normal(0, 2.0, (n, 2)), rng.normal(-5.0, 1.0, n)]
    law = make_law(n, CTL_DOB_ARM_T=0.0, **changes)
    est = make_state(pos=pos, euler=euler, omega=omega)
    out = law.update(est, make_sp(n=n), LoopMasks.all_on(n), 0.004)
    return law, est, out


@pytest.mark.parametrize("inertia", [(0.03, 0.03, 0.055), (0.02, 0.045, 0.07)])
def test_body_torque_is_the_feedback_linearisation(inertia):
    """τ = I·(W·τ̃ + Ẇ·η̇) + ω × I·ω, with the model's inertia (MDL_I*), on random states."""
    law, est, out = random_law_states(1, MDL_IXX=inertia[0], MDL_IYY=inertia[1], MDL_IZZ=inertia[2])
    i_diag = np.array(inertia)
    h = 1e-6
    for e, om, tt, tq in zip(est.euler_rad, est.omega_frd_rad_s, out.tau_tilde, out.torque_frd_n_m, strict=True):
        etad = euler_rates(e, om)
        w_dot = (w_matrix(e + h * etad) - w_matrix(e - h * etad)) / (2 * h)
        omega_dot = w_matrix(e) @ tt + w_dot @ etad
        np.testing.assert_allclose(tq, i_diag * omega_dot + np.cross(om, i_diag * om), rtol=1e-6, atol=1e-8)


def test_body_torque_equals_lagrangian_form():
    """Wᵀ·τ = J·τ̃ + C(η, η̇)·η̇ with J = Wᵀ·I·W (paper eq. 24), on random states."""
    law, est, out = random_law_states(2)
    eye = np.diag(law.gains.inertia_diag_kg_m2)
    h = 1e-6

    def jmat(e):
        w = w_matrix(e)
        return w.T @ eye @ w

    for e, om, tt, tq in zip(est.euler_rad, est.omega_frd_rad_s, out.tau_tilde, out.torque_frd_n_m, strict=True):
        etad = euler_rates(e, om)
        j = jmat(e)
        dj = [(jmat(e + h * d) - jmat(e - h * d)) / (2 * h) for d in np.eye(3)]
        jdot = sum(dj[k] * etad[k] for k in range(3))
        grad = np.array([etad @ dj[k] @ etad for k in range(3)])
        c_etad = jdot @ etad - 0.5 * grad  # C(η, η̇)·η̇ (paper eq. 24)
        np.testing.assert_allclose(w_matrix(e).T @ tq, j @ tt + c_etad, rtol=1e-6, atol=1e-8)


def test_body_torque_gives_commanded_euler_acceleration():
    """The true rigid body under the law's torque has η̈ = τ̃ (η̈ by central differences of η̇)."""
    law, est, out = random_law_states(3)
    inertia = law.gains.inertia_diag_kg_m2
    h = 1e-6
    for e, om, tt, tq in zip(est.euler_rad, est.omega_frd_rad_s, out.tau_tilde, out.torque_frd_n_m, strict=True):
        omega_dot = (tq - np.cross(om, om * inertia)) / inertia
        etad = euler_rates(e, om)
        plus = euler_rates(e + h * etad, om + h * omega_dot)
        minus = euler_rates(e - h * etad, om - h * omega_dot)
        np.testing.assert_allclose((plus - minus) / (2 * h), tt, rtol=1e-6, atol=1e-7)


def test_hover_needs_no_torque():
    """Level, still, at the setpoint: τ̃ = 0, τ = 0 and u = m·g (the closed-form hover)."""
    law = make_law()
    out = law.update(make_state(pos=(1, 2, -3)), make_sp((1, 2, -3)), LoopMasks.all_on(1), 0.004)
    np.testing.assert_array_equal(out.tau_tilde, 0.0)
    np.testing.assert_array_equal(out.torque_frd_n_m, 0.0)
    assert out.thrust_n[0] == pytest.approx(law.gains.mass_kg * G_M_S2, rel=1e-12)


def test_spinning_level_body_needs_only_the_gyroscopic_torque():
    """Level, heading 0, spinning about z only: η̇ = ω, Ẇ·η̇ = 0 (φ̇ = θ̇ = 0) and ω × I·ω = 0 (ω ∥ z), so
    τ = I·τ̃ = (0, 0, I_z·τ̃ψ) with τ̃ψ = −a_ψ1·r."""
    law = make_law()
    out = law.update(make_state(omega=(0, 0, 0.5)), make_sp(), LoopMasks.all_on(1), 0.004)
    assert out.tau_tilde[0, 2] == pytest.approx(-4.0 * 0.5)
    np.testing.assert_allclose(out.torque_frd_n_m[0], [0.0, 0.0, 0.055 * -2.0], rtol=1e-12, atol=1e-15)


# --- phases -----------------------------------------------------------------------------

def phase_cfg(**changes):
    return PhaseConfig.from_params(default_params(**changes))


def test_phases_advance_latch_restart():
    ph = Phases(phase_cfg(), 5)
    sp = make_sp((0, 20, -30), n=5)
    est = make_state(pos=[(0, 0, -30), (0, 0, -30), (0, 0, -30), (0, 20, -30), (0, 0, -10)],
                     euler=[(0, 0, 0), (0, 0, 0.5), (0, 0, 0), (0, 0, 0), (0, 0, 0)])
    flying = np.array([True, True, False, True, True])
    phase, masks = ph.update(est, sp, flying)
    # 0: alt+yaw settled, y not → 3; 1: yaw off → 2; 2: not flying → 0; 3: all → 4; 4: alt off → 1
    np.testing.assert_array_equal(phase, [PHASE_ROLL_Y, PHASE_YAW, PHASE_OFF, PHASE_PITCH_X, PHASE_ALT])
    np.testing.assert_array_equal(masks.alt, [True, True, False, True, True])
    np.testing.assert_array_equal(masks.yaw, [True, True, False, True, False])
    np.testing.assert_array_equal(masks.lateral, [[1, 0], [0, 0], [0, 0], [1, 1], [0, 0]])
    # latch: the altitude goes off again, the phases stay
    est2 = make_state(pos=(0, 0, -20), n=5)
    phase, _ = ph.update(est2, sp, flying)
    np.testing.assert_array_equal(phase, [PHASE_ROLL_Y, PHASE_YAW, PHASE_OFF, PHASE_PITCH_X, PHASE_ALT])
    ph.restart(np.array([True, False, False, True, False]))
    phase, _ = ph.update(est2, sp, flying)
    np.testing.assert_array_equal(phase, [PHASE_ALT, PHASE_YAW, PHASE_OFF, PHASE_ALT, PHASE_ALT])
    # landing / disarm → 0
    phase, masks = ph.update(est2, sp, np.zeros(5, bool))
    np.testing.assert_array_equal(phase, PHASE_OFF)
    assert not masks.alt.any()


def test_phases_off():
    ph = Phases(phase_cfg(CTL_PHASED=0), 2)
    phase, masks = ph.update(make_state(n=2), make_sp((15, 20, -30), n=2), np.array([True, False]))
    np.testing.assert_array_equal(phase, [PHASE_PITCH_X, PHASE_OFF])
    np.testing.assert_array_equal(masks.lateral, [[True, True], [False, False]])
    np.testing.assert_array_equal(masks.yaw, [True, False])


# --- ideal closed loop ------------------------------------------------------------------

MASSES_KG = np.array([1.6, 1.6 * 1.1, 1.6 / 1.1])  # plant: nominal, 10 % heavier, 10 % lighter


@pytest.fixture(scope="module")
def phased_flight():
    return fly(default_params(CTL_PHASED=1), TARGET_NED_M, 45.0, n=3, plant_mass_kg=MASSES_KG)


@pytest.fixture(scope="module")
def unphased_flight():
    return fly(default_params(CTL_PHASED=0), TARGET_NED_M, 25.0, n=3, plant_mass_kg=MASSES_KG)


def test_reference_flight_phased(phased_flight):
    rec = phased_flight
    print(f"\nphased reference flight: arrival within 0.5 m at {rec.arrival_s} s "
          f"(masses {MASSES_KG} kg, law assumes 1.6), max tilt {np.degrees(rec.max_tilt_rad)} deg, "
          f"phases begin at {rec.phase_start_s[:, PHASE_ALT:]} s")
    assert 20.0 <= rec.arrival_s[0] <= 45.0
    assert np.all(np.isfinite(rec.arrival_s)) and np.all(rec.final_error_m < 0.05)
    assert np.all(rec.max_tilt_rad < math.radians(5.0))
    starts = rec.phase_start_s[:, PHASE_ALT:]
    assert np.all(np.isfinite(starts)) and np.all(np.diff(starts, axis=1) >= 0.0)
    assert np.all(starts[:, -1] > starts[:, 0])  # pitch/x joined well after altitude


def test_reference_flight_unphased(unphased_flight):
    rec = unphased_flight
    print(f"\nunphased reference flight: arrival within 0.5 m at {rec.arrival_s} s, "
          f"max tilt {np.degrees(rec.max_tilt_rad)} deg")
    assert 8.0 <= rec.arrival_s[0] <= 22.0
    assert np.all(rec.arrival_s <= 22.0) and np.all(rec.final_error_m < 0.05)
    assert np.all(rec.max_tilt_rad < math.radians(5.0))


def test_pd_altitude_offset_with_mass_error():
    # The paper's PD law (CTL_AZ_I = 0) leaves (m_true - m_model)·g/a_z2 of offset (MODEL.md).
    rec = fly(default_params(CTL_AZ_I=0.0), (0.0, 0.0, -5.0), 15.0, n=1, plant_mass_kg=MASSES_KG[1:2])
    assert rec.final_error_m[0] == pytest.approx((MASSES_KG[1] - 1.6) * G_M_S2 / 3.6, rel=1e-3)
