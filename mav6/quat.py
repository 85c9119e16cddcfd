"""Quaternions and Euler angles, one convention for the whole project.

Order: Hamilton, scalar first, ``q = [w, x, y, z]``. ``q_ned_frd`` rotates a
vector from body FRD into NED: ``v_ned = R(q_ned_frd) @ v_frd``. This is
MAVLink's HIL_STATE_QUATERNION / ATTITUDE_QUATERNION convention, so no
conversion is needed on the wire.

Euler angles are aerospace ZYX (roll phi, pitch theta, yaw psi) with
``R = Rz(psi) @ Ry(theta) @ Rx(phi)`` (MODEL.md).

Every function accepts a leading batch shape: ``q`` is ``(..., 4)``,
vectors ``(..., 3)``, matrices ``(..., 3, 3)``.
"""

from __future__ import annotations

import numpy as np

from mav6 import kernel_math

__all__ = [
    "quat_multiply",
    "quat_conjugate",
    "quat_normalize",
    "quat_to_dcm",
    "quat_from_euler",
    "quat_to_euler",
    "quat_from_rotvec",
    "dcm_from_euler",
    "rotate_frd_to_ned",
    "rotate_ned_to_frd",
    "skew",
    "wrap_pi",
]


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` (apply ``q`` first, then ``p``): ``kernel_math.quat_mul`` on arrays."""
    pw, px, py, pz = np.moveaxis(np.asarray(p, dtype=float), -1, 0)
    qw, qx, qy, qz = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack(kernel_math.quat_mul(pw, px, py, pz, qw, qx, qy, qz), axis=-1)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse rotation of a unit quaternion."""
    return np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with a non-negative scalar part (one of the antipodal pair)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """Rotation matrix ``R`` (body FRD → NED) of a unit quaternion: ``kernel_math.quat_to_dcm`` on arrays."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    r = np.stack(np.broadcast_arrays(*kernel_math.quat_to_dcm(w, x, y, z)), axis=-1)
    return r.reshape(r.shape[:-1] + (3, 3))


def dcm_from_euler(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)``, body FRD → NED."""
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    r = np.stack(
        (
            cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy,
            cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy,
            -sp, sr * cp, cr * cp,
        ),
        axis=-1,
    )
    return r.reshape(r.shape[:-1] + (3, 3))


def quat_from_euler(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """Quaternion ``q_ned_frd`` of ZYX Euler angles."""
    cr, sr = np.cos(0.5 * np.asarray(roll_rad)), np.sin(0.5 * np.asarray(roll_rad))
    cp, sp = np.cos(0.5 * np.asarray(pitch_rad)), np.sin(0.5 * np.asarray(pitch_rad))
    cy, sy = np.cos(0.5 * np.asarray(yaw_rad)), np.sin(0.5 * np.asarray(yaw_rad))
    return np.stack(
        (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ),
        axis=-1,
    )


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """ZYX Euler angles ``(..., 3)`` = (roll, pitch, yaw) in rad; yaw in (-π, π]
    (``kernel_math.quat_to_euler`` on arrays)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack(kernel_math.quat_to_euler(w, x, y, z), axis=-1)


def quat_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Quaternion of a rotation vector (axis × angle, rad); exact, safe at zero."""
    rotvec = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle → 1/2 as angle → 0 (Taylor term keeps it exact to 1e-16)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 0, angle, 1.0), 0.5 - angle**2 / 48.0)
    return np.concatenate((np.cos(half), k * rotvec), axis=-1)


def rotate_frd_to_ned(q: np.ndarray, v_frd: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", quat_to_dcm(q), v_frd)


def rotate_ned_to_frd(q: np.ndarray, v_ned: np.ndarray) -> np.ndarray:
    return np.einsum("...ji,...j->...i", quat_to_dcm(q), v_ned)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == cross(a, b)``."""
    x, y, z = np.moveaxis(np.asarray(v, dtype=float), -1, 0)
    o = np.zeros_like(x)
    m = np.stack((o, -z, y, z, o, -x, -y, x, o), axis=-1)
    return m.reshape(m.shape[:-1] + (3, 3))


def wrap_pi(angle_rad):
    """Wrap an angle to (-π, π] (``kernel_math.wrap_pi`` on arrays)."""
    return kernel_math.wrap_pi(np.asarray(angle_rad, dtype=float))
