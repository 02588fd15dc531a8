"""`flightrl eval`: fly a policy or a classical controller over seeded episodes and score them.

    flightrl eval (--policy CKPT | --controller pid)
                  (--manoeuvre SPEC | --trajectory FILE.csv | --suite standard) ...

Protocol (notes/evaluation-suite.md): deterministic control; episode i uses seed `seed + i`,
which seeds both the small initial offset around the entry hover (`EVAL_INIT`: 0.1 m, 2 deg,
0.05 m/s, 0.05 rad/s by default) and the wind; a 2 s hover lead-in (`lead_in_s`) precedes the
reference and is left out of every metric. The classical baseline sees the same reference
look-ahead as a policy (it samples the reference itself, `PIDGains.lead_s` ahead).

Python API (used by the trainer):
- `evaluate(agent, manoeuvre_spec, episodes, seed, ...) -> dict`: one manoeuvre, the record below.
- `run_suite(agent, suite="standard", ...) -> dict`: a whole suite, the eval.json object below.
- `STANDARD_SUITE`: the Q0-Q8 quadrotor suite as a list of `SuiteEntry` (data, easy to extend);
  `position_defined` marks the references defined by a position (all but the in-place flips).
  `RC_HELI_SUITE` (H0-H5, rc-heli) and `AH1S_SUITE` (A0-A4, ADS-33-style hover tasks, ah1s) are
  the helicopter suites; `SUITES` names them all ("standard", "rc-heli", "ah1s") and
  `SUITE_AIRCRAFT` gives each one's default aircraft.
- `load_actor(path, env)`: a trained policy file as `policy(obs) -> action`, with its
  observation layout checked against the env's.
`agent` is a controller name ("pid"), a policy file path, a callable `factory(env) -> policy`
(to evaluate a bare `policy(obs) -> action`, pass `lambda env: policy`), or a policy object
returned by `flightrl.agents.ddpg.load_policy` (its layout is checked). With `out_dir=None`
nothing is written, which is the fast path for periodic evaluation during training.

eval.json (schema "flightrl.eval/1"; NaN and inf are written as null)
------------------------------------------------------------------------
Top level:
- ``schema`` (str), ``created`` (ISO-8601 local time), ``command`` (str: the equivalent
  `flightrl eval ...` command line, every option explicit), ``wall_s`` (s, total).
- ``versions``: {``flightrl``, ``jsbsim``, ``numpy``, ``python``, ``git`` (commit, "+dirty"
  when the tree had changes; "" if unknown)}; ``machine``: {``platform``, ``cpus``}.
- ``agent``: {``kind``: "controller" | "policy" | "factory", ``name``: str}.
- ``settings``: {``aircraft``, ``episodes`` (per entry), ``seed`` (first seed), ``lead_in_s`` (s),
  ``init`` ({pos m, att deg, vel m/s, rates rad/s}), ``wind`` (the --wind spec or null),
  ``env_overrides`` (object)}.
- ``suite``: the suite name, or null for a single manoeuvre.
- ``manoeuvres``: {entry id: manoeuvre record}, in run order.
- ``position_defined``: {``entries``, ``entries_all_success``, ``success_count``,
  ``n_episodes``} over the position-defined entries (errored entries count as failed).

Manoeuvre record (what `evaluate` returns):
- ``id``, ``label`` (str), ``spec`` (the canonical manoeuvre spec, or the CSV path), ``wind``
  (canonical wind spec), ``kind`` ("tracking" | "step" | "flip" | "inverted"), ``position_defined`` (bool),
  ``agent`` ({kind, name}; only in what `evaluate` returns, eval.json has it at the top),
  ``metric_options`` (the opts given to `flightrl.evaluation.metrics.episode_metrics`, times in s of the
  episode clock, i.e. including the lead-in), ``headline`` (list of metric keys shown in the
  summary), ``seeds`` (list of int), ``wall_s`` (s).
- ``aggregate``: `flightrl.evaluation.metrics.aggregate` of the episodes: ``n_episodes``,
  ``success_count``, ``success_rate``, ``crash_count``, ``crash_rate``, ``reasons`` {reason: n},
  ``metrics`` {key: {``mean``, ``ci95`` (95 % t half-width), ``worst``, ``n``}}.
- ``episodes``: one object per episode: ``seed``, ``steps``, ``terminated`` (bool), ``reason``
  (str), ``wall_s`` (s), ``flight_log`` / ``rrd`` (paths relative to the output directory, or
  null), ``metrics`` (the flat dict of `episode_metrics`; keys and units in
  `flightrl.evaluation.metrics`).
- ``error`` (str, suite only): the entry could not be set up (e.g. its reference failed to
  build); it then has no aggregate or episodes and counts as failed.

Files under the output directory: ``eval.json``, ``summary.md`` (the summary table in
Markdown with the command, date and machine), ``flights/<id>_seed<S>.npz`` (every episode,
`flightrl.flightlog` format) and, with ``--rerun save``, ``rerun/<id>_seed<S>.rrd``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import json
import math
import os
import platform
import re
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import flightrl
from flightrl import flightlog
from flightrl.envs.flight_env import FlightEnv, InitRanges
from flightrl.manoeuvres import Flip, InvertedHover, Reference, Step, make
from flightrl.evaluation.metrics import aggregate, episode_metrics, format_table, track
from flightrl.envs.rollout import Policy, rollout
from flightrl.sim.wind import make_wind

SCHEMA = "flightrl.eval/1"
EVAL_INIT = {"pos": 0.1, "att": 2.0, "vel": 0.05, "rates": 0.05}  # m, deg, m/s, rad/s
DEFAULT_LEAD_IN_S = 2.0
DEFAULT_EPISODES = 10
DEFAULT_SUITE_EPISODES = 5

AgentSource = str | os.PathLike | Callable[[FlightEnv], Policy]


# ------------------------------------------------------------------------------------ suite
@dataclass(frozen=True)
class SuiteEntry:
    """One reference of a suite. `spec`: manoeuvre spec; `wind`: wind spec; `kind`: metric kind
    (None: from the manoeuvre); `options`: extra `episode_metrics` opts (e.g. a stricter
    success_threshold in m); `position_defined`: the reference is a position to track (False
    for attitude-only references such as in-place flips); `headline`: the metric keys shown in
    the summary (empty: a default by kind)."""

    id: str
    spec: str
    label: str
    wind: str = "calm"
    kind: str | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    position_defined: bool = True
    headline: tuple[str, ...] = ()


_W_STEADY3 = "steady:speed=3"
_W_DRYDEN = "dryden:w20=25,severity=3"
_W_GUST = "gust:speed=4,at=12"  # env clock: 10 s after the 2 s lead-in
_REC = ("recovery_s", "post_event_max_m")

STANDARD_SUITE: list[SuiteEntry] = [
    SuiteEntry("Q0", "hover:duration=30", "hover 30 s"),
    SuiteEntry("Q1a", "hover:duration=30", "hover, steady 3 m/s", _W_STEADY3),
    SuiteEntry("Q1b", "hover:duration=30", "hover, steady 6 m/s", "steady:speed=6"),
    SuiteEntry("Q1c", "hover:duration=30", "hover, Dryden W20 25 ft/s sev 3", _W_DRYDEN),
    SuiteEntry("Q1d", "hover:duration=30", "hover, Dryden W20 50 ft/s sev 4",
               "dryden:w20=50,severity=4"),
    SuiteEntry("Q1e", "hover:duration=30", "hover, 1-cos gust 4 m/s at 10 s", _W_GUST, headline=_REC),
    SuiteEntry("Q1f", "hover:duration=30", "hover, steady 3 + Dryden 25 + gust 4",
               f"{_W_STEADY3}+{_W_DRYDEN}+{_W_GUST}", headline=_REC),
    # Steps hold 8 s so that settling (0.1 m band) and the steady-state error can be measured.
    SuiteEntry("Q2a", "step:dx=1,hold=8", "step dx = +1 m"),
    SuiteEntry("Q2b", "step:dx=0,dz=1,hold=8", "step dz = +1 m"),
    SuiteEntry("Q2c", "step:dx=0,dz=-1,hold=8", "step dz = -1 m"),
    SuiteEntry("Q2d", f"step:dx=0,dyaw={math.pi / 2:.6f},hold=8", "step dyaw = 90 deg"),
    SuiteEntry("Q3a", "circle:radius=2,speed=1,laps=3", "circle r 2 m, 1 m/s",
               headline=("tilt_rms_deg", "effort")),
    SuiteEntry("Q3b", "circle:radius=2,speed=2,laps=3", "circle r 2 m, 2 m/s",
               headline=("tilt_rms_deg", "effort")),
    SuiteEntry("Q3c", "circle:radius=2,speed=4,laps=3", "circle r 2 m, 4 m/s",
               headline=("tilt_rms_deg", "effort")),
    SuiteEntry("Q4a", "figure-eight:amplitude=2,period=12", "figure-eight A 2 m, 12 s"),
    SuiteEntry("Q4b", "figure-eight:amplitude=2,period=8", "figure-eight A 2 m, 8 s"),
    SuiteEntry("Q4c", "figure-eight:amplitude=2,period=5", "figure-eight A 2 m, 5 s"),
    # 0.6 m would pass by hovering in place on a 0.2 m figure: success needs < 0.1 m.
    SuiteEntry("Q4d", "figure-eight:amplitude=0.2,period=3", "figure-eight A 0.2 m, 3 s",
               options={"success_threshold": 0.1}),
    SuiteEntry("Q5", "helix:radius=2,period=8,climb=0.5,turns=3", "helix r 2 m, 8 s/lap, 0.5 m/s"),
    SuiteEntry("Q6a", "power-loop:radius=1.5,speed=4.5,loops=1", "power loop x1",
               headline=("rate_rmse_radps",)),
    SuiteEntry("Q6b", "power-loop:radius=1.5,speed=4.5,loops=3", "power loop x3",
               headline=("rate_rmse_radps",)),
    SuiteEntry("Q7a", "barrel-roll:radius=1.5,speed=4.5,drift=0.5", "barrel roll",
               headline=("rate_rmse_radps",)),
    SuiteEntry("Q7b", "matty-flip:radius=1.5,speed=4.5", "Matty flip",
               headline=("rate_rmse_radps",)),
    SuiteEntry("Q8a", "flip:n=1", "in-place flip x1", position_defined=False),
    SuiteEntry("Q8b", "flip:n=2", "in-place flip x2", position_defined=False),
    SuiteEntry("Q8c", "flip:n=3", "in-place flip x3", position_defined=False),
    SuiteEntry("Q8d", "roll:n=1", "in-place roll x1", position_defined=False),
]

# Small RC helicopter (notes/evaluation-suite.md H0-H5), on rc-heli. Flip/roll success by the issue's
# helicopter bar: back within 1 m of the hover point, less than 2 m of height lost.
_HELI_FLIP = {"radius": 1.0, "max_alt_loss": 2.0}
RC_HELI_SUITE: list[SuiteEntry] = [
    SuiteEntry("H0", "hover:duration=15", "hover 15 s"),
    SuiteEntry("H1", "step:dx=5,dz=5,at=5,smooth=5,hold=5",
               "hover-translate-hover to (5, 0, 5) m"),
    # 4 laps of 2 pi 5 m in 15 s of cruise: 8.4 m/s (bank ~55 deg), plus the 2 s speed ramps.
    SuiteEntry("H2a", "nose-in-funnel:radius=5,speed=8.4,laps=4", "nose-in funnel r 5 m, 4 rev in 15 s",
               headline=("tilt_rms_deg", "vel_rmse_mps")),
    # What policies/heli-funnel.pt was trained on (configs/heli-funnel.toml): 5.3 m/s, ~24 s.
    SuiteEntry("H2b", "nose-in-funnel:radius=5,speed=5.3,laps=4", "nose-in funnel r 5 m, 5.3 m/s",
               headline=("tilt_rms_deg", "vel_rmse_mps")),
    SuiteEntry("H3", "tail-in-funnel:radius=5,speed=5.3,laps=4", "tail-in funnel r 5 m, 5.3 m/s",
               headline=("tilt_rms_deg", "vel_rmse_mps")),
    # One turn in 1 s, as configs/heli-roll.toml trains it.
    SuiteEntry("H4a", "flip:n=1,flip_time=1", "in-place flip, 1 s", options=_HELI_FLIP,
               position_defined=False),
    SuiteEntry("H4b", "roll:n=1,flip_time=1", "in-place roll, 1 s", options=_HELI_FLIP,
               position_defined=False),
    # Success: upside down (body z within 30 deg of down) for the whole 15 s hold and position
    # RMSE over the hold <= 0.5 m (kind "inverted", flightrl.evaluation.metrics).
    SuiteEntry("H5", "inverted-hover:inverted_time=15,roll_time=1.5", "inverted hover 15 s",
               options={"max_tilt_deg": 30.0, "rmse": 0.5}, position_defined=False),
]

# Full-size helicopter (ah1s): hover mission-task elements after ADS-33E-PRF (desired performance,
# good visual environment), in SI with the feet noted. The bounds are on the error from the
# time-parameterised reference, which is stricter than the MTE's bounds on the flown path.
FT = 0.3048  # m
AH1S_SUITE: list[SuiteEntry] = [
    SuiteEntry("A0", "hover:duration=30", "hover 30 s within 3 ft horiz, 2 ft vert",
               options={"max_horizontal_m": 3 * FT, "max_vertical_m": 2 * FT},
               headline=("pos_max_h_m", "pos_max_v_m")),
    # 180 deg in place; the reference turns in 5 s; done (heading within 5 deg for good) within
    # 10 s of the start, position within 3 ft, height within 3 ft.
    SuiteEntry("A1a", f"step:dx=0,dyaw={math.pi:.6f},at=1,smooth=5,hold=10",
               "hovering turn 180 deg left",
               options={"max_horizontal_m": 3 * FT, "max_vertical_m": 3 * FT, "max_settle_s": 10.0},
               headline=("step_settle_s", "pos_max_h_m", "pos_max_v_m")),
    SuiteEntry("A1b", f"step:dx=0,dyaw={-math.pi:.6f},at=1,smooth=5,hold=10",
               "hovering turn 180 deg right",
               options={"max_horizontal_m": 3 * FT, "max_vertical_m": 3 * FT, "max_settle_s": 10.0},
               headline=("step_settle_s", "pos_max_h_m", "pos_max_v_m")),
    # A 360 deg circle of radius 100 ft around a point, nose at the centre, in 45 s (the 5 s speed
    # ramps included: 4.79 m/s cruise); within 10 ft horizontally and 3 ft vertically.
    SuiteEntry("A2", "circle:radius=30.48,speed=4.79,laps=1,yaw=centre,ramp=5,hold=1",
               "pirouette r 100 ft, 45 s", options={"max_horizontal_m": 10 * FT,
                                                   "max_vertical_m": 3 * FT},
               headline=("pos_max_h_m", "pos_max_v_m", "vel_rmse_mps")),
    # 400 ft sideways (north, the left side); the min-snap move peaks at 34.6 kt after 7.5 s and
    # stops at 15 s; done (within 3 ft of the end point for good) within 18 s of the start;
    # within 10 ft horizontally and vertically throughout.
    SuiteEntry("A3", "step:dx=0,dy=121.92,at=1,smooth=15,hold=8", "lateral reposition 400 ft",
               options={"max_horizontal_m": 10 * FT, "max_vertical_m": 10 * FT,
                        "band": 3 * FT, "max_settle_s": 18.0},
               headline=("step_settle_s", "pos_max_h_m", "pos_max_v_m")),
    # +25 ft in 4 s, 3 s there, back down in 4 s; within 3 ft horizontally and vertically. (-25 ft
    # from the 10 m start would take the skids to 2.4 m, inside the 2.5 m ground-contact bound.)
    SuiteEntry("A4", "vertical:dz=7.62,move=4,pause=3,hold=3", "vertical manoeuvre +25 ft",
               options={"max_horizontal_m": 3 * FT, "max_vertical_m": 3 * FT},
               headline=("pos_max_h_m", "pos_max_v_m", "vel_rmse_mps")),
]

SUITES: dict[str, list[SuiteEntry]] = {"standard": STANDARD_SUITE, "rc-heli": RC_HELI_SUITE,
                                       "ah1s": AH1S_SUITE}
# The aircraft `flightrl eval --suite NAME` flies when --aircraft is not given.
SUITE_AIRCRAFT: dict[str, str] = {"standard": "quadrotor", "rc-heli": "rc-heli", "ah1s": "ah1s"}

_DEFAULT_HEADLINE = {
    "tracking": ("vel_rmse_mps",),
    "step": ("step_rise_s", "step_overshoot_pct", "step_settle_s", "step_sse"),
    "flip": ("flip_alt_loss_m", "flip_end_dist_m", "flip_peak_rate_radps"),
    "inverted": ("inverted_s", "inverted_tilt_max_deg", "inverted_pos_rmse_m"),
}
_LABELS = {  # metric key -> (short label, unit)
    "vel_rmse_mps": ("vel RMSE", "m/s"), "rate_rmse_radps": ("rate RMSE", "rad/s"),
    "tilt_rms_deg": ("tilt RMS", "deg"), "effort": ("effort", ""),
    "recovery_s": ("recovery", "s"), "post_event_max_m": ("post-gust max", "m"),
    "step_rise_s": ("rise", "s"), "step_overshoot_pct": ("OS", "%"),
    "step_settle_s": ("settle", "s"), "step_sse": ("sse", ""),
    "flip_alt_loss_m": ("alt loss", "m"), "flip_end_dist_m": ("end dist", "m"),
    "flip_peak_rate_radps": ("peak rate", "rad/s"),
    "inverted_s": ("inverted", "s"), "inverted_tilt_max_deg": ("max tilt from inverted", "deg"),
    "inverted_pos_rmse_m": ("inverted RMSE", "m"),
    "pos_max_h_m": ("max horiz", "m"), "pos_max_v_m": ("max vert", "m"),
}
TABLE_METRICS = (
    "pos_rmse_m", "pos_rmse_x_m", "pos_rmse_y_m", "pos_rmse_z_m", "pos_max_m", "pos_p95_m",
    "pos_mean_m", "pos_max_h_m", "pos_max_v_m", "att_rms_deg", "att_max_deg", "tilt_rms_deg", "vel_rmse_mps", "rate_rmse_radps",
    "effort", "du_mean", "sat_frac", "recovery_s", "post_event_max_m", "step_rise_s",
    "step_overshoot_pct", "step_settle_s", "step_sse", "flip_alt_loss_m", "flip_peak_rate_radps",
    "flip_end_pos_err_m", "flip_end_vel_err_mps", "flip_end_dist_m", "inverted_s",
    "inverted_tilt_max_deg", "inverted_pos_rmse_m", "success",
)


def select_entries(suite: str | Sequence[SuiteEntry], only: Iterable[str] | None = None) -> list[SuiteEntry]:
    """The entries of a suite (a name in `SUITES` or a list), optionally only those whose id
    starts with one of `only` (e.g. ["Q0", "Q2"])."""
    if isinstance(suite, str):
        if suite not in SUITES:
            raise ValueError(f"unknown suite {suite!r}; available: {', '.join(SUITES)}")
        entries = list(SUITES[suite])
    else:
        entries = list(suite)
    if only:
        prefixes = [p.strip() for p in only if p.strip()]
        picked = [e for e in entries if any(e.id.startswith(p) for p in prefixes)]
        if not picked:
            raise ValueError(f"--only {','.join(prefixes)} matches no suite entry; ids: "
                             f"{', '.join(e.id for e in entries)}")
        entries = picked
    return entries


# ----------------------------------------------------------------------------------- agents
def _layout_text(layout: Sequence[Sequence[Any]]) -> str:
    items = [(str(b[0]), int(b[1]), int(b[2])) for b in layout]
    total = items[-1][2] if items else 0
    return "[" + ", ".join(f"{n}:{e - s}" for n, s, e in items) + f"] ({total} elements)"


def check_policy(policy: Any, env: FlightEnv, name: str) -> None:
    """ValueError if what the policy states about its inputs/outputs differs from the env's.

    Looks at `policy.spec` (obs_dim, act_dim, obs_layout) and `policy.extra` (obs_layout)."""
    env = env.unwrapped
    spec = getattr(policy, "spec", None) or {}
    extra = getattr(policy, "extra", None) or {}
    stated = extra.get("obs_layout", spec.get("obs_layout")) if isinstance(extra, Mapping) else None
    env_layout = [(n, int(s), int(e)) for n, s, e in env.obs_layout]
    n_obs = env_layout[-1][2]
    if stated is not None:
        ours = [(str(b[0]), int(b[1]), int(b[2])) for b in stated]
        if ours != env_layout:
            raise ValueError(f"{name}: policy was trained for observation layout "
                             f"{_layout_text(ours)}, env has {_layout_text(env_layout)}")
    obs_dim = spec.get("obs_dim") if isinstance(spec, Mapping) else None
    if obs_dim is not None and int(obs_dim) != n_obs:
        raise ValueError(f"{name}: policy was trained for observation layout of {int(obs_dim)} "
                         f"elements, env has {_layout_text(env_layout)}")
    act_dim = spec.get("act_dim") if isinstance(spec, Mapping) else None
    if act_dim is not None and int(act_dim) != env.n_act:
        raise ValueError(f"{name}: policy outputs {int(act_dim)} actions, env "
                         f"{env.config.aircraft!r} takes {env.n_act}")


def load_actor(path: str | os.PathLike, env: FlightEnv) -> Policy:
    """`policy(obs) -> action` from a trained policy file (`flightrl.agents.ddpg.load_policy`).

    FileNotFoundError if missing; ValueError if the file states an observation layout (or size)
    or action count that differs from `env`'s."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such policy file")
    try:
        from flightrl.agents.ddpg import load_policy
    except ImportError as e:
        raise ValueError(f"{path}: cannot load policies here ({e})") from None
    policy = load_policy(path)
    check_policy(policy, env, str(path))
    return policy


