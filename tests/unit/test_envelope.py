"""The robust law's extensions with closed-form answers: the heading frame, the x/y integral's
anti-windup bound, the disturbance estimate, the stability checks, and the commander's
phase and wind reports."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from autopilot.commander import Commander
from autopilot.control import ControlLaw, LawGains, LoopMasks, Setpoint
from autopilot.control.law import G_M_S2
from autopilot.gcs.interface import PhaseBeganEvent, StatusTextEvent
from autopilot.messages import EstimatedState
from autopilot.params import ParamError
from autopilot.registry import build_registry
from mav6.quat import quat_from_euler
from mav6.vehicle import load_vehicle

sys.path.insert(0, str(Path(__file__).resolve().parent))
from closed_loop_model import default_params, fly  # noqa: E402

VEHICLE = load_vehicle()
DT = 0.004


def law_of(**changes) -> ControlLaw:
    return ControlLaw(LawGains.from_params(default_params(**changes), VEHICLE.rotors), 1)


def state(pos, vel, euler, omega, accel=None) -> EstimatedState:
    pos, vel, euler, omega = (np.atleast_2d(np.asarray(a, float)) for a in (pos, vel, euler, omega))
    n = pos.shape[0]
    if accel is None:  # what the attitude implies at hover thrust with no disturbance
        accel = np.zeros((n, 3))
    ok = np.ones(n, bool)
    q = quat_from_euler(euler[:, 0], euler[:, 1], euler[:, 2])
    return EstimatedState(0, pos, vel, q, euler, omega, np.atleast_2d(accel), np.zeros((n, 3)), ok, ok, ok, ok)


def setpoint(pos=(0, 0, 0), yaw=0.0, n=1) -> Setpoint:
    return Setpoint(np.tile(np.asarray(pos, float), (n, 1)), np.zeros((n, 3)), np.full(n, yaw))


def rz(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def paper_chain(a, r, p, v, levels):
    """MODEL.md eq. 43 as written (the test's oracle): τ̃ = -σ1(r + σ2(a + r + σ3(2a + r + v + σ4(r + 3a + 3v
    + p)))) for angle a, its rate r, position error p and velocity error v over g; levels (σ1..σ4)."""
    s1, s2, s3, s4 = levels
    inner = np.clip(r + 3 * a + 3 * v + p, -s4, s4)
    inner = np.clip(2 * a + r + v + inner, -s3, s3)
    inner = np.clip(a + r + inner, -s2, s2)
    return -np.clip(r + inner, -s1, s1)


# --- heading frame ------------------------------------------------------------------------

def test_heading_frame_is_the_papers_law_at_heading_zero():
    """At ψ = 0, τ̃φ and τ̃θ are eqs. 43 and 47 of MODEL.md on e_y and e_x, to round-off."""
    rng = np.random.default_rng(1)
    n = 200
    pos = np.c_[rng.normal(0, 1.0, (n, 2)), np.zeros(n)]
    vel = np.c_[rng.normal(0, 0.5, (n, 2)), np.zeros(n)]
    eul = np.c_[rng.normal(0, 0.05, (n, 2)), np.zeros(n)]
    om = np.c_[rng.normal(0, 0.05, (n, 2)), np.zeros(n)]
    law = ControlLaw(LawGains.from_params(default_params(CTL_PAPER=1), VEHICLE.rotors), n)
    tt = law.update(state(pos, vel, eul, om), setpoint(n=n), LoopMasks.all_on(n), DT).tau_tilde
    # η̇ from ω at ψ = 0 (W⁻¹), then the paper's formula
    sph, cph, tth = np.sin(eul[:, 0]), np.cos(eul[:, 0]), np.tan(eul[:, 1])
    phid = om[:, 0] + tth * (om[:, 1] * sph)
    thetad = om[:, 1] * cph
    g = G_M_S2
    levels = np.array([2.0, 1.0, 0.5, 0.25])
    roll = paper_chain(eul[:, 0], phid, pos[:, 1] / g, vel[:, 1] / g, levels)
    pitch = paper_chain(eul[:, 1], thetad, -pos[:, 0] / g, -vel[:, 0] / g, levels)
    np.testing.assert_allclose(tt[:, 0], roll, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tt[:, 1], pitch, rtol=0, atol=1e-12)


@pytest.mark.parametrize("psi_deg", [30.0, 90.0, 135.0, 180.0, -90.0])
def test_heading_frame_rotates_the_errors(psi_deg):
    """A vehicle at heading ψ with NED error Rz(ψ)·e acts as the vehicle at heading 0 with error e."""
    psi = math.radians(psi_deg)
    e = np.array([0.7, -0.4])
    ev = np.array([0.1, 0.3])
    eul0, om = np.array([0.02, -0.01, 0.0]), np.array([0.01, 0.02, 0.0])
    law = law_of(CTL_PAPER=1)
    at0 = law.update(state([*e, 0], [*ev, 0], eul0, om), setpoint(), LoopMasks.all_on(1), DT).tau_tilde
    law = law_of(CTL_PAPER=1)
    rot = law.update(state([*(rz(psi) @ e), 0], [*(rz(psi) @ ev), 0], [0.02, -0.01, psi], om),
                     setpoint(yaw=psi), LoopMasks.all_on(1), DT).tau_tilde
    np.testing.assert_allclose(rot[0, :2], at0[0, :2], rtol=0, atol=1e-12)


@pytest.mark.parametrize("psi_deg", [45.0, 135.0, -90.0])
def test_ideal_flight_at_a_heading_arrives(psi_deg):
    """On the ideal plant (closed_loop_model) the paper's flight at heading ψ arrives as at 0."""
    rec = fly(default_params(), (15.0, 20.0, -30.0), 55.0, yaw_rad=math.radians(psi_deg))
    assert np.isfinite(rec.arrival_s[0]) and rec.arrival_s[0] < 45.0
    assert rec.final_error_m[0] < 0.05


