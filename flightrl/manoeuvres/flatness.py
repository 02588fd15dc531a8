"""Differential flatness of a thrust-vectoring vehicle: attitude and body rates from a path.

The thrust axis is z_b = (acc + g e_z) / |acc + g e_z| and the yaw fixes the rotation about it,
with x_c = (cos yaw, sin yaw, 0) and y_c = (-sin yaw, cos yaw, 0). Two conventions are offered,
because each is singular somewhere:

- "zyx": x_b = y_c x z_b / |.|, y_b = z_b x x_b. The nose stays in the vertical plane of the
  heading, so the Z-Y-X Euler yaw of the attitude is the yaw (nose up to past vertical, as in a
  loop, flips it by pi). Singular when z_b is along y_c (a 90 deg bank). The default.
- "zxy": y_b = z_b x x_c / |.|, x_b = y_b x z_b (Mellinger & Kumar 2011). y_b stays
  perpendicular to the heading. Singular when z_b is along x_c (90 deg nose up or down).

Body rates come from the analytic derivative of that frame, built from the jerk and the yaw
rate: with R = [x_b y_b z_b], dz_b/dt = q x_b - p y_b and dx_b/dt = r y_b - q z_b, hence
p = -dz_b.y_b, q = dz_b.x_b, r = dx_b.y_b (exactly omega_body = vee(R^T dR/dt)).
"""

from __future__ import annotations

import numpy as np

from flightrl.frames import rotmat_to_quat

G = 9.80665
E_Z = np.array([0.0, 0.0, 1.0])
YAW_CONVENTIONS = ("zyx", "zxy")


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (much cheaper than np.cross for small N)."""
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    bx, by, bz = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def _unit_with_rate(v: np.ndarray, v_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """v / |v| and its time derivative; |v| is floored so singular points stay finite."""
    n = np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
    u = v / n
    return u, (v_dot - u * np.sum(u * v_dot, axis=-1, keepdims=True)) / n


def flat_attitude(
    acc: np.ndarray,
    jerk: np.ndarray,
    yaw: np.ndarray,
    yaw_rate: np.ndarray,
    convention: str = "zyx",
) -> tuple[np.ndarray, np.ndarray]:
    """Attitude quaternions (N, 4) (w >= 0) and body rates (N, 3) rad/s of a flat trajectory.

    acc (N, 3) m/s^2, jerk (N, 3) m/s^3, yaw (N,) rad, yaw_rate (N,) rad/s, all ENU.
    Where acc + g e_z vanishes (free fall) the thrust axis is undefined: results stay finite
    but are arbitrary there.
    """
    if convention not in YAW_CONVENTIONS:
        raise ValueError(
            f"convention={convention!r} is not valid; valid choices: {', '.join(YAW_CONVENTIONS)}"
        )
    acc = np.atleast_2d(np.asarray(acc, dtype=float))
    jerk = np.atleast_2d(np.asarray(jerk, dtype=float))
    yaw = np.asarray(yaw, dtype=float).reshape(-1, 1)
    yaw_rate = np.asarray(yaw_rate, dtype=float).reshape(-1, 1)
    f = acc + G * E_Z
    # A tiny nudge towards +z keeps exact free fall (f = 0) defined instead of NaN.
    f = np.where(np.linalg.norm(f, axis=-1, keepdims=True) < 1e-9, 1e-9 * E_Z, f)
    zb, zb_dot = _unit_with_rate(f, jerk)
    c, s = np.cos(yaw), np.sin(yaw)
    zero = np.zeros_like(c)
    if convention == "zxy":
        xc = np.concatenate([c, s, zero], axis=-1)
        xc_dot = yaw_rate * np.concatenate([-s, c, zero], axis=-1)
        u = _cross(zb, xc)
        yb, yb_dot = _unit_with_rate(u, _cross(zb_dot, xc) + _cross(zb, xc_dot))
        xb = _cross(yb, zb)
        xb_dot = _cross(yb_dot, zb) + _cross(yb, zb_dot)
    else:
        yc = np.concatenate([-s, c, zero], axis=-1)
        yc_dot = yaw_rate * np.concatenate([-c, -s, zero], axis=-1)
        u = _cross(yc, zb)
        xb, xb_dot = _unit_with_rate(u, _cross(yc_dot, zb) + _cross(yc, zb_dot))
        yb = _cross(zb, xb)
    rot = np.stack([xb, yb, zb], axis=-1)  # columns are the body axes in the world frame
    rates = np.stack(
        [
            -np.sum(zb_dot * yb, axis=-1),
            np.sum(zb_dot * xb, axis=-1),
            np.sum(xb_dot * yb, axis=-1),
        ],
        axis=-1,
    )
    return rotmat_to_quat(rot), rates
