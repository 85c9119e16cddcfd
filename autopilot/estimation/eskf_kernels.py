"""Compiled (numba) kernels of the error-state EKF: one loop over the N vehicles each.

:mod:`autopilot.estimation.eskf` keeps the bookkeeping that runs rarely
(alignment, origin averaging, configuration) in numpy and calls one kernel
per public method for the rest, so one definition serves N = 1 (where the
per-call overhead of numpy dominated) and N = 1000 (where the dense batched
15×15 products did). Conventions as :mod:`mav6.quat` and :mod:`mav6.kernel_math`
(Hamilton, scalar first, ``q_ned_frd`` FRD → NED) and the error-state layout
declared below (``POS`` … ``ACCEL_BIAS``, which :mod:`autopilot.estimation.eskf` imports).

Structure that the kernels exploit:

- ``F = I + A·dt`` is identity plus three 3×3 blocks (``dp/dv = dt·I``,
  ``dv/dθ = −dt·[f]ₓ``, ``dv/dba = dθ/dbg = −dt·R``), so ``F P Fᵀ`` is done
  as in-place block-row then block-column updates (≈ 900 multiply-adds
  instead of two dense 15×15 products).
- Every measurement has a unit ``H``: a scalar update is a column of ``P``
  and a rank-1 downdate.

When they replaced the numpy filter they agreed with it to rounding (the covariance propagation
and the small solves sum in another order); the frozen numpy copy that checked it is retired
(issue 15): tests/unit/test_estimation_kernels.py checks the kernels by their properties and
tests/unit/test_estimation.py the filter in flight.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.extending import register_jitable

from mav6.arena import field as _field
from mav6.arena import rows as _rows
from mav6.kernel_math import quat_mul, quat_to_dcm, quat_to_euler, wrap_pi

# --- the error-state layout: its one definition (autopilot.estimation.eskf imports it) ---
ERROR_STATE_DIM = 15
POS = slice(0, 3)  # dp, NED, m
VEL = slice(3, 6)  # dv, NED, m/s
ATT = slice(6, 9)  # dθ, global (NED) rotation vector, rad
GYRO_BIAS = slice(9, 12)  # dbg, FRD, rad/s
ACCEL_BIAS = slice(12, 15)  # dba, FRD, m/s²
POS_N, POS_E, POS_D = range(POS.start, POS.stop)
VEL_N, VEL_E, VEL_D = range(VEL.start, VEL.stop)
ATT_N, ATT_E, ATT_D = range(ATT.start, ATT.stop)  # ATT_D: rotation about down = yaw error
NED_N, NED_E, NED_D = range(3)  # components of an NED vector
# the kernels index with plain integers (numba freezes module-level ints): each block's first column
_P0, _V0, _A0, _BG0, _BA0 = POS.start, VEL.start, ATT.start, GYRO_BIAS.start, ACCEL_BIAS.start
_DEG = math.pi / 180.0  # np.radians' factor


# ------------------------------------------------------------------ helpers (inlined)
@numba.njit(cache=True)
def _dcm(q, v, rot):
    """``rot`` (3, 3) = R(q[v]), FRD → NED."""
    (rot[0, 0], rot[0, 1], rot[0, 2], rot[1, 0], rot[1, 1], rot[1, 2], rot[2, 0], rot[2, 1],
     rot[2, 2]) = quat_to_dcm(q[v, 0], q[v, 1], q[v, 2], q[v, 3])


@register_jitable(inline="always")
def rotate(rot, a0, a1, a2):
    """``rot · (a0, a1, a2)`` (FRD → NED for ``rot`` = R(q)), summed in the order 0, 1, 2."""
    return (rot[0, 0] * a0 + rot[0, 1] * a1 + rot[0, 2] * a2,
            rot[1, 0] * a0 + rot[1, 1] * a1 + rot[1, 2] * a2,
            rot[2, 0] * a0 + rot[2, 1] * a1 + rot[2, 2] * a2)


@register_jitable(inline="always")
def heading_variance(Pv, mn, me, md, h2, mag_var):
    """Variance (rad²) of the azimuth measured from the field (mn, me, md) (NED, gauss; ``h2`` its
    horizontal part squared): the field noise ``mag_var`` (gauss²) across the horizontal field, plus
    what the tilt uncertainty in ``Pv`` puts into it (d azimuth / d dθ_N,E = −m_N,E·m_D / h²)."""
    k = -md / h2
    hn, he = k * mn, k * me
    tilt_part = hn * hn * Pv[ATT_N, ATT_N] + 2 * hn * he * Pv[ATT_N, ATT_E] + he * he * Pv[ATT_E, ATT_E]
    return mag_var / h2 + tilt_part


@numba.njit(cache=True)
def _quat_exp(r0, r1, r2, out):
    """``out`` (4,) = Exp of the rotation vector (r0, r1, r2) (as kernels.quat_exp, np.sinc's formula)."""
    h0, h1, h2 = 0.5 * r0, 0.5 * r1, 0.5 * r2
    angle = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    x = angle / math.pi
    y = math.pi * (x if x != 0.0 else 1.0e-20)
    s = math.sin(y) / y
    out[0] = math.cos(angle)
    out[1] = h0 * s
    out[2] = h1 * s
    out[3] = h2 * s


@numba.njit(cache=True)
def _quat_mul_normalize(p, r, out):
    """``out`` (4,) = normalised ``p ⊗ r`` (p, r (4,))."""
    a, b, c, d = quat_mul(p[0], p[1], p[2], p[3], r[0], r[1], r[2], r[3])
    norm = math.sqrt(a * a + b * b + c * c + d * d)
    out[0] = a / norm
    out[1] = b / norm
    out[2] = c / norm
    out[3] = d / norm


@numba.njit(cache=True)
def _scalar_update(Pv, dx, col, idx, innov, r_var):
    """Sequential scalar update with ``H = e_idx`` of one vehicle (``Pv`` (15, 15), ``dx`` (15,))."""
    resid = innov - dx[idx]
    for i in range(ERROR_STATE_DIM):
        col[i] = Pv[i, idx]
    w = 1.0 / (col[idx] + r_var)
    g = w * resid
    for i in range(ERROR_STATE_DIM):
        dx[i] += col[i] * g
    for i in range(ERROR_STATE_DIM):
        ci = col[i] * w
        for j in range(ERROR_STATE_DIM):
            Pv[i, j] -= ci * col[j]


@numba.njit(cache=True)
def _decorrelate(Pv, start, stop):
    """Zero the covariances of states ``start:stop`` with all others (their own block kept)."""
    for i in range(start, stop):
        for j in range(ERROR_STATE_DIM):
            if j < start or j >= stop:
                Pv[i, j] *= 0.0
                Pv[j, i] *= 0.0


@numba.njit(cache=True)
def _reset_state(Pv, i, var):
    """Decorrelate error state ``i`` from all and set its variance ``var``."""
    for j in range(ERROR_STATE_DIM):
        Pv[i, j] *= 0.0
    for j in range(ERROR_STATE_DIM):
        Pv[j, i] *= 0.0
    Pv[i, i] += var


@numba.njit(cache=True)
def _inhibit_unaligned(Pv, aligned, yaw_aligned, tilt_align_var):
    """Decorrelate the accel bias until the tilt is aligned, yaw until it is aligned (eskf docstring)."""
    tilt_var = Pv[ATT_N, ATT_N] + Pv[ATT_E, ATT_E]
    if aligned and tilt_var > tilt_align_var:
        _decorrelate(Pv, np.int64(_BA0), _BA0 + 3)  # np.int64: one compile, not one per literal
    if aligned and not yaw_aligned:
        _decorrelate(Pv, np.int64(ATT_D), ATT_D + 1)


@numba.njit(cache=True)
def _inject(v, dx, pos, vel, corr_pos, corr_vel, q, bg, ba, qa, qb):
    """Add the error estimate ``dx`` (15,) to vehicle ``v``'s nominal state (``qa``, ``qb`` scratch (4,))."""
    for j in range(3):
        pos[v, j] += dx[_P0 + j]
        vel[v, j] += dx[_V0 + j]
        corr_pos[v, j] += dx[_P0 + j]
        corr_vel[v, j] += dx[_V0 + j]
        bg[v, j] += dx[_BG0 + j]
        ba[v, j] += dx[_BA0 + j]
    _quat_exp(dx[_A0], dx[_A0 + 1], dx[_A0 + 2], qa)
    _quat_mul_normalize(qa, q[v], qb)
    for j in range(4):
        q[v, j] = qb[j]


# ------------------------------------------------------------------ predict
@numba.njit(cache=True)
def predict(pos, vel, q, bg, ba, accel, gyro, gravity_d, P, q_rate, dt, acc_ned, corr_pos, corr_vel,
            buf_pos_row, buf_vel_row, fake_due, t_us, aligned, yaw_aligned, t_pos_fused, t_baro_fused,
            aid_tout_us, pos_last_aided, noaid_var, tilt_align_var):
    """Propagate nominal state and covariance of every vehicle by ``dt``; store the delay-buffer row;
    then, when ``fake_due``, fuse the fake position (if any vehicle needs it, as the numpy code did)."""
    n = pos.shape[0]
    rot = np.empty((3, 3))
    a_blk = np.empty((3, 3))  # −dt·[f]ₓ
    b_blk = np.empty((3, 3))  # −dt·R
    qa = np.empty(4)
    qb = np.empty(4)
    for v in range(n):
        _dcm(q, v, rot)
        ab0, ab1, ab2 = accel[v, 0] - ba[v, 0], accel[v, 1] - ba[v, 1], accel[v, 2] - ba[v, 2]
        f0, f1, f2 = rotate(rot, ab0, ab1, ab2)
        acc_ned[v, 0] = f0
        acc_ned[v, 1] = f1
        acc_ned[v, 2] = f2 + gravity_d
        for j in range(3):
            pos[v, j] += dt * (vel[v, j] + (0.5 * dt) * acc_ned[v, j])
        for j in range(3):
            vel[v, j] += dt * acc_ned[v, j]
        _quat_exp(dt * (gyro[v, 0] - bg[v, 0]), dt * (gyro[v, 1] - bg[v, 1]), dt * (gyro[v, 2] - bg[v, 2]), qa)
        _quat_mul_normalize(q[v], qa, qb)
        for j in range(4):
            q[v, j] = qb[j]
        # F blocks (F = I + blocks, see module docstring)
        a_blk[0, 0] = 0.0
        a_blk[0, 1] = f2 * dt
        a_blk[0, 2] = -(f1 * dt)
        a_blk[1, 0] = -(f2 * dt)
        a_blk[1, 1] = 0.0
        a_blk[1, 2] = f0 * dt
        a_blk[2, 0] = f1 * dt
        a_blk[2, 1] = -(f0 * dt)
        a_blk[2, 2] = 0.0
        for i in range(3):
            for k in range(3):
                b_blk[i, k] = rot[i, k] * -dt
        Pv = P[v]
        # T = F P, block rows in the order that reads only not-yet-updated rows
        for j in range(ERROR_STATE_DIM):
            for i in range(3):
                Pv[_P0 + i, j] += dt * Pv[_V0 + i, j]
            for i in range(3):
                s = Pv[_V0 + i, j]
                for k in range(3):
                    s += a_blk[i, k] * Pv[_A0 + k, j]
                for k in range(3):
                    s += b_blk[i, k] * Pv[_BA0 + k, j]
                Pv[_V0 + i, j] = s
            for i in range(3):
                s = Pv[_A0 + i, j]
                for k in range(3):
                    s += b_blk[i, k] * Pv[_BG0 + k, j]
                Pv[_A0 + i, j] = s
        # P = T Fᵀ, block columns likewise
        for i in range(ERROR_STATE_DIM):
            for j in range(3):
                Pv[i, _P0 + j] += dt * Pv[i, _V0 + j]
            for j in range(3):
                s = Pv[i, _V0 + j]
                for k in range(3):
                    s += Pv[i, _A0 + k] * a_blk[j, k]
                for k in range(3):
                    s += Pv[i, _BA0 + k] * b_blk[j, k]
                Pv[i, _V0 + j] = s
            for j in range(3):
                s = Pv[i, _A0 + j]
                for k in range(3):
                    s += Pv[i, _BG0 + k] * b_blk[j, k]
                Pv[i, _A0 + j] = s
        for i in range(ERROR_STATE_DIM):
            Pv[i, i] += q_rate[i] * dt
        for j in range(3):
            buf_pos_row[v, j] = pos[v, j] - corr_pos[v, j]
            buf_vel_row[v, j] = vel[v, j] - corr_vel[v, j]

    if not fake_due:
        return
    # fake position: hold the last aided position where nothing aids it
    any_no_h = False
    for v in range(n):
        if aligned[v] and (t_us - t_pos_fused[v]) > aid_tout_us:
            any_no_h = True
    if not any_no_h:
        return
    dx = np.empty(ERROR_STATE_DIM)
    col = np.empty(ERROR_STATE_DIM)
    for v in range(n):
        no_h = aligned[v] and (t_us - t_pos_fused[v]) > aid_tout_us
        no_v = no_h and (t_us - t_baro_fused[v]) > aid_tout_us
        Pv = P[v]
        _inhibit_unaligned(Pv, aligned[v], yaw_aligned[v], tilt_align_var)
        dx[:] = 0.0
        for axis in range(3):
            if (no_v if axis == NED_D else no_h):
                _scalar_update(Pv, dx, col, _P0 + axis, pos_last_aided[v, axis] - pos[v, axis], noaid_var)
        _inject(v, dx, pos, vel, corr_pos, corr_vel, q, bg, ba, qa, qb)


# ------------------------------------------------------------------ magnetometer
@numba.njit(cache=True)
def fuse_mag(m_frd_in, t_us, P, pos, vel, corr_pos, corr_vel, q, bg, ba, aligned, yaw_aligned, t_hdg_fused,
             mag_var, min_h2, decl, tilt_align_var, gate_hdg, reset_tout_us, hdg_innov_out):
    """Heading fusion (and yaw reset) of every vehicle; see Estimator.fuse_mag."""
    n = pos.shape[0]
    rot = np.empty((3, 3))
    dx = np.empty(ERROR_STATE_DIM)
    col = np.empty(ERROR_STATE_DIM)
    qa = np.empty(4)
    qb = np.empty(4)
    for v in range(n):
        m0, m1, m2 = m_frd_in[v, 0], m_frd_in[v, 1], m_frd_in[v, 2]
        finite = np.isfinite(m0) and np.isfinite(m1) and np.isfinite(m2)
        if not finite:
            m0 = m1 = m2 = 0.0
        _dcm(q, v, rot)
        mn, me, md = rotate(rot, m0, m1, m2)
        h2 = mn * mn + me * me
        usable = finite and aligned[v] and h2 > min_h2
        if not usable:
            h2 = 1.0
        innov = wrap_pi(decl - math.atan2(me, mn)) if usable else 0.0
        Pv = P[v]
        r_var = heading_variance(Pv, mn, me, md, h2, mag_var)
        tilt_ok = Pv[ATT_N, ATT_N] + Pv[ATT_E, ATT_E] <= tilt_align_var
        nis = innov * innov / (Pv[ATT_D, ATT_D] + r_var)
        accept = usable and yaw_aligned[v] and nis <= gate_hdg
        stale = (t_us - t_hdg_fused[v]) > reset_tout_us
        reset = usable and tilt_ok and (not yaw_aligned[v] or (stale and not accept))
        dx[:] = 0.0
        if accept:
            _scalar_update(Pv, dx, col, np.int64(ATT_D), innov, r_var)
        if reset:
            dx[ATT_D] = innov
            _reset_state(Pv, np.int64(ATT_D), r_var)
            yaw_aligned[v] = True
        _inject(v, dx, pos, vel, corr_pos, corr_vel, q, bg, ba, qa, qb)
        if accept or reset:
            t_hdg_fused[v] = t_us
        hdg_innov_out[v] = innov if usable else np.nan


# ------------------------------------------------------------------ barometer
@numba.njit(cache=True)
def fuse_baro(alt_in, t_us, P, pos, vel, corr_pos, corr_vel, q, bg, ba, aligned, origin_set, n_fixes,
              sum_baro, n_baro, baro_ref, t_baro_fused, baro_var, gate_baro, baro_innov_out):
    """Baro height fusion (and reference bookkeeping) of every vehicle; see Estimator.fuse_baro."""
    n = pos.shape[0]
    dx = np.empty(ERROR_STATE_DIM)
    col = np.empty(ERROR_STATE_DIM)
    qa = np.empty(4)
    qb = np.empty(4)
    for v in range(n):
        alt = alt_in[v]
        finite = np.isfinite(alt)
        if not finite:
            alt = 0.0
        if finite and not origin_set[v] and n_fixes[v] > 0:
            sum_baro[v] += alt
            n_baro[v] += 1
        if origin_set[v] and np.isnan(baro_ref[v]) and finite:
            baro_ref[v] = alt + pos[v, NED_D]
        usable = finite and aligned[v] and origin_set[v] and np.isfinite(baro_ref[v])
        z_down = -(alt - (baro_ref[v] if usable else 0.0))
        innov = z_down - pos[v, NED_D] if usable else 0.0
        accept = usable and innov * innov <= gate_baro * (P[v, NED_D, NED_D] + baro_var)
        dx[:] = 0.0
        if accept:
            _scalar_update(P[v], dx, col, _P0 + NED_D, innov, baro_var)
            t_baro_fused[v] = t_us
        _inject(v, dx, pos, vel, corr_pos, corr_vel, q, bg, ba, qa, qb)
        baro_innov_out[v] = innov if usable else np.nan


# ------------------------------------------------------------------ GPS
@numba.njit(cache=True)
def fuse_gps(lat, lon, alt, vel_meas, eph, epv, fix_type, satellites, new_origin, t_us, t_meas, buf_t, buf_pos,
             buf_vel, P, pos, vel, corr_pos, corr_vel, q, bg, ba, aligned, yaw_aligned, t_aligned, origin_set,
             origin_lat, origin_lon, origin_alt, r_north, r_east, t_vel_fused, t_pos_fused, pos_last_aided,
             cfg, req_nsats, reset_tout_us,
             vel_innov_out, pos_innov_out, vel_nis_out, pos_h_nis_out, accepted_out):
    """Delayed GPS velocity and position fusion (and resets) of every vehicle; see Estimator.fuse_gps.

    ``cfg`` = (vel var, pos noise floor, alt noise floor, req eph, vel gate, pos-h gate, pos-v gate,
    tilt-align variance); see :data:`GPS_CFG_COLUMNS`.
    """
    n = pos.shape[0]
    vel_var, pn, zn, req_eph = cfg[0], cfg[1], cfg[2], cfg[3]
    gate_vel, gate_pos_h, gate_pos_v, tilt_align_var = cfg[4], cfg[5], cfg[6], cfg[7]
    # buffer slot nearest the measurement time (first of equals, as np.argmin)
    slot = 0
    best = abs(buf_t[0] - t_meas)
    for i in range(1, buf_t.shape[0]):
        d = abs(buf_t[i] - t_meas)
        if d < best:
            best, slot = d, i
    slot_t = buf_t[slot]
    dx = np.empty(ERROR_STATE_DIM)
    col = np.empty(ERROR_STATE_DIM)
    qa = np.empty(4)
    qb = np.empty(4)
    y_vel = np.empty(3)
    y_pos = np.empty(3)
    r_pos = np.empty(3)
    for v in range(n):
        good = (fix_type[v] >= 3 and satellites[v] >= req_nsats and not (eph[v] > req_eph)
                and np.isfinite(lat[v]) and np.isfinite(lon[v]) and np.isfinite(alt[v])
                and np.isfinite(vel_meas[v, 0]) and np.isfinite(vel_meas[v, 1]) and np.isfinite(vel_meas[v, 2]))
        valid = good and aligned[v] and slot_t >= t_aligned[v] and t_meas >= t_aligned[v]
        Pv = P[v]
        # velocity
        for j in range(3):
            y_vel[j] = vel_meas[v, j] - (buf_vel[slot, v, j] + corr_vel[v, j]) if valid else 0.0
        reset_vel = valid and (t_us - t_vel_fused[v]) > reset_tout_us
        fuse_vel = valid and not reset_vel
        # yᵀ S⁻¹ y with S = P_vel + R (adjugate of the 3×3)
        s00, s01, s02 = Pv[_V0, _V0] + vel_var, Pv[_V0, _V0 + 1], Pv[_V0, _V0 + 2]
        s10, s11, s12 = Pv[_V0 + 1, _V0], Pv[_V0 + 1, _V0 + 1] + vel_var, Pv[_V0 + 1, _V0 + 2]
        s20, s21, s22 = Pv[_V0 + 2, _V0], Pv[_V0 + 2, _V0 + 1], Pv[_V0 + 2, _V0 + 2] + vel_var
        c00, c01, c02 = s11 * s22 - s12 * s21, s02 * s21 - s01 * s22, s01 * s12 - s02 * s11
        c10, c11, c12 = s12 * s20 - s10 * s22, s00 * s22 - s02 * s20, s02 * s10 - s00 * s12
        c20, c21, c22 = s10 * s21 - s11 * s20, s01 * s20 - s00 * s21, s00 * s11 - s01 * s10
        det = s00 * c00 + s01 * c10 + s02 * c20
        x0 = (c00 * y_vel[0] + c01 * y_vel[1] + c02 * y_vel[2]) / det
        x1 = (c10 * y_vel[0] + c11 * y_vel[1] + c12 * y_vel[2]) / det
        x2 = (c20 * y_vel[0] + c21 * y_vel[1] + c22 * y_vel[2]) / det
        nis_vel = y_vel[0] * x0 + y_vel[1] * x1 + y_vel[2] * x2
        acc_vel = fuse_vel and nis_vel <= gate_vel
        # position
        has_pos = valid and origin_set[v]
        if has_pos:
            y_pos[0] = (lat[v] - origin_lat[v]) * _DEG * r_north[v] - (buf_pos[slot, v, 0] + corr_pos[v, 0])
            y_pos[1] = (lon[v] - origin_lon[v]) * _DEG * r_east[v] - (buf_pos[slot, v, 1] + corr_pos[v, 1])
            y_pos[2] = (origin_alt[v] - alt[v]) - (buf_pos[slot, v, 2] + corr_pos[v, 2])
        else:
            y_pos[0] = y_pos[1] = y_pos[2] = 0.0
        sig_h = eph[v] if eph[v] > pn else pn  # np.fmax: a NaN eph gives the floor
        sig_v = epv[v] if epv[v] > zn else zn
        r_pos[0] = r_pos[1] = sig_h * sig_h
        r_pos[2] = sig_v * sig_v
        reset_pos = has_pos and (new_origin[v] or (t_us - t_pos_fused[v]) > reset_tout_us)
        fuse_pos = has_pos and not reset_pos
        h00, h01 = Pv[_P0, _P0] + r_pos[0], Pv[_P0, _P0 + 1]
        h10, h11 = Pv[_P0 + 1, _P0], Pv[_P0 + 1, _P0 + 1] + r_pos[1]
        det_h = h00 * h11 - h01 * h10
        nis_pos_h = (y_pos[0] * (h11 * y_pos[0] - h01 * y_pos[1]) + y_pos[1] * (h00 * y_pos[1] - h10 * y_pos[0])) \
            / det_h
        acc_pos_h = fuse_pos and nis_pos_h <= gate_pos_h
        acc_pos_v = fuse_pos and y_pos[2] * y_pos[2] <= gate_pos_v * (Pv[_P0 + 2, _P0 + 2] + r_pos[2])

        _inhibit_unaligned(Pv, aligned[v], yaw_aligned[v], tilt_align_var)
        dx[:] = 0.0
        if acc_vel:
            for j in range(3):
                _scalar_update(Pv, dx, col, _V0 + j, y_vel[j], vel_var)
        for j in range(3):
            if acc_pos_v if j == NED_D else acc_pos_h:
                _scalar_update(Pv, dx, col, _P0 + j, y_pos[j], r_pos[j])
        if reset_vel:
            for j in range(3):
                dx[_V0 + j] = y_vel[j]
                _reset_state(Pv, _V0 + j, vel_var)
        if reset_pos:
            for j in range(3):
                dx[_P0 + j] = y_pos[j]
                _reset_state(Pv, _P0 + j, r_pos[j])
        _inject(v, dx, pos, vel, corr_pos, corr_vel, q, bg, ba, qa, qb)
        for i in range(ERROR_STATE_DIM):  # symmetrise (rounding of the propagation)
            for j in range(i, ERROR_STATE_DIM):
                s = (Pv[i, j] + Pv[j, i]) * 0.5
                Pv[i, j] = s
                Pv[j, i] = s

        if acc_vel or reset_vel:
            t_vel_fused[v] = t_us
        if acc_pos_h or reset_pos:
            t_pos_fused[v] = t_us
            for j in range(3):
                pos_last_aided[v, j] = pos[v, j]
        for j in range(3):
            vel_innov_out[v, j] = y_vel[j] if valid else np.nan
            pos_innov_out[v, j] = y_pos[j] if has_pos else np.nan
        vel_nis_out[v] = nis_vel if fuse_vel else np.nan
        pos_h_nis_out[v] = nis_pos_h if fuse_pos else np.nan
        accepted_out[v] = acc_vel and (acc_pos_h or not fuse_pos)


GPS_CFG_COLUMNS = ("vel_var", "pos_noise_m", "alt_noise_m", "req_eph_m", "gate_vel", "gate_pos_h", "gate_pos_v",
                   "tilt_align_var")


# ------------------------------------------------------------------ output
@numba.njit(cache=True)
def state(pos, vel, q, gyro, bg, acc_ned, P, aligned, yaw_aligned, origin_set, t_vel_fused, t_pos_fused,
          t_hdg_fused, t_us, aid_tout_us, ok, pos_out, vel_out, q_out, euler_out, omega_out, acc_out, bg_out,
          att_ok, vel_ok, pos_ok, hdg_ok):
    """Copies of the estimate, ZYX Euler angles (as mav6.quat.quat_to_euler) and the health flags.

    ``ok`` = (tilt, yaw, vel, pos) thresholds of the 1-sigma.
    """
    for v in range(pos.shape[0]):
        for j in range(3):
            pos_out[v, j] = pos[v, j]
            vel_out[v, j] = vel[v, j]
            omega_out[v, j] = gyro[v, j] - bg[v, j]
            acc_out[v, j] = acc_ned[v, j]
            bg_out[v, j] = bg[v, j]
        w, x, y, z = q[v, 0], q[v, 1], q[v, 2], q[v, 3]
        q_out[v, 0], q_out[v, 1], q_out[v, 2], q_out[v, 3] = w, x, y, z
        euler_out[v, 0], euler_out[v, 1], euler_out[v, 2] = quat_to_euler(w, x, y, z)
        Pv = P[v]
        tilt_sd = math.sqrt(Pv[ATT_N, ATT_N] + Pv[ATT_E, ATT_E])
        yaw_sd = math.sqrt(Pv[ATT_D, ATT_D])
        vel_sd = math.sqrt(Pv[_V0, _V0] + Pv[_V0 + 1, _V0 + 1])
        pos_sd = math.sqrt(Pv[_P0, _P0] + Pv[_P0 + 1, _P0 + 1])
        al = aligned[v]
        att_ok[v] = al and tilt_sd < ok[0]
        vel_ok[v] = al and (t_us - t_vel_fused[v]) <= aid_tout_us and vel_sd < ok[2]
        pos_ok[v] = al and origin_set[v] and (t_us - t_pos_fused[v]) <= aid_tout_us and pos_sd < ok[3]
        hdg_ok[v] = al and yaw_aligned[v] and (t_us - t_hdg_fused[v]) <= aid_tout_us and yaw_sd < ok[1]


# ------------------------------------------------------------------ the tick on the state's arenas
# The estimator keeps the state its tick reads and writes in three arenas (mav6.arena), one buffer per
# dtype: a call then unboxes three buffers and their offsets instead of ~40 arrays (in a flight that
# was 8.1 of the 11 µs that predict and state cost a tick, README "Performance"). The fields, in the
# order of the arenas' declaration (autopilot.estimation.eskf builds them from these names):
# The magnetometer's and the barometer's samples and their fusions' bookkeeping are fields too, so that a
# tick with them (one in five at 250 Hz) is one call as well ("mag_in", "alt_in": the samples; "fuse_cfg":
# mag_var, min_h2, the declination, the heading gate, baro_var, the baro gate).
FLOAT_FIELDS = ("pos", "vel", "q", "bg", "ba", "accel", "gyro", "P", "q_rate", "acc_ned", "corr_pos", "corr_vel",
                "buf_pos", "buf_vel", "pos_last_aided", "ok", "mag_in", "alt_in", "sum_baro", "baro_ref",
                "hdg_innov", "baro_innov", "fuse_cfg")
INT_FIELDS = ("t_pos_fused", "t_vel_fused", "t_hdg_fused", "t_baro_fused", "n_fixes", "n_baro")
BOOL_FIELDS = ("aligned", "yaw_aligned", "origin_set")
(_F_POS, _F_VEL, _F_Q, _F_BG, _F_BA, _F_ACCEL, _F_GYRO, _F_P, _F_Q_RATE, _F_ACC_NED, _F_CORR_POS, _F_CORR_VEL,
 _F_BUF_POS, _F_BUF_VEL, _F_POS_LAST_AIDED, _F_OK, _F_MAG_IN, _F_ALT_IN, _F_SUM_BARO, _F_BARO_REF,
 _F_HDG_INNOV, _F_BARO_INNOV, _F_FUSE_CFG) = range(len(FLOAT_FIELDS))
_I_T_POS, _I_T_VEL, _I_T_HDG, _I_T_BARO, _I_N_FIXES, _I_N_BARO = range(len(INT_FIELDS))
_B_ALIGNED, _B_YAW_ALIGNED, _B_ORIGIN_SET = range(len(BOOL_FIELDS))
FUSE_CFG_COLUMNS = ("mag_var", "min_h2", "mag_decl_rad", "gate_hdg", "baro_var", "gate_baro")
PREDICT, STATE, MAG, BARO = 1, 2, 4, 8  # the stages of a tick() call, in the order they run: PREDICT, MAG, BARO, STATE


@numba.njit(cache=True)
def tick(f, f_off, i, i_off, b, b_off, n, n_buf, stages, gravity_d, dt, h, fake_due, t_us, aid_tout_us, noaid_var,
         tilt_align_var, t_mag_us, t_baro_us, reset_tout_us, pos_out, vel_out, q_out, euler_out, omega_out, acc_out,
         bg_out, att_ok, vel_ok, pos_ok, hdg_ok):
    """:func:`predict` (``stages & PREDICT``: from the IMU sample in the arena, delay-buffer row ``h``),
    :func:`fuse_mag` (``& MAG``: the field in "mag_in", its time ``t_mag_us``), :func:`fuse_baro` (``& BARO``:
    the altitude in "alt_in", ``t_baro_us``), then :func:`state` (``& STATE``) on the estimator's arenas:
    ``f``, ``i``, ``b`` with the offsets of their fields (``FLOAT_FIELDS``, ``INT_FIELDS``, ``BOOL_FIELDS``),
    ``n`` vehicles, ``n_buf`` rows in the delay buffer. The same arithmetic as the kernels called apart (they
    are these), in the same order."""
    pos, vel, q = _rows(f, f_off, _F_POS, n, 3), _rows(f, f_off, _F_VEL, n, 3), _rows(f, f_off, _F_Q, n, 4)
    bg, ba, acc_ned = _rows(f, f_off, _F_BG, n, 3), _rows(f, f_off, _F_BA, n, 3), _rows(f, f_off, _F_ACC_NED, n, 3)
    gyro = _rows(f, f_off, _F_GYRO, n, 3)
    P = _field(f, f_off, _F_P, n * ERROR_STATE_DIM * ERROR_STATE_DIM).reshape((n, ERROR_STATE_DIM, ERROR_STATE_DIM))
    aligned, yaw_aligned = _field(b, b_off, _B_ALIGNED, n), _field(b, b_off, _B_YAW_ALIGNED, n)
    t_pos_fused = _field(i, i_off, _I_T_POS, n)
    if stages & PREDICT:
        buf_pos = _field(f, f_off, _F_BUF_POS, n_buf * n * 3).reshape((n_buf, n, 3))
        buf_vel = _field(f, f_off, _F_BUF_VEL, n_buf * n * 3).reshape((n_buf, n, 3))
        predict(pos, vel, q, bg, ba, _rows(f, f_off, _F_ACCEL, n, 3), gyro, gravity_d, P,
                _field(f, f_off, _F_Q_RATE, ERROR_STATE_DIM), dt, acc_ned, _rows(f, f_off, _F_CORR_POS, n, 3),
                _rows(f, f_off, _F_CORR_VEL, n, 3), buf_pos[h], buf_vel[h], fake_due, t_us, aligned, yaw_aligned,
                t_pos_fused, _field(i, i_off, _I_T_BARO, n), aid_tout_us, _rows(f, f_off, _F_POS_LAST_AIDED, n, 3),
                noaid_var, tilt_align_var)
    if stages & (MAG | BARO):
        cfg = _field(f, f_off, _F_FUSE_CFG, 6)
        corr_pos, corr_vel = _rows(f, f_off, _F_CORR_POS, n, 3), _rows(f, f_off, _F_CORR_VEL, n, 3)
        if stages & MAG:
            fuse_mag(_rows(f, f_off, _F_MAG_IN, n, 3), t_mag_us, P, pos, vel, corr_pos, corr_vel, q, bg, ba, aligned,
                     yaw_aligned, _field(i, i_off, _I_T_HDG, n), cfg[0], cfg[1], cfg[2], tilt_align_var, cfg[3],
                     reset_tout_us, _field(f, f_off, _F_HDG_INNOV, n))
        if stages & BARO:
            fuse_baro(_field(f, f_off, _F_ALT_IN, n), t_baro_us, P, pos, vel, corr_pos, corr_vel, q, bg, ba, aligned,
                      _field(b, b_off, _B_ORIGIN_SET, n), _field(i, i_off, _I_N_FIXES, n),
                      _field(f, f_off, _F_SUM_BARO, n), _field(i, i_off, _I_N_BARO, n),
                      _field(f, f_off, _F_BARO_REF, n), _field(i, i_off, _I_T_BARO, n), cfg[4], cfg[5],
                      _field(f, f_off, _F_BARO_INNOV, n))
    if stages & STATE:
        state(pos, vel, q, gyro, bg, acc_ned, P, aligned, yaw_aligned, _field(b, b_off, _B_ORIGIN_SET, n),
              _field(i, i_off, _I_T_VEL, n), t_pos_fused, _field(i, i_off, _I_T_HDG, n), t_us, aid_tout_us,
              _field(f, f_off, _F_OK, 4), pos_out, vel_out, q_out, euler_out, omega_out, acc_out, bg_out, att_ok,
              vel_ok, pos_ok, hdg_ok)
