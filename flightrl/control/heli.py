"""The classical helicopter baseline: cascaded position -> attitude -> rate loops on the swash plate.

It flies `FlightEnv` through the same action interface as a policy, sees the same reference
look-ahead (it tracks the reference `lead_s` ahead for the servo and rotor lags), and uses the
reference acceleration and body rates as feed-forward. Its plant model is the `HeliModel` that
`HelicopterSpec` measures on the held airframe: hover trim, control derivatives, rate damping and
the collective -> thrust / torque table.

Loops (all vectors world ENU or body FLU, SI):
    f = a_ref + kp e_p + kd e_v + ki int(e_p) + g e_z        wanted specific force, m/s^2
    z_d = +-f / |f|  (the sign the reference attitude asks for: - when inverted)
    R_d from z_d and the reference heading, or R_ref itself in attitude manoeuvres (flips)
    w_d = -k_att vee(R_d^T R - R^T R_d) / 2 - k_i int(e_R) + w_ref     desired rates, rad/s
    tau = J k_rate (w_d - w) + w x J w                                   wanted moments, N m
    collective from the thrust m f.z_b (signed: negative collective pushes "down" the body) and
    the climb speed along the shaft (inflow), via the measured still-air table,
    cyclic and tail from G^-1 (tau - D w - collective torque), G = moment per control.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightrl import frames
from flightrl.control.pid import LeadTable, measured, position_loop


@dataclass
class HeliGains:
    kp: float = 2.5  # 1/s^2, position
    kd: float = 3.0  # 1/s, velocity
    ki: float = 0.6  # 1/s^3, position integral
    k_att: float = 8.0  # 1/s, roll and pitch attitude
    k_att_yaw: float = 5.0  # 1/s, heading
    ki_att: float = 1.0  # 1/s^2, attitude integral (trim errors, tail-rotor drift)
    k_rate: float = 14.0  # 1/s, roll and pitch rate
    k_rate_yaw: float = 10.0  # 1/s, yaw rate
    max_tilt_deg: float = 45.0
    i_limit: float = 2.0  # m s, anti-windup bound of the position integral
    i_att_limit: float = 0.3  # rad s, bound of the attitude integral
    lead_s: float = 0.06  # s, look this far ahead on the reference
    attitude_mode_rate: float = 3.0  # rad/s: above this reference rate, track R_ref directly


class HeliController:
    """Classical stabilising controller for `HelicopterSpec` aircraft (rc-heli, ah1s).

    Call `reset()` at each episode start, then `act(env)` (or `controller(obs)`) every step."""

    name = "pid"

    def __init__(self, env, gains: HeliGains | None = None):
        self.env = env.unwrapped
        self.gains = gains or HeliGains()
        spec = self.env.spec_aircraft
        if not hasattr(spec, "heli_model"):
            raise ValueError(f"the helicopter controller has no model of aircraft {spec.name!r}")
        self.model = spec.heli_model(self.env.sim)
        m = self.model
        self.g_moment = m.gains[1:4, 1:4]  # moments per (lateral, longitudinal, tail)
        self.g_moment_inv = np.linalg.inv(self.g_moment)
        order = np.argsort(m.thrust)
        self.thrust_table = m.thrust[order]
        self.collective_table = m.collective[order]
        self.side_force = np.array([m.force[0], m.force[1], 0.0])  # N, body FLU, at hover
        self.low = np.asarray(spec.control_low, float)
        self.high = np.asarray(spec.control_high, float)
        self.reset()

    def reset(self, table: LeadTable | None = None) -> None:
        """A new episode; `table`: its reference tabulated ahead (else sampled each step)."""
        self.integral = np.zeros(3)
        self.att_integral = np.zeros(3)
        self.table = table

    def __call__(self, obs=None) -> np.ndarray:
        return self.act(self.env)

    def controls(self, env=None) -> np.ndarray:
        """The physical control values (the spec's control_props) for this step."""
        env = (env or self.env).unwrapped
        g, m = self.gains, self.model
        st = measured(env)
        ref, self.integral, f = position_loop(env, g, self.integral, m.g, self.table)
        r_ref = frames.quat_to_rotmat(ref.quat[0])
        w_ref = ref.rates[0]
        rot = st.rot
        # The rotor force has a sideways part at hover (tail-rotor thrust): the main rotor's thrust
        # axis must carry the rest, so take that part (turned into the world) out of the demand.
        f = f - rot @ self.side_force / m.mass
        # Upright or inverted: the thrust axis follows the side the reference attitude asks for.
        sign = 1.0 if r_ref[:, 2] @ f >= 0.0 else -1.0
        # Tilt limit about the thrust axis: keep the vertical part, scale the horizontal part.
        vertical = abs(f[2])
        max_h = max(vertical, 0.5) * np.tan(np.deg2rad(g.max_tilt_deg))
        h = np.linalg.norm(f[:2])
        if h > max_h:
            f[:2] *= max_h / h
        if np.linalg.norm(w_ref) > g.attitude_mode_rate:
            r_d = r_ref  # attitude manoeuvre (flip, roll): follow the reference attitude itself
        else:
            z_d = sign * f / max(np.linalg.norm(f), 1e-6)
            x_c = r_ref[:, 0] - z_d * (r_ref[:, 0] @ z_d)
            if np.linalg.norm(x_c) < 1e-6:
                x_c = r_ref[:, 1]
            x_c /= np.linalg.norm(x_c)
            r_d = np.column_stack([x_c, np.cross(z_d, x_c), z_d])
        e_r = 0.5 * _vee(r_d.T @ rot - rot.T @ r_d)
        self.att_integral = np.clip(self.att_integral + e_r * env.dt, -g.i_att_limit, g.i_att_limit)
        k_att = np.array([g.k_att, g.k_att, g.k_att_yaw])
        w_d = -k_att * e_r - g.ki_att * self.att_integral + w_ref
        w = st.rates
        j = m.inertia
        k_rate = np.array([g.k_rate, g.k_rate, g.k_rate_yaw])
        tau = j * k_rate * (w_d - w) + np.cross(w, j * w)
        # Collective from the thrust along the body z axis (signed), via the measured table.
        thrust = m.mass * (f @ rot[:, 2])
        # The table is for still air: climbing along the shaft costs thrust (inflow), so ask more.
        # Only the vertical speed counts: in forward flight the edgewise flow lowers the induced
        # inflow instead (translational lift).
        climb = float(st.vel[2] * rot[2, 2])
        thrust -= m.thrust_per_climb * climb
        edgewise = float(np.linalg.norm(st.vel - (st.vel @ rot[:, 2]) * rot[:, 2]))
        thrust -= np.sign(thrust) * float(np.interp(edgewise, m.edge_speed, m.edge_thrust))
        collective = float(np.interp(thrust, self.thrust_table, self.collective_table))
        yaw_col = float(np.interp(collective, m.collective, m.yaw_moment))
        need = tau - m.rate_damping @ w - np.array([0.0, 0.0, yaw_col])
        cyclic_tail = m.hover[1:] + self.g_moment_inv @ need
        u = np.concatenate([[collective], cyclic_tail])
        return np.clip(u, self.low, self.high)

    def act(self, env=None) -> np.ndarray:
        env = (env or self.env).unwrapped
        u = self.controls(env)
        hover = env.hover
        _, up, down = env.action_span  # the env's mapping, incl. action_scale
        up, down = np.maximum(up, 1e-9), np.maximum(down, 1e-9)
        action = np.where(u >= hover, (u - hover) / up, (u - hover) / down)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


def _vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1], m[0, 2], m[1, 0]])
