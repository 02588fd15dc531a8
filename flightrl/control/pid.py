"""The classical baseline: a cascaded geometric controller (position PID -> attitude -> body rates).

It flies `FlightEnv` through the same action interface as a policy, on the same measurements
(`env.measured_state`, sensor noise included) and sees the same reference look-ahead: it tracks the reference `lead_s` ahead of now (motor lag plus one control period) and
uses the reference acceleration and body rates as feed-forward.

Loops (Lee, Leok and McClamroch 2010, with an integral term):
    a_cmd = a_ref + kp e_p + kd e_v + ki int(e_p)           position, ENU, m/s^2
    z_d = (a_cmd + g e_z) / |.|, heading from the reference  desired attitude R_d
    w_d = -k_att vee(R_d^T R - R^T R_d) / 2 + w_ref         desired body rates, rad/s
    tau = J k_rate (w_d - w) + w x J w                       body torques, N m
Thrust and torques are mixed into rotor thrusts, then into rotor-speed commands s = sqrt(T/T_max).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from flightrl import frames


@dataclass
class PIDGains:
    kp: float = 5.0  # 1/s^2
    kd: float = 3.6  # 1/s
    ki: float = 1.5  # 1/s^3
    k_att: float = 9.0  # 1/s
    k_rate: float = 16.0  # 1/s
    max_tilt_deg: float = 60.0
    i_limit: float = 2.0  # m s, anti-windup bound on the integral
    lead_s: float = 0.05  # look this far ahead on the reference


class PIDController:
    """Cascaded geometric controller for the quadrotor. Call `reset()` at each episode start,
    then `act(env)` (or `controller(obs)` with the env given at construction) for each step."""

    name = "pid"

    def __init__(self, env, gains: PIDGains | None = None):
        self.env = env.unwrapped
        self.gains = gains or PIDGains()
        spec = self.env.spec_aircraft
        if not hasattr(spec, "physics"):
            raise ValueError(f"the PID baseline has no model of aircraft {spec.name!r}")
        self.phys = spec.physics(self.env.sim)
        arm, k = self.phys["arm"], self.phys["yaw_ratio"]
        # [T, tau_x, tau_y, tau_z] = M @ rotor thrusts; rotors FR, RL, FL, RR (FR and RL spin CCW).
        mix = np.array([[1, 1, 1, 1], [-arm, arm, arm, -arm], [-arm, arm, -arm, arm],
                        [-k, -k, k, k]], float)
        self.unmix = np.linalg.inv(mix)
        self.reset()

    def reset(self, table: LeadTable | None = None) -> None:
        """A new episode; `table`: its reference tabulated ahead (else sampled each step)."""
        self.integral = np.zeros(3)
        self.table = table

    def __call__(self, obs=None) -> np.ndarray:
        return self.act(self.env)

    def act(self, env=None) -> np.ndarray:
        env = (env or self.env).unwrapped
        ref, self.integral, f = position_loop(env, self.gains, self.integral, self.phys["g"],
                                              self.table)
        return self.attitude_loop(env, f, frames.quat_to_rotmat(ref.quat[0]), ref.rates[0])

    def attitude_loop(self, env, f: np.ndarray, r_ref: np.ndarray, w_ref: np.ndarray) -> np.ndarray:
        """The inner loops: fly the demanded specific force `f` (m/s^2, ENU; modified in place by
        the tilt limit) with the heading of `r_ref` (3x3, body -> ENU) and feed-forward body
        rates `w_ref` (rad/s). Returns the env action (rotor-speed commands in [-1, 1]).
        Used by the position loop above and by the discrete-control envs
        (`flightrl.envs.discrete`), which demand thrust levels or velocities instead."""
        g, p = self.gains, self.phys
        st = measured(env)
        # Limit the tilt: keep the vertical part, scale the horizontal part.
        max_h = f[2] * np.tan(np.deg2rad(g.max_tilt_deg)) if f[2] > 0 else 0.0
        h = np.linalg.norm(f[:2])
        if h > max_h and h > 0:
            f[:2] *= max_h / h
        if f[2] < 0.5:  # never command less than ~5% of weight upwards
            f[2] = 0.5
        z_d = f / np.linalg.norm(f)
        x_c = r_ref[:, 0] - z_d * (r_ref[:, 0] @ z_d)  # reference heading, projected
        if np.linalg.norm(x_c) < 1e-6:
            x_c = r_ref[:, 1]
        x_c /= np.linalg.norm(x_c)
        r_d = np.column_stack([x_c, _cross(z_d, x_c), z_d])
        rot = st.rot
        e_r = 0.5 * _vee(r_d.T @ rot - rot.T @ r_d)
        w_d = -g.k_att * e_r + w_ref
        j = p["inertia"]
        w = st.rates
        tau = j * g.k_rate * (w_d - w) + _cross(w, j * w)
        thrust = p["mass"] * (f @ rot[:, 2])
        rotor = self.unmix @ np.array([thrust, *tau])
        speed = np.sqrt(np.clip(rotor, 0.0, p["max_thrust"]) / p["max_thrust"])
        hover = env.hover
        _, up, down = env.action_span
        action = np.where(speed >= hover, (speed - hover) / up, (speed - hover) / down)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


class LeadTable:
    """An episode's reference `lead_s` ahead of each agent step, sampled in one call (a
    controller that flies every step of a long run, e.g. under a residual policy, then reads a
    row instead of sampling the reference each step)."""

    def __init__(self, env, lead_s: float) -> None:
        env = env.unwrapped
        t = np.arange(env.max_steps + 1) * env.dt - env.config.lead_in_s + lead_s
        self.samples = env.reference.sample(t)

    def row(self, step: int):
        """The samples at agent step `step` as a one-row sample (past the end: the last)."""
        k = min(step, len(self.samples.t) - 1)
        return dataclasses.replace(self.samples, **{
            f.name: getattr(self.samples, f.name)[k:k + 1] for f in dataclasses.fields(self.samples)})


def position_loop(env, gains, integral: np.ndarray, g: float, table: LeadTable | None = None):
    """The outer loop both baselines share. Returns the reference `gains.lead_s` ahead of now
    (from `table` if given), the updated (clamped) position-error integral, and the demanded
    specific force f = a_ref + kp e_p + kd e_v + ki int(e_p) + g e_z in m/s^2, ENU."""
    st = measured(env)
    if table is not None:
        ref = table.row(env.step_index)
    else:
        t = env.step_index * env.dt - env.config.lead_in_s
        ref = env.reference.sample(t + gains.lead_s)
    e_p = ref.pos[0] - st.pos
    e_v = ref.vel[0] - st.vel
    integral = np.clip(integral + e_p * env.dt, -gains.i_limit, gains.i_limit)
    f = ref.acc[0] + gains.kp * e_p + gains.kd * e_v + gains.ki * integral + np.array([0.0, 0.0, g])
    return ref, integral, f


def measured(env):
    """The state a controller flies on: the env's `measured_state` (what its sensors report,
    noise included) or, for an env without one, its `state`."""
    st = getattr(env, "measured_state", None)
    return env.state if st is None else st


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors: the same arithmetic as np.cross, without its ~30 us of overhead."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1], m[0, 2], m[1, 0]])
