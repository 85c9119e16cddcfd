"""Closed-form checks of the SITL rigid body (issue: SITL physics)."""

from __future__ import annotations

import numpy as np
import pytest

from mav6.quat import quat_to_dcm
from mav6.vehicle import load_vehicle
from sitl.dynamics import RigidBodyModel, StateLayout, derivative, initial_state, rk4_step, rotor_wrench

G = 9.80665


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle()


@pytest.fixture(scope="module")
def model(vehicle):
    return RigidBodyModel.from_vehicle(vehicle)


def hover_cmd(vehicle, model) -> np.ndarray:
    """Commands giving m·g/6 per rotor (η = 1 in the default vehicle)."""
    assert vehicle.rotor.lower_efficiency == 1.0
    f = model.mass_kg * G / model.n_rotors
    omega = np.sqrt(f / vehicle.rotor.thrust_coeff_n_s2)
    return np.full((1, model.n_rotors), omega / vehicle.rotor.omega_max_rad_s)


def state_with_rotors(model, cmd):
    layout = StateLayout(model.n_rotors)
    x = initial_state(model)
    x[:, 2] = -10.0
    x[:, layout.rotors] = cmd * model.omega_max_rad_s
    return x, layout


def test_hover_thrust_gives_zero_acceleration(vehicle, model):
    cmd = hover_cmd(vehicle, model)
    x, layout = state_with_rotors(model, cmd)
    wrench = rotor_wrench(model, x[:, layout.rotors])
    np.testing.assert_allclose(wrench[0, 0], model.mass_kg * G, rtol=1e-12)
    np.testing.assert_allclose(wrench[0, 1:], 0.0, atol=1e-12)  # torques balance: 2f·l2 = 4f·l3
    dx = derivative(model, x, cmd, np.zeros(3))
    np.testing.assert_allclose(dx[0, layout.vel], 0.0, atol=1e-12)
    np.testing.assert_allclose(dx[0, layout.omega], 0.0, atol=1e-12)
    np.testing.assert_allclose(dx[0, layout.rotors], 0.0, atol=1e-9)


def test_motion_checks_of_model_md(vehicle, model):
    """MODEL.md: more thrust on M3/M4 pitches nose down and moves forward; on M5/M6
    rolls right and moves right; faster bottom rotors yaw right."""
    base = hover_cmd(vehicle, model)
    cases = {  # rotors sped up → (torque axis, sign, translation axis, sign)
        "pitch": ([2, 3], 1, -1, 0, +1),
        "roll": ([4, 5], 0, +1, 1, +1),
        "yaw": ([1, 3, 5], 2, +1, None, 0),
    }
    for name, (idx, axis, sign, trans_axis, trans_sign) in cases.items():
        cmd = base.copy()
        cmd[0, idx] *= 1.02
        if name == "yaw":  # keep the total thrust: slow the top rotors as much
            cmd[0, [0, 2, 4]] = np.sqrt(2 * base[0, 0] ** 2 - cmd[0, 1] ** 2)
        x, layout = state_with_rotors(model, cmd)
        tau = rotor_wrench(model, x[:, layout.rotors])[0, 1:]
        assert np.sign(tau[axis]) == sign, name
        if name != "roll":  # M5/M6 sit ahead of the centre: they also pitch the nose up
            others = [a for a in range(3) if a != axis]
            np.testing.assert_allclose(tau[others], 0.0, atol=1e-9 * model.mass_kg)
        if trans_axis is not None:
            for _ in range(250):  # 0.5 s
                x = rk4_step(model, x, cmd, 0.002, np.zeros(3))
            assert np.sign(x[0, trans_axis]) == trans_sign, name
            assert abs(x[0, trans_axis]) > 1e-3


def test_free_fall(model):
    m = model.without_drag()
    x = initial_state(m)
    cmd = np.zeros((1, m.n_rotors))
    dt, t_end = 0.002, 3.0
    for _ in range(int(round(t_end / dt))):
        x = rk4_step(m, x, cmd, dt, np.zeros(3))
    np.testing.assert_allclose(x[0, 2], 0.5 * G * t_end**2, rtol=1e-10)
    np.testing.assert_allclose(x[0, 5], G * t_end, rtol=1e-10)


