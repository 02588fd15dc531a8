"""Discrete-control flight tasks: a few discrete commands, flown by the classical inner loops.

Both envs wrap a `FlightEnv` (quadrotor, JSBSim) and the classical controller's attitude and
body-rate loops (`PIDController.attitude_loop`). The agent picks one of a few discrete
commands at `decision_hz`; the inner loops turn it into rotor-speed commands at `control_hz`
(the FlightEnv's agent rate), holding it for `control_hz / decision_hz` inner steps.

`flightrl/QuadAltitudeDiscrete-v0` (`QuadAltitudeDiscreteEnv`): 1-D altitude hold (or any
reference, e.g. a step in z). Action `Discrete(len(levels))`: vertical specific force
g (1 + level), i.e. collective-thrust levels around hover; the horizontal position and the
attitude are held by the classical loops. Reward per decision: `1 - min(|e_z| + w_vz |e_vz|, 1)`
(mean over the inner steps; e = p - p_ref, m and m/s), `-crash_penalty` on a crash.

`flightrl/QuadWaypointsDiscrete-v0` (`QuadWaypointsDiscreteEnv`): fly through a course of
waypoints. Action `Discrete(7)`: a velocity command of `speed` m/s along +x, -x, +y, -y, +z, -z
(ENU) or hold (0), flown by a velocity loop and the inner loops. A waypoint is reached when the
vehicle passes within `radius` m of it (checked at every inner step). Reward: the progress
towards the current waypoint (m), + `reach_bonus` per waypoint, - `step_cost` per decision,
-`crash_penalty` on a crash.

Observations (`observation` option): "continuous" (default, float32 `Box`, for DQN) or "index"
(`Discrete(n_states)`: the binned state, for the tabular agents). `env.state_index(obs)` maps a
continuous observation to its index, so both views of one state agree.

    altitude   [e_z m, e_vz m/s]                         index: z bins x vz bins
    waypoints  [wp - p (3) m, v (3) m/s, wp' - wp (3) m,  index: wp - p binned per axis
                waypoints left / n]

`step()` before `reset()` raises `gymnasium.error.ResetNeeded`; `reset(seed=...)` takes None or
an int >= 0 (ValueError otherwise), as `FlightEnv`.

Episode end, as in `FlightEnv`: `terminated` for a crash (`info["termination"]` names it) and,
for the waypoint course, when the last waypoint is reached (`info["termination"]` is
"course complete", `info["success"]` True); `truncated` only at the time limit. Never both.
The same seed and actions give bitwise-identical observations.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from flightrl import frames
from flightrl.control.pid import PIDController, position_loop
from flightrl.envs.flight_env import EnvConfig, FlightEnv, check_seed
from flightrl.sim.jsbsim import InitialState

OBS_BOUND = 10.0  # continuous observations are clipped to +-this (m, m/s)


def _check_fields(cfg) -> None:
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{f.name} must be finite, got {v}")
    if cfg.observation not in ("continuous", "index"):
        raise ValueError(f"observation must be 'continuous' or 'index', got {cfg.observation!r}")
    if not (cfg.decision_hz > 0 and cfg.control_hz > 0):
        raise ValueError(f"decision_hz and control_hz must be > 0, got {cfg.decision_hz}, {cfg.control_hz}")
    ratio = cfg.control_hz / cfg.decision_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(f"control_hz ({cfg.control_hz:g}) must be a whole multiple of "
                         f"decision_hz ({cfg.decision_hz:g})")
    if cfg.crash_penalty < 0:
        raise ValueError(f"crash_penalty must be >= 0, got {cfg.crash_penalty}")


def _edges(values, name: str) -> tuple[float, ...]:
    v = tuple(float(x) for x in values)
    if not v or any(not math.isfinite(x) for x in v) or any(b <= a for a, b in zip(v, v[1:], strict=False)):
        raise ValueError(f"{name} must be a non-empty, strictly increasing list of finite bin edges, got {list(v)}")
    return v


@dataclass
class AltitudeConfig:
    """`QuadAltitudeDiscreteEnv` options (SI units)."""

    manoeuvre: str = "hover:duration=10"  # the reference; its z is the altitude target
    wind: str = "calm"
    decision_hz: float = 10.0  # agent decisions per second
    control_hz: float = 50.0  # inner loops (FlightEnv agent_hz)
    sim_hz: float = 500.0  # JSBSim (>= 200 Hz, a multiple of control_hz)
    # vertical specific force g (1 + level) for each action: collective levels around hover
    levels: tuple[float, ...] = (-0.3, -0.15, -0.05, 0.0, 0.05, 0.15, 0.3)
    actions: str = "discrete"  # discrete | continuous (Box(-1, 1, (1,)) over [min, max] level)
    init_z: float = 1.0  # m, initial altitude offset ~ U(-init_z, init_z)
    init_vz: float = 0.3  # m/s, initial vertical speed ~ U(-init_vz, init_vz)
    z_bins: tuple[float, ...] = (-0.6, -0.3, -0.15, -0.05, 0.05, 0.15, 0.3, 0.6)  # m, edges
    vz_bins: tuple[float, ...] = (-0.6, -0.3, -0.1, 0.1, 0.3, 0.6)  # m/s, edges
    observation: str = "continuous"  # continuous | index
    w_vz: float = 0.2  # s, weight of |e_vz| in the cost
    crash_penalty: float = 10.0

    def __post_init__(self) -> None:
        self.levels = tuple(float(x) for x in self.levels)
        self.z_bins = _edges(self.z_bins, "z_bins")
        self.vz_bins = _edges(self.vz_bins, "vz_bins")
        _check_fields(self)
        if len(self.levels) < 2 or any(not -1.0 < x < 3.0 for x in self.levels):
            raise ValueError(f"levels must be >= 2 values in (-1, 3) (fractions of g), got {list(self.levels)}")
        if self.actions not in ("discrete", "continuous"):
            raise ValueError(f"actions must be 'discrete' or 'continuous', got {self.actions!r}")
        if self.init_z < 0 or self.init_vz < 0 or self.w_vz < 0:
            raise ValueError("init_z, init_vz and w_vz must be >= 0")


@dataclass
class WaypointsConfig:
    """`QuadWaypointsDiscreteEnv` options (SI units)."""

    n_waypoints: int = 3
    spacing: float = 1.0  # m: each waypoint is the previous one + spacing * (a non-zero vector in {-1, 0, 1}^3)
    box: float = 2.0  # m: waypoints stay within +-box of the start on each axis
    radius: float = 0.3  # m: a waypoint is reached when the vehicle passes closer than this
    speed: float = 1.0  # m/s, the velocity command of each direction
    kv: float = 4.0  # 1/s, velocity-loop gain: a_cmd = kv (v_cmd - v)
    decision_hz: float = 2.0
    control_hz: float = 50.0
    sim_hz: float = 500.0  # JSBSim
    episode_s: float = 20.0
    origin_agl: float = 5.0  # m: the start point's height (the course box stays clear of the ground)
    wind: str = "calm"
    bin_size: float = 0.5  # m: index state = round((wp - p) / bin_size) per axis ...
    bin_max: int = 3  # ... clipped to +-bin_max: (2 bin_max + 1)^3 states
    observation: str = "continuous"
    reach_bonus: float = 1.0
    step_cost: float = 0.05
    crash_penalty: float = 10.0

    def __post_init__(self) -> None:
        _check_fields(self)
        checks = [
            (self.n_waypoints >= 1, "n_waypoints must be >= 1"),
            (self.spacing > 0 and self.box >= self.spacing, "need spacing > 0 and box >= spacing"),
            (self.radius > 0 and self.speed > 0 and self.kv > 0, "radius, speed and kv must be > 0"),
            (self.episode_s > 0 and self.origin_agl > self.box + 1.0,
             "need episode_s > 0 and origin_agl > box + 1 m (the course must clear the ground)"),
            (self.bin_size > 0 and self.bin_max >= 1, "need bin_size > 0 and bin_max >= 1"),
            (self.reach_bonus >= 0 and self.step_cost >= 0, "reach_bonus and step_cost must be >= 0"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(msg)


def _make_config(cls, config, overrides: dict):
    cfg = dataclasses.replace(config) if config is not None else cls()
    valid = {f.name for f in dataclasses.fields(cls)}
    for key in overrides:
        if key not in valid:
            raise ValueError(f"unknown {cls.__name__} option {key!r}; valid: {', '.join(sorted(valid))}")
    return dataclasses.replace(cfg, **overrides)  # runs __post_init__: every field is checked


class _InnerLoopEnv(gym.Env):
    """A FlightEnv flown through the classical inner loops; subclasses pick the command."""

    metadata = {"render_modes": []}

    def _setup(self, flight: EnvConfig) -> None:
        self.flight = FlightEnv(config=flight)
        self.ctl = PIDController(self.flight)
        self.g = self.ctl.phys["g"]
        self.repeat = int(round(self.config.control_hz / self.config.decision_hz))
        self.dt = 1.0 / self.config.decision_hz  # s per decision
        self.max_steps = -(-self.flight.max_steps // self.repeat)  # decisions per episode
        self._started = False  # reset() has run

    def _check_started(self) -> None:
        if not self._started:
            raise gym.error.ResetNeeded(f"{type(self).__name__}.step() before reset(): "
                                        "call reset() first")

    def _reset_flight(self, ic: InitialState) -> None:
        # The FlightEnv gets a seed drawn from our generator: the whole episode follows `seed`.
        self.flight.reset(seed=int(self.np_random.integers(2**31)), options={"initial_state": ic})
        self.ctl.reset()
        self.step_index = 0
        self._started = True

    def _fly(self, inner_action, on_inner_step) -> tuple[bool, bool, str]:
        """Hold one command for `repeat` inner steps. Returns (terminated, truncated, reason)."""
        fe = self.flight
        for _ in range(self.repeat):
            _, _, term, trunc, info = fe.step(inner_action())
            stop = on_inner_step(term)
            if term or trunc or stop:
                self.step_index += 1
                return term or stop, trunc and not (term or stop), info["termination"]
        self.step_index += 1
        return False, False, ""

    def close(self) -> None:
        if getattr(self, "flight", None) is not None:
            self.flight.close()
            self.flight = None


class QuadAltitudeDiscreteEnv(_InnerLoopEnv):
    """Altitude hold with discrete collective-thrust levels (see the module docstring).

    Args:
        config: an `AltitudeConfig`; keyword arguments override its fields.
    """

    def __init__(self, config: AltitudeConfig | None = None, render_mode: str | None = None, **overrides):
        if render_mode is not None:
            raise ValueError(f"render_mode must be None for this env, got {render_mode!r}")
        self.render_mode = None
        self.config = cfg = _make_config(AltitudeConfig, config, overrides)
        self._setup(EnvConfig(aircraft="quadrotor", manoeuvre=cfg.manoeuvre, wind=cfg.wind,
                              agent_hz=cfg.control_hz, sim_hz=cfg.sim_hz))
        self.levels = np.array(cfg.levels)
        if cfg.actions == "discrete":
            self.action_space = gym.spaces.Discrete(len(cfg.levels))
        else:
            self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.n_states = (len(cfg.z_bins) + 1) * (len(cfg.vz_bins) + 1)
        if cfg.observation == "index":
            self.observation_space = gym.spaces.Discrete(self.n_states)
        else:
            self.observation_space = gym.spaces.Box(-OBS_BOUND, OBS_BOUND, (2,), np.float32)

    def _error(self) -> tuple[float, float]:
        fe = self.flight
        ref_pos, ref_vel, _, _ = fe.reference_at(fe.step_index)
        st = fe.state
        return float(st.pos[2] - ref_pos[2]), float(st.vel[2] - ref_vel[2])

    def state_index(self, obs) -> int:
        """The bin index of a continuous observation [e_z, e_vz]."""
        e_z, e_vz = float(obs[0]), float(obs[1])
        iz = int(np.searchsorted(self.config.z_bins, e_z))
        iv = int(np.searchsorted(self.config.vz_bins, e_vz))
        return iz * (len(self.config.vz_bins) + 1) + iv

    def _obs(self):
        e = np.clip(np.array(self._error(), np.float32), -OBS_BOUND, OBS_BOUND)
        return self.state_index(e) if self.config.observation == "index" else e

    def level_of(self, action) -> float:
        """The thrust level (fraction of g) an action commands; ValueError for a bad action."""
        if self.config.actions == "discrete":
            if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)) \
                    or not 0 <= action < len(self.levels):
                raise ValueError(f"action must be an integer in [0, {len(self.levels) - 1}], got {action!r}")
            return float(self.levels[int(action)])
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (1,) or not np.isfinite(a[0]):
            raise ValueError(f"action must be one finite value in [-1, 1], got {action!r}")
        lo, hi = self.levels.min(), self.levels.max()
        return float(lo + (np.clip(a[0], -1.0, 1.0) + 1.0) * 0.5 * (hi - lo))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed, f"{type(self).__name__}.reset"))
        rng, cfg = self.np_random, self.config
        fe = self.flight
        ref_pos, ref_vel, ref_quat, ref_rates = fe.reference_at(0)
        ic = InitialState(pos=ref_pos + np.array([0.0, 0.0, rng.uniform(-cfg.init_z, cfg.init_z)]),
                          vel=ref_vel + np.array([0.0, 0.0, rng.uniform(-cfg.init_vz, cfg.init_vz)]),
                          quat=np.array(ref_quat, float), rates=np.array(ref_rates, float))
        self._reset_flight(ic)
        return self._obs(), {"t": 0.0}

    def step(self, action):
        self._check_started()
        level = self.level_of(action)
        fe, cfg, ctl = self.flight, self.config, self.ctl
        costs: list[float] = []
        sq: list[float] = []

        def inner_action():
            ref, ctl.integral, f = position_loop(fe, ctl.gains, ctl.integral, self.g)
            f[2] = self.g * (1.0 + level)  # the agent's collective; x, y held by the position loop
            return ctl.attitude_loop(fe, f, frames.quat_to_rotmat(ref.quat[0]), ref.rates[0])

        def on_inner_step(term: bool) -> bool:
            e_z, e_vz = self._error()
            if math.isfinite(e_z) and math.isfinite(e_vz):
                costs.append(min(abs(e_z) + cfg.w_vz * abs(e_vz), 1.0))
                sq.append(e_z * e_z)
            return False

        terminated, truncated, reason = self._fly(inner_action, on_inner_step)
        reward = 1.0 - (float(np.mean(costs)) if costs else 1.0)
        if terminated:
            reward -= cfg.crash_penalty
        obs = self._obs()
        if reason == "nan":
            obs = 0 if cfg.observation == "index" else np.zeros(2, np.float32)
        info = {"t": self.step_index * self.dt, "termination": reason, "level": level,
                "alt_error": float(self._error()[0]) if reason != "nan" else math.nan,
                "alt_sq_error": float(np.mean(sq)) if sq else math.inf}
        return obs, float(reward), terminated, truncated, info


DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                       [0, 0, 0]], float)
DIRECTION_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z", "hold")


class QuadWaypointsDiscreteEnv(_InnerLoopEnv):
    """A waypoint course with discrete velocity commands (see the module docstring).

    Args:
        config: a `WaypointsConfig`; keyword arguments override its fields.
    """

    def __init__(self, config: WaypointsConfig | None = None, render_mode: str | None = None, **overrides):
        if render_mode is not None:
            raise ValueError(f"render_mode must be None for this env, got {render_mode!r}")
        self.render_mode = None
        self.config = cfg = _make_config(WaypointsConfig, config, overrides)
        self._setup(EnvConfig(aircraft="quadrotor", manoeuvre=f"hover:duration={cfg.episode_s:g}",
                              wind=cfg.wind, agent_hz=cfg.control_hz, sim_hz=cfg.sim_hz,
                              origin_agl=cfg.origin_agl, max_pos_error=cfg.box + 1.5))
        self.action_space = gym.spaces.Discrete(len(DIRECTIONS))
        self.n_bins = 2 * cfg.bin_max + 1
        self.n_states = self.n_bins**3
        if cfg.observation == "index":
            self.observation_space = gym.spaces.Discrete(self.n_states)
        else:
            self.observation_space = gym.spaces.Box(-OBS_BOUND, OBS_BOUND, (10,), np.float32)
        self.waypoints = np.zeros((cfg.n_waypoints, 3))
        self.target = 0

    def state_index(self, obs) -> int:
        """The bin index of a continuous observation (its first 3 elements, wp - p)."""
        c = self.config
        b = np.clip(np.round(np.asarray(obs[:3], np.float64) / c.bin_size), -c.bin_max, c.bin_max)
        i = (b + c.bin_max).astype(int)
        return int((i[0] * self.n_bins + i[1]) * self.n_bins + i[2])

    def _obs(self):
        st, n = self.flight.state, self.config.n_waypoints
        k = min(self.target, n - 1)
        nxt = self.waypoints[k + 1] - self.waypoints[k] if k + 1 < n else np.zeros(3)
        o = np.concatenate([self.waypoints[k] - st.pos, st.vel, nxt, [(n - self.target) / n]])
        o = np.clip(np.nan_to_num(o, nan=0.0), -OBS_BOUND, OBS_BOUND).astype(np.float32)
        return self.state_index(o) if self.config.observation == "index" else o

    def _course(self, rng: np.random.Generator) -> np.ndarray:
        c = self.config
        steps = np.array([d for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)], float) - 1.0
        p, out = np.zeros(3), []
        for _ in range(c.n_waypoints):
            while True:  # a random non-zero grid step that stays inside the box
                q = p + c.spacing * steps[rng.integers(len(steps))]
                if np.all(np.abs(q) <= c.box + 1e-9):
                    break
            out.append(q)
            p = q
        return np.array(out)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed, f"{type(self).__name__}.reset"))
        self.waypoints = self._course(self.np_random)
        self.target = 0
        self._reset_flight(InitialState())
        self._dist = float(np.linalg.norm(self.waypoints[0] - self.flight.state.pos))
        return self._obs(), {"t": 0.0, "waypoints": self.waypoints.copy()}

    def step(self, action):
        self._check_started()
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)) \
                or not 0 <= action < len(DIRECTIONS):
            raise ValueError(f"action must be an integer in [0, {len(DIRECTIONS) - 1}] "
                             f"({', '.join(DIRECTION_NAMES)}), got {action!r}")
        fe, cfg, ctl = self.flight, self.config, self.ctl
        v_cmd = cfg.speed * DIRECTIONS[int(action)]
        up = np.array([0.0, 0.0, self.g])
        reward = [-cfg.step_cost]

        def inner_action():
            f = cfg.kv * (v_cmd - fe.state.vel) + up
            _, _, quat, rates = fe.reference_at(fe.step_index)
            return ctl.attitude_loop(fe, f, frames.quat_to_rotmat(quat), rates)

        def on_inner_step(term: bool) -> bool:
            if term:
                return False
            d = float(np.linalg.norm(self.waypoints[self.target] - fe.state.pos))
            reward[0] += self._dist - d
            self._dist = d
            if d < cfg.radius:
                reward[0] += cfg.reach_bonus
                self.target += 1
                if self.target == cfg.n_waypoints:
                    return True  # the course is complete
                self._dist = float(np.linalg.norm(self.waypoints[self.target] - fe.state.pos))
            return False

        terminated, truncated, reason = self._fly(inner_action, on_inner_step)
        success = self.target == cfg.n_waypoints
        if success:
            reason = "course complete"
        elif terminated:
            reward[0] -= cfg.crash_penalty
        obs = self._obs()
        if reason == "nan":
            obs = 0 if cfg.observation == "index" else np.zeros(10, np.float32)
        info = {"t": self.step_index * self.dt, "termination": reason, "success": success,
                "waypoints_reached": self.target, "direction": DIRECTION_NAMES[int(action)]}
        return obs, float(reward[0]), terminated, truncated, info
