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