# --- the x/y integral ---------------------------------------------------------------------

def test_xy_integral_never_asks_more_than_sigma4():
    """However large the integral state, its term in the roll chain is clipped at σ4 = 0.25:
    the law with a huge integral equals the law with the integral term at exactly +σ4."""
    eul, om = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    masks = LoopMasks.all_on(1)
    big = law_of(CTL_XY_I=0.1, CTL_DOB_T=0.0)
    big.xy_int_ned_m_s = np.array([[0.0, 1e6]])
    exact = law_of(CTL_XY_I=0.1, CTL_DOB_T=0.0)
    exact.xy_int_ned_m_s = np.array([[0.0, 0.25 * G_M_S2 / 0.1]])  # k·I/g = σ4
    a = big.update(state([0, 0.1, 0], [0, 0, 0], eul, om), setpoint(), masks, DT).tau_tilde
    b = exact.update(state([0, 0.1, 0], [0, 0, 0], eul, om), setpoint(), masks, DT).tau_tilde
    np.testing.assert_array_equal(a, b)


def test_xy_integral_runs_only_near_the_target_and_in_phase():
    law = law_of(CTL_XY_I=0.1, CTL_DOB_T=0.0)
    z = [0.0, 0.0, 0.0]
    out = law.update(state([0.0, 1.0, 0], z, z, z), setpoint(), LoopMasks.all_on(1), DT)
    np.testing.assert_allclose(out.xy_int_ned_m_s, [[0.0, 1.0 * DT]], atol=1e-15)  # ∫e dt
    far = law_of(CTL_XY_I=0.1, CTL_DOB_T=0.0)  # |e| > g·σ4 = 2.45 m: frozen
    out = far.update(state([0.0, 3.0, 0], z, z, z), setpoint(), LoopMasks.all_on(1), DT)
    np.testing.assert_array_equal(out.xy_int_ned_m_s, [[0.0, 0.0]])
    waiting = law_of(CTL_XY_I=0.1, CTL_DOB_T=0.0)  # before its phase: frozen
    off = LoopMasks(np.ones(1, bool), np.ones(1, bool), np.zeros((1, 2), bool))
    out = waiting.update(state([0.0, 1.0, 0], z, z, z), setpoint(), off, DT)
    np.testing.assert_array_equal(out.xy_int_ned_m_s, [[0.0, 0.0]])


# --- the disturbance estimate -------------------------------------------------------------