def policy_env_settings(source: AgentSource) -> dict:
    """The env interface a trained policy was made for (rates, look-ahead, action scale), read
    from its file (`extra["env"]`); {} for controllers and callables."""
    if isinstance(source, (str, os.PathLike)) and not (isinstance(source, str) and "/" not in source
                                                       and not Path(source).suffix):
        path = Path(source)
        if not path.is_file():
            return {}
        from flightrl.agents.ddpg import load_policy

        source = load_policy(path)
    if _is_loaded_policy(source):
        return dict((getattr(source, "extra", None) or {}).get("env", {}))
    return {}


def _policy_aircraft(source: AgentSource) -> str | None:
    """The aircraft a policy file was trained on (`extra["aircraft"]`), else None."""
    if not isinstance(source, os.PathLike):
        return None
    from flightrl.agents.ddpg import load_policy

    return (getattr(load_policy(Path(source)), "extra", None) or {}).get("aircraft")


def _is_loaded_policy(obj: Any) -> bool:
    spec = getattr(obj, "spec", None)
    return isinstance(spec, Mapping) and "obs_dim" in spec and callable(obj)


def make_agent(source: AgentSource, env: FlightEnv) -> tuple[Policy, dict]:
    """(policy, {"kind", "name"}) for one env; see the module docstring for `source`."""
    from flightrl.control.registry import CONTROLLERS, make_controller

    if isinstance(source, os.PathLike):
        return load_actor(source, env), {"kind": "policy", "name": os.fspath(source)}
    if isinstance(source, str):
        if source in CONTROLLERS:
            return make_controller(source, env), {"kind": "controller", "name": source}
        if os.sep in source or "/" in source or Path(source).suffix or Path(source).exists():
            return load_actor(source, env), {"kind": "policy", "name": source}
        return make_controller(source, env), {}  # raises: unknown controller, lists them
    if _is_loaded_policy(source):
        check_policy(source, env, "policy")
        return source, {"kind": "policy", "name": type(source).__name__}
    if callable(source):
        return source(env), {"kind": "factory", "name": getattr(source, "__name__", type(source).__name__)}
    raise ValueError(f"cannot evaluate {source!r}: expected a controller name, a policy path or "
                     "a callable factory(env) -> policy")


