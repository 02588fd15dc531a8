"""`flightrl replay`: view logged flights in Rerun, re-simulate them, reuse them for training.

    flightrl replay FLIGHT.npz|DIR [--rerun save|serve|connect|off] [--rerun-url URL] [--port P]
                    [--bind ADDR] [--web] [--out DIR] [--force] [--resimulate] [--speed X]

Viewing: a flight log goes to Rerun through `RerunSink.log_episode`, so a replay has the same
entities and layout as a live recording. ``save`` (the default) writes ``<out>/rerun/<name>.rrd``
(out: the flight's run directory when the log sits in ``<run>/flights/``, else ``logs/replay``);
an existing recording is not overwritten without ``--force``. ``serve`` hosts a gRPC server
(on 127.0.0.1 unless ``--bind`` says otherwise), prints its URL and keeps serving until Ctrl-C;
with ``--speed X``
the flight is streamed in chunks paced at X times real time, without it is sent at once.
``connect`` streams to a running viewer. A directory replays every ``*.npz`` in it (or in its
``flights/``), sorted by name, one recording per flight, and prints a summary table. A ``.rrd``
file is not replayed but described (recording id, blueprint, rows per entity).

Re-simulation (``--resimulate``): the env is rebuilt from the log (``ic.env_config``, the
manoeuvre spec), reset with the log's seed (so the wind draws the same) and its exact initial
state (and its domain-randomisation draws, ``ic.randomization``, when it has them), and the
logged actions are flown again through JSBSim. JSBSim is deterministic, so the
states must match to round-off; a divergence above ``TOLERANCE`` is an error naming the first
step where it happened (exit 2).

Off-policy reuse (``flightrl train --prefill DIR``): `prefill_buffer` re-simulates each logged
flight's actions in an env built from the *current* training config (the log supplies only the
initial state, the seed and the actions) and stores the resulting (obs, action, reward,
next_obs, terminated, truncated) transitions. Observations, rewards and terminations are thus
exactly those of the current task, whatever reward weights, look-ahead or bounds the logged
flight was flown with; only the aircraft (the action meaning) must be the same.
"""

from __future__ import annotations

import dataclasses
import glob
import os
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flightrl import flightlog
from flightrl.envs.flight_env import EnvConfig, FlightEnv, InitRanges, RewardWeights
from flightrl.envs.randomize import Randomization
from flightrl.flightlog import FlightLog
from flightrl.sim.jsbsim import InitialState

TOLERANCE = 1e-9  # max abs state difference (m, m/s, quaternion, rad/s) of a faithful re-run
STATE_FIELDS = ("pos", "vel", "quat", "rates")
DEFAULT_OUT = Path("logs/replay")


# ------------------------------------------------------------------------------- files
def flight_files(spec: str | os.PathLike | Sequence[str | os.PathLike]) -> list[Path]:
    """Flight-log paths of a file, a directory (``*.npz`` in it, else in its ``flights/``), a
    glob pattern, or a list of those; sorted per item. ValueError if nothing matches."""
    if isinstance(spec, (list, tuple)):
        return [p for item in spec for p in flight_files(item)]
    path = Path(spec)
    if path.is_dir():
        files = sorted(path.glob("*.npz")) or sorted(path.glob("flights/*.npz"))
        if not files:
            raise ValueError(f"{path}: no flight logs (*.npz) in this directory or its flights/")
        return files
    if path.exists():
        return [path]
    if glob.has_magic(str(spec)):
        files = sorted(Path(p) for p in glob.glob(str(spec), recursive=True) if p.endswith(".npz"))
        if not files:
            raise ValueError(f"{spec}: no flight logs match this pattern")
        return files
    raise FileNotFoundError(f"{path}: no such flight log or directory")


def default_out(path: Path) -> Path:
    """Where recordings of a flight go: its run directory (``<run>/flights/x.npz``) or
    ``logs/replay``."""
    path = Path(path)
    if path.is_dir():
        return path.parent if path.name == "flights" else (
            path if (path / "flights").is_dir() else DEFAULT_OUT)
    return path.parent.parent if path.parent.name == "flights" else DEFAULT_OUT


