"""Domain randomisation of a `FlightEnv`: the `[env.randomize]` table, its per-episode draws, and
the sensor noise.

`Randomization` is the `EnvConfig.randomize` field. Every field is off by default, and an env
whose randomisation is all off behaves, and draws random numbers, exactly as one without it.
When any field is on, the env draws a fresh set of values at every reset from its `np_random`,
after the initial state and the wind seed, so a seeded episode repeats and starts in the same
state as the nominal episode with that seed:

- mass_scale, inertia_scale: [lo, hi]; the vehicle's mass, and each of its principal moments
  of inertia, times U(lo, hi) (1 = nominal), independently.
- thrust_scale: motor i's thrust coefficient times U(lo, hi) (quadrotor, 4 motors; rc-heli:
  the main and the tail rotor's blade-pitch gain, i.e. their thrust per unit of command).
  One [lo, hi] for every motor (each drawn on its own), or one [lo, hi] per motor.
- motor_tau_scale: motor i's time constant times U(lo, hi) (quadrotor: the 35 ms speed lag;
  rc-heli: the main rotor's 25 ms collective and cyclic servos, the tail's 15 ms servo); one
  range, or one per motor, as thrust_scale.
- latency_steps: [lo, hi], whole agent steps drawn uniformly from lo..hi: each action reaches
  the controls that many steps after it is given (a FIFO, filled with the hover command at
  reset). 1 step is 20 ms at 50 Hz.
- pos_noise (m, world axes), vel_noise (m/s, world axes), att_noise (rad, a rotation about each
  body axis), rate_noise (rad/s, body axes): standard deviations of white Gaussian noise, new at
  every agent step, on what the observation (and `env.measured_state`, which the classical
  controllers fly on) sees. gyro_bias (rad/s): standard deviation of a bias on each body rate,
  drawn once per episode and constant through it.

Ranges with equal ends fix a value (e.g. mass_scale = [1.2, 1.2]). The hover command stays the
nominal one: the policy must cope. Rewards, crashes and the flight log use the true state.

The draws (`draw`) are a JSON-able dict (`info["randomization"]` at reset, the flight log's
``ic.randomization``); `FlightEnv.reset(options={"randomization": draws})` flies those values
instead of new draws, which is how a replay without a seed rebuilds the episode.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from flightrl import frames
from flightrl.sim.jsbsim import State

MAX_LATENCY_STEPS = 50
# (low, high) allowed for the ends of each range.
SCALE_BOUNDS = {"mass_scale": (0.1, 5.0), "inertia_scale": (0.1, 5.0),
                "thrust_scale": (0.0, 2.0), "motor_tau_scale": (0.1, 10.0)}
# Largest standard deviation accepted for each noise field (m, m/s, rad, rad/s, rad/s).
NOISE_BOUNDS = {"pos_noise": 10.0, "vel_noise": 10.0, "att_noise": 1.0, "rate_noise": 10.0,
                "gyro_bias": 1.0}
DRAW_KEYS = ("mass_scale", "inertia_scale", "thrust_scale", "motor_tau_scale", "latency_steps",
             "gyro_bias", "noise_seed")

Range = tuple[float, ...]


@dataclass
class Randomization:
    """Domain randomisation ranges (see the module docstring); None / 0 = off."""

    mass_scale: Range | None = None  # [lo, hi], x nominal mass
    inertia_scale: Range | None = None  # [lo, hi], x each nominal principal moment of inertia
    thrust_scale: Range | tuple[Range, ...] | None = None  # [lo, hi], or one per motor; x C_T
    motor_tau_scale: Range | tuple[Range, ...] | None = None  # as thrust_scale; x time constant
    latency_steps: tuple[int, ...] | None = None  # [lo, hi] whole agent steps
    pos_noise: float = 0.0  # m, std, world axes
    vel_noise: float = 0.0  # m/s, std, world axes
    att_noise: float = 0.0  # rad, std of a small rotation about each body axis
    rate_noise: float = 0.0  # rad/s, std, body axes
    gyro_bias: float = 0.0  # rad/s, std of the per-episode constant bias on each body rate

    def __post_init__(self) -> None:
        for key in ("mass_scale", "inertia_scale"):
            v = getattr(self, key)
            if v is not None:
                setattr(self, key, _range(v, key, *SCALE_BOUNDS[key]))
        for key in ("thrust_scale", "motor_tau_scale"):
            v = getattr(self, key)
            if v is None:
                continue
            if isinstance(v, (list, tuple)) and v and all(isinstance(x, (list, tuple)) for x in v):
                setattr(self, key, tuple(_range(r, f"{key}[{i}]", *SCALE_BOUNDS[key])
                                         for i, r in enumerate(v)))
            else:
                setattr(self, key, _range(v, key, *SCALE_BOUNDS[key]))
        if self.latency_steps is not None:
            v = self.latency_steps
            ok = (isinstance(v, (list, tuple)) and len(v) == 2
                  and all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) for x in v))
            if not ok or not 0 <= v[0] <= v[1] <= MAX_LATENCY_STEPS:
                raise ValueError(f"randomize.latency_steps must be [lo, hi], whole agent steps with "
                                 f"0 <= lo <= hi <= {MAX_LATENCY_STEPS}, got {v!r}")
            self.latency_steps = (int(v[0]), int(v[1]))
        for key, top in NOISE_BOUNDS.items():
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= top:
                raise ValueError(f"randomize.{key} must be a standard deviation in [0, {top:g}], "
                                 f"got {v!r}")
            setattr(self, key, float(v))

    # ------------------------------------------------------------------------ what is on
    @property
    def enabled(self) -> bool:
        """Any field on: the env draws at every reset."""
        return self != Randomization()

    @property
    def physical(self) -> bool:
        """Any of mass, inertia, thrust or time constant on (the JSBSim model is changed)."""
        return any(getattr(self, k) is not None
                   for k in ("mass_scale", "inertia_scale", "thrust_scale", "motor_tau_scale"))

    @property
    def noisy(self) -> bool:
        """Any sensor noise or gyro bias on."""
        return any(getattr(self, k) > 0.0 for k in NOISE_BOUNDS)

    def check_for(self, aircraft: str, n_motors: int, mass_inertia: bool) -> None:
        """ValueError if the aircraft cannot fly these settings: per-motor ranges that do not
        match its `n_motors`, or knobs its model lacks."""
        for key in ("thrust_scale", "motor_tau_scale"):
            v = getattr(self, key)
            if v is None:
                continue
            if n_motors == 0:
                raise ValueError(f"randomize.{key}: aircraft {aircraft!r} has no motor knobs in its "
                                 "model (latency and sensor noise work on any aircraft)")
            if _per_motor(v) and len(v) != n_motors:
                raise ValueError(f"randomize.{key}: {len(v)} ranges, aircraft {aircraft!r} has "
                                 f"{n_motors} motors (or give one [lo, hi] for all)")
        for key in ("mass_scale", "inertia_scale"):
            if getattr(self, key) is not None and not mass_inertia:
                raise ValueError(f"randomize.{key}: aircraft {aircraft!r} has no mass/inertia knobs "
                                 "in its model (latency and sensor noise work on any aircraft)")

    # --------------------------------------------------------------------------- drawing
    def draw(self, rng: np.random.Generator, n_motors: int) -> dict[str, Any]:
        """One episode's values, from `rng`, always in the same order (a field that is off
        draws its nominal value), so turning one field on leaves the others' draws alone."""
        one = (1.0, 1.0)
        mass = float(rng.uniform(*(self.mass_scale or one)))
        inertia = float(rng.uniform(*(self.inertia_scale or one)))
        thrust = [float(rng.uniform(*r)) for r in _ranges(self.thrust_scale, n_motors)]
        tau = [float(rng.uniform(*r)) for r in _ranges(self.motor_tau_scale, n_motors)]
        lo, hi = self.latency_steps or (0, 0)
        latency = int(rng.integers(lo, hi + 1))
        bias = rng.normal(size=3)
        bias = (bias * self.gyro_bias).tolist() if self.gyro_bias else [0.0, 0.0, 0.0]
        seed = int(rng.integers(2**63))
        return {"mass_scale": mass, "inertia_scale": inertia, "thrust_scale": thrust,
                "motor_tau_scale": tau, "latency_steps": latency, "gyro_bias": bias,
                "noise_seed": seed}


