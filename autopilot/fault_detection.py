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

The per-tick math is one compiled (numba) kernel, ``_detector_kernel``, with
a loop over the N vehicles (at N = 1 the numpy version spent ~220 µs a tick
in call overhead); tests/unit/test_fault_detection_speed.py checks it on seeded synthetic flights
(the right motor declared FD_ACT_TIME after a loss, never in a healthy flight).

The detector runs only while flying with at least ``ACTIVE_THRUST_FRAC`` of
the hover thrust asked: on the ground the contact forces would be read as
a fault.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numba
import numpy as np

from autopilot.allocation import MIN_EFFECTIVENESS, N_WRENCH, WRENCH_TX, Allocator
from autopilot.params import ParamDef
from mav6.atmosphere import GRAVITY_M_S2 as G_M_S2  # standard gravity, m/s²
from mav6.kernel_math import quat_to_dcm
from mav6.records import record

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


@record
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
        # Kernel constants: B, and the informed threshold over f_max.
        self._b = np.ascontiguousarray(self.B, dtype=np.float64)
        self._informed_n = np.ascontiguousarray(np.vstack((INFORMED_THRUST_FRAC * self.f_max_n, self.f_max_n)))
        self.group = np.ascontiguousarray(self.group, dtype=np.int64)
        k = np.zeros(K_COLUMNS)
        k[K_OMEGA_MAX], k[K_MASS] = self.omega_max, config.mass_kg
        k[K_IXX], k[K_IYY], k[K_IZZ] = config.inertia_kg_m2
        k[K_ACTIVE_N] = ACTIVE_THRUST_FRAC * config.mass_kg * G_M_S2
        k[K_LOSS_THR], k[K_ENABLED] = config.loss_threshold, float(config.enabled)
        k[K_PERSIST_US] = int(round(config.persist_s * 1e6))
        self._k = k
        self._prepared: tuple = (None, None, None)  # the (dt, config, _k) prepare() last made its scalars for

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
        k = self.prepare(dt_s)
        newly = np.zeros((self.n, self.n_rotors), dtype=np.bool_)
        d_hat = np.empty((self.n, self.n_rotors))
        _detector_kernel(
            int(time_us), _f64(q_ned_frd), _f64(accel_ned_m_s2), _f64(omega_frd_rad_s), _f64(last_cmd),
            np.ascontiguousarray(active, dtype=np.bool_), k, self._b, self.weights, self._informed_n, self.group,
            self._rotor_w, self._prev_w2, self._prev_omega, self._prev_fz, self._primed, self._r, self._g,
            self._f, self._w_gr, self._w_gg, self._since_us, self._cand, self.failed, self.h, newly, d_hat)
        return self.health(newly, d_hat)

    def prepare(self, dt_s: float) -> np.ndarray:
        """The kernel's scalars for a step of ``dt_s`` (``FlightCore`` calls the kernel itself)."""
        c = self.config
        k = self._k
        if dt_s == self._prepared[0] and c is self._prepared[1] and k is self._prepared[2]:
            return k  # (made for this dt already: the same dt every tick, two exp() less)
        self._prepared = (dt_s, c, k)
        # Motor lag model: exact discretisation of ω̇ = (ω_max·c − ω)/τ over the tick.
        k[K_A_MOTOR] = 1.0 if c.motor_tau_s <= 0 else 1.0 - math.exp(-dt_s / c.motor_tau_s)
        k[K_A_FILTER] = 1.0 - math.exp(-dt_s / c.tau_s)
        k[K_DT] = max(dt_s, 1e-6)
        return k

    def health(self, newly: np.ndarray, d_hat: np.ndarray) -> MotorHealth:
        """What a step that declared ``newly`` and estimated ``d_hat`` tells (copies of the latched state)."""
        return MotorHealth(self.h.copy(), self.failed.copy(), newly, d_hat)


