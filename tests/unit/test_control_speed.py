"""The compiled control law and Table I phases agree with the numpy code they replaced (issue 8).

``ReferenceLaw.update`` / ``_body_torque`` and ``ReferencePhases.update`` below are the numpy
code of autopilot/control/law.py and phases.py before the numba kernels, kept verbatim. Both
run on the same seeded synthetic flights (N = 1 and N = 4, several seconds at 250 Hz: states
wandering through every saturation and tolerance, setpoint jumps that restart the phases,
manual overrides switching on and off, thrust limits, loops opening), and every output, the
phases and the altitude integral are compared. The kernels evaluate the same IEEE expressions in
the same order, but sin/cos come from libm instead of numpy, so agreement is to rounding
(relative ≤ 1e-9); the booleans and phases must be equal.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from autopilot.control import (
    AxisOverrides,
    ControlLaw,
    LawGains,
    LawOutput,
    LoopMasks,
    PhaseConfig,
    Phases,
    Setpoint,
    sat,
)
from autopilot.control.law import N_CHAINS
from autopilot.control.phases import PHASE_ALT, PHASE_OFF, PHASE_PITCH_X, PHASE_ROLL_Y, PHASE_YAW
from autopilot.messages import EstimatedState
from mav6.quat import wrap_pi
from mav6.vehicle import load_vehicle

sys.path.insert(0, str(Path(__file__).resolve().parent))
from closed_loop_model import default_params  # noqa: E402

RTOL = 1e-9
VEHICLE = load_vehicle()


def _body_torque(sphi, cphi, stheta, ctheta, omega, phid, thetad, psid, tau_tilde, inertia):
    p, q, r = omega[..., 0], omega[..., 1], omega[..., 2]
    t_phi, t_theta, t_psi = tau_tilde[..., 0], tau_tilde[..., 1], tau_tilde[..., 2]
    i_x, i_y, i_z = inertia[0], inertia[1], inertia[2]
    # ω̇ = W·τ̃ + Ẇ·η̇, written with ω = W·η̇ to share terms; then I·ω̇ + ω × I·ω
    thpsi = thetad * psid
    out = np.empty(omega.shape)
    out[..., 0] = i_x * (t_phi - stheta * t_psi - ctheta * thpsi) + (i_z - i_y) * (q * r)
    out[..., 1] = i_y * (cphi * t_theta + sphi * (ctheta * t_psi - stheta * thpsi) + phid * r) \
        + (i_x - i_z) * (r * p)
    out[..., 2] = i_z * (cphi * (ctheta * t_psi - stheta * thpsi) - sphi * t_theta - phid * q) \
        + (i_y - i_x) * (p * q)
    return out



class ReferenceLaw(ControlLaw):
    """ControlLaw with the numpy ``update`` it had before the kernel (verbatim)."""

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
        g = self.gains
        eul, omega = est.euler_rad, est.omega_frd_rad_s
        s_rp, c_rp = np.sin(eul[:, :2]), np.cos(eul[:, :2])  # (N, 2) of (φ, θ)
        sph, sth = s_rp[:, 0], s_rp[:, 1]
        cph, cth = c_rp[:, 0], c_rp[:, 1]
        p, q, r = omega[:, 0], omega[:, 1], omega[:, 2]
        t = q * sph + r * cph
        psid = t / cth  # η̇ = W⁻¹·ω
        rate = np.empty(s_rp.shape)  # (φ̇, θ̇)
        rate[:, 0] = p + sth * psid
        rate[:, 1] = q * cph - r * sph
        phid, thetad = rate[:, 0], rate[:, 1]

        e_pos = est.pos_ned_m - sp.pos_ned_m
        e_vel = est.vel_ned_m_s - sp.vel_ned_m_s
        ez, evz = e_pos[:, 2], e_vel[:, 2]

        # -- altitude (h = -z): d1 = -a_z1·ė_h - a_z2·e_h + I, with e_h = -e_z
        d1_raw = g.az1_n_s_m * evz + g.az2_n_m * ez + self.alt_int_n
        d1 = sat(d1_raw, g.d1_max_n)
        u_raw = (self._mg + d1) / np.maximum(cph * cth, g.tilt_cos_min)
        u = np.minimum(np.maximum(u_raw, 0.0), g.thrust_max_n)
        d1_limited = d1 != d1_raw
        clamped = u != u_raw

        # -- yaw PD, heading error wrapped to (-π, π]
        yaw_err = np.pi - (np.pi - (eul[:, 2] - sp.yaw_rad)) % (2.0 * np.pi)
        t_psi = -g.apsi1_1_s * psid - g.apsi2_1_s2 * (yaw_err * masks.yaw)

        # -- roll/y and pitch/x nested chains, stacked (N, 2)
        lat = masks.lateral
        ang = eul[:, :2]
        if overrides is not None:
            lat = lat & ~overrides.tilt_on
            ang = ang - np.where(overrides.tilt_on, overrides.tilt_sp_rad, 0.0)
            t_psi = np.where(overrides.yaw_rate_on,
                             -g.apsi1_1_s * (psid - overrides.yaw_rate_sp_rad_s), t_psi)
            u = np.where(overrides.thrust_on, overrides.thrust_n, u)
        lv = self._levels
        a = ang * self._ang_scale
        rs = rate * self._rate_scale
        vg = (e_vel @ self._vel_proj) * lat
        s4 = sat(rs + 3.0 * (a + vg) + (e_pos @ self._pos_proj) * lat, lv[3])
        s3 = sat(2.0 * a + rs + vg + s4, lv[2])
        inner = rs + sat(a + rs + s3, lv[1])
        chain = sat(inner, lv[0])

        tau_tilde = np.empty(omega.shape)
        tau_tilde[:, :N_CHAINS] = chain * -self._out_scale
        tau_tilde[:, N_CHAINS] = t_psi
        torque = _body_torque(sph, cph, sth, cth, omega, phid, thetad, psid, tau_tilde,
                              g.inertia_diag_kg_m2)

        # -- altitude integral, conditional integration (anti-windup)
        if self._int_gain > 0.0:
            run = masks.alt & ~(d1_limited | clamped) & (np.abs(evz) < g.az_i_vz_m_s)
            if thrust_limited is not None:
                run &= ~thrust_limited
            if overrides is not None:
                run &= ~overrides.thrust_on
            ai = self.alt_int_n + (self._int_gain * dt_s) * ez * run  # -a_zI·∫e_h dt
            self.alt_int_n = sat(ai, g.az_i_max_n)

        alt = masks.alt
        if not alt.all():
            u = u * alt
            torque = torque * alt[:, None]
        return LawOutput(thrust_n=u, torque_frd_n_m=torque, tau_tilde=tau_tilde, d1_n=d1,
                         alt_int_n=self.alt_int_n, d1_limited=d1_limited, thrust_clamped=clamped,
                         chain_saturated=chain != inner)


class ReferencePhases(Phases):
    """Phases with the numpy ``update`` it had before the kernel (verbatim)."""

    def update(self, est: EstimatedState, sp: Setpoint, flying: np.ndarray) -> tuple[np.ndarray, LoopMasks]:
        """Advance the phases.

        Parameters
        ----------
        est : EstimatedState
            Uses pos_ned_m, vel_ned_m_s, euler_rad (N, 3) and omega_frd_rad_s[:, 2]
            (the body z rate stands for ψ̇: equal when level, close enough for a tolerance).
        sp : Setpoint
        flying : (N,) bool
            False: phase 0 (motors off, every loop off).

        Returns
        -------
        phase : (N,) int
        masks : LoopMasks
        """
        c = self.config
        if not c.phased:
            self.phase = np.where(flying, PHASE_PITCH_X, PHASE_OFF)
            n = flying.shape[0]
            return self.phase, LoopMasks(flying.copy(), flying.copy(),
                                         np.broadcast_to(flying[:, None], (n, N_CHAINS)))
        e_pos = est.pos_ned_m - sp.pos_ned_m
        e_vel = est.vel_ned_m_s - sp.vel_ned_m_s
        alt_ok = (np.abs(e_pos[:, 2]) < c.alt_tol_m) & (np.abs(e_vel[:, 2]) < c.vz_tol_m_s)
        yaw_ok = alt_ok & (np.abs(wrap_pi(est.euler_rad[:, 2] - sp.yaw_rad)) < c.yaw_tol_rad) \
            & (np.abs(est.omega_frd_rad_s[:, 2]) < c.yaw_rate_tol_rad_s)
        y_ok = yaw_ok & (np.abs(e_pos[:, 1]) < c.y_tol_m) & (np.abs(e_vel[:, 1]) < c.vy_tol_m_s)
        reached = PHASE_ALT + alt_ok.astype(np.int64) + yaw_ok + y_ok
        self.phase = np.where(flying, np.maximum(np.maximum(self.phase, PHASE_ALT), reached), PHASE_OFF)
        ph = self.phase
        lateral = np.stack((ph >= PHASE_ROLL_Y, ph >= PHASE_PITCH_X), axis=-1)
        return ph, LoopMasks(ph >= PHASE_ALT, ph >= PHASE_YAW, lateral)


# --------------------------------------------------------------------------- the comparison
RATE_HZ = 250


def _inputs(n: int, seconds: float, seed: int):
    """Yield (est, sp, flying, thrust_limited, overrides | None) of a seeded synthetic flight."""
    rng = np.random.default_rng(seed)
    steps = int(seconds * RATE_HZ)
    t = np.arange(steps) / RATE_HZ
    # sums of sinusoids per vehicle and component: smooth, and sweeping through the tolerances
    def wave(amp, comps):
        f = rng.uniform(0.1, 1.5, (n, comps, 3))
        ph = rng.uniform(0, 2 * np.pi, (n, comps, 3))
        a = amp * rng.uniform(0.3, 1.0, (n, comps, 3))
        return np.einsum("nck,tnck->tnc", a, np.sin(2 * np.pi * f[None] * t[:, None, None, None] + ph[None]))
    env = (0.5 * (1.0 + np.cos(2 * np.pi * t / 1.6)))[:, None, None] ** 3  # ≈ 0 mid-way between jumps: settles
    e_pos = env * wave(3.0, 3)
    e_vel = env * wave(1.0, 3)
    eul = wave(0.4, 3) * np.array([1.0, 1.0, 0.0]) + env * wave(0.4, 3) * np.array([0.0, 0.0, 8.0])
    omega = env * wave(0.8, 3)
    sp_pos = np.zeros((n, 3)) + np.array([0.5, -0.3, -10.0])
    for k in range(steps):
        if k % 400 == 200:  # a setpoint jump: the phases restart
            sp_pos = sp_pos + rng.normal(0, 2.0, (n, 3))
        flying = (k > 10) & (rng.random(n) > 0.002 if k % 300 else np.zeros(n, bool))
        ok = np.ones(n, bool)
        sp = Setpoint(sp_pos.copy(), 0.2 * np.ones((n, 3)), np.full(n, 0.3))
        yaw = eul[k].copy()
        yaw[:, 2] += 0.3  # about the setpoint's yaw; sweeps past ±π
        est = EstimatedState(k * 4000, sp.pos_ned_m + e_pos[k], sp.vel_ned_m_s + e_vel[k],
                             np.tile([1.0, 0, 0, 0], (n, 1)), yaw, omega[k].copy(), np.zeros((n, 3)),
                             np.zeros((n, 3)), ok, ok, ok, ok)
        limited = rng.random(n) < 0.1
        overrides = None
        if (k // 200) % 3 == 2:
            overrides = AxisOverrides(rng.normal(0, 0.2, (n, 2)), rng.random((n, 2)) < 0.5,
                                      rng.normal(0, 0.5, n), rng.random(n) < 0.5,
                                      rng.uniform(5, 40, n), rng.random(n) < 0.3)
        yield est, sp, flying, limited, overrides


def _rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.max(np.abs(b))
    return float(np.max(np.abs(a - b)) / scale) if scale > 0 else float(np.max(np.abs(a - b)))


def compare(n: int, seed: int, seconds: float = 6.0, **param_changes) -> dict[str, float]:
    params = default_params(**param_changes)
    gains = LawGains.from_params(params, VEHICLE.rotors)
    cfg = PhaseConfig.from_params(params)
    law, ref_law = ControlLaw(gains, n), ReferenceLaw(gains, n)
    phases, ref_phases = Phases(cfg, n), ReferencePhases(cfg, n)
    worst: dict[str, float] = {}
    seen_phases = set()
    for k, (est, sp, flying, limited, ov) in enumerate(_inputs(n, seconds, seed)):
        if k % 400 == 200:
            phases.restart()
            ref_phases.restart()
        ph, masks = phases.update(est, sp, flying)
        ph_ref, masks_ref = ref_phases.update(est, sp, flying)
        np.testing.assert_array_equal(ph, ph_ref)
        for f in ("alt", "yaw", "lateral"):
            np.testing.assert_array_equal(getattr(masks, f), getattr(masks_ref, f))
        seen_phases.update(ph_ref.tolist())
        limited_arg = limited if k % 2 else None
        out = law.update(est, sp, masks, 0.004, thrust_limited=limited_arg, overrides=ov)
        ref = ref_law.update(est, sp, masks_ref, 0.004, thrust_limited=limited_arg, overrides=ov)
        for f in ("d1_limited", "thrust_clamped", "chain_saturated"):
            np.testing.assert_array_equal(getattr(out, f), getattr(ref, f), err_msg=f"{f} at step {k}")
        for f in ("thrust_n", "torque_frd_n_m", "tau_tilde", "d1_n", "alt_int_n"):
            worst[f] = max(worst.get(f, 0.0), _rel(getattr(out, f), getattr(ref, f)))
        worst["law.alt_int_n"] = max(worst.get("law.alt_int_n", 0.0), _rel(law.alt_int_n, ref_law.alt_int_n))
        if (~flying).any():
            law.reset(~flying)
            ref_law.reset(~flying)
    assert seen_phases == {PHASE_OFF, PHASE_ALT, PHASE_YAW, PHASE_ROLL_Y, PHASE_PITCH_X}
    return worst


@pytest.mark.parametrize("n", [1, 4])
@pytest.mark.parametrize("changes", [{}, {"CTL_TSCALE": 1.7, "CTL_AZ_I": 0.0}], ids=["defaults", "scaled_pd"])
def test_compiled_law_and_phases_match_numpy_reference(n, changes):
    worst = compare(n, seed=10 + n, **changes)
    print(n, changes, {k: f"{v:.1e}" for k, v in worst.items()})
    bad = {k: v for k, v in worst.items() if not v <= RTOL}
    assert not bad, bad


def test_unphased_branch_unchanged():
    cfg = PhaseConfig.from_params(default_params(CTL_PHASED=0))
    phases = Phases(cfg, 3)
    est, sp, *_ = next(_inputs(3, 1.0, 1))
    ph, masks = phases.update(est, sp, np.array([True, False, True]))
    np.testing.assert_array_equal(ph, [PHASE_PITCH_X, PHASE_OFF, PHASE_PITCH_X])
    assert masks.lateral.shape == (3, N_CHAINS)
