"""`flightrl export POLICY.pt --format onnx|torchscript|c [--out DIR]`: a trained actor as a model
file for a flight computer, checked against torch, with its interface in a JSON file beside it.

The env the policy was trained in is rebuilt from the file (aircraft, manoeuvre and
``extra["env"]``: rates, look-ahead, action scale, ...). It gives the metadata (the observation
blocks with their units and frames, the hover command and the action spans) and the parity
observations:

    logged        observations of short deterministic episodes of the policy in that env
                  (seeds 0, 1, ...; --rollout-steps in all)
    random        uniform within the observation bounds, with the elements the env clips at
                  +-100 (m, m/s, rad/s, m s) limited to the flight envelope +-ENVELOPE
                  (--envelope, default 2); rotation and previous-action elements over all of
                  [-1, 1]. logged + random = --samples (default 10,000); both must agree with
                  the torch actor to 1e-5
    full_bounds   2,000 uniform over the whole observation bounds (+-100): float32 rounding
                  alone reaches ~1e-4 there (torch against itself), so this set only has to
                  agree to 1e-3, which still catches a wrong weight or activation

Files (in --out, default logs/export/<policy name>): <name>.onnx, <name>.torchscript.pt or
<name>.h, and <model file>.json. See docs/deploying.md.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_SAMPLES = 10_000
DEFAULT_ROLLOUT_STEPS = 2_000
DEFAULT_ENVELOPE = 2.0
FULL_BOUNDS_SAMPLES = 2_000
FULL_BOUNDS_TOL = 1e-3

# What each observation block holds (flightrl.envs.flight_env's module docstring):
# name -> (unit, frame, content). R: body FLU -> world ENU; p, v world ENU; w body rates.
OBS_BLOCKS: dict[str, tuple[str, str, str]] = {
    "pos_error": ("m", "body FLU",
                  "R^T (p - p_ref): position minus reference position (world ENU), in the body frame"),
    "vel_error": ("m/s", "body FLU",
                  "R^T (v - v_ref): velocity minus reference velocity (world ENU), in the body frame"),
    "lookahead": ("m", "body FLU",
                  "R^T (p_ref(t + k h) - p) for k = 1..K, x y z of k = 1 first: where the reference "
                  "will be, relative to the vehicle"),
    "attitude": ("1", "body FLU -> world ENU",
                 "R, the rotation taking body vectors into the world frame, row-major "
                 "(R00 R01 R02 R10 ... R22); its last row is the body-frame up direction"),
    "att_error_6d": ("1", "body FLU -> reference body",
                     "R_ref^T R: its first column (3), then its second column (3)"),
    "rate_error": ("rad/s", "body FLU", "w - w_ref: body angular rate minus the reference's"),
    "prev_action": ("action, [-1, 1]", "controls",
                    "the previous action, clipped to [-1, 1], in control order (zeros at the "
                    "first step)"),
    "action_history": ("action, [-1, 1]", "controls",
                       "the H actions before the previous one, newest first, each in control "
                       "order (zeros before the episode's first steps)"),
    "rotor_speed": ("1", "-", "rotor rpm / nominal rpm - 1, one per rotor"),
    "att_lookahead": ("1", "body FLU -> reference body at t + k h",
                      "R_ref(t + k h)^T R for k = 1..K, each as att_error_6d (6 per k)"),
    "pos_integral": ("m s", "body FLU",
                     "R^T I, I the integral over the episode of p - p_ref (world ENU), each world "
                     "axis clipped to +-pos_integral"),
    "pos_fine": ("1", "body FLU",
                 "tanh(pos_error / fine_scale), fine_scale in m: the position error magnified "
                 "near zero"),
    "att_fine": ("1", "body FLU",
                 "tanh(s / att_fine_scale), s the sine vector of R_ref^T R (axis x sin(angle)), "
                 "att_fine_scale in rad: the attitude error magnified near zero"),
    "residual_base": ("action, [-1, 1]", "controls",
                      "the classical controller's action for this step (residual policies: the "
                      "network's action x residual_scale is added to it)"),
}
_CLIPPED_UNITS = {"m", "m/s", "rad/s", "m s"}


# ------------------------------------------------------------------------------ the env
def build_env(policy: Any, name: str):
    """(FlightEnv of the policy's training settings, notes). Falls back to the hover manoeuvre
    if the policy's own cannot be built here (e.g. a CSV file that is not present)."""
    from flightrl.agents.policy_file import check_interface, env_settings, trained_aircraft
    from flightrl.envs.flight_env import FlightEnv

    aircraft = trained_aircraft(policy) or "quadrotor"
    manoeuvre = str((policy.extra or {}).get("manoeuvre") or "hover")
    settings = env_settings(policy)
    notes = []
    try:
        env = FlightEnv(aircraft=aircraft, manoeuvre=manoeuvre, **settings)
    except (ValueError, OSError) as e:
        notes.append(f"manoeuvre {manoeuvre!r} not available here ({e}); rollouts fly hover")
        env = FlightEnv(aircraft=aircraft, manoeuvre="hover", **settings)
    check_interface(policy, env.obs_layout, env.n_act, aircraft, name)
    return env, notes


def rollout_observations(env, policy: Any, steps: int, max_episodes: int = 20) -> np.ndarray:
    """Observations (N <= steps, D) of deterministic episodes of ``policy`` (seeds 0, 1, ...)."""
    out: list[np.ndarray] = []
    for seed in range(max_episodes):
        if len(out) >= steps:
            break
        obs, _ = env.reset(seed=seed)
        while len(out) < steps:
            out.append(obs)
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            if terminated or truncated:
                break
    return np.asarray(out, np.float32).reshape(len(out), -1)


def envelope_bounds(env, envelope: float) -> tuple[np.ndarray, np.ndarray]:
    """The observation bounds with the +-100-clipped elements limited to +-envelope."""
    low = env.observation_space.low.astype(np.float64).copy()
    high = env.observation_space.high.astype(np.float64).copy()
    wide = high > 1.0
    low[wide] = np.maximum(low[wide], -envelope)
    high[wide] = np.minimum(high[wide], envelope)
    return low, high


def parity_sets(env, policy: Any, samples: int, rollout_steps: int, envelope: float,
                seed: int) -> list:
    """The logged, random and full_bounds :class:`ParitySet` s (see the module docstring)."""
    from flightrl.agents.export import PARITY_TOL, ParitySet

    rng = np.random.default_rng(seed)
    logged = rollout_observations(env, policy, min(rollout_steps, samples))
    n_random = samples - len(logged)
    low, high = envelope_bounds(env, envelope)
    rand = rng.uniform(low, high, (n_random, len(low))).astype(np.float32)
    full = rng.uniform(env.observation_space.low, env.observation_space.high,
                       (FULL_BOUNDS_SAMPLES, len(low))).astype(np.float32)
    sets = []
    if len(logged):
        sets.append(ParitySet("logged", logged, PARITY_TOL,
                              f"{len(logged)} observations of deterministic episodes (seeds 0, 1, "
                              f"...) of {env.reference.spec!r} on {env.config.aircraft}"))
    if n_random:
        sets.append(ParitySet("random", rand, PARITY_TOL,
                              f"{n_random} uniform within the observation bounds, the elements in "
                              f"m, m/s, rad/s, m s limited to +-{envelope:g}"))
    sets.append(ParitySet("full_bounds", full, FULL_BOUNDS_TOL,
                          f"{FULL_BOUNDS_SAMPLES} uniform within the whole observation bounds "
                          "(+-100 m, m/s, rad/s): float32 rounding alone reaches ~1e-4 here"))
    return sets


# ------------------------------------------------------------------------------ metadata
def observation_metadata(env) -> dict[str, Any]:
    """The observation layout: blocks with sizes, units, frames, contents and bounds."""
    from flightrl.envs.flight_env import OBS_BOUND

    space = env.observation_space
    blocks = []
    for name, i0, i1 in env.obs_layout:
        unit, frame, content = OBS_BLOCKS.get(
            name, ("?", "?", "see the FlightEnv module docstring (flightrl.envs.flight_env)"))
        blocks.append({"name": name, "start": int(i0), "end": int(i1), "size": int(i1 - i0),
                       "unit": unit, "frame": frame, "content": content,
                       "low": float(space.low[i0]), "high": float(space.high[i0])})
    cfg = env.config
    return {
        "size": int(space.shape[0]), "dtype": "float32",
        "frames": "world ENU (x east, y north, z up); body FLU (x forward, y left, z up); "
                  "R rotates body vectors into the world frame",
        "clip": f"every element clipped to +-{OBS_BOUND:g}; the rotation and previous-action "
                "entries lie in [-1, 1] by construction; a non-finite state gives an all-zero "
                "observation",
        "lookahead": {"K": int(cfg.lookahead), "lookahead_s": float(cfg.lookahead_s),
                      "h_s": float(env.stride * env.dt), "h_steps": int(env.stride)},
        "blocks": blocks,
    }


def action_metadata(env) -> dict[str, Any]:
    """The action -> physical command mapping of the env (hover, spans, clipping)."""
    a = env.spec_aircraft
    scale = float(env.config.action_scale)
    hover, up, down = env.action_span  # what env.step applies
    controls = []
    for i, (name, prop) in enumerate(zip(a.control_names, a.control_props, strict=True)):
        controls.append({"index": i, "name": name, "property": prop,
                         "low": float(a.control_low[i]), "high": float(a.control_high[i]),
                         "hover": float(hover[i]), "span_up": float(up[i]),
                         "span_down": float(down[i])})
    return {
        "size": int(env.n_act), "range": [-1.0, 1.0], "action_scale": scale,
        "clip": "clip each element to [-1, 1] first (the network's tanh output already is)",
        "mapping": "command_i = hover_i + a_i * span_up_i if a_i >= 0 else hover_i + a_i * "
                   "span_down_i, span_up = action_scale (high - hover), span_down = "
                   "action_scale (hover - low): 0 is the hover command, +-1 the ends of "
                   "action_scale of the range on each side",
        "hold": "the command is held for one agent step (1 / agent_hz s)",
        "controls": controls,
    } | ({"residual": {
        "controller": env.config.residual, "scale": float(env.config.residual_scale),
        "mapping": "a_i = clip(base_i + residual_scale * network_i, -1, 1), base = the "
                   "classical controller's action (the residual_base block); a_i then maps "
                   "to the command as above"}} if env.config.residual else {})


def training_command(path: Path, extra: dict) -> str | None:
    """How the policy was trained, if known: ``extra["command"]``, a ``config.toml`` beside the
    file (a run directory) or the file's row in a README.md table beside it (policies/)."""
    cmd = extra.get("command")
    if isinstance(cmd, str) and cmd:
        return cmd
    if (path.parent / "config.toml").is_file():
        return f"flightrl train --config {path.parent / 'config.toml'}"
    readme = path.parent / "README.md"
    if readme.is_file():
        for line in readme.read_text(errors="replace").splitlines():
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if len(cells) >= 2 and re.match(rf"^`{re.escape(path.name)}`", cells[0]):
                return cells[1].replace("`", "")
    return None


def metadata(env, policy: Any, path: Path, notes: list[str]) -> dict[str, Any]:
    """Everything `flightrl export` writes about the interface (see docs/deploying.md)."""
    a, cfg = env.spec_aircraft, env.config
    extra = dict(policy.extra or {})
    info: dict[str, Any] = {
        "aircraft": {"name": a.name, "model": a.model, "description": a.description},
        "rates": {"agent_hz": float(cfg.agent_hz), "sim_hz": float(cfg.sim_hz),
                  "agent_dt_s": float(env.dt), "sim_steps_per_agent_step": int(env.substeps)},
        "observation": observation_metadata(env),
        "action": action_metadata(env),
        "training": {"command": training_command(path, extra),
                     "algo": extra.get("algo"), "step": extra.get("step"),
                     "actor": extra.get("actor"), "manoeuvre": extra.get("manoeuvre"),
                     "eval": extra.get("eval")},
        "env_settings": dict(extra.get("env") or {}),
    }
    if notes:
        info["notes"] = notes
    return info


# ------------------------------------------------------------------------------ the command
def export_policy(path: str | os.PathLike, fmt: str, out: str | os.PathLike | None = None,
                  samples: int = DEFAULT_SAMPLES, rollout_steps: int = DEFAULT_ROLLOUT_STEPS,
                  envelope: float = DEFAULT_ENVELOPE, seed: int = 0):
    """Export the policy file ``path`` as ``fmt`` (see the module docstring); returns the
    `flightrl.agents.export.ExportResult`. ValueError / OSError for bad input."""
    from flightrl.agents.export import check_format, export, prepare_out_dir, read_policy

    check_format(fmt)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ValueError(f"--samples must be an integer >= 1, got {samples!r}")
    if not isinstance(rollout_steps, int) or rollout_steps < 0:
        raise ValueError(f"--rollout-steps must be an integer >= 0, got {rollout_steps!r}")
    if not (math.isfinite(envelope) and envelope > 0):
        raise ValueError(f"--envelope must be > 0, got {envelope!r}")
    path = Path(path)
    policy = read_policy(path)
    stem = path.name[:-3] if path.name.endswith(".pt") else path.stem
    out_dir = prepare_out_dir(Path(out) if out is not None else Path("logs") / "export" / stem)
    env, notes = build_env(policy, os.fspath(path))
    try:
        sets = parity_sets(env, policy, samples, rollout_steps, envelope, seed)
        info = metadata(env, policy, path, notes)
        first = sets[0]
        obs0 = first.obs[0]
        info["example"] = {
            "description": f"observation 0 of the {first.name} parity set and the torch actor's "
                           "action for it: a vector to test an integration with",
            "obs": [float(x) for x in obs0],
            "action": [float(x) for x in np.asarray(policy(obs0), np.float32)]}
    finally:
        env.close()
    return export(policy, fmt, out_dir, stem, sets, info, source=path)


def _cmd_export(args: argparse.Namespace) -> int:
    result = export_policy(args.policy, args.format, args.out, samples=args.samples,
                           rollout_steps=args.rollout_steps, envelope=args.envelope, seed=args.seed)
    size = result.model.stat().st_size
    print(f"wrote {result.model} ({size / 1024:.1f} kB) and {result.metadata.name}")
    for name, r in result.parity.items():
        print(f"  parity {name:11s} max |diff| {r['max_abs_diff']:.2e} <= {r['tolerance']:g} over "
              f"{r['observations']} observations (torch vs itself {r['torch_self_diff']:.1e})")
    return 0


def register_cli(sub: Any) -> None:
    """Add the `export` subcommand."""
    p = sub.add_parser("export", help="export a trained policy as ONNX, TorchScript or a C header",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policy", metavar="POLICY.pt", help="trained policy file (TD3/DDPG actor)")
    p.add_argument("--format", required=True, metavar="onnx|torchscript|c",
                   help="onnx (checked with onnxruntime), torchscript, or c (one C99 header)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default logs/export/<policy name>)")
    p.add_argument("--samples", type=int, default=DEFAULT_SAMPLES, metavar="N",
                   help="logged + random parity observations (default %(default)s)")
    p.add_argument("--rollout-steps", type=int, default=DEFAULT_ROLLOUT_STEPS, metavar="N",
                   help="of which at most N logged from episodes of the policy (default %(default)s)")
    p.add_argument("--envelope", type=float, default=DEFAULT_ENVELOPE, metavar="X",
                   help="random observations: m, m/s, rad/s elements within +-X (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random observations")
    p.set_defaults(func=_cmd_export)