def _f64(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (no copy when it already is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


# Columns of MotorFailureDetector._k, the detector's scalars packed for the kernel.
(K_A_MOTOR, K_A_FILTER, K_DT, K_OMEGA_MAX, K_MASS, K_IXX, K_IYY, K_IZZ, K_ACTIVE_N, K_LOSS_THR,
 K_ENABLED, K_PERSIST_US, K_COLUMNS) = range(13)


@numba.njit(cache=True)
def _detector_kernel(time_us, q, accel, omega, last_cmd, active, k, b, weights, informed_n, group,
                     rotor_w, prev_w2, prev_omega, prev_fz, primed, r_f, g_f, f_f, w_gr, w_gg, since_us, cand_grp,
                     failed, h, newly, d_hat):
    """:meth:`MotorFailureDetector.update` for each of the N vehicles (the numpy code's expressions,
    in its order); the state arrays are updated in place, ``newly`` and ``d_hat`` are outputs."""
    n_rot = rotor_w.shape[1]
    n_w = b.shape[0]
    a_m, a, dt = k[K_A_MOTOR], k[K_A_FILTER], k[K_DT]
    w_max, mass = k[K_OMEGA_MAX], k[K_MASS]
    i_x, i_y, i_z = k[K_IXX], k[K_IYY], k[K_IZZ]
    enabled = k[K_ENABLED] != 0.0
    persist_us = np.int64(k[K_PERSIST_US])
    f_mid = np.empty(n_rot)
    g = np.empty((n_w, n_rot))
    r = np.empty(n_w)
    meas = np.empty(n_w)
    s_gr = np.empty(n_rot)
    s_gg = np.empty(n_rot)
    for v in range(rotor_w.shape[0]):
        f_sum = 0.0
        for i in range(n_rot):
            rotor_w[v, i] += a_m * (w_max * min(max(last_cmd[v, i], 0.0), 1.0) - rotor_w[v, i])
            w2 = (rotor_w[v, i] / w_max) ** 2
            f_mid[i] = 0.5 * (w2 + prev_w2[v, i]) * informed_n[1, i]
            prev_w2[v, i] = w2
            f_sum += f_mid[i]
        # measured wrench: specific force along body z (third column of R(q)), I·ω̇ + ω × I·ω
        _, _, r02, _, _, r12, _, _, r22 = quat_to_dcm(q[v, 0], q[v, 1], q[v, 2], q[v, 3])
        fz = r02 * accel[v, 0] + r12 * accel[v, 1] + r22 * (accel[v, 2] - G_M_S2)
        p, qq, rr = omega[v, 0], omega[v, 1], omega[v, 2]
        pm, qm, rm = 0.5 * (p + prev_omega[v, 0]), 0.5 * (qq + prev_omega[v, 1]), 0.5 * (rr + prev_omega[v, 2])
        jx, jy, jz = i_x * pm, i_y * qm, i_z * rm
        meas[0] = -mass * 0.5 * (fz + prev_fz[v])
        meas[1] = i_x * (p - prev_omega[v, 0]) / dt + (qm * jz - rm * jy)
        meas[2] = i_y * (qq - prev_omega[v, 1]) / dt + (rm * jx - pm * jz)
        meas[3] = i_z * (rr - prev_omega[v, 2]) / dt + (pm * jy - qm * jx)
        prev_omega[v, 0], prev_omega[v, 1], prev_omega[v, 2] = p, qq, rr
        prev_fz[v] = fz
        for j in range(n_w):
            pred = 0.0
            for i in range(n_rot):
                g[j, i] = b[j, i] * f_mid[i] * weights[j]
                pred += g[j, i]
            r[j] = pred - meas[j] * weights[j]
        run = active[v] and primed[v] and enabled and f_sum > k[K_ACTIVE_N]
        primed[v] = primed[v] or active[v]
        if run:
            for j in range(n_w):
                r_f[v, j] += a * (r[j] - r_f[v, j])
                for i in range(n_rot):
                    g_f[v, j, i] += a * (g[j, i] - g_f[v, j, i])
            for i in range(n_rot):
                f_f[v, i] += a * (f_mid[i] - f_f[v, i])
        # least squares per single-fault hypothesis on the filtered residual and regressors
        s_rr = 0.0
        for j in range(n_w):
            s_rr += r_f[v, j] * r_f[v, j]
        best, best_expl = 0, -np.inf
        for i in range(n_rot):
            sgr, sgg = 0.0, 0.0
            for j in range(n_w):
                sgr += g_f[v, j, i] * r_f[v, j]
                sgg += g_f[v, j, i] * g_f[v, j, i]
            s_gr[i], s_gg[i] = sgr, sgg
            informed = f_f[v, i] > informed_n[0, i]
            d = sgr / sgg if informed else 0.0
            d_hat[v, i] = d
            expl = sgr * d if informed and d > 0 else 0.0
            if expl > best_expl:
                best, best_expl = i, expl
        fit = best_expl / max(s_rr, 1e-12)
        grp = group[best]
        none_failed = True
        for i in range(n_rot):
            if failed[v, i]:
                none_failed = False
        cand = run and none_failed and d_hat[v, best] > k[K_LOSS_THR] and fit > FIT_MIN
        same = cand and cand_grp[v] == grp and since_us[v] >= 0
        if not same:
            since_us[v] = time_us if cand else -1
        cand_grp[v] = grp if cand else -1
        # the rotor within the pair: evidence summed over the whole candidate window
        blamed, blamed_expl = 0, -np.inf
        for i in range(n_rot):
            wgr = (w_gr[v, i] if same else 0.0) + (s_gr[i] if cand else 0.0)
            wgg = (w_gg[v, i] if same else 0.0) + (s_gg[i] if cand else 0.0)
            w_gr[v, i], w_gg[v, i] = wgr, wgg
            w_d = wgr / max(wgg, 1e-12)
            w_expl = wgr * w_d if group[i] == grp and w_d > 0 else -1.0
            if w_expl > blamed_expl:
                blamed, blamed_expl = i, w_expl
        if cand and time_us - since_us[v] >= persist_us:
            newly[v, blamed] = True
            failed[v, blamed] = True
        # effectiveness of the failed rotor, re-estimated while it is informative; stopped is latched
        for i in range(n_rot):
            if failed[v, i] and run and f_f[v, i] > informed_n[0, i] and h[v, i] >= MIN_EFFECTIVENESS:
                h[v, i] = min(max(1.0 - d_hat[v, i], 0.0), 1.0)
            if failed[v, i] and h[v, i] < MIN_EFFECTIVENESS:
                h[v, i] = 0.0


__all__ = ["FD_PARAMS", "DetectorConfig", "MotorFailureDetector", "MotorHealth"]