def test_energy_and_angular_momentum_conserved_for_60_s(model):
    """No drag, no thrust: E = ½m|v|² + ½ωᵀIω + m·g·h (h = −z) and L_ned = R·I·ω are constant.

    Tolerance: RK4 at 500 Hz drifts by far less than 1e-6 relative over 60 s.
    """
    m = model.without_drag()
    layout = StateLayout(m.n_rotors)
    x = initial_state(m)
    x[0, layout.vel] = (1.0, -2.0, 0.5)
    x[0, layout.omega] = (0.7, -1.3, 2.1)  # tumbling about all three axes
    cmd = np.zeros((1, m.n_rotors))
    inertia = m.inertia_kg_m2

    def energy(x):
        v, w = x[0, layout.vel], x[0, layout.omega]
        return 0.5 * m.mass_kg * v @ v + 0.5 * w @ inertia @ w + m.mass_kg * G * -x[0, 2]

    def momentum(x):
        return quat_to_dcm(x[0, layout.quat]) @ inertia @ x[0, layout.omega]

    e0, l0 = energy(x), momentum(x)
    for _ in range(30000):
        x = rk4_step(m, x, cmd, 0.002, np.zeros(3))
    np.testing.assert_allclose(energy(x), e0, rtol=1e-6)
    np.testing.assert_allclose(momentum(x), l0, rtol=1e-6, atol=1e-9)
    assert abs(np.linalg.norm(x[0, layout.quat]) - 1.0) < 1e-12


def test_ground_sit_takeoff_land_rest(vehicle, model):
    from sitl.simulation import SimConfig, Simulation

    sim = Simulation(vehicle, SimConfig(seed=1))
    idle = np.zeros((1, model.n_rotors))
    for _ in range(500):  # 2 s sitting, motors off
        sim.advance(idle)
    assert sim.on_ground[0] and sim.pos_ned_m[0, 2] == 0.0
    climb = hover_cmd(vehicle, model) * 1.1
    for _ in range(500):  # 2 s of climb
        sim.advance(climb)
    assert sim.pos_ned_m[0, 2] < -2.0 and not sim.on_ground[0]
    descend = hover_cmd(vehicle, model) * 0.97
    for _ in range(5000):  # fall back, land, rest
        sim.advance(descend)
    assert sim.on_ground[0]
    resting = sim.pos_ned_m[0].copy()
    for _ in range(1000):
        sim.advance(descend)
    np.testing.assert_array_equal(sim.pos_ned_m[0], resting)  # no sinking, bouncing or drifting
    assert resting[2] == 0.0
    np.testing.assert_array_equal(sim.vel_ned_m_s[0], 0.0)


def test_a_cg_offset_pitches_and_rolls_as_its_moment_arm_says(vehicle, model):
    """Hover thrust with the CG 2 cm forward and 1 cm right: the thrust's moment about the CG is
    (c_y·u, −c_x·u, 0), so the nose drops and the vehicle rolls right at c·m·g / I."""
    from sitl.dynamics import BodyArrays, step_period

    cmd = hover_cmd(vehicle, model)
    x, layout = state_with_rotors(model, cmd)
    cg = np.array([[0.02, 0.01, 0.0]])
    body = BodyArrays.of(model, 1, cg_offset_frd_m=cg)
    dt = 1e-4
    step_period(model, x, cmd, np.zeros((1, 3)), np.ones((1, model.n_rotors)), dt, 1, False,
                np.zeros(1, bool), np.zeros((1, 3)), body)
    u = model.mass_kg * G
    inertia = np.diag(model.inertia_kg_m2)
    expect = np.array([0.01 * u / inertia[0], -0.02 * u / inertia[1], 0.0])
    np.testing.assert_allclose(x[0, layout.omega] / dt, expect, rtol=1e-3, atol=1e-9)
    # and no offset: no rotation at all
    x0, _ = state_with_rotors(model, cmd)
    step_period(model, x0, cmd, np.zeros((1, 3)), np.ones((1, model.n_rotors)), dt, 1, False,
                np.zeros(1, bool), np.zeros((1, 3)), BodyArrays.of(model, 1))
    np.testing.assert_allclose(x0[0, layout.omega], 0.0, atol=1e-12)


