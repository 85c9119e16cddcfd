"""Rigid-body dynamics of a multirotor, vectorised over N vehicles.

State (per vehicle, NED inertial / FRD body, SI units), packed into one
array ``x`` of shape (N, 13 + n_rotors); :class:`StateLayout` names the
slices so nothing indexes by magic number:

- ``pos_ned_m`` (3), ``vel_ned_m_s`` (3), ``q_ned_frd`` (4, [w, x, y, z]),
  ``omega_frd_rad_s`` (3), ``rotor_omega_rad_s`` (n_rotors).

Equations (MODEL.md "Rigid body", "Rotors"):

- m·v̇ = R·(F_rotors + F_drag) + m·g·e3, F_rotors = (0, 0, −Σ k_i·ω_i²) in FRD,
  F_drag = −D_lin ⊙ (Rᵀ·(v − wind)) in FRD;
- I·ω̇ = τ − ω × I·ω − D_ang ⊙ ω, τ from the rotor table (arm × thrust, and
  −spin_i·b·ω_i² about z: a CW rotor pushes the body CCW);
- q̇ = ½·q ⊗ (0, ω);  ω̇_i = (ω_max·c_i − ω_i)/τ_m (first-order motor lag).

Rotor gyroscopic and blade-flapping effects are not modelled: for coaxial
counter-rotating pairs the rotor angular momenta nearly cancel.

Integrator: classical fixed-step RK4 with the motor commands held over the
step (zero-order hold, as an ESC latches its input). RK4 is 4th order and,
at the default 500 Hz, stable with a wide margin for the fastest mode (the
30 ms motor lag: |λ·dt| = 0.07). The quaternion is renormalised after each
step.

Speed: the kernels are compiled with numba (``cache=True``, so only the
first run of a checkout compiles). Written as loops over the N vehicles,
the one definition serves the flight process (N = 1, a few µs per step,
where numpy's per-call overhead would cost ~0.5 ms) and a batch of
thousands.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numba
import numpy as np

from mav6.atmosphere import GRAVITY_M_S2
from mav6.kernel_math import quat_mul, quat_to_dcm, quat_yaw
from mav6.vehicle import VehicleConfig

POS, VEL, QUAT, OMEGA, ROTORS = 0, 3, 6, 10, 13  # start offsets of the packed state's fields


@dataclass(frozen=True)
class StateLayout:
    n_rotors: int

    pos = slice(POS, POS + 3)
    vel = slice(VEL, VEL + 3)
    quat = slice(QUAT, QUAT + 4)
    omega = slice(OMEGA, OMEGA + 3)

    @property
    def rotors(self) -> slice:
        return slice(ROTORS, ROTORS + self.n_rotors)

    @property
    def size(self) -> int:
        return ROTORS + self.n_rotors


@dataclass(frozen=True)
class RigidBodyModel:
    """Constant matrices of one airframe, built from its vehicle file."""

    mass_kg: float
    inertia_kg_m2: np.ndarray  # (3, 3)
    inertia_inv: np.ndarray  # (3, 3)
    # wrench_per_omega2[j, i]: contribution of ω_i² to (u, τx, τy, τz)[j]
    wrench_per_omega2: np.ndarray  # (4, n)
    omega_max_rad_s: float
    motor_time_constant_s: float
    drag_linear_n_s_m: np.ndarray  # (3,) FRD
    drag_angular_n_m_s_rad: np.ndarray  # (3,) FRD
    gravity_m_s2: float = GRAVITY_M_S2

    @property
    def n_rotors(self) -> int:
        return self.wrench_per_omega2.shape[1]

    @classmethod
    def from_vehicle(cls, v: VehicleConfig) -> RigidBodyModel:
        pos = v.rotor_positions_frd_m()
        k_i = v.rotor_thrust_coeffs()
        b = v.rotor.drag_coeff_n_m_s2
        # Thrust along body −z at r = (x, y, z): τ = r × (0, 0, −f) = (−y·f, x·f, 0).
        wrench = np.ascontiguousarray(np.stack(
            (k_i, -pos[:, 1] * k_i, pos[:, 0] * k_i, -v.rotor_spins() * b), axis=0))
        inertia = np.array(v.body.inertia_kg_m2, dtype=float)
        return cls(
            mass_kg=v.body.mass_kg,
            inertia_kg_m2=inertia,
            inertia_inv=np.linalg.inv(inertia),
            wrench_per_omega2=wrench,
            omega_max_rad_s=v.rotor.omega_max_rad_s,
            motor_time_constant_s=v.rotor.motor_time_constant_s,
            drag_linear_n_s_m=np.array(v.body.drag_linear_n_s_m, dtype=float),
            drag_angular_n_m_s_rad=np.array(v.body.drag_angular_n_m_s_rad, dtype=float),
        )

    def without_drag(self) -> RigidBodyModel:
        """The same airframe with no aerodynamic drag (for conservation checks)."""
        return replace(self, drag_linear_n_s_m=np.zeros(3), drag_angular_n_m_s_rad=np.zeros(3))

    def kernel_args(self) -> tuple:
        return (self.mass_kg, self.inertia_kg_m2, self.inertia_inv, self.wrench_per_omega2,
                self.omega_max_rad_s, self.motor_time_constant_s, self.drag_linear_n_s_m,
                self.drag_angular_n_m_s_rad, self.gravity_m_s2)


@dataclass(frozen=True)
class BodyArrays:
    """What a batch may disperse per vehicle: mass (N,), inertia (N, 3, 3), the motors' time constant (N,)
    and the centre of gravity's offset from the airframe's reference point (N, 3), FRD metres.

    A CG offset c moves every rotor's arm to r − c: a thrust f at r then gives the torque
    (c_y·f − r_y·f, r_x·f − c_x·f, 0), i.e. the nominal torque plus (c_y, −c_x, 0)·u for the total
    thrust u (c_z adds nothing: the thrust is along z). The inertia stays the airframe's about the
    CG (a parallel-axis term of m·|c|² is ~1 % for a centimetre offset)."""

    mass_kg: np.ndarray
    inertia_kg_m2: np.ndarray
    inertia_inv: np.ndarray
    motor_tau_s: np.ndarray
    cg_offset_frd_m: np.ndarray

    @classmethod
    def of(cls, model: RigidBodyModel, n: int, mass_scale=None, inertia_scale=None, motor_tau_scale=None,
           cg_offset_frd_m=None) -> BodyArrays:
        ms = np.ones(n) if mass_scale is None else np.asarray(mass_scale, dtype=float)
        js = np.ones(n) if inertia_scale is None else np.asarray(inertia_scale, dtype=float)
        ts = np.ones(n) if motor_tau_scale is None else np.asarray(motor_tau_scale, dtype=float)
        cg = np.zeros((n, 3)) if cg_offset_frd_m is None else np.asarray(cg_offset_frd_m, dtype=float)
        inertia = model.inertia_kg_m2[None, :, :] * js[:, None, None]
        return cls(model.mass_kg * ms, np.ascontiguousarray(inertia), np.ascontiguousarray(np.linalg.inv(inertia)),
                   np.ascontiguousarray(model.motor_time_constant_s * ts), np.ascontiguousarray(cg.reshape(n, 3)))


def initial_state(model: RigidBodyModel, n: int = 1) -> np.ndarray:
    """N vehicles at rest at the NED origin, level, facing north, rotors stopped."""
    x = np.zeros((n, StateLayout(model.n_rotors).size))
    x[:, QUAT] = 1.0
    return x


def rotor_wrench(model: RigidBodyModel, rotor_omega_rad_s: np.ndarray,
                 thrust_scale: np.ndarray | None = None) -> np.ndarray:
    """(N, 4) body wrench (u [N], τx, τy, τz [N·m]) of rotor speeds (N, n).

    ``thrust_scale`` (N, n) multiplies each rotor's thrust and torque (1 =
    healthy, 0 = a stopped motor), for fault injection.
    """
    w2 = rotor_omega_rad_s * rotor_omega_rad_s
    if thrust_scale is not None:
        w2 = w2 * thrust_scale
    return w2 @ model.wrench_per_omega2.T


# --- compiled kernels ----------------------------------------------------------

@numba.njit(cache=True, fastmath=False, inline="always")
def _derivative_one(x, cmd, wind, tscale, mass, inertia, inertia_inv, wrench, omega_max, tau_m,
                    drag_lin, drag_ang, g, cg_x, cg_y, out):
    """dx/dt of one vehicle's packed state ``x`` into ``out`` (``cg_x``, ``cg_y``: the CG's offset, FRD m)."""
    n_rot = wrench.shape[1]
    u = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    for i in range(n_rot):
        w = x[ROTORS + i]
        w2 = w * w * tscale[i]
        u += wrench[0, i] * w2
        tx += wrench[1, i] * w2
        ty += wrench[2, i] * w2
        tz += wrench[3, i] * w2
        if tau_m > 0.0:
            out[ROTORS + i] = (omega_max * cmd[i] - w) / tau_m
        else:
            out[ROTORS + i] = 0.0
    if cg_x != 0.0 or cg_y != 0.0:  # the arms are measured from the CG (BodyArrays)
        tx += cg_y * u
        ty -= cg_x * u
    qw, qx, qy, qz = x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3]
    # R (body → NED) of the unit quaternion
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_dcm(qw, qx, qy, qz)
    vax = x[VEL] - wind[0]
    vay = x[VEL + 1] - wind[1]
    vaz = x[VEL + 2] - wind[2]
    # air velocity in FRD (Rᵀ·v_air), drag force in FRD, plus thrust
    fb0 = -drag_lin[0] * (r00 * vax + r10 * vay + r20 * vaz)
    fb1 = -drag_lin[1] * (r01 * vax + r11 * vay + r21 * vaz)
    fb2 = -drag_lin[2] * (r02 * vax + r12 * vay + r22 * vaz) - u
    out[POS] = x[VEL]
    out[POS + 1] = x[VEL + 1]
    out[POS + 2] = x[VEL + 2]
    out[VEL] = (r00 * fb0 + r01 * fb1 + r02 * fb2) / mass
    out[VEL + 1] = (r10 * fb0 + r11 * fb1 + r12 * fb2) / mass
    out[VEL + 2] = (r20 * fb0 + r21 * fb1 + r22 * fb2) / mass + g
    p, q, r = x[OMEGA], x[OMEGA + 1], x[OMEGA + 2]
    dw, dx, dy, dz = quat_mul(qw, qx, qy, qz, 0.0, p, q, r)  # q̇ = ½·q ⊗ (0, ω)
    out[QUAT] = 0.5 * dw
    out[QUAT + 1] = 0.5 * dx
    out[QUAT + 2] = 0.5 * dy
    out[QUAT + 3] = 0.5 * dz
    # I·ω̇ = τ − ω × (I·ω) − D_ang·ω
    ip = inertia[0, 0] * p + inertia[0, 1] * q + inertia[0, 2] * r
    iq = inertia[1, 0] * p + inertia[1, 1] * q + inertia[1, 2] * r
    ir = inertia[2, 0] * p + inertia[2, 1] * q + inertia[2, 2] * r
    m0 = tx - (q * ir - r * iq) - drag_ang[0] * p
    m1 = ty - (r * ip - p * ir) - drag_ang[1] * q
    m2 = tz - (p * iq - q * ip) - drag_ang[2] * r
    out[OMEGA] = inertia_inv[0, 0] * m0 + inertia_inv[0, 1] * m1 + inertia_inv[0, 2] * m2
    out[OMEGA + 1] = inertia_inv[1, 0] * m0 + inertia_inv[1, 1] * m1 + inertia_inv[1, 2] * m2
    out[OMEGA + 2] = inertia_inv[2, 0] * m0 + inertia_inv[2, 1] * m1 + inertia_inv[2, 2] * m2
    return u


@numba.njit(cache=True, inline="always")
def _ground_one(x, thrust, weight):
    """Contact constraint at z_NED = 0 (see :func:`step_period`). Returns True if resting."""
    if x[POS + 2] < 0.0:
        return False
    x[POS + 2] = 0.0
    if x[VEL + 2] > 0.0:
        x[VEL + 2] = 0.0
    if thrust > weight:
        return False
    for j in range(3):
        x[VEL + j] = 0.0
        x[OMEGA + j] = 0.0
    # level the attitude, keep the heading
    qw, qx, qy, qz = x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3]
    yaw = quat_yaw(qw, qx, qy, qz)
    x[QUAT] = np.cos(0.5 * yaw)
    x[QUAT + 1] = 0.0
    x[QUAT + 2] = 0.0
    x[QUAT + 3] = np.sin(0.5 * yaw)
    return True


@numba.njit(cache=True)
def _step_period(x, cmd, wind, tscale, dt, substeps, ground, on_ground, accel_out, level_out,
                 masses, inertias, inertia_invs, wrench, omega_max, taus, cgs, drag_lin, drag_ang, g):
    n, s = x.shape
    levelled = False
    ks = np.empty((4, s))  # the RK4 stages' derivatives k1..k4
    tmp = np.empty(s)
    n_rot = wrench.shape[1]
    for v in range(n):
        xv = x[v]
        mass = masses[v]  # per-vehicle body: a batch disperses mass and inertia
        inertia = inertias[v]
        inertia_inv = inertia_invs[v]
        tau_m = taus[v]
        cg_x, cg_y = cgs[v, 0], cgs[v, 1]
        weight = mass * g
        if tau_m <= 0.0:
            for i in range(n_rot):
                xv[ROTORS + i] = omega_max * cmd[v, i]
        v0n, v0e, v0d = xv[VEL], xv[VEL + 1], xv[VEL + 2]
        cmd_v, wind_v, tscale_v = cmd[v], wind[v], tscale[v]
        if not ground:
            on_ground[v] = False
        level_out[v, 0] = level_out[v, 1] = level_out[v, 2] = 0.0
        period = dt * substeps
        for _ in range(substeps):
            x_before = xv[POS]
            y_before = xv[POS + 1]
            # The four stages as a loop round ONE inlined copy of the derivative (four copies compiled
            # 2 s slower from a cold cache, for no speed): stage i reads x + h_i·k_i-1.
            for stage in range(4):
                _derivative_one(xv if stage == 0 else tmp, cmd_v, wind_v, tscale_v, mass, inertia, inertia_inv,
                                wrench, omega_max, tau_m, drag_lin, drag_ang, g, cg_x, cg_y, ks[stage])
                if stage < 3:
                    h = dt if stage == 2 else 0.5 * dt
                    for j in range(s):
                        tmp[j] = xv[j] + h * ks[stage, j]
            for j in range(s):
                xv[j] += (dt / 6.0) * (ks[0, j] + 2.0 * ks[1, j] + 2.0 * ks[2, j] + ks[3, j])
            qn = np.sqrt(xv[QUAT] ** 2 + xv[QUAT + 1] ** 2 + xv[QUAT + 2] ** 2 + xv[QUAT + 3] ** 2)
            for j in range(4):
                xv[QUAT + j] /= qn
            if ground:
                thrust = 0.0
                for i in range(n_rot):
                    thrust += wrench[0, i] * xv[ROTORS + i] * xv[ROTORS + i] * tscale[v, i]
                was_resting = on_ground[v]
                qw, qx, qy, qz = xv[QUAT], xv[QUAT + 1], xv[QUAT + 2], xv[QUAT + 3]
                on_ground[v] = _ground_one(xv, thrust, weight)
                if on_ground[v] and was_resting:  # static friction: a resting vehicle does not creep
                    xv[POS] = x_before
                    xv[POS + 1] = y_before
                elif on_ground[v]:  # touchdown: the gear stood it level, a rotation its gyro feels
                    # body-frame rotation q_before⁻¹ ⊗ q_level as a rotation vector, spread over the period
                    dw, dx, dy, dz = quat_mul(qw, -qx, -qy, -qz, xv[QUAT], xv[QUAT + 1], xv[QUAT + 2], xv[QUAT + 3])
                    if dw < 0.0:
                        dw, dx, dy, dz = -dw, -dx, -dy, -dz
                    sin_half = np.sqrt(dx * dx + dy * dy + dz * dz)
                    if sin_half > 0.0:
                        k_rot = 2.0 * np.arctan2(sin_half, dw) / sin_half / period
                        level_out[v, 0] += k_rot * dx
                        level_out[v, 1] += k_rot * dy
                        level_out[v, 2] += k_rot * dz
                        levelled = True
        # The period's mean kinematic acceleration, Δv/T, is what the IMU reports (an IMU
        # integrates delta-velocity): it holds the ground's impulse at touchdown too, so the
        # estimator sees the vehicle stop. (The end-of-period derivative would miss it.)
        accel_out[v, 0] = (xv[VEL] - v0n) / period
        accel_out[v, 1] = (xv[VEL + 1] - v0e) / period
        accel_out[v, 2] = (xv[VEL + 2] - v0d) / period
    return levelled


def derivative(model: RigidBodyModel, x: np.ndarray, motor_cmd: np.ndarray, wind_ned_m_s: np.ndarray,
               thrust_scale: np.ndarray | None = None) -> np.ndarray:
    """dx/dt of the packed state (N, S) under motor commands (N, n) in [0, 1]."""
    n = x.shape[0]
    ts = np.ones((n, model.n_rotors)) if thrust_scale is None else np.asarray(thrust_scale, dtype=float)
    wind = np.broadcast_to(np.asarray(wind_ned_m_s, dtype=float), (n, 3))
    out = np.empty_like(x)
    for v in range(n):
        _derivative_one(x[v], np.asarray(motor_cmd[v], dtype=float), np.ascontiguousarray(wind[v]), ts[v],
                        *model.kernel_args(), 0.0, 0.0, out[v])
    return out


def step_period(model: RigidBodyModel, x: np.ndarray, motor_cmd: np.ndarray, wind_ned_m_s: np.ndarray,
                thrust_scale: np.ndarray, dt_s: float, substeps: int, ground: bool,
                on_ground: np.ndarray, accel_ned_m_s2: np.ndarray, body: BodyArrays | None = None,
                level_rate_frd_rad_s: np.ndarray | None = None) -> bool:
    """Advance ``x`` (N, S) in place by ``substeps`` RK4 steps of ``dt_s``.

    With ``ground``, the contact constraint at z_NED = 0 (home level) is
    applied after each step: a vehicle at or below the ground that is not
    lifting off (rotor thrust at most its weight) rests there, with no
    velocity or rotation and a level attitude that keeps its heading (the
    landing gear stands it upright; friction holds it); one that pushes with
    more than its weight leaves freely. A constraint rather than a stiff
    spring, so the integrator needs no small step for it and the vehicle
    neither sinks, bounces nor drifts. ``on_ground`` (N,) and the period's
    mean kinematic acceleration ``accel_ned_m_s2`` (N, 3, Δv over the period; zero when
    resting) are written in place.

    The levelling at touchdown is a rotation the vehicle really makes (on its gear, within the
    period), though the state jumps: ``level_rate_frd_rad_s`` (N, 3), when given, receives it as the
    body rate that turns the attitude before touchdown into the level one over the period, which the
    gyro adds to ω (an IMU integrates delta-angles). Without it the estimator keeps the tilt it
    landed with (~2° in a 6 m/s wind), and gravity seen through that tilt drifts its horizontal
    velocity by ~0.3 m/s² while the vehicle stands still. Returns True when a vehicle was levelled.
    """
    b = body if body is not None else BodyArrays.of(model, x.shape[0])
    (_m, _i, _ii, wrench, omega_max, _tau, drag_lin, drag_ang, g) = model.kernel_args()
    level = level_rate_frd_rad_s if level_rate_frd_rad_s is not None else np.empty((x.shape[0], 3))
    return _step_period(x, motor_cmd, wind_ned_m_s, thrust_scale, dt_s, substeps, ground, on_ground,
                        accel_ned_m_s2, level, b.mass_kg, b.inertia_kg_m2, b.inertia_inv, wrench, omega_max,
                        b.motor_tau_s, b.cg_offset_frd_m, drag_lin, drag_ang, g)


def rk4_step(model: RigidBodyModel, x: np.ndarray, motor_cmd: np.ndarray, dt_s: float,
             wind_ned_m_s: np.ndarray, thrust_scale: np.ndarray | None = None, ground: bool = False) -> np.ndarray:
    """One RK4 step of ``dt_s`` on a copy of ``x``; returns the new state."""
    n = x.shape[0]
    x_new = np.array(x, dtype=float, copy=True)
    ts = np.ones((n, model.n_rotors)) if thrust_scale is None else np.ascontiguousarray(thrust_scale, dtype=float)
    wind = np.ascontiguousarray(np.broadcast_to(np.asarray(wind_ned_m_s, dtype=float), (n, 3)))
    step_period(model, x_new, np.ascontiguousarray(motor_cmd, dtype=float), wind, ts, dt_s, 1, ground,
                np.zeros(n, dtype=bool), np.zeros((n, 3)))
    return x_new