# ------------------------------------------------------------------------ re-simulation
def env_config_from_log(log: FlightLog, source: str = "flight log") -> EnvConfig:
    """The EnvConfig a flight was flown with (``ic.env_config``; the manoeuvre spec from the log
    when it is a string). ValueError if the log lacks it or has fields this flightrl lacks."""
    raw = (log.ic or {}).get("env_config")
    if not isinstance(raw, dict):
        raise ValueError(f"{source}: no ic.env_config in the metadata, cannot rebuild its env "
                         "(logs written by flightrl.envs.rollout have it)")
    known = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ValueError(f"{source}: env_config has fields this flightrl does not know: {unknown}")
    kw = dict(raw)
    try:
        kw["reward"] = RewardWeights(**kw.get("reward", {}))
        kw["init"] = InitRanges(**kw.get("init", {}))
        kw["randomize"] = Randomization(**(kw.get("randomize") or {}))
        cfg = EnvConfig(**kw)
    except TypeError as e:
        raise ValueError(f"{source}: bad env_config ({e})") from None
    if isinstance(log.manoeuvre, str) and log.manoeuvre:
        cfg.manoeuvre = log.manoeuvre  # canonical spec of the reference actually flown
    cfg.validate()
    return cfg


def initial_state_from_log(log: FlightLog, source: str = "flight log") -> InitialState:
    """The exact initial state stored in the log (pos m, vel m/s, quat wxyz, rates rad/s)."""
    s = log.initial_state or {}
    missing = [k for k in STATE_FIELDS if k not in s]
    if missing:
        raise ValueError(f"{source}: initial_state lacks {missing}, cannot re-simulate")
    return InitialState(**{k: np.asarray(s[k], float) for k in STATE_FIELDS})


def _check_actions(log: FlightLog, env: FlightEnv, source: str) -> None:
    if log.n_actions != env.n_act:
        raise ValueError(f"{source}: {log.n_actions} logged controls but {env.config.aircraft} "
                         f"has {env.n_act} (a different aircraft?)")
    if log.aircraft and log.aircraft != env.config.aircraft:
        raise ValueError(f"{source}: flown with {log.aircraft!r}, the env is "
                         f"{env.config.aircraft!r}")


def _reset_like(env: FlightEnv, log: FlightLog, source: str,
                randomization: bool = False) -> np.ndarray:
    """Reset `env` as the logged episode began: its seed, its exact initial state and, with
    `randomization` and when the log has them (``ic.randomization``), its domain-randomisation
    draws."""
    options = {"initial_state": initial_state_from_log(log, source)}
    draws = (log.ic or {}).get("randomization")
    if randomization and draws is not None:
        options["randomization"] = draws
    try:
        obs, _ = env.reset(seed=None if log.seed is None else int(log.seed), options=options)
    except ValueError as e:
        raise ValueError(f"{source}: cannot rebuild the episode's randomisation ({e})") from None
    return obs


def resimulate(log: FlightLog, tolerance: float = TOLERANCE, source: str = "flight log") -> dict:
    """Fly the logged actions again from the logged initial state and seed; compare states.

    Returns ``max_divergence`` (max abs difference over pos m, vel m/s, quat, rates rad/s),
    ``first_step`` (first step index whose state differs by more than `tolerance`, or where the
    episode ended differently; None if faithful), ``first_field``, ``per_field`` (max abs
    difference of each state field and of the reward), ``steps``, ``ok``, ``tolerance`` and
    ``note`` (why it cannot be exact, e.g. no seed with a random wind).
    """
    env = FlightEnv(config=env_config_from_log(log, source))
    try:
        _check_actions(log, env, source)
        _reset_like(env, log, source, randomization=True)
        n = log.n_steps
        sim = {f: np.full((n, 4 if f == "quat" else 3), np.nan) for f in STATE_FIELDS}
        reward = np.full(n, np.nan)
        ended_at = None
        for i in range(n):
            _, r, term, trunc, _ = env.step(log.action[i])
            st = env.state
            for f in STATE_FIELDS:
                sim[f][i] = getattr(st, f)
            reward[i] = r
            if term or trunc:
                ended_at = i
                break
        note = ""
        if log.seed is None and not env.wind.is_calm:
            note = "the log has no seed, so a random wind cannot be reproduced"
    finally:
        env.close()
    per_field = {f: _max_abs_diff(sim[f], np.asarray(getattr(log, f), float)) for f in STATE_FIELDS}
    per_field["reward"] = _max_abs_diff(reward[:, None], np.asarray(log.reward, float)[:, None])
    per_step = np.max([_abs_diff(sim[f], np.asarray(getattr(log, f), float)).max(axis=1)
                       for f in STATE_FIELDS], axis=0) if n else np.zeros(0)
    bad = np.flatnonzero(per_step > tolerance)
    first = int(bad[0]) if len(bad) else None
    first_field = None
    if first is not None:  # the field that differs most at that step
        first_field = max(STATE_FIELDS, key=lambda f: float(_abs_diff(
            sim[f][first], np.asarray(getattr(log, f)[first], float)).max()))
    end_expected = n - 1 if (log.terminated or log.truncated) else None
    if ended_at != end_expected and (first is None or (ended_at is not None and ended_at < first)):
        first = ended_at if ended_at is not None else n - 1
        first_field = "end of episode"
    max_div = max((per_field[f] for f in STATE_FIELDS), default=0.0)
    return {"max_divergence": max_div, "first_step": first, "first_field": first_field,
            "per_field": per_field, "steps": n, "ok": first is None, "tolerance": tolerance,
            "note": note}


