"""Motor failure detection from the wrench residual (pure math, vectorised over N).

Why a model-based residual and not ESC telemetry
------------------------------------------------
An ESC reports rpm: it sees a motor that stopped, but not a propeller that
lost half its blade while spinning at the commanded speed. Both faults must
be caught (a 50 % loss on one rotor of this Y6 is a 0.39 N·m roll/pitch
offset, six times the torque the paper's nested law may command, so the
vehicle is lost unless the allocator learns it), so the detector compares
what the allocator *asked* the rotors for with what the body *did*:

- predicted wrench: the motor commands through a first-order model of the
  motor lag (``MDL_MOT_TAU``), thrust ``k·ω²`` and the effectiveness matrix
  B of the allocator, ``W_pred = B·f``, averaged over the tick;
- measured wrench: ``u = -m·a_z`` (body specific force from the estimate)
  and ``τ = I·ω̇ + ω × I·ω``, ω̇ by the backward difference of the
  bias-corrected gyro rate over the tick (so both sides describe the same
  interval);
- residual ``r = W_pred − W_meas``, rows weighted by their noise
  (``SIGMA_*``), low-passed (``FD_ACT_TAU``) together with the regressors.

A rotor i that gives only ``h_i = 1 − d_i`` of its thrust (and drag torque,
both scale with ω²·propeller) leaves ``r = d_i·G_i`` with ``G_i = B[:, i]·f_i``.
Coaxial partners share u, τx, τy and differ in the sign of their yaw
torque, so the four rows isolate the pair (τx, τy) and the rotor within it
(τz). Under the single-fault hypothesis the filtered least-squares estimate
per rotor is ``d̂_i = S_gr,i / S_gg,i`` (exponentially forgotten sums of
``G_i·r`` and ``|G_i|²``), and the hypothesis that explains the residual best
(smallest remaining ``S_rr − S_gr,i²/S_gg,i``) names the rotor. A rotor is
declared failed when its d̂ exceeds ``FD_ACT_THR``, its hypothesis explains
at least ``FIT_MIN`` of the residual energy, and both hold for
``FD_ACT_TIME``. From then on its effectiveness ``h = 1 − d̂`` keeps being
estimated against the *nominal* prediction (so reallocation does not bias
it) and drives the allocator; below ``allocation.MIN_EFFECTIVENESS`` the
rotor is latched stopped. One failed rotor per flight is handled (the
single-fault hypothesis); the latch clears on disarm.

The detector runs only while flying with at least ``ACTIVE_THRUST_FRAC`` of
the hover thrust asked: on the ground the contact forces would be read as
a fault.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from autopilot.allocation import MIN_EFFECTIVENESS, N_WRENCH, WRENCH_TX, Allocator
from autopilot.params import ParamDef
from mav6.quat import quat_to_dcm

G_M_S2 = 9.80665

FD_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("FD_ACT_EN", 1, 0, 1, "", "Detect motor failures from the wrench residual (1) or not (0)", "int"),
    ParamDef("FD_ACT_THR", 0.3, 0.05, 0.95, "", "Fraction of a rotor's thrust lost at which it is declared failed"),
    ParamDef("FD_ACT_TIME", 0.008, 0.0, 2.0, "s", "A motor loss must persist this long to be declared"),
    ParamDef("FD_ACT_TAU", 0.004, 0.004, 1.0, "s", "Time constant of the residual filter and least-squares memory"),
    ParamDef("MDL_MOT_TAU", 0.03, 0.0, 1.0, "s", "Motor time constant the failure detector assumes"),
)

# Noise of each measured wrench row, used as weights (1/σ): the specific force is the
# least trusted (airframe drag, a mass error and ground effect all show in it).
# Measured in the reference flight (seeded SITL, FD_ACT_TAU = 8 ms): 0.54 N, 0.0045, 0.0046,
# 0.0083 N·m (yaw is noisier: Izz is larger for the same gyro noise).
SIGMA_THRUST_N = 0.5
SIGMA_TORQUE_N_M = (0.005, 0.005, 0.008)
INFORMED_THRUST_FRAC = 0.05  # of f_max: a rotor asked for less is not estimated
FIT_MIN = 0.8  # share of the residual energy the named rotor must explain
ACTIVE_THRUST_FRAC = 0.5  # of m·g: the detector runs only above this thrust


@dataclass(frozen=True)
class DetectorConfig:
    enabled: bool
    loss_threshold: float
    persist_s: float
    tau_s: float
    motor_tau_s: float
    mass_kg: float
    inertia_kg_m2: np.ndarray  # (3,) diagonal, body FRD

    @staticmethod
    def from_params(p: Mapping[str, float]) -> DetectorConfig:
        return DetectorConfig(bool(p["FD_ACT_EN"]), float(p["FD_ACT_THR"]), float(p["FD_ACT_TIME"]),
                              float(p["FD_ACT_TAU"]), float(p["MDL_MOT_TAU"]), float(p["MDL_MASS"]),
                              np.array([p["MDL_IXX"], p["MDL_IYY"], p["MDL_IZZ"]], dtype=float))


@dataclass(frozen=True)
class MotorHealth:
    """What the detector believes about each rotor after one step."""

    effectiveness: np.ndarray  # (N, n) h in [0, 1] for the allocator (1 healthy, 0 stopped)
    failed: np.ndarray  # (N, n) bool, latched
    newly_failed: np.ndarray  # (N, n) bool, declared at this step
    loss_estimate: np.ndarray  # (N, n) filtered least-squares d̂ per rotor (single-fault hypothesis)

    @staticmethod
    def healthy(n_veh: int, n_rotors: int) -> MotorHealth:
        no = np.zeros((n_veh, n_rotors), dtype=bool)
        return MotorHealth(np.ones((n_veh, n_rotors)), no, no, np.zeros((n_veh, n_rotors)))


class MotorFailureDetector:
    """Residual-based detection and effectiveness estimation for N vehicles (module docstring)."""

    def __init__(self, allocator: Allocator, omega_max_rad_s: float, config: DetectorConfig, n: int) -> None:
        self.n, self.n_rotors = n, allocator.n_rotors
        self.weights = 1.0 / np.array((SIGMA_THRUST_N, *SIGMA_TORQUE_N_M))
        self.configure(allocator, omega_max_rad_s, config)
        self.reset(np.ones(n, dtype=bool))

    def configure(self, allocator: Allocator, omega_max_rad_s: float, config: DetectorConfig) -> None:
        """New model constants (parameters changed); the state is kept."""
        self.B = allocator.B
        # Coaxial partners: rotors with the same (τx, τy) column share a group id.
        key = [tuple(np.round(allocator.B[WRENCH_TX:WRENCH_TX + 2, i], 9)) for i in range(self.n_rotors)]
        self.group = np.array([key.index(k) for k in key])
        self.f_max_n = allocator.f_max_n  # k_i·ω_max², so f_i = f_max_i·(ω_i/ω_max)²
        self.omega_max = float(omega_max_rad_s)
        self.config = config

    def reset(self, mask: np.ndarray) -> None:
        """Forget everything (filters and latched failures) for the vehicles in ``mask``."""
        n, r = self.n, self.n_rotors
        if not hasattr(self, "_rotor_w"):
            self._rotor_w = np.zeros((n, r))  # modelled rotor speed, rad/s
            self._prev_w2 = np.zeros((n, r))  # (ω/ω_max)² of the modelled rotors at the previous step
            self._prev_omega = np.zeros((n, 3))
            self._prev_fz = np.zeros(n)
            self._primed = np.zeros(n, dtype=bool)
            self._r = np.zeros((n, N_WRENCH))
            self._g = np.zeros((n, N_WRENCH, r))
            self._f = np.zeros((n, r))
            self._w_gr = np.zeros((n, r))  # evidence summed over the candidate window
            self._w_gg = np.zeros((n, r))
            self._since_us = np.full(n, -1, dtype=np.int64)
            self._cand = np.full(n, -1)
            self.failed = np.zeros((n, r), dtype=bool)
            self.h = np.ones((n, r))
        m = np.asarray(mask, dtype=bool)
        self._primed[m] = False
        self._r[m] = 0.0
        self._g[m] = 0.0
        self._f[m] = 0.0
        self._w_gr[m] = 0.0
        self._w_gg[m] = 0.0
        self._since_us[m] = -1
        self._cand[m] = -1
        self.failed[m] = False
        self.h[m] = 1.0

    def update(self, time_us: int, q_ned_frd: np.ndarray, accel_ned_m_s2: np.ndarray, omega_frd_rad_s: np.ndarray,
               last_cmd: np.ndarray, dt_s: float, active: np.ndarray) -> MotorHealth:
        """One step.

        Parameters
        ----------
        q_ned_frd, accel_ned_m_s2, omega_frd_rad_s : (N, 4), (N, 3), (N, 3) the estimate at this tick
            (kinematic acceleration, gravity removed; bias-corrected body rate).
        last_cmd : (N, n) motor commands in [0, 1] sent at the previous tick (they acted until now).
        active : (N,) bool, vehicles that are flying (the detector holds its filters elsewhere).
        """
        c = self.config
        # Motor lag model: exact discretisation of ω̇ = (ω_max·c − ω)/τ over the tick.
        a_m = 1.0 if c.motor_tau_s <= 0 else 1.0 - np.exp(-dt_s / c.motor_tau_s)
        self._rotor_w += a_m * (self.omega_max * np.clip(last_cmd, 0.0, 1.0) - self._rotor_w)
        w2 = (self._rotor_w / self.omega_max) ** 2
        f_mid = 0.5 * (w2 + self._prev_w2) * self.f_max_n  # (N, n) rotor thrusts over the tick, N
        self._prev_w2 = w2
        # Measured wrench over the tick.
        r_ned_frd = quat_to_dcm(q_ned_frd)
        spec_frd = np.einsum("vji,vj->vi", r_ned_frd, accel_ned_m_s2 - np.array([0.0, 0.0, G_M_S2]))
        fz = spec_frd[:, 2]
        inertia = c.inertia_kg_m2
        omega = omega_frd_rad_s
        omega_mid = 0.5 * (omega + self._prev_omega)
        tau_meas = inertia * (omega - self._prev_omega) / max(dt_s, 1e-6) \
            + np.cross(omega_mid, inertia * omega_mid)
        u_meas = -c.mass_kg * 0.5 * (fz + self._prev_fz)
        self._prev_omega, self._prev_fz = omega.copy(), fz.copy()
        g = self.B[None, :, :] * f_mid[:, None, :] * self.weights[None, :, None]  # (N, 4, n) per-rotor columns
        pred = np.sum(g, axis=2)
        meas = np.concatenate((u_meas[:, None], tau_meas), axis=1) * self.weights
        r = pred - meas
        run = np.asarray(active, dtype=bool) & self._primed & c.enabled \
            & (np.sum(f_mid, axis=1) > ACTIVE_THRUST_FRAC * c.mass_kg * G_M_S2)
        self._primed |= np.asarray(active, dtype=bool)
        a = 1.0 - np.exp(-dt_s / c.tau_s)
        sel = run[:, None]
        self._r = np.where(sel, self._r + a * (r - self._r), self._r)
        self._g = np.where(sel[:, :, None], self._g + a * (g - self._g), self._g)
        self._f = np.where(sel, self._f + a * (f_mid - self._f), self._f)
        # Least squares per single-fault hypothesis on the filtered residual and regressors.
        s_gr = np.einsum("vki,vk->vi", self._g, self._r)
        s_gg = np.einsum("vki,vki->vi", self._g, self._g)
        s_rr = np.einsum("vk,vk->v", self._r, self._r)
        informed = self._f > INFORMED_THRUST_FRAC * self.f_max_n  # a rotor asked for nothing tells nothing
        d_hat = np.where(informed, s_gr / np.where(informed, s_gg, 1.0), 0.0)
        explained = np.where(informed & (d_hat > 0), s_gr * d_hat, 0.0)  # S_gr²/S_gg
        best = np.argmax(explained, axis=1)
        rows = np.arange(self.n)
        fit = explained[rows, best] / np.maximum(s_rr, 1e-12)
        group = self.group[best]  # the coaxial pair: isolated at once by (τx, τy); the rotor by τz
        none_failed = ~self.failed.any(axis=1)
        cand = run & none_failed & (d_hat[rows, best] > c.loss_threshold) & (fit > FIT_MIN)
        same = cand & (self._cand == group) & (self._since_us >= 0)
        self._since_us = np.where(same, self._since_us, np.where(cand, time_us, -1))
        self._cand = np.where(cand, group, -1)
        # The pair is named by (τx, τy) at once; the rotor within it by the sign of the yaw
        # residual, which is small: its evidence is summed over the whole candidate window.
        self._w_gr = np.where(same[:, None], self._w_gr, 0.0) + np.where(cand[:, None], s_gr, 0.0)
        self._w_gg = np.where(same[:, None], self._w_gg, 0.0) + np.where(cand[:, None], s_gg, 0.0)
        declare = cand & (time_us - self._since_us >= int(round(c.persist_s * 1e6)))
        w_d = self._w_gr / np.maximum(self._w_gg, 1e-12)
        w_explained = np.where((self.group[None, :] == group[:, None]) & (w_d > 0), self._w_gr * w_d, -1.0)
        blamed = np.argmax(w_explained, axis=1)
        newly = np.zeros_like(self.failed)
        newly[rows[declare], blamed[declare]] = True
        self.failed |= newly
        # Effectiveness of the failed rotor, re-estimated while it is informative; stopped is latched.
        update_h = self.failed & informed & run[:, None] & (self.h >= MIN_EFFECTIVENESS)
        self.h = np.where(update_h, np.clip(1.0 - d_hat, 0.0, 1.0), self.h)
        self.h = np.where(self.failed & (self.h < MIN_EFFECTIVENESS), 0.0, self.h)
        return MotorHealth(self.h.copy(), self.failed.copy(), newly, d_hat)


__all__ = ["FD_PARAMS", "DetectorConfig", "MotorFailureDetector", "MotorHealth"]
