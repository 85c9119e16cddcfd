"""The compiled motor-failure detector agrees with the numpy code it replaced.

``ReferenceDetector`` below is the numpy code of autopilot/fault_detection.py before the numba
kernel, kept verbatim (apart from its name). Both run on the same seeded synthetic flights (N = 1
and N = 4, a few seconds at 250 Hz): hover-like estimates with noise, motor commands that follow
a wandering wrench through the allocator, a rotor that loses half or all of its thrust part-way
(its effect shows in the measured body rate and specific force), take-off and landing thresholds
crossed, and a disarm that resets part of the batch. Every output and every filter state is
compared. The kernel evaluates the same IEEE expressions in the same order except the sums inside
``einsum`` and ``exp`` from libm, so agreement is to rounding (relative ≤ 1e-9); booleans, the
candidate bookkeeping and the declared failures must be equal.
"""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.allocation import MIN_EFFECTIVENESS, N_WRENCH, WRENCH_TX, Allocator
from autopilot.fault_detection import (
    ACTIVE_THRUST_FRAC,
    FIT_MIN,
    G_M_S2,
    INFORMED_THRUST_FRAC,
    SIGMA_THRUST_N,
    SIGMA_TORQUE_N_M,
    DetectorConfig,
    MotorFailureDetector,
    MotorHealth,
)
from autopilot.registry import build_registry
from mav6.quat import quat_from_euler, quat_to_dcm
from mav6.vehicle import load_vehicle

RTOL = 1e-9
DT_S = 0.004
VEHICLE = load_vehicle()


class ReferenceDetector:
    """autopilot/fault_detection.py's MotorFailureDetector before the numba kernel, verbatim."""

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



def _params() -> dict[str, float]:
    return build_registry().values()


def _setup(n: int):
    params = _params()
    alloc = Allocator.from_params(VEHICLE.rotors, params)
    cfg = DetectorConfig.from_params(params)
    w_max = float(params["MDL_OMEGA_MAX"])
    return alloc, cfg, w_max, MotorFailureDetector(alloc, w_max, cfg, n), ReferenceDetector(alloc, w_max, cfg, n)


def _close(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype == bool or np.issubdtype(a.dtype, np.integer):
        np.testing.assert_array_equal(a, b, err_msg=what)
    else:
        scale = max(float(np.max(np.abs(b), initial=0.0)), 1e-300)
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * 1e-3 * scale, err_msg=what)


def _flight(n: int, motor: int, thrust: float, seed: int, ticks: int = 1000):
    """Seeded closed-ish loop: the allocator turns a wandering wrench into commands; the
    'measured' body rate and specific force follow what the rotors (one of them weakened from
    tick 300 on) deliver, plus noise. Yields the detector inputs per tick."""
    alloc, cfg, w_max, new, ref = _setup(n)
    rng = np.random.default_rng(seed)
    inertia = cfg.inertia_kg_m2
    omega = np.zeros((n, 3))
    eul = np.zeros((n, 3))
    cmd = np.zeros((n, alloc.n_rotors))
    rotor_w = np.zeros((n, alloc.n_rotors))
    for t in range(ticks):
        time_us = 1_000_000 + t * int(DT_S * 1e6)
        climb = min(1.0, t / 100.0)  # spin-up: crosses ACTIVE_THRUST_FRAC
        hover = cfg.mass_kg * G_M_S2 * (0.3 + 0.75 * climb)
        thrust_n = hover + 0.5 * rng.standard_normal(n)
        torque = 0.01 * rng.standard_normal((n, 3)) - inertia * 5.0 * omega
        h = np.ones((n, alloc.n_rotors))
        health_h = new.h if t > 0 else h
        res = alloc.allocate(thrust_n, torque, effectiveness=health_h.copy())
        eff = np.ones((n, alloc.n_rotors))
        if t >= 300:
            eff[:, motor] = thrust
        rotor_w += (1.0 - np.exp(-DT_S / 0.03)) * (w_max * cmd - rotor_w)
        f_del = (rotor_w / w_max) ** 2 * alloc.f_max_n * eff
        w = f_del @ alloc.B.T
        domega = (w[:, 1:] - np.cross(omega, inertia * omega)) / inertia
        omega = omega + DT_S * domega + 1e-3 * rng.standard_normal((n, 3))
        eul = eul + DT_S * omega
        q = quat_from_euler(eul[:, 0], eul[:, 1], eul[:, 2])
        spec_frd = np.zeros((n, 3))
        spec_frd[:, 2] = -w[:, 0] / cfg.mass_kg + 0.2 * rng.standard_normal(n)
        accel_ned = np.einsum("vij,vj->vi", quat_to_dcm(q), spec_frd) + np.array([0.0, 0.0, G_M_S2])
        flying = np.full(n, t > 20)
        armed = np.ones(n, dtype=bool)
        if t == 800 and n > 1:
            armed[1] = False
        yield time_us, q, accel_ned, omega, cmd.copy(), flying, armed, new, ref
        cmd = res.command.copy()