def check_draws(draws: Mapping[str, Any], n_motors: int) -> dict[str, Any]:
    """A draws dict (as `Randomization.draw` returns) checked and normalised; ValueError
    naming what is wrong (a missing key, a wrong count, a value out of range)."""
    if not isinstance(draws, Mapping):
        raise ValueError(f"randomization draws must be a dict, got {type(draws).__name__}")
    missing = [k for k in DRAW_KEYS if k not in draws]
    if missing:
        raise ValueError(f"randomization draws lack {missing}")
    try:
        d = {"mass_scale": float(draws["mass_scale"]), "inertia_scale": float(draws["inertia_scale"]),
             "thrust_scale": [float(x) for x in draws["thrust_scale"]],
             "motor_tau_scale": [float(x) for x in draws["motor_tau_scale"]],
             "latency_steps": int(draws["latency_steps"]),
             "gyro_bias": [float(x) for x in draws["gyro_bias"]],
             "noise_seed": int(draws["noise_seed"])}
    except (TypeError, ValueError) as e:
        raise ValueError(f"bad randomization draws ({e})") from None
    if len(d["thrust_scale"]) != n_motors or len(d["motor_tau_scale"]) != n_motors:
        raise ValueError(f"randomization draws: {n_motors} motor scales expected")
    if len(d["gyro_bias"]) != 3:
        raise ValueError("randomization draws: gyro_bias needs 3 values (rad/s)")
    values = [d["mass_scale"], d["inertia_scale"], *d["thrust_scale"], *d["motor_tau_scale"],
              *d["gyro_bias"]]
    if not all(map(math.isfinite, values)) or not 0 <= d["latency_steps"] <= MAX_LATENCY_STEPS:
        raise ValueError(f"randomization draws out of range: {dict(draws)}")
    for key in ("mass_scale", "inertia_scale"):
        lo, hi = SCALE_BOUNDS[key]
        if not lo <= d[key] <= hi:
            raise ValueError(f"randomization draws: {key} {d[key]} outside [{lo}, {hi}]")
    for key in ("thrust_scale", "motor_tau_scale"):
        lo, hi = SCALE_BOUNDS[key]
        if not all(lo <= x <= hi for x in d[key]):
            raise ValueError(f"randomization draws: {key} {d[key]} outside [{lo}, {hi}]")
    return d


