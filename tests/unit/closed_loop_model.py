"""An ideal test plant for closed-loop checks of the law and the allocator.

Rigid body, vectorised over N: ``m·v̇ = R·[0, 0, -u] + m·g·e3`` (NED),
``I·ω̇ = τ - ω × I·ω`` (FRD), ``η̇ = W⁻¹(η)·ω`` (ZYX Euler angles), no drag,
no motor lag, no ground, perfect state knowledge. Rotor thrusts come from
the motor commands through the *true* rotor constants, so a law whose model
is wrong on purpose flies a plant that is right. Semi-implicit Euler.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.allocation import WRENCH_TX, WRENCH_U, Allocator
from autopilot.control import (
    CONTROL_PARAMS,
    ControlLaw,
    LawGains,
    PhaseConfig,
    Phases,
    Setpoint,
)
from autopilot.control.law import G_M_S2
from autopilot.messages import EstimatedState
from mav6.quat import dcm_from_euler, quat_from_euler
from mav6.vehicle import VehicleConfig, load_vehicle


def default_params(**changes: float) -> dict[str, float]:
    p = {d.name: float(d.default) for d in CONTROL_PARAMS}
    p.update(changes)
    return p


def euler_rates(euler_rad: np.ndarray, omega_frd_rad_s: np.ndarray) -> np.ndarray:
    """The plant's ZYX kinematics η̇ = W⁻¹(η)·ω, (N, 3) rad/s (written here, apart from the law's)."""
    phi, theta = euler_rad[:, 0], euler_rad[:, 1]
    p, q, r = omega_frd_rad_s[:, 0], omega_frd_rad_s[:, 1], omega_frd_rad_s[:, 2]
    t = q * np.sin(phi) + r * np.cos(phi)
    return np.stack((p + t * np.tan(theta), q * np.cos(phi) - r * np.sin(phi), t / np.cos(theta)), axis=-1)


class RigidBodyPlant:
    """Ideal 6-DOF rigid body with N vehicles; ``mass_kg`` may differ per vehicle."""

    def __init__(self, vehicle: VehicleConfig, n: int, mass_kg: np.ndarray | None = None,
                 ext_acc_ned_m_s2=None) -> None:
        self.n = n
        # a constant external acceleration (a wind's drag, say), NED
        self.ext_acc = np.zeros((n, 3)) if ext_acc_ned_m_s2 is None else np.broadcast_to(
            np.asarray(ext_acc_ned_m_s2, float), (n, 3)).copy()
        self.acc = np.zeros((n, 3))
        self.mass_kg = np.full(n, vehicle.body.mass_kg) if mass_kg is None else np.asarray(mass_kg, float)
        self.inertia = np.diag(vehicle.body.inertia_kg_m2).copy()
        r = vehicle.rotor
        self.true_alloc = Allocator(vehicle.rotors, vehicle.body.arm_length_m, r.thrust_coeff_n_s2,
                                    r.drag_coeff_n_m_s2, r.lower_efficiency, r.omega_max_rad_s)
        self.k_i = vehicle.rotor_thrust_coeffs()
        self.omega_max = r.omega_max_rad_s
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.euler = np.zeros((n, 3))
        self.omega = np.zeros((n, 3))

    def step(self, command: np.ndarray, dt_s: float) -> None:
        f = self.k_i * (self.omega_max * command) ** 2
        w = self.true_alloc.wrench(f)
        u, tau = w[:, WRENCH_U], w[:, WRENCH_TX:]
        body_z_ned = dcm_from_euler(self.euler[:, 0], self.euler[:, 1], self.euler[:, 2])[:, :, 2]
        acc = body_z_ned * (-u / self.mass_kg)[:, None]
        acc[:, 2] += G_M_S2
        acc += self.ext_acc
        self.acc = acc
        self.vel = self.vel + acc * dt_s
        self.pos = self.pos + self.vel * dt_s
        i_om = self.omega * self.inertia
        self.omega = self.omega + (tau - np.cross(self.omega, i_om)) / self.inertia * dt_s
        self.euler = self.euler + euler_rates(self.euler, self.omega) * dt_s

    def estimate(self, time_us: int) -> EstimatedState:
        n = self.n
        ok = np.ones(n, bool)
        return EstimatedState(
            time_us=time_us, pos_ned_m=self.pos, vel_ned_m_s=self.vel,
            q_ned_frd=quat_from_euler(self.euler[:, 0], self.euler[:, 1], self.euler[:, 2]),
            euler_rad=self.euler, omega_frd_rad_s=self.omega, accel_ned_m_s2=self.acc,
            gyro_bias_frd_rad_s=np.zeros((n, 3)), attitude_ok=ok, velocity_ok=ok, position_ok=ok,
            heading_ok=ok,
        )


@dataclass
class FlightRecord:
    arrival_s: np.ndarray  # (N,) time after which the vehicle stays within the radius (nan: never)
    max_tilt_rad: np.ndarray  # (N,)
    phase_start_s: np.ndarray  # (N, 5) first time the phase was ≥ 0..4 (nan: never)
    final_error_m: np.ndarray  # (N,)


def fly(params: dict[str, float], target_ned_m, t_end_s: float, n: int = 1,
        plant_mass_kg: np.ndarray | None = None, rate_hz: float = 250.0,
        radius_m: float = 0.5, yaw_rad=0.0, ext_acc_ned_m_s2=None) -> FlightRecord:
    """Fly from rest at the origin to ``target_ned_m`` at heading ``yaw_rad`` (a number or (n,))
    through phases, law, allocator and the ideal plant, under a constant external acceleration."""
    vehicle = load_vehicle()
    plant = RigidBodyPlant(vehicle, n, plant_mass_kg, ext_acc_ned_m_s2)
    law = ControlLaw(LawGains.from_params(params, vehicle.rotors), n)
    phases = Phases(PhaseConfig.from_params(params), n)
    alloc = Allocator.from_params(vehicle.rotors, params)
    sp = Setpoint(np.tile(np.asarray(target_ned_m, float), (n, 1)), np.zeros((n, 3)),
                  np.broadcast_to(np.asarray(yaw_rad, float), (n,)).copy())
    flying = np.ones(n, bool)
    dt = 1.0 / rate_hz
    steps = int(round(t_end_s * rate_hz))
    last_out = np.zeros(n)
    max_tilt = np.zeros(n)
    start = np.full((n, 5), np.nan)
    thrust_limited = None
    for i in range(steps):
        t = i * dt
        est = plant.estimate(int(t * 1e6))
        phase, masks = phases.update(est, sp, flying)
        out = law.update(est, sp, masks, dt, thrust_limited=thrust_limited)
        res = alloc.allocate(out.thrust_n, out.torque_frd_n_m)
        thrust_limited = res.thrust_limited
        plant.step(res.command, dt)
        start = np.where(np.isnan(start) & (phase[:, None] >= np.arange(5)), t, start)
        err = np.linalg.norm(plant.pos - sp.pos_ned_m, axis=1)
        last_out = np.where(err > radius_m, t + dt, last_out)
        max_tilt = np.maximum(max_tilt, np.max(np.abs(plant.euler[:, :2]), axis=1))
    final = np.linalg.norm(plant.pos - sp.pos_ned_m, axis=1)
    arrival = np.where(final <= radius_m, last_out, np.nan)
    return FlightRecord(arrival, max_tilt, start, final)
