"""The 3P-MAV6 control law (MODEL.md "Control law", paper §IV), vectorised over N.

Conventions: NED inertial, FRD body, ZYX Euler angles (roll φ, pitch θ,
yaw ψ). The law works in the paper's altitude ``h = -z_NED``. Every array
has a leading batch axis N.

Structure
---------
* Altitude (eqs. 33–35): ``u = (m·g + d1) / max(cosθ·cosφ, c_min)``,
  ``d1 = -a_z1·(ḣ - ḣ_d) - a_z2·(h - h_d) + I``, ``|d1| ≤ d1_max``,
  ``u ∈ [0, u_max]``. ``I = -a_zI·∫(h - h_d) dt`` is the integral extension
  (``CTL_AZ_I = 0`` is the paper's PD law); it is clamped to ``±CTL_AZ_I_MAX``
  and frozen (conditional integration) while d1 or u saturate, while the
  allocator reported thrust saturation on the previous step, while the
  altitude loop is off, and while the climb-rate error exceeds
  ``CTL_AZ_I_VZ`` (so it does not wind up during a climb, yet always runs
  at a steady offset).
* Yaw (eqs. 36–37): ``τ̃ψ = -a_ψ1·ψ̇ - a_ψ2·wrap(ψ - ψ_d)``.
* Roll/y (eq. 43) and pitch/x (eq. 47): the nested saturations
  ``τ̃ = -σ1(r + σ2(a + r + σ3(2a + r + v + σ4(r + 3a + 3v + p))))`` with a = angle, r = its
  rate, p = position error / g, v = velocity error / g. Pitch is roll's law fed with ``-e_x``
  (``ẍ = -g·θ`` while ``ÿ = +g·φ``).
* Feedback linearisation (eq. 24): τ̃ is the desired η̈; the body torque is
  ``τ_body = I·(W·τ̃ + Ẇ·η̇) + ω × I·ω`` with ``ω = W(η)·η̇``. This equals
  ``W⁻ᵀ·(J·τ̃ + C·η̇)`` with ``J = Wᵀ·I·W`` (tested).

Time scale (optional extension, ``CTL_TSCALE = λ``, 1 = the paper): the
nested laws run on scaled states ``φ/λ²``, ``φ̇/λ³``, ``ė/λ``, ``e`` and the
output is multiplied by ``λ⁴``; the linearised chain then has its four
poles at ``-λ`` and every closed-loop trajectory is the paper's one run
``λ`` times faster (tilt bound ×λ², speed bound ×λ, angular-acceleration
bound ×λ⁴).

Manual and semi-automatic axes (:class:`AxisOverrides`): a roll/pitch
axis can take an angle setpoint instead of its translational loop; it then
runs the same nested chain with the translational terms dropped and the
angle replaced by the angle error, whose linearisation is the PD
``φ̈ = -4·φ̇ - 6·(φ - φ_d)`` (poles -2 ± 1.41j, ×λ with the time scale). Yaw
can take a rate setpoint (``τ̃ψ = -a_ψ1·(ψ̇ - ψ̇_d)``), and the collective
thrust can be given directly (N, no tilt compensation; the integrator is
frozen there). Orientation stays stabilised in every case.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numba
import numpy as np

from autopilot.messages import EstimatedState
from autopilot.params import ParamDef
from mav6.atmosphere import GRAVITY_M_S2
from mav6.kernel_math import euler_rates, sat, to_heading, wrap_pi
from mav6.records import record
from mav6.vehicle import RotorSpec, thrust_coeffs

__all__ = [
    "G_M_S2",
    "MODEL_PARAMS",
    "LAW_PARAMS",
    "law_stability_reason",
    "Setpoint",
    "LoopMasks",
    "AxisOverrides",
    "LawGains",
    "LawOutput",
    "ControlLaw",
]

G_M_S2 = GRAVITY_M_S2  # standard gravity (MODEL.md), m/s²

# Column order of the stacked horizontal chains: (roll ↔ y, pitch ↔ x).
CHAIN_ROLL_Y = 0
CHAIN_PITCH_X = 1
N_CHAINS = 2
N_SAT_LEVELS = 4

# --- parameters ---------------------------------------------------------------
# The autopilot's own model of the vehicle (defaults = sitl/vehicles/mav6.toml),
# so a test can fly a model that is wrong on purpose.
MODEL_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("MDL_MASS", 1.6, 0.1, 20.0, "kg", "Vehicle mass the law assumes"),
    ParamDef("MDL_IXX", 0.030, 1e-4, 5.0, "kg·m²", "Roll inertia the law assumes (body FRD)"),
    ParamDef("MDL_IYY", 0.030, 1e-4, 5.0, "kg·m²", "Pitch inertia the law assumes (body FRD)"),
    ParamDef("MDL_IZZ", 0.055, 1e-4, 5.0, "kg·m²", "Yaw inertia the law assumes (body FRD)"),
    ParamDef("MDL_ARM", 0.30, 0.05, 2.0, "m", "Centroid-to-pair distance R_arm the allocator assumes"),
    ParamDef("MDL_K", 6.0e-6, 1e-8, 1e-3, "N·s²", "Rotor thrust coefficient k (f = k·ω²)"),
    ParamDef("MDL_B", 9.6e-8, 1e-10, 1e-4, "N·m·s²", "Rotor drag-torque coefficient b (τ = b·ω²)"),
    ParamDef("MDL_ETA", 1.0, 0.1, 1.0, "", "Thrust efficiency of a bottom rotor (k_low = η·k)"),
    ParamDef("MDL_OMEGA_MAX", 1100.0, 10.0, 1e4, "rad/s", "Rotor speed at full motor command"),
)

LAW_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("CTL_AZ1", 4.8, 0.0, 100.0, "N·s/m", "Altitude rate gain a_z1 (paper eq. 34)"),
    ParamDef("CTL_AZ2", 3.6, 0.0, 100.0, "N/m", "Altitude gain a_z2 (paper eq. 34)"),
    ParamDef("CTL_AZ_I", 1.0, 0.0, 50.0, "N/(m·s)", "Altitude integral gain; 0 = the paper's PD law"),
    ParamDef("CTL_AZ_I_MAX", 5.0, 0.0, 100.0, "N", "Bound on the altitude integral term"),
    ParamDef("CTL_AZ_I_VZ", 0.3, 0.0, 10.0, "m/s",
             "Altitude integral runs only while the climb-rate error is below this"),
    ParamDef("CTL_D1_MAX", 8.0, 0.1, 200.0, "N", "Bound on the altitude correction d1"),
    ParamDef("CTL_TILT_CMIN", 0.5, 0.05, 1.0, "", "Lower clamp of cosθ·cosφ in the tilt compensation"),
    ParamDef("CTL_APSI1", 4.0, 0.0, 100.0, "1/s", "Yaw rate gain a_ψ1 (paper eq. 36)"),
    ParamDef("CTL_APSI2", 4.0, 0.0, 100.0, "1/s²", "Yaw angle gain a_ψ2 (paper eq. 36)"),
    ParamDef("CTL_ROLL_SAT1", 2.0, 1e-3, 100.0, "rad/s²", "Roll/y nested saturation level 1 (outer)"),
    ParamDef("CTL_ROLL_SAT2", 1.0, 1e-3, 100.0, "", "Roll/y nested saturation level 2"),
    ParamDef("CTL_ROLL_SAT3", 0.5, 1e-3, 100.0, "", "Roll/y nested saturation level 3"),
    ParamDef("CTL_ROLL_SAT4", 0.25, 1e-3, 100.0, "", "Roll/y nested saturation level 4 (inner)"),
    ParamDef("CTL_PITCH_SAT1", 2.0, 1e-3, 100.0, "rad/s²", "Pitch/x nested saturation level 1 (outer)"),
    ParamDef("CTL_PITCH_SAT2", 1.0, 1e-3, 100.0, "", "Pitch/x nested saturation level 2"),
    ParamDef("CTL_PITCH_SAT3", 0.5, 1e-3, 100.0, "", "Pitch/x nested saturation level 3"),
    ParamDef("CTL_PITCH_SAT4", 0.25, 1e-3, 100.0, "", "Pitch/x nested saturation level 4 (inner)"),
    ParamDef("CTL_HOLD_VEL", 1, 0, 1, "",
             "Before its Table I phase an axis keeps its velocity term (1) or only levels (0: MODEL.md)", "int"),
    ParamDef("CTL_DOB_T", 0.5, 0.0, 10.0, "s",
             "Time constant of the horizontal disturbance-force estimate; 0 = none (the paper's law)"),
    ParamDef("CTL_DOB_TILT", 7.0, 0.0, 30.0, "deg",
             "Largest tilt the disturbance estimate may add (beyond it the wind is too strong to hold)"),
    ParamDef("CTL_DOB_ARM_T", 0.015, 0.0, 10.0, "s",
             "Time constant of the body torque-disturbance estimate, per newton of thrust (a CG offset, a "
             "weak motor); 0 = none (the paper's law)"),
    ParamDef("CTL_DOB_ARM_MAX", 0.05, 0.0, 0.5, "m",
             "Largest torque disturbance per newton of thrust (a CG offset's lever arm) the estimate cancels"),
    ParamDef("CTL_XY_I", 0.0, 0.0, 0.5, "1/s",
             "Integral gain of the x/y position error inside the nested saturation (bounded by σ4); 0 = none"),
    ParamDef("CTL_PAPER", 0, 0, 1, "",
             "1: MODEL.md's law exactly (no altitude or x/y integral, no disturbance estimate, x/y open "
             "before their phases); 0: the robust law (README)", "int"),
    ParamDef("CTL_TSCALE", 1.0, 0.25, 4.0, "rad/s",
             "Time scale λ of the nested laws: poles at -λ; 1 = the paper"),
)


def law_stability_reason(p: Mapping[str, float]) -> str | None:
    """Why these gains would fly an unstable law (None: they would not). A registry check.

    - altitude: ``m·s³ + a_z1·s² + a_z2·s + a_zI`` (PD + integral on the model mass) is
      Hurwitz iff a_z1, a_z2 > 0 and a_z1·a_z2 > m·a_zI (Routh);
    - yaw: ``s² + a_ψ1·s + a_ψ2`` iff both are positive;
    - nested saturations: each level at most half the next outer one (the paper's
      (2, 1, 0.5, 0.25) meet it with equality), the condition of its stability proof;
    - x/y integral: the linearised chain with it, ``s⁵ + 4s⁴ + 6s³ + 4s² + s + k/λ`` in time
      scaled by λ, must keep every root in the left half-plane.
    """
    for name in ("CTL_AZ1", "CTL_AZ2", "CTL_APSI1", "CTL_APSI2"):
        if p[name] <= 0.0:
            return f"{name} must be positive, or its loop has no {'damping' if name[-1] == '1' else 'stiffness'}"
    a_i = 0.0 if p.get("CTL_PAPER", 0) else p["CTL_AZ_I"]
    if p["CTL_AZ1"] * p["CTL_AZ2"] <= p["MDL_MASS"] * a_i:
        return (f"the altitude loop would be unstable: CTL_AZ1·CTL_AZ2 = {p['CTL_AZ1'] * p['CTL_AZ2']:g} must "
                f"exceed MDL_MASS·CTL_AZ_I = {p['MDL_MASS'] * a_i:g}")
    for ax in ("ROLL", "PITCH"):
        for j in range(1, N_SAT_LEVELS):
            outer, inner = p[f"CTL_{ax}_SAT{j}"], p[f"CTL_{ax}_SAT{j + 1}"]
            if inner > 0.5 * outer + 1e-12:
                return (f"CTL_{ax}_SAT{j + 1}={inner:g} must be at most half of CTL_{ax}_SAT{j}={outer:g} "
                        "(the nested saturations' stability condition)")
    k_i = 0.0 if p.get("CTL_PAPER", 0) else p["CTL_XY_I"]
    if k_i > 0.0:
        worst = float(np.max(np.roots([1.0, 4.0, 6.0, 4.0, 1.0, k_i / p["CTL_TSCALE"]]).real))
        if worst >= 0.0:
            return f"CTL_XY_I={k_i:g} makes the x/y chains unstable (a pole at {worst:+.3f}·λ rad/s)"
    return None


# --- messages -----------------------------------------------------------------
@record
class Setpoint:
    """Position/yaw setpoint of the law, NED.

    ``vel_ned_m_s`` is the setpoint's own velocity (feed-forward, 0 for a fixed
    point); the law regulates ``e = x - x_d`` and ``ė = ẋ - ẋ_d``.
    """

    pos_ned_m: np.ndarray  # (N, 3)
    vel_ned_m_s: np.ndarray  # (N, 3)
    yaw_rad: np.ndarray  # (N,)


@dataclass(frozen=True)
class LoopMasks:
    """Which loops are closed (from :mod:`autopilot.control.phases`).

    ``alt`` False: no thrust and no torque (not flying). ``yaw`` False: yaw
    rate damping only (heading error dropped). ``lateral[:, CHAIN_ROLL_Y]`` /
    ``lateral[:, CHAIN_PITCH_X]`` False: the y / x terms are dropped and the
    roll / pitch axis only holds its angle at zero.
    """

    alt: np.ndarray  # (N,) bool
    yaw: np.ndarray  # (N,) bool
    lateral: np.ndarray  # (N, 2) bool, columns (roll↔y, pitch↔x)

    @staticmethod
    def all_on(n: int) -> LoopMasks:
        return LoopMasks(np.ones(n, bool), np.ones(n, bool), np.ones((n, N_CHAINS), bool))


@dataclass(frozen=True)
class AxisOverrides:
    """Per-axis manual/semi-automatic commands (see the module docstring).

    Where a ``*_on`` flag is False the automatic law of that axis applies.
    """

    tilt_sp_rad: np.ndarray  # (N, 2) commanded (roll, pitch), rad
    tilt_on: np.ndarray  # (N, 2) bool
    yaw_rate_sp_rad_s: np.ndarray  # (N,) commanded ψ̇, rad/s
    yaw_rate_on: np.ndarray  # (N,) bool
    thrust_n: np.ndarray  # (N,) commanded collective thrust, N
    thrust_on: np.ndarray  # (N,) bool


@record
class LawOutput:
    """One step of the law."""

    thrust_n: np.ndarray  # (N,) collective thrust u along body -z, N
    torque_frd_n_m: np.ndarray  # (N, 3) body torque, FRD
    tau_tilde: np.ndarray  # (N, 3) desired Euler accelerations (φ̈, θ̈, ψ̈), rad/s²
    d1_n: np.ndarray  # (N,) altitude correction after its bound, N
    alt_int_n: np.ndarray  # (N,) integral part of d1, N
    d1_limited: np.ndarray  # (N,) bool: d1 hit ±d1_max
    thrust_clamped: np.ndarray  # (N,) bool: u hit 0 or u_max
    chain_saturated: np.ndarray  # (N, 2) bool: outer σ1 of the (roll, pitch) chain saturated
    dist_ned_m_s2: np.ndarray  # (N, 2) estimated horizontal disturbance acceleration (north, east)
    xy_int_ned_m_s: np.ndarray  # (N, 2) the x/y integral state ∫e dt (north, east), m·s
    dist_limited: np.ndarray  # (N,) bool: the disturbance needs more tilt than CTL_DOB_TILT gives
    dist_arm_frd_m: np.ndarray  # (N, 3) estimated body torque disturbance per newton of thrust (cancelled)


@dataclass(frozen=True)
class LawGains:
    """Gains and model constants of the law (build with :meth:`from_params`)."""

    mass_kg: float
    inertia_diag_kg_m2: np.ndarray  # (3,) Ixx, Iyy, Izz (body FRD)
    thrust_max_n: float  # u_max: all rotors at omega_max
    az1_n_s_m: float
    az2_n_m: float
    az_i_n_m_s: float
    az_i_max_n: float
    az_i_vz_m_s: float
    d1_max_n: float
    tilt_cos_min: float
    apsi1_1_s: float
    apsi2_1_s2: float
    sat_levels: np.ndarray  # (2, 4) rows (roll, pitch), columns σ1..σ4
    time_scale: float  # λ, rad/s
    hold_velocity: bool = False  # CTL_HOLD_VEL: velocity term kept before an axis's phase
    dob_time_s: float = 0.0  # CTL_DOB_T: disturbance-estimate low-pass time constant, 0 = off
    dob_tilt_max_rad: float = 0.0  # CTL_DOB_TILT: bound on the tilt the estimate adds
    xy_i_1_s: float = 0.0  # CTL_XY_I: x/y integral gain inside σ4
    dob_arm_time_s: float = 0.0  # CTL_DOB_ARM_T: torque-disturbance estimate's time constant, 0 = off
    dob_arm_max_m: float = 0.0  # CTL_DOB_ARM_MAX: its bound per body axis, N·m per N

    @staticmethod
    def from_params(params: Mapping[str, float], rotors: tuple[RotorSpec, ...]) -> LawGains:
        """Gains from a parameter mapping (a ParamRegistry or a dict of every
        name in :data:`MODEL_PARAMS` + :data:`LAW_PARAMS`) and the rotor table
        (which gives u_max)."""
        k_i = thrust_coeffs(rotors, params["MDL_K"], params["MDL_ETA"])
        levels = np.array([[params[f"CTL_{ax}_SAT{j + 1}"] for j in range(N_SAT_LEVELS)]
                           for ax in ("ROLL", "PITCH")])
        levels.setflags(write=False)
        inertia = np.array([params["MDL_IXX"], params["MDL_IYY"], params["MDL_IZZ"]])
        inertia.setflags(write=False)
        paper = bool(params["CTL_PAPER"])  # MODEL.md's law: every robustness extension off
        return LawGains(
            mass_kg=float(params["MDL_MASS"]),
            inertia_diag_kg_m2=inertia,
            thrust_max_n=float(np.sum(k_i) * params["MDL_OMEGA_MAX"] ** 2),
            az1_n_s_m=float(params["CTL_AZ1"]),
            az2_n_m=float(params["CTL_AZ2"]),
            az_i_n_m_s=0.0 if paper else float(params["CTL_AZ_I"]),
            az_i_max_n=float(params["CTL_AZ_I_MAX"]),
            az_i_vz_m_s=float(params["CTL_AZ_I_VZ"]),
            d1_max_n=float(params["CTL_D1_MAX"]),
            tilt_cos_min=float(params["CTL_TILT_CMIN"]),
            apsi1_1_s=float(params["CTL_APSI1"]),
            apsi2_1_s2=float(params["CTL_APSI2"]),
            sat_levels=levels,
            time_scale=float(params["CTL_TSCALE"]),
            hold_velocity=False if paper else bool(params["CTL_HOLD_VEL"]),
            dob_time_s=0.0 if paper else float(params["CTL_DOB_T"]),
            dob_tilt_max_rad=math.radians(params["CTL_DOB_TILT"]),
            xy_i_1_s=0.0 if paper else float(params["CTL_XY_I"]),
            dob_arm_time_s=0.0 if paper else float(params["CTL_DOB_ARM_T"]),
            dob_arm_max_m=float(params["CTL_DOB_ARM_MAX"]),
        )


# --- the law ------------------------------------------------------------------
class ControlLaw:
    """The control law with its one piece of state: the altitude integral.

    Call :meth:`update` once per control step. Constant matrices are built
    in :meth:`set_gains` (call it when a parameter changes).
    """

    def __init__(self, gains: LawGains, n: int) -> None:
        self.n = n
        self.alt_int_n = np.zeros(n)  # (N,) integral part of d1, N
        self.dist_ned_m_s2 = np.zeros((n, 2))  # (N, 2) horizontal disturbance estimate, NED
        self.xy_int_ned_m_s = np.zeros((n, 2))  # (N, 2) ∫(x - x_d, y - y_d) dt, NED
        # the torque-disturbance estimate and what it compares: the last tick's body rate, and the thrust
        # and torque applied after it (the core sets applied_torque_frd_n_m when it adds its own damping)
        self.dist_arm_frd_m = np.zeros((n, 3))
        self.prev_omega_frd_rad_s = np.full((n, 3), np.nan)  # NaN: no previous tick (estimate not started)
        self.applied_torque_frd_n_m = np.zeros((n, 3))
        self.prev_thrust_n = np.zeros(n)
        self.set_gains(gains)

    def set_gains(self, gains: LawGains) -> None:
        self.gains = gains
        lam = gains.time_scale
        self._mg = gains.mass_kg * G_M_S2
        self._ang_scale = 1.0 / lam**2
        self._rate_scale = 1.0 / lam**3
        self._out_scale = lam**4
        # (3, 2) projections of NED errors onto the chains' p = (e_y, -e_x)/g
        # and v = (ė_y, -ė_x)/(λ·g) (eqs. 43, 47, time-scaled).
        proj = np.zeros((3, N_CHAINS))
        proj[1, CHAIN_ROLL_Y] = 1.0 / G_M_S2
        proj[0, CHAIN_PITCH_X] = -1.0 / G_M_S2
        self._pos_proj = proj
        self._vel_proj = proj / lam
        self._levels = np.ascontiguousarray(gains.sat_levels.T, dtype=np.float64)  # (4, 2): row j = σ_{j+1}
        self._int_gain = gains.az_i_n_m_s
        self._inertia = np.ascontiguousarray(gains.inertia_diag_kg_m2, dtype=np.float64)
        k = np.empty(K_COLUMNS)
        k[K_MG], k[K_D1_MAX], k[K_TILT_CMIN], k[K_U_MAX] = self._mg, gains.d1_max_n, gains.tilt_cos_min, \
            gains.thrust_max_n
        k[K_AZ1], k[K_AZ2], k[K_APSI1], k[K_APSI2] = gains.az1_n_s_m, gains.az2_n_m, gains.apsi1_1_s, gains.apsi2_1_s2
        k[K_ANG_SCALE], k[K_RATE_SCALE], k[K_OUT_SCALE] = self._ang_scale, self._rate_scale, self._out_scale
        k[K_POS_PROJ], k[K_VEL_PROJ] = proj[1, CHAIN_ROLL_Y], self._vel_proj[1, CHAIN_ROLL_Y]
        assert proj[0, CHAIN_PITCH_X] == -k[K_POS_PROJ] and self._vel_proj[0, CHAIN_PITCH_X] == -k[K_VEL_PROJ]
        k[K_INT_GAIN], k[K_AZ_I_VZ], k[K_AZ_I_MAX] = gains.az_i_n_m_s, gains.az_i_vz_m_s, gains.az_i_max_n
        k[K_HOLD_VEL] = 1.0 if gains.hold_velocity else 0.0
        k[K_DOB_T], k[K_DOB_TILT], k[K_XY_I] = gains.dob_time_s, gains.dob_tilt_max_rad, gains.xy_i_1_s
        k[K_DOB_ARM_T], k[K_DOB_ARM_MAX] = gains.dob_arm_time_s, gains.dob_arm_max_m
        self._k = k
        n = self.n
        self._no_vehicle = np.zeros(n, bool)
        self._no_overrides = AxisOverrides(np.zeros((n, N_CHAINS)), np.zeros((n, N_CHAINS), bool), np.zeros(n),
                                           np.zeros(n, bool), np.zeros(n), np.zeros(n, bool))

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Zero the integrals and the disturbance estimate where ``mask`` (N,) is True (all if None)."""
        # new arrays: outputs already handed out keep their values
        if mask is None:
            mask = np.ones(self.n, dtype=bool)
        self.alt_int_n = np.where(mask, 0.0, self.alt_int_n)
        self.dist_ned_m_s2 = np.where(mask[:, None], 0.0, self.dist_ned_m_s2)
        self.xy_int_ned_m_s = np.where(mask[:, None], 0.0, self.xy_int_ned_m_s)
        self.dist_arm_frd_m = np.where(mask[:, None], 0.0, self.dist_arm_frd_m)

    def update(self, est: EstimatedState, sp: Setpoint, masks: LoopMasks, dt_s: float,
               thrust_limited: np.ndarray | None = None,
               overrides: AxisOverrides | None = None) -> LawOutput:
        """One step of the law.

        Parameters
        ----------
        est : EstimatedState
            Uses pos_ned_m, vel_ned_m_s (N, 3), euler_rad, omega_frd_rad_s (N, 3).
        sp : Setpoint
        masks : LoopMasks
            Loops closed (from the phases).
        dt_s : float
            Step of the integral term, s.
        thrust_limited : (N,) bool, optional
            The allocator's ``thrust_limited`` of the previous step: freezes
            the altitude integral (anti-windup).
        overrides : AxisOverrides, optional
            Manual/semi-automatic axes.
        """
        ov = overrides if overrides is not None else self._no_overrides
        out = self.new_output()
        _law_kernel(_f64(est.euler_rad), _f64(est.omega_frd_rad_s), _f64(est.pos_ned_m), _f64(est.vel_ned_m_s),
                    _f64(est.accel_ned_m_s2), _f64(self.dist_ned_m_s2), _f64(self.xy_int_ned_m_s),
                    _f64(sp.pos_ned_m), _f64(sp.vel_ned_m_s), _f64(sp.yaw_rad), _bool(masks.alt), _bool(masks.yaw),
                    _bool(masks.lateral), _f64(self.alt_int_n),
                    _bool(thrust_limited) if thrust_limited is not None else self._no_vehicle,
                    _f64(ov.tilt_sp_rad), _bool(ov.tilt_on), _f64(ov.yaw_rate_sp_rad_s), _bool(ov.yaw_rate_on),
                    _f64(ov.thrust_n), _bool(ov.thrust_on), overrides is not None, self._k, self._levels,
                    self._inertia, dt_s, out.thrust_n, out.torque_frd_n_m, out.tau_tilde, out.d1_n,
                    out.alt_int_n, out.d1_limited, out.thrust_clamped, out.chain_saturated, out.dist_ned_m_s2,
                    out.xy_int_ned_m_s, out.dist_limited, _f64(self.dist_arm_frd_m),
                    _f64(self.prev_omega_frd_rad_s), _f64(self.applied_torque_frd_n_m), _f64(self.prev_thrust_n),
                    out.dist_arm_frd_m)
        self.commit(out, est.omega_frd_rad_s)
        return out

    def new_output(self) -> LawOutput:
        """A LawOutput of new (unfilled) arrays, for the kernel to write (``FlightCore`` calls it too)."""
        n = self.n
        return LawOutput(thrust_n=np.empty(n), torque_frd_n_m=np.empty((n, 3)), tau_tilde=np.empty((n, 3)),
                         d1_n=np.empty(n), alt_int_n=np.empty(n), d1_limited=np.empty(n, bool),
                         thrust_clamped=np.empty(n, bool), chain_saturated=np.empty((n, N_CHAINS), bool),
                         dist_ned_m_s2=np.empty((n, 2)), xy_int_ned_m_s=np.empty((n, 2)),
                         dist_limited=np.empty(n, bool), dist_arm_frd_m=np.empty((n, 3)))

    def commit(self, out: LawOutput, omega_frd_rad_s: np.ndarray) -> None:
        """The law's state after a step that wrote ``out``: its integrals and estimates, and what the
        next step's torque-disturbance estimate compares (this tick's body rate, thrust and torque)."""
        if self._int_gain > 0.0:
            self.alt_int_n = out.alt_int_n
        self.dist_ned_m_s2 = out.dist_ned_m_s2
        self.xy_int_ned_m_s = out.xy_int_ned_m_s
        self.dist_arm_frd_m = out.dist_arm_frd_m
        self.prev_omega_frd_rad_s = _f64(omega_frd_rad_s).copy()
        self.applied_torque_frd_n_m = out.torque_frd_n_m  # the core replaces it when it adds damping
        self.prev_thrust_n = out.thrust_n


