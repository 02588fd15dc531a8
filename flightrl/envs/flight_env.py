"""`FlightEnv`: one Gymnasium environment for every aircraft x manoeuvre x wind combination.

Observation (float32, flat `Box`; every vector is in the body FLU frame unless said otherwise):

    block          size  content
    pos_error      3     R^T (p - p_ref), m
    vel_error      3     R^T (v - v_ref), m/s
    lookahead      3K    R^T (p_ref(t + k h) - p) for k = 1..K, h = lookahead_s / K, m
    attitude       9     R (body -> world ENU), row-major: gives the gravity direction
    att_error_6d   6     R_ref^T R, first column then second (the 6-D rotation representation)
    rate_error     3     w - w_ref, rad/s
    prev_action    A     the previous (clipped) action, A = number of controls
    action_history HA    (only with `action_history` = H > 0) the H actions before the previous
                         one, most recent first (zeros before the episode's first steps): with
                         the motors' lag, what the rotors are still doing
    rotor_speed    R     (helicopters only) rotor rpm / nominal - 1
    att_lookahead  6K    (only with `lookahead_att`) R_ref(t + k h)^T R for k = 1..K, 6-D as
                         att_error_6d: the attitude the reference is about to ask for
    pos_integral   3     (only with `pos_integral` > 0) R^T I / pos_integral, where I is the
                         world-frame integral of p - p_ref over the episode (m s), each axis
                         clipped to +-pos_integral: what lets a policy remove a steady offset
    pos_fine       3     (only with `fine_scale` > 0) tanh(pos_error / fine_scale): the position
                         error magnified near zero, saturating past a few fine_scale
    att_fine       3     (only with `att_fine_scale` > 0) tanh(s / att_fine_scale), s the sine
                         vector of R_ref^T R (its axis times sin(angle), body FLU): roll, pitch
                         and yaw errors of a degree as inputs of order one
    residual_base  A     (only with `residual`) the classical controller's action for this step,
                         to which the agent's action x `residual_scale` is added
    privileged     P     (only with `privileged`; for an asymmetric critic, never an actor) what
                         a flight controller cannot measure: the wind R^T w (m/s), the true
                         pos_error and vel_error (without sensor noise), this episode's
                         randomisation draws (mass and inertia scale - 1, thrust and time-constant
                         scale - 1 per motor, latency in agent steps) and every rotor's rpm /
                         nominal - 1; P = 12 + 2 x motors + rotors (24 for the quadrotor)

`env.obs_layout` lists (name, start, end) of each block; with the default K = 5 and a quadrotor
the observation has 43 elements.

What other modules read of an env (its public seams): `state` (the JSBSim state after the last
step), `step_index`, `observation()` (the current observation, as the last step returned it),
`reference_at(step)` and `lookahead_at(step)` (the tabulated reference), `reference_path` (the
reference positions over the episode), `action_span` (hover, up, down: how actions map onto
the controls), `prev_action`, `rotor_rpm()`, `initial_state`, `config`, `measured_state` (the
state as the sensors report it: `state` plus the sensor noise of `config.randomize`, `state`
itself without) and `randomization` (this episode's domain-randomisation draws, None when
off). `step()` before `reset()` raises `gymnasium.error.ResetNeeded`; `reset(seed=...)` takes
None or an int >= 0.

Action: `Box(-1, 1, (A,))`; 0 is the hover command and +-1 the ends of each control's physical
range (`AircraftSpec.control_low/high`) times `action_scale`, linear on each side of hover, so the
whole range stays reachable (at action_scale 1) even when hover is not mid-range. Values outside
[-1, 1] are clipped. NaN, inf, a wrong shape or a non-real dtype (strings, complex, datetimes,
objects) raises `ValueError`; a list, tuple or any bool/int/float array is converted to float64.

Reward per step: `alive - min(tracking, cost_cap) - effort` with the quadratic costs in
`info["reward_terms"]`: tracking = w_pos |e_p|^2 + w_pos_abs |e_p| + w_vel |e_v|^2 +
w_att (1 - <q, q_ref>^2) + w_rate |e_w|^2 and effort = w_action |a|^2 + w_smooth |a - a_prev|^2.
A crash subtracts `crash_penalty` once. Observation elements are clipped to +-100 (m, m/s,
rad/s), so a blow-up never feeds huge numbers to a network; a NaN state gives an all-zero one.

Domain randomisation (`config.randomize`, `flightrl.envs.randomize`; all off by default): mass,
inertia, per-motor thrust and time constant, actuation latency (whole agent steps) and sensor
noise, drawn at every reset; the observation is computed from `measured_state`, the reward and
the crash checks from the true state, and the hover command stays the nominal one.

Reference events (`Reference.events()`, e.g. an autorotation's engine cut): each (t, property,
value) is written to the JSBSim property before the physics of the first agent step at or after
t on the reference's clock (t + lead_in_s on the episode's); `reset` writes the values they had
back first. A property the aircraft lacks is a ValueError when the env is made.

Episode end: `terminated` only for a crash (`info["termination"]`: nan, ground contact, extreme
body rate, extreme speed, or position error beyond `max_pos_error`); `truncated` only when the
time limit or the reference ends. Never both.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from flightrl import frames
from flightrl.control.pid import LeadTable
from flightrl.control.registry import make_controller
from flightrl.envs.randomize import Randomization, SensorNoise, check_draws
from flightrl.manoeuvres import Reference, ReferenceDistribution
from flightrl.sim.aircraft import AircraftSpec, get_aircraft
from flightrl.sim.jsbsim import InitialState, Simulator
from flightrl.sim.perturb import Perturbation
from flightrl.sim.wind import make_wind

OBS_BOUND = 100.0  # observation elements are clipped to +-this (rotation entries to +-1)
MAX_SUBSTEPS = 1000  # sim steps per agent step
MAX_ACTION_HISTORY = 32  # past actions an observation may hold besides the previous one
MAX_EPISODE_STEPS = 1_000_000  # agent steps per episode (the reference table is ~0.5 kB a step)


@dataclass
class RewardWeights:
    """Weights of the per-step quadratic costs and the alive bonus (per agent step)."""

    alive: float = 1.0
    pos: float = 1.0
    # Weight of the position error's norm |e_p| (m, not squared): a cost whose slope does not
    # vanish near zero, so that centimetres still matter to the critic. 0 = off.
    pos_abs: float = 0.0
    vel: float = 0.05
    att: float = 0.5
    rate: float = 0.01
    action: float = 0.02
    smooth: float = 0.1
    crash_penalty: float = 10.0
    # The tracking cost (pos + vel + att + rate terms) is capped at this per step (inf = no
    # cap); the effort terms (action, smooth) are not, so chattering is always penalised. With
    # the cap at `alive`, tracking badly still beats crashing.
    cost_cap: float = math.inf

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "cost_cap":
                ok, want = v > 0, "> 0 (inf = no cap)"
            elif f.name == "alive":
                ok, want = math.isfinite(v), "finite"
            else:  # a negative cost weight would reward the error it should punish
                ok, want = math.isfinite(v) and v >= 0, "finite and >= 0"
            if not ok:
                raise ValueError(f"reward.{f.name} must be {want}, got {v}")


# The largest pos (m), vel (m/s) and rates (rad/s) bound: beyond it the initial state overflows.
INIT_LIMIT = 1e6


@dataclass
class InitRanges:
    """Random initial offsets around the reference's start, drawn from `np_random`.

    Each is a magnitude bound: a uniformly random direction scaled by U(0, bound).
    pos m, att deg (rotation about a random axis), vel m/s, rates rad/s."""

    pos: float = 0.5
    att: float = 10.0
    vel: float = 0.2
    rates: float = 0.2

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            top = 180.0 if f.name == "att" else INIT_LIMIT
            if not (math.isfinite(v) and 0 <= v <= top):
                limit = "180 deg" if f.name == "att" else f"{INIT_LIMIT:g} (INIT_LIMIT)"
                raise ValueError(f"init.{f.name} must be a bound >= 0 and <= {limit}, got {v}")


@dataclass
class EnvConfig:
    """Everything that defines an environment. Sim rate must be a multiple of the agent rate."""

    aircraft: str = "quadrotor"
    manoeuvre: str = "hover"
    wind: str = "calm"
    agent_hz: float = 50.0
    sim_hz: float = 1000.0
    episode_s: float | None = None  # None: lead_in_s + the reference's duration
    lead_in_s: float = 0.0  # hover at the start point before the reference starts
    lookahead: int = 5
    lookahead_s: float = 0.5
    lookahead_att: bool = False  # also observe the reference attitude at the look-ahead points
    # Observe the integral of the position error (m s), each world axis clipped to +- this
    # bound (anti-windup); 0 = off. Integral action removes a steady offset.
    pos_integral: float = 0.0
    # Observe tanh(pos_error / fine_scale) too (m; 0 = off): centimetre errors as large inputs.
    fine_scale: float = 0.0
    # Observe tanh(attitude error / att_fine_scale) too (rad; 0 = off): a degree of yaw error
    # as a large input, where the 6-D attitude error moves by 0.02.
    att_fine_scale: float = 0.0
    # Observe the H actions before the previous one too (0 = off, at most MAX_ACTION_HISTORY).
    action_history: int = 0
    # A residual policy: "pid" adds the agent's action, times `residual_scale`, to the classical
    # controller's (`flightrl.control`), which the `residual_base` block shows; "" = off.
    residual: str = ""
    residual_scale: float = 0.2
    # Append the `privileged` block (see the module docstring) for an asymmetric critic. A
    # training setting: policy files do not store it, so a policy's own env never has it.
    privileged: bool = False
    origin_agl: float | None = None  # m, start point above the ground; None = the aircraft's
    max_pos_error: float = 3.0  # m, beyond this the episode is terminated
    action_scale: float = 1.0  # fraction of each control's range on either side of hover
    # Reference state initialisation (training only): each episode starts at a time drawn
    # uniformly from the first `random_start` fraction of the episode, in the reference's state
    # there (plus the offsets); 0 = always at the start.
    random_start: float = 0.0
    reward: RewardWeights = field(default_factory=RewardWeights)
    init: InitRanges = field(default_factory=InitRanges)
    # Domain randomisation ([env.randomize]), drawn at every reset; all off by default. A
    # training setting: policy files do not store it, so evaluations fly nominal unless asked.
    randomize: Randomization = field(default_factory=Randomization)

    def validate(self) -> None:
        for key in ("agent_hz", "sim_hz", "lookahead_s", "origin_agl", "action_scale", "pos_integral",
                    "fine_scale", "att_fine_scale"):
            v = getattr(self, key)
            if v is not None and not math.isfinite(v):
                raise ValueError(f"{key} must be finite, got {v}")
        if not (self.agent_hz > 0 and self.sim_hz > 0):
            raise ValueError(f"agent_hz and sim_hz must be positive, got {self.agent_hz}, {self.sim_hz}")
        ratio = self.sim_hz / self.agent_hz
        if ratio > MAX_SUBSTEPS:  # one agent step would take minutes of physics
            raise ValueError(f"sim_hz / agent_hz ({ratio:g}) must be at most {MAX_SUBSTEPS} sim steps "
                             "per agent step")
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"sim_hz ({self.sim_hz:g}) must be a whole multiple of agent_hz ({self.agent_hz:g})"
            )
        if self.sim_hz < 200:
            raise ValueError(f"sim_hz must be at least 200 Hz for stable rotor dynamics, got {self.sim_hz:g}")
        if self.lookahead < 1 or self.lookahead_s <= 0:
            raise ValueError("lookahead must be >= 1 and lookahead_s > 0")
        if self.lookahead > 100 or self.lookahead_s > 60:
            raise ValueError(f"lookahead must be <= 100 points and lookahead_s <= 60 s, got "
                             f"{self.lookahead}, {self.lookahead_s:g}")
        if self.origin_agl is not None and self.origin_agl < 0:
            raise ValueError(f"origin_agl must be >= 0 (m above the ground), got {self.origin_agl}")
        if self.episode_s is not None and not self.episode_s > 0:
            raise ValueError(f"episode_s must be positive, got {self.episode_s}")
        if not self.lead_in_s >= 0:
            raise ValueError(f"lead_in_s must be >= 0, got {self.lead_in_s}")
        if not 0.0 <= self.random_start < 1.0:
            raise ValueError(f"random_start must be in [0, 1), got {self.random_start}")
        if not 0.0 <= self.fine_scale <= 10.0:
            raise ValueError(f"fine_scale must be in [0, 10] m (0 = off), got {self.fine_scale}")
        if not 0.0 <= self.att_fine_scale <= 1.0:
            raise ValueError(f"att_fine_scale must be in [0, 1] rad (0 = off), got {self.att_fine_scale}")
        if not 0 <= self.action_history <= MAX_ACTION_HISTORY:
            raise ValueError(f"action_history must be in [0, {MAX_ACTION_HISTORY}] actions (0 = off), "
                             f"got {self.action_history}")
        if not 0.0 <= self.pos_integral <= 100.0:
            raise ValueError(f"pos_integral must be in [0, 100] m s (0 = off), got {self.pos_integral}")
        if self.residual not in ("", "pid"):
            raise ValueError(f"residual must be '' (off) or 'pid', got {self.residual!r}")
        if not 0.0 < self.residual_scale <= 1.0:
            raise ValueError(f"residual_scale must be in (0, 1], got {self.residual_scale}")
        if not 0.0 < self.action_scale <= 1.0:
            raise ValueError(f"action_scale must be in (0, 1], got {self.action_scale}")
        if not self.max_pos_error > 0:  # inf: never; nan would silently mean never too
            raise ValueError(f"max_pos_error must be positive, got {self.max_pos_error}")


def check_seed(seed, who: str = "FlightEnv.reset") -> int | None:
    """`seed` as an int >= 0 (or None); ValueError saying what a seed must be otherwise."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{who}(seed=...) takes None or an integer >= 0, got {seed!r}")
    return int(seed)