_resimulate = resimulate  # `replay` has a parameter of the same name


def _abs_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| with NaN == NaN counted as equal and any other NaN as infinite."""
    d = np.abs(a - b)
    both = np.isnan(a) & np.isnan(b)
    return np.where(both, 0.0, np.where(np.isnan(d), np.inf, d))


def _max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(_abs_diff(a, b).max()) if a.size else 0.0


def divergence_message(name: str, res: dict) -> str:
    """One line describing a failed re-simulation."""
    where = f"step {res['first_step']}"
    if res["first_field"] == "end of episode":
        what = "the episode ended differently"
    else:
        what = (f"{res['first_field']} diverged (max {res['max_divergence']:.3g} over the flight, "
                f"tolerance {res['tolerance']:.0e})")
    return f"{name}: re-simulation is not faithful: {what}, first at {where}" + (
        f"; {res['note']}" if res.get("note") else "")


# ------------------------------------------------------------------------------ viewing
def head(log: FlightLog, n: int) -> FlightLog:
    """The first `n` steps of a log as views (for live chunks)."""
    cut = {k: getattr(log, k)[:n] for k in flightlog.REQUIRED_ARRAYS}
    for k in flightlog.OPTIONAL_ARRAYS:
        if getattr(log, k) is not None:
            cut[k] = getattr(log, k)[:n]
    cut["reward_terms"] = {k: v[:n] for k, v in log.reward_terms.items()}
    cut["extras"] = {k: v[:n] for k, v in log.extras.items()}
    return dataclasses.replace(log, **cut)


def stream(sink: Any, log: FlightLog, name: str, speed: float | None = None) -> Path | None:
    """Send one flight to `sink`; with `speed` (live modes), in chunks of ``sink.chunk_steps``
    paced at `speed` x real time. Returns the .rrd path in save mode."""
    if speed is not None and sink.live and log.n_steps:
        if not speed > 0:
            raise ValueError(f"--speed must be > 0, got {speed}")
        t0_wall, t0 = time.perf_counter(), float(log.t[0])
        for hi in range(sink.chunk_steps, log.n_steps, sink.chunk_steps):
            sink.log_chunk(head(log, hi), name)
            due = t0_wall + (float(log.t[hi - 1]) - t0) / speed
            time.sleep(max(0.0, due - time.perf_counter()))
    return sink.log_episode(log, name)


def serve_until_interrupt(sink: Any, wait: bool = True, poll_s: float = 0.2) -> None:
    """In serve mode, keep the process (and so the gRPC server) alive until Ctrl-C.
    `wait=False` returns at once (tests)."""
    if getattr(sink, "mode", "off") != "serve" or not wait:
        return
    where = sink.web_url or sink.url
    try:
        sink.flush()
        print(f"serving the recordings at {where}; press Ctrl-C to stop", flush=True)
        while True:
            time.sleep(poll_s)
    except KeyboardInterrupt:
        print("stopped serving", flush=True)


def replay(path: str | os.PathLike, rerun: str = "save", out: str | os.PathLike | None = None,
           resimulate: bool = False, speed: float | None = None, wait: bool = True, *,
           rerun_url: str | None = None, port: int = 9876, bind: str | None = None,
           web: bool = False, tolerance: float = TOLERANCE, quiet: bool = False,
           force: bool = False) -> list[dict]:
    """Replay one flight log or a directory of them (see the module docstring).

    Returns one dict per flight: ``name``, ``path``, ``steps``, ``return``, ``reason``,
    ``success``, ``rrd`` (save mode), and with `resimulate` ``resim`` (see `resimulate`).
    All logs are loaded before anything is sent, so a corrupt one fails early (ValueError);
    in save mode, FileExistsError before anything is written if a recording exists already
    and not `force`.
    """
    from flightrl.viz.rerun import DEFAULT_BIND, RerunSink

    path = Path(path)
    files = flight_files(path)
    logs = [(f, flightlog.load(f)) for f in files]
    rows: list[dict] = []
    out_dir = Path(out) if out is not None else default_out(path)
    sink = RerunSink(rerun, directory=out_dir / "rerun" if rerun == "save" else None,
                     url=rerun_url, grpc_port=port, bind=bind or DEFAULT_BIND, web=web,
                     overwrite=force)
    try:
        if not force:
            _refuse_overwrite([sink.recording_path(f.stem) for f, _ in logs])
        for f, log in logs:
            name = f.stem
            row = {"name": name, "path": str(f), "steps": log.n_steps,
                   "return": float(log.episode_return), "reason": log.reason or (
                       "truncated" if log.truncated else ""), "success": log.success, "rrd": None}
            if resimulate:
                row["resim"] = _resimulate(log, tolerance, source=str(f))
            rrd = stream(sink, log, name, speed)
            row["rrd"] = str(rrd) if rrd is not None else None
            rows.append(row)
        sink.flush()
        serve_until_interrupt(sink, wait)
    finally:
        sink.close()
    if not quiet:
        print(summary_table(rows))
    return rows


def _refuse_overwrite(paths: Sequence[Path | None]) -> None:
    existing = [p for p in paths if p is not None and p.exists()]
    if existing:
        more = f" (and {len(existing) - 1} more)" if len(existing) > 1 else ""
        raise FileExistsError(f"{existing[0]}: a recording of this name exists already{more}; "
                              "pass --force to overwrite it, or --out DIR to write elsewhere")


def summary_table(rows: list[dict]) -> str:
    """Plain-text table: name, steps, return, reason, success, divergence, recording."""
    resim = any("resim" in r for r in rows)
    head_ = ["flight", "steps", "return", "reason", "success"] + (["divergence"] if resim else []) + [
        "recording"]
    lines = []
    for r in rows:
        cells = [r["name"], str(r["steps"]), f"{r['return']:.2f}", r["reason"] or "-",
                 {True: "yes", False: "no", None: "-"}[r["success"]]]
        if resim:
            res = r.get("resim")
            cells.append("-" if res is None else (f"{res['max_divergence']:.1e}" + (
                "" if res["ok"] else f" FAIL@{res['first_step']}")))
        cells.append(r["rrd"] or "-")
        lines.append(cells)
    widths = [max(len(h), *(len(c[i]) for c in lines)) if lines else len(h)
              for i, h in enumerate(head_)]
    fmt = "  ".join(f"{{:{'>' if h in ('steps', 'return') else '<'}{w}}}"
                    for h, w in zip(head_, widths, strict=True))
    return "\n".join(fmt.format(*c).rstrip() for c in [head_, *lines])


# ------------------------------------------------------------------------ buffer prefill
def flight_transitions(log: FlightLog, env: FlightEnv, source: str = "flight log") -> dict:
    """(obs, action, reward, next_obs, terminated, truncated) arrays of `log`'s actions flown in
    `env` (the current task) from the log's initial state and seed. Stops where `env` ends the
    episode; if the log ends first, its last transition is marked truncated. ``divergence``: max
    abs state difference from the logged flight (0 unless the env's dynamics settings differ)."""
    _check_actions(log, env, source)
    obs = _reset_like(env, log, source)
    n = min(log.n_steps, env.max_steps)
    o = np.zeros((n, obs.shape[0]), np.float32)
    no = np.zeros_like(o)
    act = np.asarray(log.action[:n], np.float32)
    rew = np.zeros(n, np.float32)
    term = np.zeros(n, bool)
    trunc = np.zeros(n, bool)
    states = np.zeros((n, 13))
    k = 0
    while k < n:
        nobs, r, te, tr, _ = env.step(np.asarray(log.action[k], float))
        o[k], no[k], rew[k], term[k], trunc[k] = obs, nobs, r, te, tr
        st = env.state
        states[k] = np.concatenate([st.pos, st.vel, st.quat, st.rates])
        obs = nobs
        k += 1
        if te or tr:
            break
    if k and not (term[k - 1] or trunc[k - 1]):
        trunc[k - 1] = True  # the log stopped first: an episode boundary, still bootstrapped
    logged = np.concatenate([np.asarray(getattr(log, f)[:k], float) for f in STATE_FIELDS], axis=1)
    return {"obs": o[:k], "action": act[:k], "reward": rew[:k], "next_obs": no[:k],
            "terminated": term[:k], "truncated": trunc[:k],
            "divergence": _max_abs_diff(states[:k], logged)}


def prefill_buffer(buffer: Any, flights_dir_or_files: str | os.PathLike | Iterable[Any],
                   env_cfg: EnvConfig) -> int:
    """Load logged flights into a replay buffer as transitions of the task `env_cfg`; return the
    number of transitions added.

    Each flight is re-simulated (see the module docstring), so observations and rewards are the
    current task's. Flights are spread over the buffer's ``n_envs`` lanes (one episode after
    another per lane, shortest lane first); unused slots of the last rows are marked invalid.
    If the flights do not fit, the later ones are dropped with a warning.
    """
    spec = flights_dir_or_files
    files = flight_files(list(spec) if not isinstance(spec, (str, os.PathLike)) else spec)
    env = FlightEnv(config=dataclasses.replace(env_cfg, random_start=0.0))  # logs start at t = 0
    try:
        if env.observation_space.shape[0] != buffer.obs_dim or env.n_act != buffer.act_dim:
            raise ValueError(f"prefill: the env has obs {env.observation_space.shape[0]}, act "
                             f"{env.n_act}; the buffer obs {buffer.obs_dim}, act {buffer.act_dim}")
        n_lanes, rows_free = buffer.n_envs, buffer.rows
        lanes: list[list[dict]] = [[] for _ in range(n_lanes)]
        lengths = [0] * n_lanes
        dropped, off_track = 0, []
        for f in files:
            tr = flight_transitions(flightlog.load(f), env, source=str(f))
            if tr.pop("divergence") > TOLERANCE:
                off_track.append(f.name)
            lane = int(np.argmin(lengths))
            if lengths[lane] + len(tr["reward"]) > rows_free:
                dropped += 1
                continue
            lanes[lane].append(tr)
            lengths[lane] += len(tr["reward"])
    finally:
        env.close()
    if dropped:
        print(f"prefill: the buffer is full, {dropped} of {len(files)} flights left out",
              file=sys.stderr)
    if off_track:
        print(f"prefill: {len(off_track)} of {len(files)} flights (e.g. {off_track[0]}) leave their "
              "logged trajectory in this env (its dynamics settings differ from the log's); "
              "their transitions are still exact for the current task", file=sys.stderr)
    cat = [{k: np.concatenate([t[k] for t in lane]) for k in lane[0]} if lane else None
           for lane in lanes]
    total = sum(lengths)
    for row in range(max(lengths, default=0)):
        obs = np.zeros((n_lanes, buffer.obs_dim), np.float32)
        nobs = np.zeros_like(obs)
        act = np.zeros((n_lanes, buffer.act_dim), np.float32)
        rew = np.zeros(n_lanes, np.float32)
        term, trunc, valid = (np.zeros(n_lanes, bool) for _ in range(3))
        for i, c in enumerate(cat):
            if c is not None and row < lengths[i]:
                obs[i], act[i], rew[i], nobs[i] = (c["obs"][row], c["action"][row],
                                                   c["reward"][row], c["next_obs"][row])
                term[i], trunc[i], valid[i] = c["terminated"][row], c["truncated"][row], True
        buffer.add(obs, act, rew, nobs, term, trunc, valid)
    return total


# --------------------------------------------------------------------------- recordings
def describe_rrd(path: str | os.PathLike) -> str:
    """Text summary of a .rrd recording: ids, blueprint views, rows per entity. ValueError
    naming the file if it is not a readable .rrd."""
    from flightrl.viz.rerun import read_rrd_info, read_rrd_summary

    info = read_rrd_info(path)
    rows = read_rrd_summary(path)
    lines = [f"{path}: recording {', '.join(info['recording_ids']) or '?'} "
             f"(application {', '.join(info['application_ids']) or '?'}), "
             f"blueprint {'yes' if info['has_blueprint'] else 'no'}, {len(info['views'])} views"]
    width = max((len(e) for e in rows), default=0)
    lines += [f"  {e:{width}s}  {n:>7d} rows" if n else f"  {e:{width}s}   static" for e, n in
              rows.items()]
    return "\n".join(lines)


__all__ = ["TOLERANCE", "describe_rrd", "env_config_from_log", "flight_files", "flight_transitions", "head",
           "initial_state_from_log", "prefill_buffer", "replay", "resimulate",
           "serve_until_interrupt", "stream", "summary_table"]