def test_disturbance_estimate_is_a_first_order_lag_of_the_body_lateral_force():
    """A constant horizontal force on a vehicle held level: d̂_k = d·(1 - (1-α)^k), α = dt/(T+dt);
    within 1 % of d after 5·T (2.5 s at the default T = 0.5 s)."""
    t_dob = 0.5
    law = law_of(CTL_DOB_T=t_dob)
    d = np.array([0.3, -0.2])  # m/s², NED: what the accelerometer shows beyond thrust and gravity
    z = [0.0, 0.0, 0.0]
    est = state(z, z, z, z, accel=[d[0], d[1], 0.0])
    steps = int(round(5 * t_dob / DT))
    for _ in range(steps):
        out = law.update(est, setpoint(), LoopMasks.all_on(1), DT)
    alpha = DT / (t_dob + DT)
    np.testing.assert_allclose(out.dist_ned_m_s2[0], d * (1 - (1 - alpha) ** steps), rtol=1e-12)
    assert np.all(np.abs(out.dist_ned_m_s2[0] - d) < 0.01 * np.abs(d))


def _pitch_with_cg_offset(cg_fwd_m: float, seconds: float, **params):
    """The law holding attitude (x/y loops open) over a pitch axis with a CG offset: I·q̇ = τ_y − c·u,
    integrated per tick from the torque and thrust the law commands. Returns (pitch (rad), the law's
    last output)."""
    law = law_of(**params)
    i_y = VEHICLE.body.inertia_kg_m2[1][1]
    theta = q = 0.0
    masks = LoopMasks(np.ones(1, bool), np.ones(1, bool), np.zeros((1, 2), bool))
    out = None
    for _ in range(int(round(seconds / DT))):
        out = law.update(state([0, 0, -10], [0, 0, 0], [0, theta, 0], [0, q, 0]), setpoint((0, 0, -10)), masks, DT)
        q += DT * (out.torque_frd_n_m[0, 1] - cg_fwd_m * out.thrust_n[0]) / i_y
        theta += DT * q
        if abs(theta) > 1.0:
            break
    return theta, out


def test_torque_disturbance_estimate_finds_a_cg_offset_and_the_attitude_holds():
    """A 2 cm forward CG offset at hover thrust is 10 rad/s² of pitch disturbance, five times what the
    nested chain's σ1 may command: without the estimate (CTL_DOB_ARM_T = 0) the attitude runs away;
    with it the estimate converges to the lever arm (τ_d / u = -c) and the pitch settles back within 0.5°."""
    c = 0.02
    # (the horizontal-force estimate off: this synthetic vehicle never accelerates, so a tilt would read
    # to it as a lateral force)
    lost, _ = _pitch_with_cg_offset(c, 3.0, CTL_DOB_ARM_T=0.0, CTL_DOB_T=0.0)
    assert abs(lost) > 1.0  # gone past 57°
    theta, out = _pitch_with_cg_offset(c, 8.0, CTL_DOB_T=0.0)  # (the angle chain's poles settle in ~3 s)
    np.testing.assert_allclose(out.dist_arm_frd_m[0], [0.0, -c, 0.0], rtol=0, atol=2e-4)
    assert abs(math.degrees(theta)) < 0.5, math.degrees(theta)
    # the paper's law has no such estimate
    assert law_of(CTL_PAPER=1).gains.dob_arm_time_s == 0.0


def test_tilted_hover_without_acceleration_is_a_disturbance():
    """Tilted by φ with zero acceleration, the thrust's horizontal part g·tan φ must be balanced
    by an outside force. The estimate sees the force's body-lateral part only (its part along the
    thrust is hidden in the thrust): it converges to -g·sin φ·cos φ across the heading's right,
    g·tan φ to within φ² (0.25 % here)."""
    phi, psi = 0.05, math.radians(60.0)
    law = law_of(CTL_DOB_T=0.5)
    z = [0.0, 0.0, 0.0]
    est = state(z, z, [phi, 0.0, psi], z, accel=z)
    for _ in range(2000):
        out = law.update(est, setpoint(yaw=psi), LoopMasks.all_on(1), DT)
    right = np.array([-math.sin(psi), math.cos(psi)])  # the heading frame's right, NED
    np.testing.assert_allclose(out.dist_ned_m_s2[0], -G_M_S2 * math.sin(phi) * math.cos(phi) * right, rtol=1e-6)