def _f64(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (no copy when it already is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


def _bool(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.bool_)


# Columns of ControlLaw._k, the law's scalars packed for the kernel.
(K_MG, K_D1_MAX, K_TILT_CMIN, K_U_MAX, K_AZ1, K_AZ2, K_APSI1, K_APSI2, K_ANG_SCALE, K_RATE_SCALE, K_OUT_SCALE,
 K_POS_PROJ, K_VEL_PROJ, K_INT_GAIN, K_AZ_I_VZ, K_AZ_I_MAX, K_HOLD_VEL, K_DOB_T, K_DOB_TILT, K_XY_I,
 K_DOB_ARM_T, K_DOB_ARM_MAX, K_COLUMNS) = range(23)


@numba.njit(cache=True)
def _law_kernel(eul, omega, pos, vel, accel, dist_in, xyi_in, sp_pos, sp_vel, sp_yaw, m_alt, m_yaw, m_lat, alt_int,
                thrust_limited, tilt_sp, tilt_on, yaw_rate_sp, yaw_rate_on, thrust_sp, thrust_on, use_overrides, k,
                levels, inertia, dt_s, u_out, torque_out, tau_out, d1_out, alt_int_out, d1_lim_out, clamped_out,
                sat_out, dist_out, xyi_out, dist_lim_out, arm_in, prev_omega, applied_torque, prev_u, arm_out):
    """The law of :meth:`ControlLaw.update` for each of the N vehicles."""
    i_x, i_y, i_z = inertia[0], inertia[1], inertia[2]
    for v in range(eul.shape[0]):
        sph, sth = math.sin(eul[v, 0]), math.sin(eul[v, 1])
        cph, cth = math.cos(eul[v, 0]), math.cos(eul[v, 1])
        sps, cps = math.sin(eul[v, 2]), math.cos(eul[v, 2])
        p, q, r = omega[v, 0], omega[v, 1], omega[v, 2]
        phid, thetad, psid = euler_rates(p, q, r, sph, cph, sth, cth)  # η̇ = W⁻¹·ω
        e_x, e_y, ez = pos[v, 0] - sp_pos[v, 0], pos[v, 1] - sp_pos[v, 1], pos[v, 2] - sp_pos[v, 2]
        ev_x, ev_y, evz = vel[v, 0] - sp_vel[v, 0], vel[v, 1] - sp_vel[v, 1], vel[v, 2] - sp_vel[v, 2]
        # heading frame (MODEL.md): [e_f, e_r] = Rz(ψ)ᵀ·[e_x, e_y]; at ψ = 0 exactly e_x, e_y
        e_f, e_r = to_heading(e_x, e_y, cps, sps)
        ev_f, ev_r = to_heading(ev_x, ev_y, cps, sps)

        # altitude (h = -z): d1 = -a_z1·ė_h - a_z2·e_h + I, with e_h = -e_z
        d1_raw = k[K_AZ1] * evz + k[K_AZ2] * ez + alt_int[v]
        d1 = sat(d1_raw, k[K_D1_MAX])
        u_raw = (k[K_MG] + d1) / max(cph * cth, k[K_TILT_CMIN])
        u = min(max(u_raw, 0.0), k[K_U_MAX])
        d1_limited = d1 != d1_raw
        clamped = u != u_raw

        # yaw PD, heading error wrapped to (-π, π]
        yaw_err = wrap_pi(eul[v, 2] - sp_yaw[v])
        t_psi = -k[K_APSI1] * psid - k[K_APSI2] * (yaw_err * m_yaw[v])

        # horizontal disturbance (MODEL.md "robust defaults"): the accelerometer's body x/y specific
        # force is everything but thrust (wind drag, a wrong model); low-passed, in NED
        dn, de = dist_in[v, 0], dist_in[v, 1]
        if k[K_DOB_T] > 0.0 and m_alt[v]:
            s0, s1, s2 = accel[v, 0], accel[v, 1], accel[v, 2] - G_M_S2  # specific force, NED
            r00, r10, r20 = cth * cps, cth * sps, -sth  # R's first two columns (ZYX)
            r01, r11, r21 = sph * sth * cps - cph * sps, sph * sth * sps + cph * cps, sph * cth
            fx, fy = r00 * s0 + r10 * s1 + r20 * s2, r01 * s0 + r11 * s1 + r21 * s2  # body x, y
            a = dt_s / (k[K_DOB_T] + dt_s)
            dn += a * ((r00 * fx + r01 * fy) - dn)
            de += a * ((r10 * fx + r11 * fy) - de)
        dist_out[v, 0], dist_out[v, 1] = dn, de
        # the tilt that cancels it: ẍ_f = -g·θ + d_f, ÿ_r = g·φ + d_r (heading frame)
        d_f, d_r = to_heading(dn, de, cps, sps)
        eq_p, eq_r = d_f / G_M_S2, -d_r / G_M_S2
        eq_norm = math.sqrt(eq_p * eq_p + eq_r * eq_r)
        dist_lim_out[v] = eq_norm > k[K_DOB_TILT]
        if eq_norm > k[K_DOB_TILT]:
            eq_p, eq_r = eq_p * (k[K_DOB_TILT] / eq_norm), eq_r * (k[K_DOB_TILT] / eq_norm)

        lat_r, lat_p = m_lat[v, CHAIN_ROLL_Y], m_lat[v, CHAIN_PITCH_X]
        man_r, man_p = False, False
        if use_overrides:
            man_r, man_p = tilt_on[v, CHAIN_ROLL_Y], tilt_on[v, CHAIN_PITCH_X]
            if yaw_rate_on[v]:
                t_psi = -k[K_APSI1] * (psid - yaw_rate_sp[v])
            if thrust_on[v]:
                u = thrust_sp[v]
        # a manual axis flies the pilot's angle; an automatic one the angle that cancels the disturbance
        ang_r = eul[v, 0] - (tilt_sp[v, CHAIN_ROLL_Y] if man_r else eq_r)
        ang_p = eul[v, 1] - (tilt_sp[v, CHAIN_PITCH_X] if man_p else eq_p)
        lat_r, lat_p = lat_r and not man_r, lat_p and not man_p
        # x/y integral inside σ4, in NED so that it keeps its direction while the heading turns
        i_f, i_r = to_heading(xyi_in[v, 0], xyi_in[v, 1], cps, sps)
        ki = k[K_XY_I]
        # roll/y and pitch/x nested chains: p = (e_r, -e_f)/g, v = (ė_r, -ė_f)/(λ·g)
        hold = k[K_HOLD_VEL] != 0.0
        di_f, di_r = 0.0, 0.0
        for c in range(N_CHAINS):
            if c == CHAIN_ROLL_Y:
                a, rs, on, manual = ang_r * k[K_ANG_SCALE], phid * k[K_RATE_SCALE], lat_r, man_r
                pg, vg, ig = e_r * k[K_POS_PROJ], ev_r * k[K_VEL_PROJ], i_r * (ki * k[K_POS_PROJ])
            else:
                a, rs, on, manual = ang_p * k[K_ANG_SCALE], thetad * k[K_RATE_SCALE], lat_p, man_p
                pg, vg, ig = e_f * -k[K_POS_PROJ], ev_f * -k[K_VEL_PROJ], i_f * (ki * -k[K_POS_PROJ])
            ig = sat(ig, levels[3, c])  # anti-windup: the integral never asks more than σ4
            # before its phase an axis drops its translational terms; with CTL_HOLD_VEL it keeps
            # the velocity term (it damps drift, e.g. in wind) and drops only the position error
            vg = vg * (on or (hold and not manual))
            inner4 = rs + 3.0 * (a + vg) + (pg + ig) * on
            s4 = sat(inner4, levels[3, c])
            s3 = sat(2.0 * a + rs + vg + s4, levels[2, c])
            inner = rs + sat(a + rs + s3, levels[1, c])
            chain = sat(inner, levels[0, c])
            tau_out[v, c] = chain * -k[K_OUT_SCALE]
            sat_out[v, c] = chain != inner
            # conditional integration: only in the axis's phase, near the target (the position
            # term alone inside σ4: |e| < g·σ4, 2.5 m with the paper's levels) and σ4 not saturated
            if ki > 0.0 and on and s4 == inner4 and abs(pg) < levels[3, c]:
                if c == CHAIN_ROLL_Y:
                    di_r = e_r * dt_s
                else:
                    di_f = e_f * dt_s
        tau_out[v, N_CHAINS] = t_psi
        xyi_out[v, 0] = xyi_in[v, 0] + (cps * di_f - sps * di_r)
        xyi_out[v, 1] = xyi_in[v, 1] + (sps * di_f + cps * di_r)

        # body torque: ω̇ = W·τ̃ + Ẇ·η̇, written with ω = W·η̇ to share terms; then I·ω̇ + ω × I·ω
        t_phi, t_theta = tau_out[v, 0], tau_out[v, 1]
        thpsi = thetad * psid
        tq0 = i_x * (t_phi - sth * t_psi - cth * thpsi) + (i_z - i_y) * (q * r)
        tq1 = i_y * (cph * t_theta + sph * (cth * t_psi - sth * thpsi) + phid * r) + (i_x - i_z) * (r * p)
        tq2 = i_z * (cph * (cth * t_psi - sth * thpsi) - sph * t_theta - phid * q) + (i_y - i_x) * (p * q)

        # altitude integral, conditional integration (anti-windup)
        ai = alt_int[v]
        if k[K_INT_GAIN] > 0.0:
            run = m_alt[v] and not (d1_limited or clamped) and abs(evz) < k[K_AZ_I_VZ] and not thrust_limited[v]
            if use_overrides:
                run = run and not thrust_on[v]
            ai = sat(alt_int[v] + (k[K_INT_GAIN] * dt_s) * ez * run, k[K_AZ_I_MAX])
        alt_int_out[v] = ai

        # torque disturbance (robust law): the body's angular acceleration the gyro shows, less the one
        # the last applied torque explains (I·ω̇ = τ − ω × I·ω), as a torque per newton of the thrust
        # that acted (a lever arm: a CG offset's torque grows with the thrust, so the estimate holds
        # through a climb), low-passed and cancelled. Without it a constant torque (a CG offset, a weak
        # motor) is balanced by the nested chains alone, which can do so only with a standing angle
        # error; a few millimetres of CG offset then need more than σ3 and the vehicle runs away.
        for j in range(3):
            arm_out[v, j] = arm_in[v, j]
        if k[K_DOB_ARM_T] > 0.0 and m_alt[v] and prev_omega[v, 0] == prev_omega[v, 0] \
                and prev_u[v] > 0.2 * k[K_MG]:
            a = dt_s / (k[K_DOB_ARM_T] + dt_s)
            wp, wq, wr = prev_omega[v, 0], prev_omega[v, 1], prev_omega[v, 2]
            res0 = i_x * ((p - wp) / dt_s) - (applied_torque[v, 0] - (i_z - i_y) * (wq * wr))
            res1 = i_y * ((q - wq) / dt_s) - (applied_torque[v, 1] - (i_x - i_z) * (wr * wp))
            res2 = i_z * ((r - wr) / dt_s) - (applied_torque[v, 2] - (i_y - i_x) * (wp * wq))
            lim = k[K_DOB_ARM_MAX]
            arm_out[v, 0] = sat(arm_in[v, 0] + a * (res0 / prev_u[v] - arm_in[v, 0]), lim)
            arm_out[v, 1] = sat(arm_in[v, 1] + a * (res1 / prev_u[v] - arm_in[v, 1]), lim)
            arm_out[v, 2] = sat(arm_in[v, 2] + a * (res2 / prev_u[v] - arm_in[v, 2]), lim)
        if k[K_DOB_ARM_T] > 0.0:
            tq0 -= arm_out[v, 0] * u
            tq1 -= arm_out[v, 1] * u
            tq2 -= arm_out[v, 2] * u

        if not m_alt[v]:
            u, tq0, tq1, tq2 = u * 0.0, tq0 * 0.0, tq1 * 0.0, tq2 * 0.0
            for j in range(3):
                arm_out[v, j] = 0.0
        u_out[v] = u
        torque_out[v, 0], torque_out[v, 1], torque_out[v, 2] = tq0, tq1, tq2
        d1_out[v] = d1
        d1_lim_out[v] = d1_limited
        clamped_out[v] = clamped
