"""Control allocation: wrench (u, τx, τy, τz) → per-rotor thrust → motor commands.

Built from the rotor table (``mav6.vehicle.RotorSpec``) and the autopilot's
model constants (MDL_* parameters), vectorised over a batch axis N.

Effectiveness (MODEL.md "Rotors"): rotor i at body FRD position
``(x_i, y_i)`` with thrust ``f_i`` along body -z gives ``u = Σ f_i``,
``τx = -y_i·f_i``, ``τy = +x_i·f_i``, ``τz = -spin_i·(b/k_i)·f_i``
(spin CW = +1 seen from above; k_i = k on top, η·k on the bottom). For the
Y6 with η = 1, ``pinv(B)`` sets each coaxial pair's sum from (u, τx, τy)
and splits it inside the pair for τz (tested).

Saturation, priority roll/pitch > thrust > yaw (rotor bounds [0, f_max],
``f_max = k_i·ω_max²``):

1. the pseudo-inverse solution is used as is when it is within bounds;
2. otherwise yaw is dropped and thrust shifted to the nearest u at which
   the roll/pitch demand fits; only if no u fits are τx, τy scaled down
   together (``tilt_scale < 1``, last resort, flagged);
3. then as much yaw as fits is put back: its direction is the
   margin-weighted least-norm solution ``M·Bᵀ·(B·M·Bᵀ)⁻¹·e_z`` (M = the
   rotors' distance to their nearest bound), which for coaxial pairs spreads
   the split in proportion to each pair's margin, and τz is scaled down
   until it fits (``yaw_scale``).

Unavailable rotors (a motor-availability mask) are removed and the
pseudo-inverse recomputed over the rest (cached per mask pattern).

Weak rotors (an *effectiveness* h_i ∈ [0, 1] per rotor, from
:mod:`autopilot.fault_detection`: a damaged propeller or motor that gives
h_i times the thrust and drag torque it should at a command): the columns of
B are scaled, ``B_h = B·diag(h)``, and everything above runs on B_h with
the pseudo-inverse recomputed per vehicle; ``rotor_thrust_n`` is then the
thrust each rotor is *asked* for (what a healthy one would give at its
command, so ``c_i = sqrt(f_i/f_max)`` spins a weak rotor harder), and the
delivered wrench is ``B_h·f``. A rotor with h_i below ``MIN_EFFECTIVENESS``
is treated as unavailable.

Commands: ``c_i = sqrt(f_i / (k_i·ω_max²))`` ∈ [0, 1], so ω_i = ω_max·c_i.

The common case (all rotors available and healthy, the pseudo-inverse
solution within bounds for every vehicle) runs as one compiled kernel,
``_fast_kernel``; anything else falls through to the numpy code above
(tests/unit/test_fault_detection_speed.py compares the two).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numba
import numpy as np

from mav6.records import record
from mav6.vehicle import RotorSpec, thrust_coeffs

__all__ = [
    "WRENCH_U", "WRENCH_TX", "WRENCH_TY", "WRENCH_TZ", "N_WRENCH",
    "effectiveness_matrix", "AllocationResult", "Allocator",
]

# Row order of the effectiveness matrix and of wrench vectors.
WRENCH_U = 0  # collective thrust along body -z, N
WRENCH_TX = 1  # roll torque, N·m (FRD)
WRENCH_TY = 2  # pitch torque, N·m (FRD, nose up positive)
WRENCH_TZ = 3  # yaw torque, N·m (FRD, nose right positive)
N_WRENCH = 4
_TILT = slice(WRENCH_TX, WRENCH_TY + 1)  # wrench rows (τx, τy)
# Columns of a (N, 3) body torque array.
_TQ_TILT = slice(WRENCH_TX - WRENCH_TX, WRENCH_TY - WRENCH_TX + 1)  # (τx, τy)
_TQ_Z = WRENCH_TZ - WRENCH_TX

MIN_EFFECTIVENESS = 0.05  # below this a rotor is treated as stopped (its column would need f → ∞)
_BISECT_STEPS = 40  # tilt-scale bisection: 2⁻⁴⁰ resolution
_REL_TOL = 1e-9


def effectiveness_matrix(rotors: tuple[RotorSpec, ...], arm_length_m: float, k_n_s2: float,
                         b_n_m_s2: float, lower_efficiency: float) -> np.ndarray:
    """(4, n) matrix B: wrench (u, τx, τy, τz) = B @ f, f (n,) rotor thrusts in N."""
    pos = np.array([r.position_frd_m(arm_length_m) for r in rotors])
    spin = np.array([r.spin for r in rotors], dtype=float)
    k_i = thrust_coeffs(rotors, k_n_s2, lower_efficiency)
    b = np.empty((N_WRENCH, len(rotors)))
    b[WRENCH_U] = 1.0
    b[WRENCH_TX] = -pos[:, 1]
    b[WRENCH_TY] = pos[:, 0]
    b[WRENCH_TZ] = -spin * b_n_m_s2 / k_i
    return b


@record
class AllocationResult:
    """What the allocator commanded and what that delivers (the ``unmet`` record)."""

    command: np.ndarray  # (N, n) motor commands in [0, 1], ω_i = ω_max·c_i
    rotor_thrust_n: np.ndarray  # (N, n) f_i the model expects, N
    thrust_asked_n: np.ndarray  # (N,)
    torque_asked_frd_n_m: np.ndarray  # (N, 3)
    thrust_n: np.ndarray  # (N,) delivered (per the model)
    torque_frd_n_m: np.ndarray  # (N, 3) delivered (per the model)
    yaw_limited: np.ndarray  # (N,) bool: τz given way
    thrust_limited: np.ndarray  # (N,) bool: u shifted
    tilt_limited: np.ndarray  # (N,) bool: τx, τy not met (last resort or impossible)
    yaw_scale: np.ndarray  # (N,) fraction of τz delivered (1 unless yaw_limited)
    tilt_scale: np.ndarray  # (N,) fraction of (τx, τy) delivered


_FAST_FLAGS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _fast_flags(n_veh: int) -> tuple[np.ndarray, np.ndarray]:
    """(N,) ones and (N,) False of a fast-path result, made once per N and shared by every result (a
    result's arrays are read, never written: a tick made two new ones before)."""
    flags = _FAST_FLAGS.get(n_veh)
    if flags is None:
        flags = _FAST_FLAGS[n_veh] = (np.ones(n_veh), np.zeros(n_veh, dtype=bool))
    return flags


class Allocator:
    """Wrench → rotor thrusts → motor commands for one airframe model.

    Parameters
    ----------
    rotors : the rotor table.
    arm_length_m, k_n_s2, b_n_m_s2, lower_efficiency, omega_max_rad_s :
        the model constants (the autopilot's MDL_* parameters).
    """

    def __init__(self, rotors: tuple[RotorSpec, ...], arm_length_m: float, k_n_s2: float,
                 b_n_m_s2: float, lower_efficiency: float, omega_max_rad_s: float) -> None:
        self.rotors = tuple(rotors)
        self.n_rotors = len(self.rotors)
        self.B = effectiveness_matrix(self.rotors, arm_length_m, k_n_s2, b_n_m_s2, lower_efficiency)
        self.k_i = thrust_coeffs(self.rotors, k_n_s2, lower_efficiency)
        self.f_max_n = self.k_i * omega_max_rad_s**2  # (n,)
        self._inv_f_max = 1.0 / self.f_max_n
        self._f_half = 0.5 * self.f_max_n
        self._bits = (1 << np.arange(self.n_rotors)).astype(np.int64)
        self._all = int(self._bits.sum())
        self._cache: dict[int, np.ndarray] = {}
        self.pinv = self._pattern_pinv(self._all)  # (n, 4)
        self._pu = np.ascontiguousarray(self.pinv[:, WRENCH_U])
        self._pt = np.ascontiguousarray(self.pinv[:, WRENCH_TX:].T)  # (3, n)
        # flag tolerances per wrench row: 1e-6 of what all rotors at f_max could give
        self._tol = 1e-6 * np.max(np.abs(self.B), axis=1) * float(np.sum(self.f_max_n))
        yaw_reg = 1e-12 * float(np.sum(self.B**2) * np.max(self.f_max_n))
        self._yaw_reg_eye = yaw_reg * np.eye(N_WRENCH)
        self._e_yaw = np.eye(N_WRENCH)[:, WRENCH_TZ, None]  # (4, 1)
        self._all_h = np.ones((1, self.n_rotors))  # the fast path's stand-in for "no effectiveness given"
        self._all_avail = np.ones((1, self.n_rotors), dtype=np.bool_)

    @staticmethod
    def from_params(rotors: tuple[RotorSpec, ...], params: Mapping[str, float]) -> Allocator:
        """Build from the rotor table and the MDL_* parameters."""
        return Allocator(rotors, params["MDL_ARM"], params["MDL_K"], params["MDL_B"],
                         params["MDL_ETA"], params["MDL_OMEGA_MAX"])

    def _pattern_pinv(self, code: int) -> np.ndarray:
        """(n, 4) pseudo-inverse over the rotors in bit pattern ``code`` (zero rows elsewhere)."""
        p = self._cache.get(code)
        if p is None:
            avail = (code & self._bits) != 0
            p = np.zeros((self.n_rotors, N_WRENCH))
            if avail.any():
                p[avail] = np.linalg.pinv(self.B[:, avail])
            p.setflags(write=False)
            self._cache[code] = p
        return p

    def wrench(self, rotor_thrust_n: np.ndarray) -> np.ndarray:
        """(N, 4) wrench (u, τx, τy, τz) of rotor thrusts (N, n)."""
        return rotor_thrust_n @ self.B.T

    def allocate(self, thrust_n: np.ndarray, torque_frd_n_m: np.ndarray,
                 available: np.ndarray | None = None,
                 effectiveness: np.ndarray | None = None) -> AllocationResult:
        """Allocate a wrench.

        Parameters
        ----------
        thrust_n : (N,) collective thrust u, N.
        torque_frd_n_m : (N, 3) body torque, N·m.
        available : (N, n) bool, optional
            Motor availability; None = all available.
        effectiveness : (N, n) float in [0, 1], optional
            Per-rotor effectiveness h (1 healthy, 0 stopped); None = all 1.
        """
        fast = self._allocate_fast(thrust_n, torque_frd_n_m, available, effectiveness)
        if fast is not None:
            return fast
        if effectiveness is not None:
            h = np.clip(np.asarray(effectiveness, dtype=float), 0.0, 1.0)
            usable = h >= MIN_EFFECTIVENESS
            if available is not None:
                usable = usable & np.asarray(available, dtype=bool)
            if np.any(usable & (h < 1.0)):
                return self._allocate_scaled(thrust_n, torque_frd_n_m, np.where(usable, h, 0.0))
            available = usable
        n_veh = thrust_n.shape[0]
        if available is None or available.all():
            avail = None
            pinv = self.pinv
            f = thrust_n[:, None] * self._pu + torque_frd_n_m @ self._pt
        else:
            avail = np.asarray(available, dtype=bool)
            codes = avail.astype(np.int64) @ self._bits
            uniq, inverse = np.unique(codes, return_inverse=True)
            table = np.stack([self._pattern_pinv(int(c)) for c in uniq])  # loop over patterns, not N
            pinv = table[inverse]  # (N, n, 4)
            f = np.einsum("vik,vk->vi", pinv[..., WRENCH_TX:], torque_frd_n_m) \
                + thrust_n[:, None] * pinv[..., WRENCH_U]
        fits = np.all(np.abs(f - self._f_half) <= self._f_half, axis=1)  # 0 ≤ f ≤ f_max
        if fits.all():
            ones = np.ones(n_veh)
            if avail is None:
                return self._result(f, thrust_n, torque_frd_n_m, thrust_n, torque_frd_n_m, ones, ones)
            return self._result(f, thrust_n, torque_frd_n_m, None, None, ones, ones)
        # Saturated vehicles only: the rest keep the pseudo-inverse solution.
        sel = np.flatnonzero(~fits)
        f_sel, yaw_sel, tilt_sel = self._saturate(
            thrust_n[sel], torque_frd_n_m[sel],
            pinv if avail is None else pinv[sel], None if avail is None else avail[sel])
        f = f.copy()
        f[sel] = f_sel
        yaw_scale, tilt_scale = np.ones(n_veh), np.ones(n_veh)
        yaw_scale[sel] = yaw_sel
        tilt_scale[sel] = tilt_sel
        return self._result(f, thrust_n, torque_frd_n_m, None, None, yaw_scale, tilt_scale)

    def _allocate_fast(self, thrust_n, torque_frd_n_m, available, effectiveness) -> AllocationResult | None:
        """:meth:`allocate` when every rotor is available and healthy and every vehicle's
        pseudo-inverse solution fits (one compiled pass); None otherwise (the general path runs)."""
        n_veh = thrust_n.shape[0]
        f = np.empty((n_veh, self.n_rotors))
        cmd = np.empty((n_veh, self.n_rotors))
        if not _fast_kernel(
                _f64(thrust_n), _f64(torque_frd_n_m),
                self._all_h if effectiveness is None else _f64(effectiveness),
                self._all_avail if available is None else np.ascontiguousarray(available, dtype=np.bool_),
                effectiveness is not None, available is not None,
                self._pu, self._pt, self._f_half, self.f_max_n, self._inv_f_max, f, cmd):
            return None
        return self.fast_result(cmd, f, thrust_n, torque_frd_n_m)

    @staticmethod
    def fast_result(cmd: np.ndarray, f: np.ndarray, thrust_n: np.ndarray,
                    torque_frd_n_m: np.ndarray) -> AllocationResult:
        """The result of a fast-path allocation (``_fast_kernel`` wrote ``cmd`` and ``f``): the wrench asked
        is delivered whole, nothing limited (``FlightCore`` runs the kernel itself and calls this too)."""
        ones, no = _fast_flags(thrust_n.shape[0])
        return AllocationResult(cmd, f, thrust_n, torque_frd_n_m, thrust_n, torque_frd_n_m, no, no, no, ones, ones)

    def _allocate_scaled(self, thrust_n: np.ndarray, torque_frd_n_m: np.ndarray, h: np.ndarray) -> AllocationResult:
        """:meth:`allocate` with column-scaled effectiveness ``B·diag(h)``, h (N, n), 0 = unavailable."""
        n_veh = thrust_n.shape[0]
        b_h = self.B[None, :, :] * h[:, None, :]  # (N, 4, n)
        pinv = np.linalg.pinv(b_h)  # (N, n, 4); a zero column gives a zero row
        avail = h > 0.0
        f = np.einsum("vik,vk->vi", pinv[..., WRENCH_TX:], torque_frd_n_m) + thrust_n[:, None] * pinv[..., WRENCH_U]
        fits = np.all(np.abs(f - self._f_half) <= self._f_half, axis=1)
        yaw_scale, tilt_scale = np.ones(n_veh), np.ones(n_veh)
        if not fits.all():
            sel = np.flatnonzero(~fits)
            f = f.copy()
            f[sel], yaw_scale[sel], tilt_scale[sel] = self._saturate(
                thrust_n[sel], torque_frd_n_m[sel], pinv[sel], avail[sel], b_h[sel])
        return self._result(f * avail, thrust_n, torque_frd_n_m, None, None, yaw_scale, tilt_scale, b_h)

    # --- saturation -------------------------------------------------------------
    def _saturate(self, thrust_n, torque, pinv, avail, b_mat=None):
        """Prioritised solution for vehicles whose pseudo-inverse solution does not fit.
        ``b_mat`` (M, 4, n): per-vehicle effectiveness (None = ``self.B``).
        Returns f (M, n), yaw_scale (M,), tilt_scale (M,)."""
        n_veh = thrust_n.shape[0]
        fmax = self.f_max_n
        shape = (n_veh, self.n_rotors)
        if avail is None:
            lo = np.zeros(shape)
            hi = np.broadcast_to(fmax, shape)
            c_tilt = pinv[:, _TILT]  # (n, 2)
            f_tilt = torque[:, _TQ_TILT] @ c_tilt.T
            c_u = np.broadcast_to(pinv[:, WRENCH_U], shape)
        else:
            lo = np.where(avail, 0.0, -np.inf)
            hi = np.where(avail, fmax, np.inf)
            f_tilt = np.einsum("vik,vk->vi", pinv[..., _TILT], torque[:, _TQ_TILT])
            c_u = pinv[..., WRENCH_U]
        eps = _REL_TOL * float(np.max(np.abs(self._pu)))
        a = np.where(np.abs(c_u) < eps, eps, c_u)

        def u_range(ft):
            t1 = (lo - ft) / a
            t2 = (hi - ft) / a
            return np.max(np.minimum(t1, t2), axis=1), np.min(np.maximum(t1, t2), axis=1)

        tol = _REL_TOL * float(np.sum(fmax))
        u_lo, u_hi = u_range(f_tilt)
        tilt_scale = np.ones(n_veh)
        bad = u_lo > u_hi + tol
        if bad.any():
            # Last resort: scale (τx, τy) by the largest r ∈ [0, 1] for which some u fits
            # (the feasible set of r is an interval [0, r*], r = 0 always fits).
            r_ok, r_no = np.zeros(n_veh), np.ones(n_veh)
            for _ in range(_BISECT_STEPS):  # iterations of the bisection, not a loop over N
                mid = 0.5 * (r_ok + r_no)
                m_lo, m_hi = u_range(f_tilt * mid[:, None])
                fits = m_lo <= m_hi
                r_ok = np.where(fits, mid, r_ok)
                r_no = np.where(fits, r_no, mid)
            tilt_scale = np.where(bad, r_ok, 1.0)
            f_tilt = f_tilt * tilt_scale[:, None]
            u_lo, u_hi = u_range(f_tilt)
            u_hi = np.maximum(u_hi, u_lo)
        u = np.minimum(np.maximum(thrust_n, u_lo), u_hi)
        base = f_tilt + a * u[:, None]
        base = np.minimum(np.maximum(base, lo), hi)

        # Yaw: margin-weighted least-norm direction, then the largest scale that fits.
        margin = np.minimum(base - lo, hi - base)
        margin = np.where(np.isfinite(margin), margin, 0.0)
        if b_mat is None:
            bm = self.B * margin[:, None, :]  # (M, 4, n) = B·M
            bmb = bm @ self.B.T + self._yaw_reg_eye
            lam = np.linalg.solve(bmb, self._e_yaw)  # (M, 4, 1)
            yaw_dir = margin * (lam[..., 0] @ self.B)  # (M, n): f change per N·m of τz
        else:
            bm = b_mat * margin[:, None, :]
            bmb = bm @ np.swapaxes(b_mat, 1, 2) + self._yaw_reg_eye
            lam = np.linalg.solve(bmb, self._e_yaw)
            yaw_dir = margin * np.einsum("vk,vki->vi", lam[..., 0], b_mat)
        step = yaw_dir * torque[:, _TQ_Z, None]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            room = np.where(step > 0, (hi - base) / step, np.where(step < 0, (lo - base) / step, np.inf))
        yaw_scale = np.clip(np.min(room, axis=1), 0.0, 1.0)
        f = np.minimum(np.maximum(base + step * yaw_scale[:, None], 0.0), fmax)
        if avail is not None:
            f = f * avail
        return f, yaw_scale, tilt_scale

    def _result(self, f, thrust_asked, torque_asked, thrust_del, torque_del, yaw_scale, tilt_scale, b_mat=None):
        """Commands and the unmet record; ``thrust_del`` None: compute the delivered wrench
        (with the per-vehicle effectiveness ``b_mat`` (N, 4, n) when given)."""
        f = np.minimum(np.maximum(f, 0.0), self.f_max_n)
        cmd = np.sqrt(f * self._inv_f_max)
        if thrust_del is None:
            w = f @ self.B.T if b_mat is None else np.einsum("vki,vi->vk", b_mat, f)
            thrust_del, torque_del = w[:, WRENCH_U], w[:, WRENCH_TX:]
        elif thrust_del is thrust_asked:
            no = np.zeros(thrust_asked.shape[0], dtype=bool)
            return AllocationResult(cmd, f, thrust_asked, torque_asked, thrust_del, torque_del,
                                    no, no, no, yaw_scale, tilt_scale)
        d_torque = np.abs(torque_del - torque_asked)
        return AllocationResult(
            cmd, f, thrust_asked, torque_asked, thrust_del, torque_del,
            yaw_limited=d_torque[:, _TQ_Z] > self._tol[WRENCH_TZ],
            thrust_limited=np.abs(thrust_del - thrust_asked) > self._tol[WRENCH_U],
            tilt_limited=np.any(d_torque[:, _TQ_TILT] > self._tol[_TILT], axis=1),
            yaw_scale=yaw_scale, tilt_scale=tilt_scale,
        )


def _f64(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (no copy when it already is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


@numba.njit(cache=True)
def _fast_kernel(thrust, torque, h, avail, use_h, use_avail, pu, pt, f_half, f_max, inv_f_max, f_out, cmd_out):
    """Unsaturated, all-healthy :meth:`Allocator.allocate` (``f = u·P_u + τ·P_τ``, the ``_result``
    clip and ``c = sqrt(f/f_max)``) for each of the N vehicles; False as soon as one vehicle needs the
    general path (a rotor unavailable or weak: h < 1, or a rotor out of [0, f_max])."""
    n_rot = pu.shape[0]
    for v in range(thrust.shape[0]):
        for i in range(n_rot):
            if (use_h and not h[v, i] >= 1.0) or (use_avail and not avail[v, i]):
                return False
            fi = thrust[v] * pu[i] + (torque[v, 0] * pt[0, i] + torque[v, 1] * pt[1, i] + torque[v, 2] * pt[2, i])
            if not abs(fi - f_half[i]) <= f_half[i]:
                return False
            fi = min(max(fi, 0.0), f_max[i])
            f_out[v, i] = fi
            cmd_out[v, i] = math.sqrt(fi * inv_f_max[i])
    return True