# ---------------------------------------------------------------------------------- helpers
def entry_id(spec: str | os.PathLike | Reference) -> str:
    """A file-name-safe id of a manoeuvre: its name, or the CSV file's stem."""
    if isinstance(spec, Reference):
        text = spec.name
    elif isinstance(spec, os.PathLike) or str(spec).strip().lower().endswith(".csv"):
        text = Path(os.fspath(spec)).stem
    else:
        text = str(spec).split(":")[0]
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text.strip()) or "manoeuvre"


def kind_of(ref: Reference) -> str:
    """Metric kind of a reference: "step", "flip" (flips and rolls), "inverted" (inverted
    hover: success needs the hold flown upside down) or "tracking"."""
    if isinstance(ref, Flip):
        return "flip"
    if isinstance(ref, InvertedHover):
        return "inverted"
    if isinstance(ref, Step):
        return "step"
    return "tracking"


def _step_axis(ref: Step) -> str:
    d = {"x": ref.dx, "y": ref.dy, "z": ref.dz}
    axis = max(d, key=lambda k: abs(d[k]))
    return axis if abs(d[axis]) > 0 or not ref.dyaw else "yaw"


def metric_options(ref: Reference, kind: str, lead_in_s: float, wind: str,
                   extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """`episode_metrics` opts for a reference (times in s of the episode clock): the step time
    and axis, the flip window, the first gust's start; then `extra` on top."""
    o: dict[str, Any] = {}
    if kind == "step" and isinstance(ref, Step):
        o.update(axis=_step_axis(ref), t_step=lead_in_s + float(ref.at))
    elif kind == "flip" and isinstance(ref, Flip):
        o.update(t_start=lead_in_s + float(ref.hold),
                 t_end=lead_in_s + float(ref.hold) + int(ref.n) * float(ref.flip_time))
    elif kind == "inverted" and isinstance(ref, InvertedHover):
        t_in = lead_in_s + float(ref.hold) + float(ref.roll_time)  # rolled over: the hold starts
        o.update(t_start=t_in, t_end=t_in + float(ref.inverted_time))
    events = make_wind(wind).events
    if events and events[0].t_start < lead_in_s + ref.duration:
        o["event_t"] = float(events[0].t_start)  # the env applies wind on the episode clock
    o.update(extra or {})
    if kind in ("flip", "inverted") and ("t_start" not in o or "t_end" not in o):
        what = "flip/roll" if kind == "flip" else "inverted hover"
        raise ValueError(f"kind {kind!r} needs the {kind} window: {ref.spec!r} is not a {what}, "
                         "give options t_start and t_end (s)")
    return o


def _episode_metrics(log: flightlog.FlightLog, lead_in_s: float, kind: str,
                     opts: Mapping[str, Any]) -> dict[str, float | str]:
    """Metrics without the lead-in. An episode that crashed before the step / flip / gust it is
    scored on gets the tracking metrics of what it flew and success 0."""
    tr = track(log, lead_in_s if float(log.t[-1]) >= lead_in_s else 0.0)
    try:
        return episode_metrics(tr, kind, **opts)
    except ValueError:
        if not tr.crashed:
            raise
        keep = {k: v for k, v in opts.items() if k in ("success_threshold", "sat_level")}
        m = episode_metrics(tr, "tracking", **keep)
        m["success"] = 0.0
        return m


def _init_dict(init: InitRanges | Mapping[str, float] | None) -> dict[str, float]:
    if init is None:
        return dict(EVAL_INIT)
    if isinstance(init, InitRanges):
        return dataclasses.asdict(init)
    valid = {f.name for f in dataclasses.fields(InitRanges)}
    bad = sorted(set(init) - valid)
    if bad:
        raise ValueError(f"unknown initial-offset key(s) {bad}; valid: {', '.join(sorted(valid))}")
    return {**EVAL_INIT, **{k: float(v) for k, v in init.items()}}


def parse_init(text: str) -> dict[str, float]:
    """'pos=1,att=15' -> {"pos": 1.0, "att": 15.0} (m, deg, m/s, rad/s); others keep EVAL_INIT."""
    out: dict[str, float] = {}
    for item in filter(None, (p.strip() for p in text.split(","))):
        key, eq, raw = item.partition("=")
        try:
            value = float(raw)
        except ValueError:
            value = float("nan")
        if not eq or not math.isfinite(value) or value < 0:
            raise ValueError(f"--init: bad item {item!r}; expected key=value with value >= 0, "
                             "keys pos (m), att (deg), vel (m/s), rates (rad/s)")
        out[key.strip()] = value
    return _init_dict(out)


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def _git_commit() -> str:
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    return head + ("+dirty" if dirty else "")


def versions() -> dict[str, str]:
    """Versions that identify an evaluation: flightrl, jsbsim, numpy, python, git commit."""
    return {"flightrl": flightrl.__version__, "jsbsim": flightlog.jsbsim_version(),
            "numpy": np.__version__, "python": platform.python_version(), "git": _git_commit()}


def machine() -> dict[str, Any]:
    return {"platform": platform.platform(), "processor": platform.machine(), "cpus": os.cpu_count()}


class _Progress:
    """A tqdm bar over episodes on stderr, only when there are more than 3 and `enabled`. It
    appears at `start()` (after the first setup), so set-up errors print alone."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled, self.bar = total, enabled and total > 3, None

    def start(self) -> None:
        if self.enabled and self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, unit="ep", file=sys.stderr, dynamic_ncols=True,
                            leave=False)

    def step(self, label: str) -> None:
        self.start()
        if self.bar is not None:
            self.bar.set_description(label, refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _open_sink(rerun: Any, out_dir: Path | None):
    """(sink, owned) from None/"off", a mode string, a dict of RerunSink kwargs or a sink."""
    if rerun is None or rerun == "off":
        return None, False
    if isinstance(rerun, (str, Mapping)):
        from flightrl.viz.rerun import RerunSink

        kw = {"mode": rerun} if isinstance(rerun, str) else dict(rerun)
        if kw.get("mode") == "save":
            if out_dir is None and "directory" not in kw:
                raise ValueError("rerun 'save' needs out_dir (recordings go to <out_dir>/rerun)")
            kw.setdefault("directory", out_dir / "rerun")
        return RerunSink(**kw), True
    return rerun, False


# -------------------------------------------------------------------------------- evaluate
def _entry_setup(agent: AgentSource, entry: SuiteEntry, aircraft: str,
                 env_overrides: Mapping[str, Any], lead_in_s: float, init: dict[str, float]):
    """(env, policy, agent info, reference, metric kind, metric options) for one entry."""
    overrides = {**policy_env_settings(agent), **env_overrides, "init": init}
    ref = make(entry.spec)
    env = FlightEnv(aircraft=aircraft, reference=ref, wind=entry.wind, lead_in_s=lead_in_s,
                    **overrides)
    policy, info = make_agent(agent, env)
    kind = entry.kind or kind_of(ref)
    opts = metric_options(ref, kind, lead_in_s, env.wind.spec, entry.options)
    return env, policy, info, ref, kind, opts


def _entry_record(entry: SuiteEntry, ref: Reference, wind_spec: str, kind: str,
                  opts: Mapping[str, Any], seeds: list[int]) -> dict[str, Any]:
    return {
        "id": entry.id, "label": entry.label, "spec": ref.spec, "wind": wind_spec,
        "kind": kind, "position_defined": entry.position_defined, "metric_options": dict(opts),
        "headline": list(entry.headline or _DEFAULT_HEADLINE[kind]), "seeds": list(seeds),
    }


def fly_episodes(agent: AgentSource, entry: SuiteEntry, seeds: Sequence[int], aircraft: str,
                 env_overrides: Mapping[str, Any], lead_in_s: float, init: dict[str, float]):
    """Fly the episodes of one entry with the given seeds and score them, writing nothing:
    the unit of work of a parallel evaluation (`flightrl.evaluation.parallel`). Returns
    (record without episodes, agent info, [(seed, flight log, metrics, wall_s)])."""
    env, policy, info, ref, kind, opts = _entry_setup(agent, entry, aircraft, env_overrides,
                                                      lead_in_s, init)
    record = _entry_record(entry, ref, env.wind.spec, kind, opts, list(seeds))
    out = []
    try:
        for s in seeds:
            t0 = time.perf_counter()
            log = rollout(env, policy, seed=s, controller=info.get("name", ""))
            m = _episode_metrics(log, lead_in_s, kind, opts)
            out.append((s, log, m, time.perf_counter() - t0))
    finally:
        env.close()
    return record, info, out


def _save_episode(log: flightlog.FlightLog, m: dict, entry_id: str, s: int, out_dir: Path | None,
                  sink: Any, t0: float) -> dict[str, Any]:
    """The episode object of a record; writes its flight log (and recording) when asked.
    `wall_s` counts from `t0` (perf_counter)."""
    log.success = bool(m["success"])
    ep: dict[str, Any] = {"seed": s, "reference": log.manoeuvre, "steps": int(log.n_steps),
                          "terminated": bool(log.terminated), "reason": log.reason,
                          "flight_log": None, "rrd": None}
    name = f"{entry_id}_seed{s}"
    if out_dir is not None:
        path = flightlog.save(log, out_dir / "flights" / f"{name}.npz")
        ep["flight_log"] = path.relative_to(out_dir).as_posix()
    if sink is not None:
        rrd = sink.log_episode(log, name)
        if rrd is not None:
            rrd = Path(rrd)
            ep["rrd"] = (rrd.relative_to(out_dir).as_posix()
                         if out_dir is not None and rrd.is_relative_to(out_dir) else str(rrd))
    ep["wall_s"] = time.perf_counter() - t0
    ep["metrics"] = m
    return ep


def _finish_record(record: dict[str, Any], eps: list[dict], wall_s: float) -> dict[str, Any]:
    """Aggregate the episodes (in seed order) into the record."""
    record["aggregate"] = aggregate([e["metrics"] for e in eps])
    record["episodes"] = eps
    record["wall_s"] = wall_s
    return record


def _evaluate_entry(agent: AgentSource, entry: SuiteEntry, episodes: int, seed: int,
                    aircraft: str, env_overrides: Mapping[str, Any], lead_in_s: float,
                    init: dict[str, float], out_dir: Path | None, sink: Any,
                    progress: _Progress | None, agent_info: dict) -> dict:
    t_start = time.perf_counter()
    env, policy, info, ref, kind, opts = _entry_setup(agent, entry, aircraft, env_overrides,
                                                      lead_in_s, init)
    agent_info.update(info)
    record = _entry_record(entry, ref, env.wind.spec, kind, opts,
                           [seed + i for i in range(episodes)])
    eps: list[dict] = []
    controller = agent_info.get("name", "")
    if progress is not None:
        progress.start()
    for s in record["seeds"]:
        t0 = time.perf_counter()
        log = rollout(env, policy, seed=s, controller=controller)
        m = _episode_metrics(log, lead_in_s, kind, opts)
        eps.append(_save_episode(log, m, entry.id, s, out_dir, sink, t0))
        if progress is not None:
            progress.step(entry.id)
    env.close()
    return _finish_record(record, eps, time.perf_counter() - t_start)


def evaluate(policy_or_controller_factory: AgentSource, manoeuvre_spec: str | os.PathLike | Reference,
             episodes: int = DEFAULT_EPISODES, seed: int = 0, aircraft: str = "quadrotor",
             wind: str = "calm", env_overrides: Mapping[str, Any] | None = None,
             lead_in_s: float = DEFAULT_LEAD_IN_S, kind: str | None = None,
             out_dir: str | os.PathLike | None = None, rerun: Any = None,
             options: Mapping[str, Any] | None = None, init: Mapping[str, float] | None = None,
             progress: bool = False, entry: str | None = None, workers: int = 1,
             address: str | None = None, backend: str = "auto") -> dict:
    """Fly `episodes` seeded episodes of one manoeuvre and return its record (module docstring).

    kind: "tracking" | "step" | "flip" | "inverted", None = from the manoeuvre; options: extra
    `episode_metrics` opts; init: initial-offset bounds (pos m, att deg, vel m/s, rates rad/s,
    default `EVAL_INIT`); env_overrides: more `EnvConfig` fields; out_dir: where flight logs
    (and recordings) go, None = write nothing; rerun: None/"off", a RerunSink mode, a dict of
    RerunSink kwargs, or an open RerunSink. `entry`: the id used in file names.
    workers > 1 spreads the episodes over Ray workers or local processes (`flightrl.evaluation.parallel`:
    `address` joins a Ray cluster, `backend` is "auto" | "ray" | "processes"); the metrics are
    identical to the serial run's.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    _check_workers(workers, address, backend)
    ref = make(manoeuvre_spec)
    spec = os.fspath(manoeuvre_spec) if isinstance(manoeuvre_spec, os.PathLike) else ref.spec
    wind = make_wind(wind).spec
    label = spec if wind == "calm" else f"{spec}, wind {wind}"
    e = SuiteEntry(entry or entry_id(manoeuvre_spec), spec, label, wind, kind,
                   dict(options or {}), (kind or kind_of(ref)) not in ("flip", "inverted"))
    out = Path(out_dir) if out_dir is not None else None
    sink, owned = _open_sink(rerun, out)
    bar = _Progress(episodes, progress)
    try:
        info: dict = {}
        if workers > 1:
            from flightrl.evaluation.parallel import evaluate_entries

            rec = evaluate_entries(policy_or_controller_factory, [e], episodes, seed, aircraft,
                                   dict(env_overrides or {}), lead_in_s, _init_dict(init), out,
                                   sink, bar, info, workers=workers, address=address,
                                   backend=backend)[e.id]
        else:
            rec = _evaluate_entry(policy_or_controller_factory, e, episodes, seed, aircraft,
                                  dict(env_overrides or {}), lead_in_s, _init_dict(init), out,
                                  sink, bar, info)
        rec["agent"] = info
        return rec
    finally:
        bar.close()
        if owned:
            sink.close()


def run_suite(policy_or_controller_factory: AgentSource, suite: str | Sequence[SuiteEntry] = "standard",
              episodes: int = DEFAULT_SUITE_EPISODES, seed: int = 0, aircraft: str = "quadrotor",
              wind: str | None = None, env_overrides: Mapping[str, Any] | None = None,
              lead_in_s: float = DEFAULT_LEAD_IN_S, out_dir: str | os.PathLike | None = None,
              rerun: Any = None, only: Iterable[str] | None = None,
              init: Mapping[str, float] | None = None, progress: bool = False,
              command: str = "", workers: int = 1, address: str | None = None,
              backend: str = "auto") -> dict:
    """Evaluate every entry of a suite (`episodes` each) and return the eval.json object.

    wind: None keeps each entry's own wind; a spec replaces the wind of the calm entries (the
    wind entries keep theirs). only: id prefixes to run (e.g. ["Q0", "Q2"]). An entry whose
    reference cannot be built is recorded with an "error" and counts as failed; any other
    error (a bad policy, a bad option) raises. Writes eval.json and summary.md to out_dir.
    workers, address, backend: as in `evaluate` (episodes of all entries share the workers)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    _check_workers(workers, address, backend)
    entries = select_entries(suite, only)
    if wind is not None:
        make_wind(wind)  # fail early on a bad spec
        entries = [dataclasses.replace(e, wind=wind) if make_wind(e.wind).is_calm else e
                   for e in entries]
    get_init = _init_dict(init)
    out = Path(out_dir) if out_dir is not None else None
    result = _header(command, aircraft, episodes, seed, lead_in_s, get_init, wind, env_overrides,
                     suite if isinstance(suite, str) else "custom")
    t0 = time.perf_counter()
    sink, owned = _open_sink(rerun, out)
    bar = _Progress(episodes * len(entries), progress)
    parallel: list[SuiteEntry] = []
    try:
        for e in entries:
            try:
                make(e.spec)
            except ValueError as err:
                result["manoeuvres"][e.id] = {
                    "id": e.id, "label": e.label, "spec": e.spec, "wind": e.wind, "kind": e.kind,
                    "position_defined": e.position_defined, "error": str(err).splitlines()[0]}
                for _ in range(episodes):
                    bar.step(e.id)
                continue
            if workers > 1:
                result["manoeuvres"][e.id] = None  # filled below, keeping the suite's order
                parallel.append(e)
                continue
            result["manoeuvres"][e.id] = _evaluate_entry(
                policy_or_controller_factory, e, episodes, seed, aircraft, dict(env_overrides or {}),
                lead_in_s, get_init, out, sink, bar, result["agent"])
        if parallel:
            from flightrl.evaluation.parallel import evaluate_entries

            result["manoeuvres"].update(evaluate_entries(
                policy_or_controller_factory, parallel, episodes, seed, aircraft,
                dict(env_overrides or {}), lead_in_s, get_init, out, sink, bar, result["agent"],
                workers=workers, address=address, backend=backend))
    finally:
        bar.close()
        if owned:
            sink.close()
    result["wall_s"] = time.perf_counter() - t0
    result["position_defined"] = position_defined_summary(result)
    if out is not None:
        write_outputs(result, out)
    return result


def _check_workers(workers: int, address: str | None, backend: str) -> None:
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"--workers must be an integer >= 1, got {workers!r}")
    if backend not in ("auto", "ray", "processes"):
        raise ValueError(f"backend must be one of auto, ray, processes; got {backend!r}")
    if address and workers == 1:
        raise ValueError("--address needs --workers N (N > 1): a serial evaluation runs here")


def _header(command: str, aircraft: str, episodes: int, seed: int, lead_in_s: float,
            init: dict, wind: str | None, env_overrides: Mapping[str, Any] | None,
            suite: str | None) -> dict:
    return {
        "schema": SCHEMA,
        "created": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": command,
        "versions": versions(),
        "machine": machine(),
        "agent": {},
        "settings": {"aircraft": aircraft, "episodes": episodes, "seed": seed,
                     "lead_in_s": lead_in_s, "init": init, "wind": wind,
                     "env_overrides": dict(env_overrides or {})},
        "suite": suite,
        "manoeuvres": {},
        "wall_s": 0.0,
    }


def position_defined_summary(result: Mapping) -> dict[str, int]:
    """Success over the position-defined entries of a result (errored entries fail)."""
    recs = [r for r in result["manoeuvres"].values() if r.get("position_defined")]
    aggs = [r.get("aggregate") for r in recs]
    n_ep = result["settings"]["episodes"]
    return {
        "entries": len(recs),
        "entries_all_success": sum(1 for a in aggs if a and a["success_count"] == a["n_episodes"]),
        "success_count": sum(a["success_count"] for a in aggs if a),
        "n_episodes": sum(a["n_episodes"] if a else n_ep for a in aggs),
    }


# -------------------------------------------------------------------------------- reporting
def _g(v: float | None, digits: int = 3) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}g}"


def _mean(agg: Mapping, key: str) -> float | None:
    s = agg["metrics"].get(key)
    return None if s is None else s["mean"]


def _headline_text(rec: Mapping) -> str:
    agg = rec["aggregate"]
    parts = []
    for key in rec.get("headline", ()):
        s = agg["metrics"].get(key)
        if s is None:
            continue
        label, unit = _LABELS.get(key, (key, ""))
        n_note = f" (n={s['n']})" if s["n"] < agg["n_episodes"] else ""
        parts.append(f"{label} {_g(s['mean'])}{(' ' + unit) if unit and unit != '%' else unit}{n_note}")
    return ", ".join(parts)


SUMMARY_COLUMNS = ("id", "reference", "success", "crash", "pos RMSE m (mean ± CI)", "pos max m",
                   "att RMS deg", "key metrics (mean)", "crash reasons")
MARKDOWN_EXTRA = ("spec", "wind")


def summary_rows(result: Mapping, extra: bool = False) -> list[tuple[str, ...]]:
    """One row per entry, columns `SUMMARY_COLUMNS` (+ `MARKDOWN_EXTRA` with extra=True);
    errored entries say so."""
    rows = []
    for rec in result["manoeuvres"].values():
        more = (rec["spec"], rec["wind"]) if extra else ()
        if "error" in rec:
            rows.append((rec["id"], rec["label"], "error", "-", "-", "-", "-",
                         f"ERROR: {rec['error']}", "-", *more))
            continue
        agg = rec["aggregate"]
        pos = agg["metrics"].get("pos_rmse_m", {})
        rmse = f"{_g(pos.get('mean'))} ± {_g(pos.get('ci95'))}" if pos else "-"
        reasons = ", ".join(f"{r}: {c}" for r, c in agg["reasons"].items()) or "-"
        rows.append((rec["id"], rec["label"], f"{agg['success_count']}/{agg['n_episodes']}",
                     f"{100 * agg['crash_rate']:.0f}%", rmse, _g(_mean(agg, "pos_max_m")),
                     _g(_mean(agg, "att_rms_deg")), _headline_text(rec), reasons, *more))
    return rows


def format_summary(result: Mapping, markdown: bool = False) -> str:
    """The one-row-per-entry summary table, plain text or Markdown (which adds spec and wind)."""
    rows = summary_rows(result, extra=markdown)
    if markdown:
        cols = SUMMARY_COLUMNS + MARKDOWN_EXTRA
        lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
        lines += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]
        return "\n".join(lines)
    table = [SUMMARY_COLUMNS, *rows]
    w = [max(len(r[i]) for r in table) for i in range(len(SUMMARY_COLUMNS))]
    fmt = lambda r: "  ".join(c.ljust(wi) for c, wi in zip(r, w, strict=True)).rstrip()  # noqa: E731
    return "\n".join([fmt(SUMMARY_COLUMNS), "-" * len(fmt(SUMMARY_COLUMNS)), *map(fmt, rows)])


def format_record(rec: Mapping) -> str:
    """The detailed per-metric table of one manoeuvre record (`metrics.format_table`)."""
    if "error" in rec:
        return f"{rec['id']}: ERROR: {rec['error']}"
    title = f"{rec['id']}: {rec['spec']} / wind {rec['wind']} / kind {rec['kind']}"
    return format_table({rec["id"]: rec["aggregate"]}, metrics=TABLE_METRICS, title=title)


def summary_markdown(result: Mapping, note: str = "") -> str:
    """summary.md: the summary table plus command, date, versions and machine."""
    v, mach, st = result["versions"], result["machine"], result["settings"]
    pdef = result.get("position_defined")
    lines = [f"# flightrl eval: {result['agent'].get('name', '?')} on "
             f"{result['suite'] or ', '.join(result['manoeuvres'])}", "",
             f"- command: `{result['command']}`" if result["command"] else "- command: (Python API)",
             f"- date: {result['created']}",
             f"- machine: {mach['platform']}, {mach['cpus']} CPUs; wall time {result['wall_s']:.0f} s",
             f"- versions: flightrl {v['flightrl']}, jsbsim {v['jsbsim']}, numpy {v['numpy']}, "
             f"python {v['python']}, git {v['git'] or '?'}",
             f"- protocol: {st['episodes']} episodes per entry, seeds {st['seed']}..{st['seed'] + st['episodes'] - 1}, "
             f"{st['lead_in_s']:g} s hover lead-in excluded from metrics, initial offset "
             + ", ".join(f"{k} {v:g}" for k, v in st["init"].items()) + " (m, deg, m/s, rad/s)"]
    if pdef:
        lines.append(f"- position-defined entries: {pdef['entries_all_success']}/{pdef['entries']} "
                     f"all-success, {pdef['success_count']}/{pdef['n_episodes']} episodes")
    if note:
        lines += ["", note]
    lines += ["", format_summary(result, markdown=True), ""]
    return "\n".join(lines)


def write_outputs(result: Mapping, out_dir: str | os.PathLike) -> Path:
    """Write eval.json and summary.md into out_dir; return the eval.json path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "eval.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_json_safe(result), indent=1, allow_nan=False) + "\n")
    os.replace(tmp, path)
    (out / "summary.md").write_text(summary_markdown(result))
    return path


# -------------------------------------------------------------------------------------- CLI
_EPILOG = "\n\n".join(
    f"{name} suite (--suite {name}, aircraft {SUITE_AIRCRAFT[name]}; --only takes id prefixes):\n"
    + "\n".join(f"  {e.id:4s} {e.label:42s} {e.spec}"
                + ("" if e.wind == "calm" else f"  wind {e.wind}") for e in entries)
    for name, entries in SUITES.items()) + """

examples:
  flightrl eval --controller pid --suite standard
  flightrl eval --controller pid --suite rc-heli --only H0,H5
  flightrl eval --controller pid --manoeuvre figure-eight:amplitude=2,period=8 --episodes 10
  flightrl eval --policy logs/train/run1/policy.pt --trajectory my_path.csv --rerun save
"""


def _command_line(args: argparse.Namespace, episodes: int) -> str:
    parts = ["flightrl", "eval"]
    parts += ["--policy", args.policy] if args.policy else ["--controller", args.controller]
    if args.suite:
        parts += ["--suite", args.suite] + (["--only", args.only] if args.only else [])
    elif args.trajectory:
        parts += ["--trajectory", args.trajectory]
    else:
        parts += ["--manoeuvre", args.manoeuvre]
    parts += ["--aircraft", args.aircraft, "--episodes", str(episodes), "--seed", str(args.seed)]
    if args.wind is not None:
        parts += ["--wind", args.wind]
    if args.init:
        parts += ["--init", args.init]
    parts += ["--lead-in", f"{args.lead_in:g}", "--out", str(args.out_resolved)]
    if args.rerun != "off":
        parts += ["--rerun", args.rerun]
    if args.workers > 1:
        parts += ["--workers", str(args.workers), "--backend", args.backend]
        parts += ["--address", args.address] if args.address else []
    return shlex.join(parts)


def _cmd_eval(args: argparse.Namespace) -> int:
    if args.policy and Path(args.policy).is_file():  # --- discrete-control policies (issue 9) ---
        from flightrl.training.discrete import eval_cli, is_discrete_policy

        if is_discrete_policy(args.policy):  # a q-table / model-vi / dqn controller: its own env
            if args.manoeuvre or args.trajectory or args.suite:
                raise ValueError(f"{args.policy} is a discrete-control policy: it flies the env it was "
                                 "trained on; leave out --manoeuvre, --trajectory and --suite")
            out = Path(args.out) if args.out else Path("logs") / "eval" / f"{Path(args.policy).stem}_discrete"
            return eval_cli(args.policy, args.episodes or DEFAULT_EPISODES, args.seed, out)
    if not (args.manoeuvre or args.trajectory or args.suite):
        raise ValueError("one of --manoeuvre, --trajectory or --suite is required")
    agent: AgentSource = Path(args.policy) if args.policy else args.controller
    if args.policy and not Path(args.policy).is_file():
        raise FileNotFoundError(f"{args.policy}: no such policy file")
    if args.trajectory and not Path(args.trajectory).is_file():
        raise FileNotFoundError(f"{args.trajectory}: no such trajectory file")
    if args.aircraft is None:  # the policy's own aircraft, else the suite's, else the quadrotor
        args.aircraft = (_policy_aircraft(agent) or SUITE_AIRCRAFT.get(args.suite or "")
                         or "quadrotor")
    if args.only and not args.suite:
        raise ValueError("--only needs --suite")
    episodes = args.episodes or (DEFAULT_SUITE_EPISODES if args.suite else DEFAULT_EPISODES)
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    _check_workers(args.workers, args.address, args.backend)
    if args.workers > 1:
        from flightrl.evaluation.parallel import resolve_backend

        resolve_backend(args.backend, args.address)  # Ray missing: fail before any work
    par = {"workers": args.workers, "address": args.address, "backend": args.backend}
    init = parse_init(args.init) if args.init else None
    agent_name = Path(args.policy).stem if args.policy else args.controller
    target = args.suite or (Path(args.trajectory) if args.trajectory else args.manoeuvre)
    name = f"{agent_name}_{args.suite or entry_id(target)}"
    out = Path(args.out) if args.out else Path("logs") / "eval" / name
    args.out_resolved = out
    rerun = None
    if args.rerun != "off":
        rerun = {"mode": args.rerun, "url": args.rerun_url, "grpc_port": args.port, "web": args.web}
        if args.rerun == "save":
            rerun["directory"] = out / "rerun"
    command = _command_line(args, episodes)
    only = args.only.split(",") if args.only else None
    if args.suite:
        result = run_suite(agent, args.suite, episodes, args.seed, args.aircraft, args.wind,
                           lead_in_s=args.lead_in, out_dir=out, rerun=rerun, only=only,
                           init=init, progress=True, command=command, **par)
    else:
        result = _header(command, args.aircraft, episodes, args.seed, args.lead_in,
                         _init_dict(init), args.wind, {}, None)
        t0 = time.perf_counter()
        spec = Path(args.trajectory) if args.trajectory else args.manoeuvre
        rec = evaluate(agent, spec, episodes, args.seed, args.aircraft, args.wind or "calm",
                       lead_in_s=args.lead_in, out_dir=out, rerun=rerun, init=init,
                       progress=True, **par)
        result["agent"] = rec.pop("agent")
        result["manoeuvres"][rec["id"]] = rec
        result["wall_s"] = time.perf_counter() - t0
        result["position_defined"] = position_defined_summary(result)
        write_outputs(result, out)
        print(format_record(rec))
        print()
    print(format_summary(result))
    print(f"\n{sum(len(r.get('episodes', ())) for r in result['manoeuvres'].values())} episodes "
          f"in {result['wall_s']:.1f} s; results: {out / 'eval.json'}, flight logs: {out / 'flights'}")
    return 0


def register_cli(subparsers: argparse._SubParsersAction) -> None:
    """Add the `eval` subcommand."""
    p = subparsers.add_parser(
        "eval", help="evaluate a policy or controller over seeded episodes (tables + eval.json)",
        description="Fly a trained policy or a classical controller over seeded episodes of a\n"
                    "manoeuvre, a CSV trajectory or the standard suite, and report tracking\n"
                    "metrics (mean, 95% CI, worst, success). Episode i uses seed SEED+i for its\n"
                    "initial offset and its wind; a hover lead-in precedes the reference and is\n"
                    "excluded from the metrics. Writes OUT/eval.json, OUT/summary.md, a flight\n"
                    "log per episode in OUT/flights/ and, with --rerun save, OUT/rerun/*.rrd.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", metavar="CKPT", help="trained policy file (policy.pt)")
    who.add_argument("--controller", metavar="NAME", help="classical controller, e.g. pid")
    what = p.add_mutually_exclusive_group()  # one is required, except for discrete-control policies
    what.add_argument("--manoeuvre", metavar="SPEC",
                      help="manoeuvre spec, e.g. figure-eight:amplitude=2,period=8 "
                           "(see `flightrl manoeuvres`)")
    what.add_argument("--trajectory", metavar="FILE.csv", help="trajectory CSV file to track")
    what.add_argument("--suite", choices=sorted(SUITES), help="a scripted suite (listed below)")
    p.add_argument("--only", metavar="IDS", default=None,
                   help="with --suite: comma-separated id prefixes to run, e.g. Q0,Q2")
    p.add_argument("--aircraft", default=None,
                   help="aircraft name (default: the policy's own, else the suite's, else "
                        "quadrotor)")
    p.add_argument("--episodes", type=int, default=None,
                   help=f"episodes per manoeuvre (default {DEFAULT_SUITE_EPISODES} for a suite, "
                        f"{DEFAULT_EPISODES} otherwise)")
    p.add_argument("--seed", type=int, default=0, help="first episode seed (default %(default)s)")
    p.add_argument("--wind", default=None, metavar="SPEC",
                   help="wind spec, e.g. steady:speed=3+dryden:w20=25 (default calm; with "
                        "--suite it replaces the calm entries' wind only)")
    p.add_argument("--init", default=None, metavar="K=V,...",
                   help="initial-offset bounds, e.g. pos=1,att=15 (pos m, att deg, vel m/s, "
                        "rates rad/s; default " + ",".join(f"{k}={v:g}" for k, v in EVAL_INIT.items()) + ")")
    p.add_argument("--lead-in", type=float, default=DEFAULT_LEAD_IN_S, metavar="S",
                   help="hover lead-in before the reference, s, excluded from metrics "
                        "(default %(default)s)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default logs/eval/<agent>_<manoeuvre or suite>)")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="fly episodes on N parallel workers: Ray tasks, or local processes "
                        "without Ray; same metrics as serial (default %(default)s: serial)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="with --workers: join this Ray cluster (e.g. auto, ray://head:10001) "
                        "instead of starting a local Ray instance")
    p.add_argument("--backend", choices=["auto", "ray", "processes"], default="auto",
                   help="with --workers: Ray tasks or local processes; auto = Ray when "
                        "installed (default %(default)s)")
    from flightrl.cli import add_rerun_args

    add_rerun_args(p)
    p.set_defaults(func=_cmd_eval)