class SensorNoise:
    """What the sensors report: the true `State` plus white Gaussian noise, new at every call,
    and a constant gyro bias (rad/s, body FLU). pos m and vel m/s are perturbed on world axes,
    the attitude by a small body-frame rotation, the body rates on body axes; specific force,
    height and the fault flag are passed through."""

    def __init__(self, config: Randomization, gyro_bias, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.std = np.repeat([config.pos_noise, config.vel_noise, config.att_noise,
                              config.rate_noise], 3)
        self.bias = np.asarray(gyro_bias, float)

    def measure(self, st: State) -> State:
        n = self.rng.standard_normal(12) * self.std
        v = list(st.values)
        for i in range(6):
            v[i] += float(n[i])
        rv = n[6:9]
        angle = float(np.linalg.norm(rv))
        if angle > 0.0:
            q = frames.quat_mul(np.asarray(v[6:10]), frames.quat_from_axis_angle(rv / angle, angle))
            q = q / np.linalg.norm(q)
            v[6:10] = q.tolist()
            v[16:25] = frames.quat_to_rotmat(q).ravel().tolist()
        w = n[9:12] + self.bias
        for i in range(3):
            v[10 + i] += float(w[i])
        return State(v, st.agl, st.fault)


def _range(v, key: str, lo: float, hi: float) -> tuple[float, float]:
    ok = isinstance(v, (list, tuple)) and len(v) == 2 and all(
        isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) for x in v)
    if ok:
        a, b = float(v[0]), float(v[1])
        ok = math.isfinite(a) and math.isfinite(b) and lo <= a <= b <= hi
    if not ok:
        raise ValueError(f"randomize.{key} must be a range [lo, hi] with {lo:g} <= lo <= hi <= "
                         f"{hi:g} (equal ends fix the value), got {v!r}")
    return (a, b)


def _per_motor(v) -> bool:
    return bool(v) and isinstance(v[0], tuple)


def _ranges(v, n: int) -> list[tuple[float, float]]:
    """The per-motor ranges of a thrust_scale / motor_tau_scale value (None: nominal)."""
    if v is None:
        return [(1.0, 1.0)] * n
    return list(v) if _per_motor(v) else [v] * n