def test_each_vehicles_motor_time_constant_is_its_own(vehicle, model):
    """Two vehicles from stopped rotors under full command, one with a motor lag 1.5 times the other's:
    each rotor reaches 1 − 1/e of ω_max after its own time constant (first-order lag)."""
    from sitl.dynamics import BodyArrays, step_period

    x = np.vstack([initial_state(model)] * 2)
    x[:, 2] = -100.0
    layout = StateLayout(model.n_rotors)
    body = BodyArrays.of(model, 2, motor_tau_scale=np.array([1.0, 1.5]))
    tau = body.motor_tau_s
    assert tau[1] == pytest.approx(1.5 * model.motor_time_constant_s)
    dt, steps = 1e-4, int(round(tau[1] / 1e-4))
    cmd = np.ones((2, model.n_rotors))
    step_period(model, x, cmd, np.zeros((2, 3)), np.ones((2, model.n_rotors)), dt, steps, False,
                np.zeros(2, bool), np.zeros((2, 3)), body)
    t = steps * dt
    for v in range(2):
        expect = model.omega_max_rad_s * (1 - np.exp(-t / tau[v]))
        np.testing.assert_allclose(x[v, layout.rotors], expect, rtol=1e-6)
    assert x[1, layout.rotors][0] == pytest.approx(model.omega_max_rad_s * (1 - np.exp(-1)), rel=1e-6)


def test_a_tilted_touchdown_levels_the_vehicle_and_its_gyro_feels_the_rotation(vehicle, model):
    """The gear stands a vehicle that lands tilted level within the period; the state jumps, so the period's
    levelling rate (sense() adds it to the gyro) is what turns the attitude before touchdown into the level
    one: integrated over the period it gives the jump, and with it an estimator's attitude follows."""
    from mav6.quat import quat_multiply as quat_mul
    from sitl.simulation import SimConfig, Simulation

    sim = Simulation(vehicle, SimConfig(seed=1))
    tilt = np.radians(3.0)  # rolled, heading 40°: q = yaw ⊗ roll
    yaw = np.radians(40.0)
    q_yaw = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    q_roll = np.array([np.cos(tilt / 2), np.sin(tilt / 2), 0.0, 0.0])
    lay = sim.layout
    sim.x[0, lay.pos] = (0.0, 0.0, -0.001)  # just above the ground, sinking
    sim.x[0, lay.vel] = (0.0, 0.0, 0.5)
    sim.x[0, lay.quat] = quat_mul(q_yaw, q_roll)
    sim.on_ground[:] = False
    q_before = sim.q_ned_frd[0].copy()
    sim.advance(np.zeros((1, model.n_rotors)))
    assert sim.on_ground[0]
    q_after = sim.q_ned_frd[0]
    np.testing.assert_allclose(q_after, q_yaw, atol=1e-9)  # level, the heading kept
    rate = sim.level_rate_frd_rad_s[0]
    angle = np.linalg.norm(rate) * sim.period_us * 1e-6
    assert angle == pytest.approx(tilt, rel=0.05)  # the roll the gear took out (the fall itself adds little)
    axis = rate / np.linalg.norm(rate)
    turned = quat_mul(q_before, np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis]))
    np.testing.assert_allclose(turned, q_after, atol=1e-9)
    frame = sim.sense()  # the gyro reads it (noise and bias are far smaller than 13 rad/s)
    assert frame.imu.gyro_frd_rad_s[0] @ axis == pytest.approx(np.linalg.norm(rate), rel=0.01)
    sim.advance(np.zeros((1, model.n_rotors)))  # resting: nothing levelled any more, the gyro back to ω
    np.testing.assert_array_equal(sim.level_rate_frd_rad_s[0], 0.0)
    assert np.linalg.norm(sim.sense().imu.gyro_frd_rad_s[0]) < 0.05