def _in_body(a: float, b: float, c: float, rot) -> list[float]:
    """The world vector (a, b, c) in the body frame, R^T v, with R row-major in `rot` (9)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    return [a * r00 + b * r10 + c * r20, a * r01 + b * r11 + c * r21, a * r02 + b * r12 + c * r22]


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / max(np.linalg.norm(v), 1e-12)


class FlightEnv(gym.Env):
    """Fly an aircraft along a reference trajectory in JSBSim.

    Args:
        config: an `EnvConfig` (or None for defaults); keyword arguments override its fields,
            e.g. `FlightEnv(manoeuvre="circle", wind="steady:speed=3")`.
        reference: a `Reference` object to fly instead of `config.manoeuvre`.
        render_mode: None, "rerun" (see `flightrl.viz.rerun`) or "rgb_array" (`render()` returns
            a uint8 (H, W, 3) frame, default 640 x 480, drawn by `flightrl.viz.video.FrameRenderer`;
            render_kwargs go to it, e.g. width, height; needs the ``plot`` extra).
    """

    metadata = {"render_modes": ["rerun", "rgb_array"], "render_fps": 50}

    def __init__(self, config: EnvConfig | None = None, reference: Reference | None = None,
                 render_mode: str | None = None, render_kwargs: dict | None = None, **overrides):
        cfg = dataclasses.replace(config or EnvConfig())
        for key, value in overrides.items():
            if key == "reward" and isinstance(value, dict):
                value = RewardWeights(**value)
            elif key == "init" and isinstance(value, dict):
                value = InitRanges(**value)
            elif key == "randomize" and isinstance(value, dict):
                value = Randomization(**value)
            if not hasattr(cfg, key):
                valid = ", ".join(f.name for f in dataclasses.fields(EnvConfig))
                raise ValueError(f"unknown FlightEnv option {key!r}; valid: {valid}")
            setattr(cfg, key, value)
        cfg.validate()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}")
        self.config = cfg
        self.render_mode = render_mode
        self.render_kwargs = dict(render_kwargs or {})
        self.spec_aircraft: AircraftSpec = get_aircraft(cfg.aircraft)
        if reference is None:
            from flightrl.manoeuvres import make

            reference = make(cfg.manoeuvre)
        # A ReferenceDistribution (e.g. "random") gives a new reference at every reset.
        self._source = reference if isinstance(reference, ReferenceDistribution) else None
        self.reference: Reference = reference
        self.wind = make_wind(cfg.wind)
        a = self.spec_aircraft
        if cfg.origin_agl is None:
            cfg.origin_agl = a.start_agl
        self.sim = Simulator(a.model, cfg.sim_hz, cfg.origin_agl, a.max_rate, a.max_speed, a.min_agl)
        self.substeps = int(round(cfg.sim_hz / cfg.agent_hz))
        self.dt = 1.0 / cfg.agent_hz
        a.prepare(self.sim)  # one-off start-up (e.g. the AH-1S lift-off)
        self.hover = a.hover_command(self.sim)
        low, high = np.asarray(a.control_low), np.asarray(a.control_high)
        if not np.all((low <= self.hover) & (self.hover <= high)):  # e.g. far too high up to hover
            raise ValueError(f"{a.name} cannot hover here (origin_agl {self.sim.origin_agl:g} m): "
                             f"hover command {np.round(self.hover, 3).tolist()} is outside its "
                             f"control range {list(a.control_low)}..{list(a.control_high)}")
        # --- domain randomisation (flightrl.envs.randomize): the model's knobs, read nominal ---
        self._perturb = Perturbation(self.sim, a)
        cfg.randomize.check_for(a.name, self._perturb.n_motors, self._perturb.mass_inertia)
        self.randomization: dict | None = None  # this episode's draws
        self._fifo: collections.deque | None = None  # actions on their way to the controls
        self._noise: SensorNoise | None = None
        self._perturbed = False  # the model's physics knobs are off nominal
        self.measured_state = None
        # --- end ---
        self._control_nodes = [self.sim.node(p) for p in a.control_props]
        self._rpm_all = [self.sim.node(p) for p in a.rpm_props]  # rotor_rpm()
        self._rpm_nodes = self._rpm_all if a.rotor_obs else []  # observed
        self.n_act = a.n_controls
        self.stride = max(1, int(round(cfg.lookahead_s / cfg.lookahead / self.dt)))
        duration = cfg.episode_s if cfg.episode_s is not None else cfg.lead_in_s + self.reference.duration
        if not duration * cfg.agent_hz <= MAX_EPISODE_STEPS:  # the reference is tabulated per step
            raise ValueError(f"an episode of {duration:g} s at {cfg.agent_hz:g} Hz is more than "
                             f"{MAX_EPISODE_STEPS:,} agent steps: shorten episode_s or the reference")
        self.max_steps = max(1, int(round(duration / self.dt)))
        self.obs_layout = self._layout()
        n_obs = self.obs_layout[-1][2]
        bound = np.full(n_obs, OBS_BOUND, np.float32)
        for name, i0, i1 in self.obs_layout:
            if name in ("attitude", "att_error_6d", "prev_action", "att_lookahead", "pos_fine"):
                bound[i0:i1] = 1.0
            elif name == "pos_integral":  # a clipped world vector seen in the body frame
                bound[i0:i1] = math.sqrt(3.0)
        self.observation_space = gym.spaces.Box(-bound, bound, (n_obs,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.n_act,), np.float32)
        self._ref = self._tabulate_reference()
        self._event_saved: dict[str, tuple[object, float]] = {}  # property: (node, value before)
        self._load_events()
        if self._source is None:  # a ReferenceDistribution: each drawn reference, at reset
            self._check_above_ground()
        low, high = np.asarray(a.control_low), np.asarray(a.control_high)
        self._hover_list = self.hover.tolist()
        self._span_up = (cfg.action_scale * (high - self.hover)).tolist()
        self._span_down = (cfg.action_scale * (self.hover - low)).tolist()
        self._max_err2 = cfg.max_pos_error * cfg.max_pos_error  # inf, not OverflowError, past 1e154
        self._n_obs = n_obs
        self._init_scale = 1.0
        self.state = None
        self.step_index = 0
        # --- render_mode="rerun": episode recording (flightrl.envs.recording) ---
        self._rerun = None
        if render_mode == "rerun":
            from flightrl.envs.recording import EpisodeRecording

            self._rerun = EpisodeRecording(self, self.render_kwargs)
        self._frames = None  # --- render_mode="rgb_array": a FrameRenderer, made at the first render()
        # --- residual: the classical controller the agent's action is added to ---
        self._residual = None
        self._base = [0.0] * self.n_act
        if cfg.residual:
            self._residual = make_controller(cfg.residual, self)

    # ---------------------------------------------------------------------------- layout
    def _layout(self) -> list[tuple[str, int, int]]:
        """(name, start, end) of each observation block; stored in policies to check shapes."""
        sizes = [("pos_error", 3), ("vel_error", 3), ("lookahead", 3 * self.config.lookahead),
                 ("attitude", 9), ("att_error_6d", 6), ("rate_error", 3),
                 ("prev_action", self.n_act)]
        if self.config.action_history:
            sizes.append(("action_history", self.config.action_history * self.n_act))
        if self._rpm_nodes:
            sizes.append(("rotor_speed", len(self._rpm_nodes)))
        if self.config.lookahead_att:
            sizes.append(("att_lookahead", 6 * self.config.lookahead))
        if self.config.pos_integral > 0:
            sizes.append(("pos_integral", 3))
        if self.config.fine_scale > 0:
            sizes.append(("pos_fine", 3))
        if self.config.att_fine_scale > 0:
            sizes.append(("att_fine", 3))
        if self.config.residual:
            sizes.append(("residual_base", self.n_act))
        if self.config.privileged:
            sizes.append(("privileged", 12 + 2 * self._perturb.n_motors + len(self._rpm_all)))
        out, i = [], 0
        for name, n in sizes:
            out.append((name, i, i + n))
            i += n
        return out

    def _check_above_ground(self) -> None:
        """ValueError if the reference, flown from `config.origin_agl` m above flat ground, goes
        lower than the aircraft's crash height (`AircraftSpec.min_agl`, m of its CG above the
        ground): it would fly into the ground. The message gives the lowest point and the start
        height it needs."""
        z = self._ref["pos"][: self.max_steps + 1, 2]
        lowest = float(np.min(z))
        a, start = self.spec_aircraft, float(self.config.origin_agl)
        if start + lowest >= a.min_agl - 1e-6:  # 1e-6 m: float rounding of the heights
            return
        need = math.ceil((a.min_agl - lowest) * 100.0 - 1e-6) / 100.0
        t_low = float(self._ref["t"][int(np.argmin(z))])
        spec = str(getattr(self.reference, "spec", self.config.manoeuvre))
        low = start + lowest
        where = f"{low:.2f} m above" if low >= 0.0 else f"{-low:.2f} m below"
        raise ValueError(
            f"the reference {spec} goes {-lowest:.2f} m below its start: its lowest point "
            f"(t = {t_low:.2f} s) is {where} the ground when starting {start:g} m up, lower than "
            f"{a.name}'s crash height {a.min_agl:g} m, so it would fly into the ground; start at "
            f"least {need:g} m above the ground (origin_agl, --origin-agl {need:g})")

    def _tabulate_reference(self):
        """Sample the reference once, on the agent-step grid plus the look-ahead horizon."""
        n = self.max_steps + 1 + self.config.lookahead * self.stride
        t = np.arange(n) * self.dt - self.config.lead_in_s
        s = self.reference.sample(t)
        rot = frames.quat_to_rotmat(s.quat)
        k, h = self.config.lookahead, self.stride
        m = self.max_steps + 1
        look = np.stack([s.pos[j * h: j * h + m] for j in range(1, k + 1)], axis=1)
        rot_t = np.swapaxes(rot, 1, 2)
        # Row i (flattened): p_ref, v_ref, p_ref(t + k h) x K, R_ref^T; see `_observe`.
        stack = np.concatenate([s.pos[:m, None], s.vel[:m, None], look, rot_t[:m]], axis=1)
        out = {"t": t, "pos": s.pos, "vel": s.vel, "quat": s.quat, "rates": s.rates, "rot": rot,
               "rows": np.ascontiguousarray(stack.reshape(m, -1)), "rates_list": s.rates[:m].tolist()}
        if self.config.lookahead_att:  # (m, K, 3, 3): R_ref(t + k h)^T, k = 1..K
            out["rot_ahead_t"] = np.stack([rot_t[j * h: j * h + m] for j in range(1, k + 1)], axis=1)
        return out

    # ------------------------------------------------------------------------------- API
    def set_init_scale(self, scale: float) -> None:
        """Scale the initial-offset bounds (a training curriculum); 1 = as configured."""
        if not 0.0 <= scale <= 1.0:
            raise ValueError(f"init scale must be in [0, 1], got {scale}")
        self._init_scale = float(scale)

    def set_reward_weight(self, name: str, value: float) -> None:
        """Change one reward weight (a training curriculum), e.g. ("pos", 8.0)."""
        if name not in {f.name for f in dataclasses.fields(RewardWeights)}:
            raise ValueError(f"unknown reward weight {name!r}")
        self.config.reward = dataclasses.replace(self.config.reward, **{name: float(value)})

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        seed = check_seed(seed)
        if self.sim is None:
            raise gym.error.ClosedEnvironmentError("FlightEnv.reset(): the env is closed")
        if self._rerun is not None:  # --- render_mode="rerun" ---
            self._rerun.begin(seed)
        super().reset(seed=seed)
        rng = self.np_random
        c = self._init_scale
        r = dataclasses.replace(self.config.init, pos=self.config.init.pos * c,
                                att=self.config.init.att * c, vel=self.config.init.vel * c,
                                rates=self.config.init.rates * c)
        if self._source is not None:
            self.reference = self._source.draw(rng)
            self._ref = self._tabulate_reference()
            self._check_above_ground()
            self._load_events()
        self._restore_events()
        ref = self._ref
        k = 0
        if self.config.random_start > 0.0:
            k = int(rng.integers(0, int(self.config.random_start * self.max_steps) + 1))
        ic = InitialState(
            pos=ref["pos"][k] + _random_unit(rng) * rng.uniform(0.0, r.pos),
            vel=ref["vel"][k] + _random_unit(rng) * rng.uniform(0.0, r.vel),
            quat=frames.quat_mul(ref["quat"][k], frames.quat_from_axis_angle(
                _random_unit(rng), np.deg2rad(rng.uniform(0.0, r.att)))),
            rates=ref["rates"][k] + _random_unit(rng) * rng.uniform(0.0, r.rates),
        )
        if options and "initial_state" in options:
            ic = options["initial_state"]
        self.initial_state = ic
        self.wind.reset(np.random.default_rng(rng.integers(2**63)))
        physics = self._randomize(rng, options)  # the model's physics knobs, written with the controls
        hover_controls = dict(zip(self.spec_aircraft.control_props, self.hover.tolist(), strict=True))
        self.state = self.spec_aircraft.reset(self.sim, ic, {**hover_controls, **physics})  # rotor spin-up
        self.measured_state = self._noise.measure(self.state) if self._noise else self.state
        self.step_index = k
        self._event_next = 0
        self._apply_events()
        self._prev = [0.0] * self.n_act
        self._history = [0.0] * (self.config.action_history * self.n_act)  # flat, newest first
        self._integral, self._integral_step = [0.0, 0.0, 0.0], k
        self._wind_now = None  # (mean, gust) ENU m/s as last written; calm air writes none
        self._apply_wind()
        if self._residual is not None:
            self._residual.reset(LeadTable(self, self._residual.gains.lead_s))
            self._next_base()
        obs = self.observation()
        info = {"t": k * self.dt, "initial_state": ic.as_dict(), "reference": self.reference.spec}
        if self.randomization is not None:
            info["randomization"] = dict(self.randomization)
        return obs, info

    def step(self, action):
        if self.state is None:
            raise gym.error.ResetNeeded("FlightEnv.step() before reset(): call reset() first")
        a = self._check_action(action)
        applied = a
        if self._residual is not None:  # --- residual: the controller's action plus the agent's ---
            k = self.config.residual_scale
            applied = [min(1.0, max(-1.0, b + k * x)) for b, x in zip(self._base, a, strict=True)]
        if self._fifo is not None:  # --- randomize: actuation latency (whole agent steps) ---
            self._fifo.append(applied)
            applied = self._fifo.popleft()
        hover, up, down = self._hover_list, self._span_up, self._span_down
        for node, ai, h, su, sd in zip(self._control_nodes, applied, hover, up, down, strict=True):
            node.set_double_value(h + ai * (su if ai >= 0.0 else sd))
        if self._event_next < len(self._events):
            self._apply_events()
        self.sim.step(self.substeps)
        self.step_index += 1
        self._apply_wind()
        self.state = st = self.sim.state()
        if self._history:  # the previous action joins the history as this step's becomes it
            self._history = self._prev + self._history[:-self.n_act]
        self.measured_state = self._noise.measure(st) if self._noise is not None else st
        if self._residual is not None:
            self._next_base()
        if self._noise is not None:  # --- randomize: observe the measured state, score the true one ---
            obs = self._observe(self.measured_state, a)[0]
            terms = self._observe(st, a)[1]
        else:
            obs, terms = self._observe(st, a)
        if self.config.privileged:
            obs = np.concatenate([obs, self._privileged()])
        w = self.config.reward
        tracking = (w.pos * terms["pos"] + w.vel * terms["vel"] + w.att * terms["att"]
                    + w.rate * terms["rate"])
        if w.pos_abs:
            tracking += w.pos_abs * math.sqrt(terms["pos"])
        effort = w.action * terms["action"] + w.smooth * terms["smooth"]
        reward = w.alive - min(tracking, w.cost_cap) - effort
        reason = st.fault
        if not reason and terms["pos"] > self._max_err2:
            reason = "position error beyond bound"
        terminated = bool(reason)
        if terminated:
            reward = -w.crash_penalty + (reward if math.isfinite(reward) else 0.0)
            if reason == "nan":
                obs = np.zeros_like(obs)
        truncated = not terminated and self.step_index >= self.max_steps
        self._prev = a
        info = {"t": self.step_index * self.dt, "reward_terms": terms, "termination": reason,
                "pos_error": math.sqrt(terms["pos"]) if math.isfinite(terms["pos"]) else math.inf}
        if self._rerun is not None:  # --- render_mode="rerun" ---
            self._rerun.record(reward, terminated, truncated, info)
        return obs, float(reward), terminated, truncated, info

    # --------------------------------------------------------------------------- helpers
    def _load_events(self) -> None:
        """The reference's events as (agent step, property, node, value), in time order."""
        out = []
        events = getattr(self.reference, "events", None)  # a ReferenceDistribution has none
        for t, prop, value in (events() if events is not None else []):
            try:
                node = self.sim.node(prop)
            except KeyError:
                raise ValueError(f"the reference {self.reference.spec} sets the property {prop!r}, "
                                 f"which aircraft {self.spec_aircraft.name} does not have") from None
            step = max(0, math.ceil((t + self.config.lead_in_s) / self.dt - 1e-9))
            out.append((step, prop, node, float(value)))
        self._events = sorted(out, key=lambda e: e[0])
        self._event_next = len(self._events)  # none due before a reset

    def _apply_events(self) -> None:
        """Write the events due by the current agent step (keeping each property's old value)."""
        while self._event_next < len(self._events) and (
                self._events[self._event_next][0] <= self.step_index):
            _, prop, node, value = self._events[self._event_next]
            self._event_saved.setdefault(prop, (node, node.get_double_value()))
            node.set_double_value(value)
            self._event_next += 1

    def _restore_events(self) -> None:
        """Write back the values the last episode's events changed."""
        for node, value in self._event_saved.values():
            node.set_double_value(value)
        self._event_saved.clear()

    def _check_action(self, action) -> list[float]:
        """Validated, clipped action as a list of floats (the fast path avoids numpy calls)."""
        if type(action) is not np.ndarray or action.dtype.kind != "f":
            try:  # bool, int and float only: no strings, complex, datetimes or objects
                arr = np.asarray(action)
            except (TypeError, ValueError, RuntimeError):  # RuntimeError: a tensor needing grad
                arr = None
            if arr is None or arr.dtype.kind not in "biuf":
                raise ValueError(
                    f"action must be a real array of shape ({self.n_act},), got "
                    f"{' '.join(repr(action).split())[:120]}"  # one line, however big
                ) from None
            action = arr.astype(np.float64)
        if action.shape != (self.n_act,):
            raise ValueError(f"action must have shape ({self.n_act},), got shape {action.shape}")
        a = action.tolist()
        if not math.isfinite(sum(a)) and not all(map(math.isfinite, a)):  # 1e308 + 1e308 is inf
            raise ValueError(f"action must be finite, got {a}")
        return [-1.0 if x < -1.0 else (1.0 if x > 1.0 else x) for x in a]

    def _apply_wind(self) -> None:
        if self.wind.is_calm:
            return
        st = self.state
        agl = st.agl if st is not None else self.config.origin_agl
        speed = float(np.linalg.norm(st.vel)) if st is not None else 0.0
        mean, gust = self.wind.step(self.step_index * self.dt, self.dt, agl, speed)
        self.sim.set_wind(mean, gust)
        self._wind_now = (mean, gust)

    def _next_base(self) -> None:
        """The residual controller's action for the coming step, from the state just observed
        (zeros once the state is not finite: the episode is over)."""
        if self.state.fault == "nan":
            self._base = [0.0] * self.n_act
            return
        base = np.clip(self._residual.act(self), -1.0, 1.0)
        self._base = [float(x) if math.isfinite(x) else 0.0 for x in base]

    def _privileged(self) -> np.ndarray:
        """The `privileged` block, from the true state (see the module docstring)."""
        v = self.state.values
        rot = v[16:25]
        i = self.step_index if self.step_index < self.max_steps else self.max_steps
        s = self._ref["rows"][i]
        wind = (0.0, 0.0, 0.0) if self._wind_now is None else self._wind_now[0] + self._wind_now[1]
        out = [*_in_body(*wind, rot), *_in_body(v[0] - s[0], v[1] - s[1], v[2] - s[2], rot),
               *_in_body(v[3] - s[3], v[4] - s[4], v[5] - s[5], rot)]
        d = self.randomization
        n = self._perturb.n_motors
        if d is None:
            out += [0.0] * (3 + 2 * n)
        else:
            out += [d["mass_scale"] - 1.0, d["inertia_scale"] - 1.0,
                    *(x - 1.0 for x in d["thrust_scale"]), *(x - 1.0 for x in d["motor_tau_scale"]),
                    float(d["latency_steps"])]
        nominal = self.spec_aircraft.nominal_rpm or 1.0
        out += [nd.get_double_value() / nominal - 1.0 for nd in self._rpm_all]
        return np.clip(np.array(out, np.float32), -OBS_BOUND, OBS_BOUND)

    def _observe(self, st, action: list[float]) -> tuple[np.ndarray, dict]:
        """The observation (see the module docstring) and the reward's cost terms.

        Row i of the reference table holds p_ref, v_ref, p_ref(t + k h) (k = 1..K) and the rows
        of R_ref^T. Each error vector e (p - p_ref, v - v_ref, p_ref(t + k h) - p, and the rows
        of R_ref^T) goes to the body frame as the row e R. Plain float arithmetic, written out:
        at ~40 numbers it beats numpy calls, and it leaves JSBSim's working set in the caches
        (hot path: this is half of the wrapper's cost per step).
        """
        i = self.step_index if self.step_index < self.max_steps else self.max_steps
        s = self._ref["rows"][i].tolist()
        v = st.values
        p0, p1, p2 = v[0], v[1], v[2]
        rot = v[16:25]
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
        a, b, c = p0 - s[0], p1 - s[1], p2 - s[2]
        e0, e1, e2 = a * r00 + b * r10 + c * r20, a * r01 + b * r11 + c * r21, a * r02 + b * r12 + c * r22
        a, b, c = v[3] - s[3], v[4] - s[4], v[5] - s[5]
        f0, f1, f2 = a * r00 + b * r10 + c * r20, a * r01 + b * r11 + c * r21, a * r02 + b * r12 + c * r22
        o = [e0, e1, e2, f0, f1, f2]
        n = 6 + 3 * self.config.lookahead
        for j in range(6, n, 3):
            a, b, c = s[j] - p0, s[j + 1] - p1, s[j + 2] - p2
            o += (a * r00 + b * r10 + c * r20, a * r01 + b * r11 + c * r21, a * r02 + b * r12 + c * r22)
        # R_ref^T R: its rows are the rows of R_ref^T times R; its first two columns are the 6-D
        # attitude error, its trace gives the attitude cost.
        a, b, c = s[n], s[n + 1], s[n + 2]
        m00, m01 = a * r00 + b * r10 + c * r20, a * r01 + b * r11 + c * r21
        a, b, c = s[n + 3], s[n + 4], s[n + 5]
        m10, m11 = a * r00 + b * r10 + c * r20, a * r01 + b * r11 + c * r21
        a, b, c = s[n + 6], s[n + 7], s[n + 8]
        m20, m21, m22 = a * r00 + b * r10 + c * r20, a * r01 + b * r11 + c * r21, a * r02 + b * r12 + c * r22
        w_ref = self._ref["rates_list"][i]
        w0, w1, w2 = v[10] - w_ref[0], v[11] - w_ref[1], v[12] - w_ref[2]
        o += (*rot, m00, m10, m20, m01, m11, m21, w0, w1, w2, *action)
        if self._history:
            o += self._history
        if self._rpm_nodes:
            nominal = self.spec_aircraft.nominal_rpm
            o += [nd.get_double_value() / nominal - 1.0 for nd in self._rpm_nodes]
        if self.config.lookahead_att:  # R_ref(t + k h)^T R, its first two columns (opt-in: numpy)
            ahead = self._ref["rot_ahead_t"][i] @ np.reshape(rot, (3, 3))
            o += ahead[:, :, :2].transpose(0, 2, 1).ravel().tolist()
        if self.config.pos_integral > 0:
            o += self._integrate(p0 - s[0], p1 - s[1], p2 - s[2], rot)
        if self.config.fine_scale > 0:
            k = 1.0 / self.config.fine_scale
            o += (math.tanh(e0 * k), math.tanh(e1 * k), math.tanh(e2 * k))
        if self.config.att_fine_scale > 0:  # the skew part of M = R_ref^T R: sin(angle) x axis
            a, b, c = s[n], s[n + 1], s[n + 2]
            m02 = a * r02 + b * r12 + c * r22
            a, b, c = s[n + 3], s[n + 4], s[n + 5]
            m12 = a * r02 + b * r12 + c * r22
            k = 0.5 / self.config.att_fine_scale
            o += (math.tanh((m21 - m12) * k), math.tanh((m02 - m20) * k), math.tanh((m10 - m01) * k))
        if self._residual is not None:
            o += self._base
        obs = np.array(o, np.float32)
        if max(o) > OBS_BOUND or min(o) < -OBS_BOUND:  # rare (a crash): skip two numpy calls
            np.clip(obs, -OBS_BOUND, OBS_BOUND, out=obs)
        prev = self._prev
        terms = {
            "pos": e0 * e0 + e1 * e1 + e2 * e2,
            "vel": f0 * f0 + f1 * f1 + f2 * f2,
            # 1 - <q, q_ref>^2 = 1 - (trace(R_ref^T R) + 1) / 4
            "att": 0.75 - 0.25 * (m00 + m11 + m22),
            "rate": w0 * w0 + w1 * w1 + w2 * w2,
            "action": sum(x * x for x in action),
            "smooth": sum((x - y) * (x - y) for x, y in zip(action, prev, strict=True)),
        }
        return obs, terms

    def _integrate(self, a: float, b: float, c: float, rot) -> list[float]:
        """Add one step of the world-frame position error (m) to the clipped integral; return
        the integral in the body frame as a fraction of its bound. Observing the state again (a
        reset) adds nothing."""
        acc = self._integral
        if self.step_index != self._integral_step:
            lim, dt = self.config.pos_integral, self.dt
            acc[:] = [min(lim, max(-lim, x + e * dt)) if math.isfinite(e) else x
                      for x, e in zip(acc, (a, b, c), strict=True)]
            self._integral_step = self.step_index
        k = 1.0 / self.config.pos_integral
        return _in_body(acc[0] * k, acc[1] * k, acc[2] * k, rot)

    def _randomize(self, rng: np.random.Generator, options: dict | None) -> dict[str, float]:
        """This episode's domain randomisation: draw it (or take options["randomization"]), set
        up the latency FIFO and the sensor noise, and return the JSBSim properties of its
        physics (`flightrl.sim.perturb`; {} when nothing is to change), which the reset writes
        with the controls. Draws nothing when off."""
        cfg, knobs = self.config.randomize, self._perturb
        given = (options or {}).get("randomization")
        if not cfg.enabled and given is None:
            self.randomization, self._fifo, self._noise = None, None, None
            if self._perturbed:  # an earlier episode flew given draws: back to nominal
                self._perturbed = False
                return knobs.settings()
            return {}
        d = check_draws(given, knobs.n_motors) if given is not None else cfg.draw(rng, knobs.n_motors)
        physics: dict[str, float] = {}
        if cfg.physical or given is not None or self._perturbed:
            scales = (d["mass_scale"], d["inertia_scale"], d["thrust_scale"], d["motor_tau_scale"])
            physics = knobs.settings(*scales)
            self._perturbed = scales != (1.0, 1.0, [1.0] * knobs.n_motors, [1.0] * knobs.n_motors)
        lag = d["latency_steps"]
        self._fifo = collections.deque([[0.0] * self.n_act for _ in range(lag)]) if lag else None
        noisy = cfg.noisy or any(d["gyro_bias"])
        self._noise = SensorNoise(cfg, d["gyro_bias"], d["noise_seed"]) if noisy else None
        self.randomization = d
        return physics

    def observation(self) -> np.ndarray:
        """The current observation (what the last step or reset returned; see the module
        docstring). Observing again changes nothing."""
        if self.state is None:
            raise gym.error.ResetNeeded("FlightEnv.observation() before reset(): call reset() first")
        obs = self._observe(self.measured_state, self._prev)[0]
        return np.concatenate([obs, self._privileged()]) if self.config.privileged else obs

    @property
    def prev_action(self) -> np.ndarray:
        """The previous (clipped) action; zeros after a reset."""
        return np.array(self._prev)

    def reference_at(self, step: int):
        """Reference (pos m, vel m/s, quat wxyz, rates rad/s) at an agent step index (steps
        past the end give the last one)."""
        i = min(step, self.max_steps)
        r = self._ref
        return r["pos"][i], r["vel"][i], r["quat"][i], r["rates"][i]

    def lookahead_at(self, step: int) -> np.ndarray:
        """The K look-ahead points the observation sees at an agent step index: reference
        positions (K, 3), m, `lookahead_s / K` apart in time."""
        j, s, k = min(step, self.max_steps), self.stride, self.config.lookahead
        return self._ref["pos"][j + s: j + s * k + 1: s]

    @property
    def reference_path(self) -> np.ndarray:
        """Reference positions at every agent step of the episode, (max_steps + 1, 3), m."""
        return self._ref["pos"][: self.max_steps + 1]

    @property
    def action_span(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(hover, up, down): control = hover + a * up for an action a >= 0, hover + a * down
        for a < 0 (each (A,), in the controls' units, `action_scale` included)."""
        return (np.array(self._hover_list), np.array(self._span_up), np.array(self._span_down))

    def rotor_rpm(self) -> np.ndarray | None:
        """The rotor speeds now, rpm (None for an aircraft without rotor-speed properties)."""
        return np.array([n.get_double_value() for n in self._rpm_all]) if self._rpm_all else None

    @property
    def recording(self):
        """With render_mode="rerun": the `flightrl.envs.recording.EpisodeRecording` (its
        ``sink``, ``paths``); else None."""
        return self._rerun

    def render(self):
        """With render_mode="rerun" the episode streams to Rerun as it is flown (see
        `flightrl.viz.rerun`); nothing is returned. With render_mode=None this does nothing."""
        if self._rerun is not None:  # --- render_mode="rerun" ---
            self._rerun.render()
        if self.render_mode == "rgb_array":  # --- render_mode="rgb_array": one video frame ---
            if self.state is None:
                raise ValueError("FlightEnv.render(): call reset() first")
            if self._frames is None:
                from flightrl.viz.video import FrameRenderer

                self._frames = FrameRenderer(aircraft=self.spec_aircraft.name,
                                             vehicle=dict(self.spec_aircraft.geometry),
                                             **self.render_kwargs)
            return self._frames.frame(self.state.pos, self.state.quat,
                                      ref_path=self._ref["pos"][: self.max_steps + 1],
                                      ref_pos=self.reference_at(self.step_index)[0],
                                      t=self.step_index * self.dt)
        return None

    def close(self) -> None:
        if getattr(self, "_rerun", None) is not None:  # --- render_mode="rerun" ---
            self._rerun.close()
        if getattr(self, "_frames", None) is not None:  # --- render_mode="rgb_array" ---
            self._frames.close()
            self._frames = None
        self.sim = None