def test_papers_offset_is_six_d_and_the_robust_law_leaves_none():
    """A constant push d on the ideal plant: the paper's law (all loops on) settles e_y = 6·d
    (linearised chain: 6·φ + e_y/g = 0 with φ = -d/g); the disturbance estimate removes it."""
    d = 0.3
    paper = fly(default_params(CTL_PAPER=1, CTL_PHASED=0), (0.0, 0.0, -10.0), 60.0, ext_acc_ned_m_s2=[0, d, 0])
    robust = fly(default_params(CTL_PHASED=0), (0.0, 0.0, -10.0), 60.0, ext_acc_ned_m_s2=[0, d, 0])
    assert paper.final_error_m[0] == pytest.approx(6 * d, rel=0.02)
    assert robust.final_error_m[0] < 0.01


def test_disturbance_tilt_is_bounded_and_flagged():
    law = law_of(CTL_DOB_T=0.5, CTL_DOB_TILT=7.0)
    z = [0.0, 0.0, 0.0]
    est = state(z, z, z, z, accel=[3.0, 0.0, 0.0])  # needs atan(3/g) = 17° of tilt
    for _ in range(2000):
        out = law.update(est, setpoint(), LoopMasks.all_on(1), DT)
    assert out.dist_limited[0]
    calm = law_of(CTL_DOB_T=0.5).update(state(z, z, z, z, accel=[0.5, 0, 0]), setpoint(), LoopMasks.all_on(1), DT)
    assert not calm.dist_limited[0]


# --- gains that would make the law unstable ---------------------------------------------

@pytest.mark.parametrize("name, value, words", [
    ("CTL_AZ1", 0.0, "must be positive"),
    ("CTL_APSI2", 0.0, "must be positive"),
    ("CTL_AZ_I", 20.0, "altitude loop would be unstable"),
    ("CTL_PITCH_SAT3", 0.8, "at most half of CTL_PITCH_SAT2"),
])
def test_unstable_gains_are_refused_with_the_reason(name, value, words):
    reg = build_registry()
    before = reg[name]
    with pytest.raises(ParamError, match=words):
        reg.set(name, value)
    assert reg[name] == before


def test_xy_integral_refused_where_the_chain_would_go_unstable():
    reg = build_registry()
    reg.set("CTL_TSCALE", 0.25)  # k/λ = 2: s⁵+4s⁴+6s³+4s²+s+2 has right-half-plane roots
    with pytest.raises(ParamError, match="unstable"):
        reg.set("CTL_XY_I", 0.5)
    reg.set("CTL_XY_I", 0.05)  # k/λ = 0.2: stable
    assert reg["CTL_XY_I"] == 0.05


# --- commander: every phase reported, and the wind warning ------------------------------

def _output(phase: int, limited: bool = False):
    return SimpleNamespace(phase=np.array([phase]), law=SimpleNamespace(thrust_n=np.array([15.0]),
                                                                        dist_limited=np.array([limited])),
                           motor_health=SimpleNamespace(failed=np.zeros((1, 6), bool)))


def test_every_phase_is_announced_in_order_even_when_several_begin_at_once():
    c = Commander(build_registry(), 6)
    for ph in (0, 1, 1, 3, 4, 1):
        c.on_output(_output(ph))
    events = c.drain_events()
    assert [e.phase for e in events if isinstance(e, PhaseBeganEvent)] == [1, 2, 3, 4, 1]
    texts = [e.text for e in events if isinstance(e, StatusTextEvent)]
    assert texts == ["Table I phase 1: altitude", "Table I phase 2: yaw (already settled)",
                     "Table I phase 3: roll/y", "Table I phase 4: pitch/x", "Table I phase 1: altitude"]


def test_wind_warning_after_two_seconds_and_all_clear_after_five():
    c = Commander(build_registry(), 6)

    def run(seconds: float, limited: bool, t0_us: int) -> int:
        t = t0_us
        for _ in range(int(seconds / DT)):
            c.est = SimpleNamespace(time_us=t)
            c.on_output(_output(4, limited))
            t += int(DT * 1e6)
        return t

    t = run(1.9, True, 0)
    assert not any(isinstance(e, StatusTextEvent) and "Wind" in e.text for e in c.drain_events())
    t = run(0.2, True, t)
    assert [e.text for e in c.drain_events() if isinstance(e, StatusTextEvent) and "Wind" in e.text] == [
        "Wind too strong to hold position: drifting"]
    t = run(4.9, False, t)
    assert not any(isinstance(e, StatusTextEvent) and "Wind" in e.text for e in c.drain_events())
    run(0.3, False, t)
    assert [e.text for e in c.drain_events() if isinstance(e, StatusTextEvent) and "Wind" in e.text] == [
        "Wind back within limits: holding position"]
