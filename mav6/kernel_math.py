"""The formulas the compiled kernels share, each written once (numba, inlined into its callers).

Conventions as :mod:`mav6.quat`: quaternions ``[w, x, y, z]`` (Hamilton, scalar first) rotate
body FRD into NED; Euler angles are ZYX (roll φ, pitch θ, yaw ψ); angles in rad, rates in rad/s.
:mod:`mav6.quat` holds the numpy versions the pure-Python code uses (``quat_to_dcm``, ``wrap_pi``).

Every helper is ``@numba.njit(inline="always")``: numba pastes its body into each kernel that
calls it, before optimisation, so a kernel runs exactly the operations it ran when it wrote the
formula out itself (same IEEE operations in the same order: the same bits), with no call. An
inlined helper is never compiled or cached on its own (``mav6.kernels.dispatchers`` skips it).
Numba's cache checks only the stamp of a kernel's *own* file, so a kernel that inlines a helper
from here, or calls a kernel of another file (the flight core calls the law's, the phases', the
detector's; the SITL's tick the physics' and sensors'), would keep its old machine code after an
edit of that file: its cache still holds the callee it was compiled with. So on import this module
compares the project's kernel sources (every file of ``PACKAGES`` that defines one) with the
digest it last saw and, when one changed, drops every cached kernel of the project
(:func:`drop_stale_kernel_caches`); they compile again on first use.

The helpers take and return scalars (tuples for several values), so a kernel keeps its own
loops and arrays. Those written with arithmetic and numpy ufuncs only are ``register_jitable``:
the same definition also runs as plain Python on numpy arrays, which is what :mod:`mav6.quat`'s
vectorised versions (``quat_to_dcm``, ``quat_multiply``, ``quat_to_euler``, ``wrap_pi``) call, so
each formula is written once for the kernels and the Python code alike.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numba
import numpy as np
from numba.extending import register_jitable

TWO_PI = 2.0 * math.pi
PACKAGES = ("autopilot", "sitl", "mav6", "gcs_tools")  # whose kernels may inline these helpers


def kernel_sources_digest(root: Path) -> str:
    """SHA-256 of the project's kernel sources: every ``.py`` file of ``PACKAGES`` under ``root`` that
    defines or inlines a compiled kernel (its text names ``njit`` or ``register_jitable``), with its
    path. Reading them costs ~5 ms at a process's start (2026-12-18, AMD EPYC)."""
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            text = f.read_bytes()
            if b"njit" in text or b"register_jitable" in text:
                h.update(str(f.relative_to(root)).encode() + b"\0" + text + b"\0")
    return h.hexdigest()


def drop_stale_kernel_caches(source: Path = Path(__file__)) -> bool:
    """Delete numba's cache of every kernel of the project when one of its kernel sources changed since
    the last call (:func:`kernel_sources_digest`, kept beside the cache). Returns True when it did. Never
    raises: a cache it cannot touch is left as it is (a read-only install has none of ours to go stale)."""
    try:
        root = source.resolve().parents[1]
        digest = kernel_sources_digest(root)
        cache_dir = numba.config.CACHE_DIR  # NUMBA_CACHE_DIR: one cache for all, the digest kept in it
        stamp = Path(cache_dir) / "kernels.digest" if cache_dir else \
            source.parent / "__pycache__" / "kernels.digest"
        if stamp.exists() and stamp.read_text() == digest:
            return False
        dirs = [Path(cache_dir)] if cache_dir else [root / p for p in PACKAGES]
        for d in dirs:
            for f in [*d.rglob("*.nbi"), *d.rglob("*.nbc")]:
                f.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        tmp = stamp.with_suffix(f".{digest[:8]}.tmp")
        tmp.write_text(digest)
        tmp.replace(stamp)  # (two processes starting at once both drop, then agree)
        return True
    except OSError:
        return False


drop_stale_kernel_caches()


@register_jitable(inline="always")
def quat_to_dcm(w, x, y, z):
    """Rotation matrix R (body FRD → NED, ``v_ned = R·v_frd``) of the unit quaternion (w, x, y, z).

    Returns its nine entries row by row: ``(r00, r01, r02, r10, r11, r12, r20, r21, r22)``
    (dimensionless). ``Rᵀ`` takes NED into FRD.
    """
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    wx, wy, wz, xy, xz, yz = w * x, w * y, w * z, x * y, x * z, y * z
    return (ww + xx - yy - zz, 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), ww - xx + yy - zz, 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), ww - xx - yy + zz)


@register_jitable(inline="always")
def quat_mul(pw, px, py, pz, qw, qx, qy, qz):
    """Hamilton product p ⊗ q (apply q first, then p) of two quaternions; returns (w, x, y, z).

    The attitude kinematics
    q̇ = ½·q ⊗ (0, ω) is this product with a pure quaternion (its zero terms add exact zeros)."""
    return (pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw)


@register_jitable(inline="always")
def quat_yaw(w, x, y, z):
    """Heading ψ (ZYX yaw, rad, in (-π, π]) of the unit quaternion (w, x, y, z), body FRD → NED."""
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@register_jitable(inline="always")
def quat_to_euler(w, x, y, z):
    """ZYX Euler angles (roll φ, pitch θ, yaw ψ), rad, of the unit quaternion (w, x, y, z); the
    pitch's sine is clamped to [-1, 1]."""
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.minimum(np.maximum(2.0 * (w * y - z * x), -1.0), 1.0))
    return roll, pitch, quat_yaw(w, x, y, z)


@register_jitable(inline="always")
def euler_rates(p, q, r, sin_phi, cos_phi, sin_theta, cos_theta):
    """ZYX Euler-angle rates η̇ = W⁻¹(η)·ω of the body rates ω = (p, q, r) (FRD, rad/s).

    Takes sin/cos of roll φ and pitch θ (the caller has them already). Returns (φ̇, θ̇, ψ̇) in rad/s;
    singular at θ = ±90° (cos θ = 0). ``register_jitable``: the one definition is inlined into the
    kernels (the law) and called as plain Python by the offboard body-rate form (one vehicle a tick).
    """
    t = q * sin_phi + r * cos_phi
    psi_dot = t / cos_theta
    phi_dot = p + sin_theta * psi_dot
    theta_dot = q * cos_phi - r * sin_phi
    return phi_dot, theta_dot, psi_dot


@register_jitable(inline="always")
def wrap_pi(angle_rad):
    """An angle (rad) wrapped to (-π, π] (π itself stays π)."""
    a = (angle_rad + math.pi) % TWO_PI - math.pi
    return a + TWO_PI * (a <= -math.pi)


@numba.njit(cache=True, inline="always")
def sat(s, level):
    """The saturation σ_a(s) = min(max(s, −a), a) (paper eq. 44), for a level a ≥ 0 in s's unit."""
    return min(max(s, -level), level)


@numba.njit(cache=True, inline="always")
def to_heading(north, east, cos_psi, sin_psi):
    """(forward, right) = Rz(ψ)ᵀ·(north, east): a horizontal NED vector in the heading frame.

    Takes cos/sin of the heading ψ; the units are the vector's (m, m/s, m/s², …).
    """
    return cos_psi * north + sin_psi * east, cos_psi * east - sin_psi * north