STATE = ("_rotor_w", "_prev_w2", "_prev_omega", "_prev_fz", "_primed", "_r", "_g", "_f", "_w_gr", "_w_gg",
         "_since_us", "_cand", "failed", "h")


@pytest.mark.parametrize("n", [1, 4])
@pytest.mark.parametrize("motor, thrust", [(0, 0.0), (3, 0.5), (4, 0.5), (1, 1.0)])
def test_kernel_matches_the_numpy_detector(n, motor, thrust):
    declared = np.zeros(n, dtype=bool)
    for step in _flight(n, motor, thrust, seed=11 + 7 * motor + n):
        time_us, q, accel, omega, cmd, flying, armed, new, ref = step
        if (~armed).any():
            new.reset(~armed)
            ref.reset(~armed)
        a = new.update(time_us, q, accel, omega, cmd, DT_S, flying)
        b = ref.update(time_us, q, accel, omega, cmd, DT_S, flying)
        assert isinstance(a, MotorHealth)
        for name in ("effectiveness", "failed", "newly_failed", "loss_estimate"):
            _close(getattr(a, name), getattr(b, name), f"{name} at {time_us}")
        for name in STATE:
            _close(getattr(new, name), getattr(ref, name), f"{name} at {time_us}")
        declared |= a.newly_failed.any(axis=1)
    if thrust < 1.0:  # the fault was found (so the comparison covered the declaration and the h estimate)
        assert declared[0] and new.failed[0, motor]
        assert new.h[0, motor] == pytest.approx(thrust, abs=0.1)
    else:
        assert not new.failed.any()


@pytest.mark.parametrize("n", [1, 4])
def test_allocator_fast_path_matches_the_general_path(n):
    """The compiled unsaturated fast path of Allocator.allocate gives the numpy path's result (the
    code that runs when ``_allocate_fast`` declines, unchanged), on seeded wrenches that are in
    range, saturated, with weak or unavailable rotors, with and without the optional arguments."""
    alloc = Allocator.from_params(VEHICLE.rotors, _params())
    general = Allocator.from_params(VEHICLE.rotors, _params())
    general._allocate_fast = lambda *args: None
    rng = np.random.default_rng(5 + n)
    hover = VEHICLE.body.mass_kg * G_M_S2
    fast_used = 0
    for t in range(400):
        thrust_n = hover * (1.0 + (0.2 if t % 5 else 1.5) * rng.standard_normal(n))
        torque = (0.05 if t % 7 else 1.0) * rng.standard_normal((n, 3))
        h = np.ones((n, alloc.n_rotors))
        avail = np.ones((n, alloc.n_rotors), dtype=bool)
        if t % 11 == 0:
            h[rng.integers(n), rng.integers(alloc.n_rotors)] = rng.choice([0.0, 0.5, 1.2])
        if t % 13 == 0:
            avail[rng.integers(n), rng.integers(alloc.n_rotors)] = False
        kwargs = ({}, {"effectiveness": h}, {"available": avail}, {"available": avail, "effectiveness": h})[t % 4]
        a = alloc.allocate(thrust_n, torque, **kwargs)
        b = general.allocate(thrust_n, torque, **kwargs)
        fast_used += alloc._allocate_fast(thrust_n, torque, kwargs.get("available"),
                                          kwargs.get("effectiveness")) is not None
        for name in a.__dataclass_fields__:
            _close(getattr(a, name), getattr(b, name), f"{name} at {t}")
    assert 100 < fast_used < 400
