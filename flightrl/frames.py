"""Rotations and frame conventions.

Public convention everywhere in flightrl: world frame ENU (x east, y north, z up), body frame FLU
(x forward, y left, z up), quaternions (w, x, y, z) rotating body vectors into the world frame.
JSBSim works in NED / FRD; the conversions live here and are used by `flightrl.sim.jsbsim` only.

All functions accept a single item (shape (4,), (3,), (3, 3)) or a batch with leading axis N.
"""

from __future__ import annotations

import math

import numpy as np

# v_enu = ENU_FROM_NED @ v_ned ; v_flu = FLU_FROM_FRD @ v_frd (both are their own inverse).
ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_FROM_FRD = np.diag([1.0, -1.0, -1.0])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse for unit quaternions)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix R (body -> world) of a unit quaternion; shape (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    r = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return r.reshape(q.shape[:-1] + (3, 3))


def rotmat_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix; numerically safe branch selection."""
    r = np.asarray(r, dtype=float)
    batch = r.shape[:-2]
    m = r.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=-1)
    k = np.argmax(diag, axis=-1)
    for i in range(m.shape[0]):
        a = m[i]
        if k[i] == 0:
            s = 2.0 * np.sqrt(max(1.0 + tr[i], 1e-300))
            q = [0.25 * s, (a[2, 1] - a[1, 2]) / s, (a[0, 2] - a[2, 0]) / s, (a[1, 0] - a[0, 1]) / s]
        elif k[i] == 1:
            s = 2.0 * np.sqrt(max(1.0 + a[0, 0] - a[1, 1] - a[2, 2], 1e-300))
            q = [(a[2, 1] - a[1, 2]) / s, 0.25 * s, (a[0, 1] + a[1, 0]) / s, (a[0, 2] + a[2, 0]) / s]
        elif k[i] == 2:
            s = 2.0 * np.sqrt(max(1.0 + a[1, 1] - a[0, 0] - a[2, 2], 1e-300))
            q = [(a[0, 2] - a[2, 0]) / s, (a[0, 1] + a[1, 0]) / s, 0.25 * s, (a[1, 2] + a[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(max(1.0 + a[2, 2] - a[0, 0] - a[1, 1], 1e-300))
            q = [(a[1, 0] - a[0, 1]) / s, (a[0, 2] + a[2, 0]) / s, (a[1, 2] + a[2, 1]) / s, 0.25 * s]
        out[i] = q
    out *= np.where(out[:, :1] < 0, -1.0, 1.0)
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    return out.reshape(batch + (4,))


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternion of a rotation by `angle` (rad) about the unit `axis`."""
    axis = np.asarray(axis, dtype=float)
    angle = np.asarray(angle, dtype=float)
    half = 0.5 * angle[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def quat_from_euler(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Quaternion from intrinsic Z-Y-X Euler angles (rad) in the ENU/FLU convention.

    Each angle is a right-handed rotation about an FLU body axis: roll about x (forward, so
    positive rolls the right side down), pitch about y (left, so positive is nose down) and yaw
    about z (up): the ENU heading, 0 = east, counter-clockwise positive.
    """
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cy, sy = np.cos(np.asarray(yaw) / 2), np.sin(np.asarray(yaw) / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles (roll, pitch, yaw) in rad of (w, x, y, z) quaternions; shape (..., 3)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate body vectors v into the world frame: R(q) @ v."""
    return np.einsum("...ij,...j->...i", quat_to_rotmat(q), np.asarray(v, dtype=float))


def geodesic_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Geodesic attitude distance 2 arccos|<q1, q2>| in rad, in [0, pi]."""
    dot = np.abs(np.sum(np.asarray(q1, float) * np.asarray(q2, float), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def tilt_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Angle in rad between the body z axes (thrust directions) of two attitudes."""
    z1 = quat_to_rotmat(q1)[..., :, 2]
    z2 = quat_to_rotmat(q2)[..., :, 2]
    return np.arccos(np.clip(np.sum(z1 * z2, axis=-1), -1.0, 1.0))


def slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions, s in [0, 1] (broadcasts)."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    s = np.asarray(s, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1.0 - s, np.sin((1.0 - s) * theta) / safe)
    w1 = np.where(small, s, np.sin(s * theta) / safe)
    return quat_normalize(w0 * q0 + w1 * q1)


def enu_flu_rotmat_from_ned_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """Body-FLU -> world-ENU rotation matrix from JSBSim's NED/FRD Euler angles (rad)."""
    r_ned_frd = _rotmat_zyx(phi, theta, psi)
    return ENU_FROM_NED @ r_ned_frd @ FLU_FROM_FRD


def ned_euler_from_enu_quat(q: np.ndarray) -> tuple[float, float, float]:
    """JSBSim (phi, theta, psi) in rad that give the body-FLU -> ENU attitude q."""
    r_ned_frd = ENU_FROM_NED @ quat_to_rotmat(q) @ FLU_FROM_FRD
    phi = float(np.arctan2(r_ned_frd[2, 1], r_ned_frd[2, 2]))
    theta = float(-np.arcsin(np.clip(r_ned_frd[2, 0], -1.0, 1.0)))
    psi = float(np.arctan2(r_ned_frd[1, 0], r_ned_frd[0, 0]))
    return phi, theta, psi


def _rotmat_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi), the aerospace body -> NED rotation."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.array(
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


_H = math.sqrt(0.5)


def enu_flu_quat_from_ned_euler(phi: float, theta: float, psi: float) -> tuple[float, ...]:
    """Body-FLU -> ENU quaternion (w, x, y, z), w >= 0, from JSBSim's NED/FRD Euler angles (rad).

    Scalar fast path for the simulator's hot loop: q = q(ENU<-NED) * q(NED<-FRD) * q(FRD<-FLU),
    where ENU<-NED is a half turn about (1, 1, 0)/sqrt(2) and FRD<-FLU a half turn about x.
    """
    cf, sf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    ct, st = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cp, sp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    w = cf * ct * cp + sf * st * sp
    x = sf * ct * cp - cf * st * sp
    y = cf * st * cp + sf * ct * sp
    z = cf * ct * sp - sf * st * cp
    # (0, h, h, 0) * (w, x, y, z) * (0, 1, 0, 0), expanded.
    qw = -_H * (w + z)
    qx = -_H * (x + y)
    qy = _H * (y - x)
    qz = _H * (z - w)
    if qw < 0.0:
        return -qw, -qx, -qy, -qz
    return qw, qx, qy, qz
