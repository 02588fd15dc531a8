"""Running an evaluation: build the env and the agent of each entry, fly seeded episodes, score
them, and collect the records (`flightrl.evaluation.report` describes them and writes the files).

Protocol: deterministic control; episode i uses seed `seed + i`, which seeds both the small
initial offset around the entry hover (`EVAL_INIT`: 0.1 m, 2 deg, 0.05 m/s, 0.05 rad/s by
default) and the wind (and, for an entry with a randomisation in its `env`, its draws and
sensor noise); a 2 s hover lead-in (`lead_in_s`) precedes the reference and is left out of
every metric. An env is nominal unless the entry or `env_overrides` asks for a randomisation
(a policy file's env settings never carry one). The classical baseline sees the same reference look-ahead as a policy (it
samples the reference itself, `PIDGains.lead_s` ahead).

Python API:
- `evaluate(agent, manoeuvre_spec, episodes, seed, ...) -> dict`: one manoeuvre, its record.
- `evaluate_lockstep(batch_policy, manoeuvre_spec, ...) -> dict`: the same record, its episodes
  flown side by side with one batched policy call per step (the trainer's periodic evaluation).
- `run_suite(agent, suite="standard", ...) -> dict`: a whole suite (`flightrl.evaluation.suites`),
  the eval.json object.
`agent` is anything `flightrl.evaluation.agent.resolve_agent` takes: a controller name ("pid"),
a policy file path, a loaded policy, a callable `factory(env) -> policy`, or an `Agent`. A policy
file is read once per call. With `out_dir=None` nothing is written, which is the fast path for
periodic evaluation during training.

`workers > 1` spreads the episodes over Ray tasks or local processes
(`flightrl.evaluation.parallel`): the unit of work is a chunk of consecutive seeds of one entry
(`fly_episodes`); this process writes every file and aggregates the episodes in seed order, so
the metrics are identical to the serial run's (only `wall_s` differs).
"""

from __future__ import annotations

import dataclasses
import math
import os
import pickle
import re
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flightrl import flightlog
from flightrl.envs.flight_env import FlightEnv, InitRanges
from flightrl.envs.rollout import BatchPolicy, rollout, rollouts
from flightrl.evaluation import parallel
from flightrl.evaluation.agent import Agent, AgentSource, resolve_agent
from flightrl.evaluation.metrics import aggregate
from flightrl.evaluation.report import new_result, position_defined_summary, write_outputs
from flightrl.evaluation.scoring import kind_of, metric_options, score_episode
from flightrl.evaluation.suites import DEFAULT_HEADLINE, SuiteEntry, select_entries
from flightrl.manoeuvres import Reference, make
from flightrl.sim.wind import make_wind

EVAL_INIT = {"pos": 0.1, "att": 2.0, "vel": 0.05, "rates": 0.05}  # m, deg, m/s, rad/s
DEFAULT_LEAD_IN_S = 2.0
DEFAULT_EPISODES = 10
DEFAULT_SUITE_EPISODES = 5
# Episodes per entry at most: each keeps its metrics in memory and writes a flight log, and at
# ~1 s an episode this is hours of flying already.
MAX_EPISODES = 10_000


# ---------------------------------------------------------------------------------- checks
def check_episodes(episodes: int, option: str = "episodes") -> int:
    """`episodes` if it is an integer in 1..MAX_EPISODES; ValueError naming `option` otherwise."""
    if not _is_int(episodes) or not 1 <= episodes <= MAX_EPISODES:
        raise ValueError(f"{option} must be an integer from 1 to {MAX_EPISODES:,} "
                         f"(MAX_EPISODES), got {episodes!r}")
    return int(episodes)


def check_seed(seed: int, option: str = "seed") -> int:
    """`seed` if it is an integer >= 0; ValueError naming `option` otherwise."""
    if not _is_int(seed) or seed < 0:
        raise ValueError(f"{option} must be an integer >= 0, got {seed!r}")
    return int(seed)


def _is_int(x: Any) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def check_workers(workers: int, address: str | None, backend: str) -> None:
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"--workers must be an integer >= 1, got {workers!r}")
    if backend not in parallel.BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(parallel.BACKENDS)}; got {backend!r}")
    if address and workers == 1:
        raise ValueError("--address needs --workers N (N > 1): a serial evaluation runs here")


def init_bounds(init: InitRanges | Mapping[str, float] | None) -> dict[str, float]:
    """Initial-offset bounds (pos m, att deg, vel m/s, rates rad/s): `EVAL_INIT` updated by
    `init`; ValueError for an unknown key."""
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
    bounds = init_bounds(out)
    try:
        InitRanges(**bounds)  # the env's own bounds (INIT_LIMIT), named as the flag
    except ValueError as e:
        raise ValueError(f"--init: {e}") from None
    return bounds


def entry_id(spec: str | os.PathLike | Reference) -> str:
    """A file-name-safe id of a manoeuvre: its name, or the CSV file's stem."""
    if isinstance(spec, Reference):
        text = spec.name
    elif isinstance(spec, os.PathLike) or str(spec).strip().lower().endswith(".csv"):
        text = Path(os.fspath(spec)).stem
    else:
        text = str(spec).split(":")[0]
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text.strip()) or "manoeuvre"


# ------------------------------------------------------------------------------- plumbing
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


# --------------------------------------------------------------------------------- entries
@dataclasses.dataclass
class _Setup:
    """One entry, ready to fly: its env and policy, and how its episodes are scored."""

    env: FlightEnv
    policy: Any
    kind: str
    opts: dict[str, Any]
    record: dict[str, Any]  # the entry's record, without episodes


def _make_env(agent: Agent, entry: SuiteEntry, ref: Reference, aircraft: str,
              env_overrides: Mapping[str, Any], lead_in_s: float,
              init: dict[str, float]) -> FlightEnv:
    overrides = {**agent.env_settings(), **env_overrides, **entry.env, "init": init}
    return FlightEnv(aircraft=aircraft, reference=ref, wind=entry.wind, lead_in_s=lead_in_s,
                     **overrides)


def _setup(agent: Agent, entry: SuiteEntry, aircraft: str, env_overrides: Mapping[str, Any],
           lead_in_s: float, init: dict[str, float], seeds: Sequence[int]) -> _Setup:
    ref = make(entry.spec)
    env = _make_env(agent, entry, ref, aircraft, env_overrides, lead_in_s, init)
    try:
        policy = agent.policy_for(env)
        kind = entry.kind or kind_of(ref)
        opts = metric_options(ref, kind, lead_in_s, env.wind.spec, entry.options, aircraft)
    except BaseException:
        env.close()
        raise
    record = {
        "id": entry.id, "label": entry.label, "spec": ref.spec, "wind": env.wind.spec,
        "kind": kind, "position_defined": entry.position_defined, "metric_options": dict(opts),
        "headline": list(entry.headline or DEFAULT_HEADLINE[kind]), "seeds": list(seeds),
    }
    if entry.env:  # the entry's own env overrides (e.g. a fixed randomisation)
        record["env"] = dict(entry.env)
    return _Setup(env, policy, kind, opts, record)


def fly_episodes(agent: Agent, entry: SuiteEntry, seeds: Sequence[int], aircraft: str,
                 env_overrides: Mapping[str, Any], lead_in_s: float, init: dict[str, float]):
    """Fly the episodes of one entry with the given seeds and score them, writing nothing:
    the unit of work of a parallel evaluation. Returns (record without episodes,
    [(seed, flight log, metrics, wall_s)])."""
    su = _setup(agent, entry, aircraft, env_overrides, lead_in_s, init, seeds)
    out = []
    try:
        for s in seeds:
            t0 = time.perf_counter()
            log = rollout(su.env, su.policy, seed=s, controller=agent.name)
            out.append((s, log, score_episode(log, lead_in_s, su.kind, su.opts),
                        time.perf_counter() - t0))
    finally:
        su.env.close()
    return su.record, out


def _fly_task(agent, entry, seeds, aircraft, env_overrides, lead_in_s, init):
    """One chunk of episodes in a worker, with one torch thread (as the serial run)."""
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    return fly_episodes(agent, entry, seeds, aircraft, env_overrides, lead_in_s, init)


def recording_name(log: flightlog.FlightLog, entry_id: str, seed: int) -> str:
    """The name of an episode's Rerun recording: ``<agent>_<aircraft>_<entry>_seed<S>``, the
    agent being the controller's name or the policy file's ``<folder>-<stem>``, e.g.
    ``pid_quadrotor_flip_seed0`` or ``run1-policy_quadrotor_Q0_seed3``."""
    agent = str(log.controller or "agent")
    if agent.endswith((".pt", ".pth")) or "/" in agent or os.sep in agent:
        p = Path(agent)
        agent = f"{p.parent.name}-{p.stem}" if p.parent.name else p.stem
    return f"{agent}_{log.aircraft or 'aircraft'}_{entry_id}_seed{seed}"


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
        rrd = sink.log_episode(log, recording_name(log, entry_id, s))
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


def _evaluate_entry(agent: Agent, entry: SuiteEntry, seeds: range, aircraft: str,
                    env_overrides: Mapping[str, Any], lead_in_s: float, init: dict[str, float],
                    out_dir: Path | None, sink: Any, progress: _Progress) -> dict:
    t_start = time.perf_counter()
    su = _setup(agent, entry, aircraft, env_overrides, lead_in_s, init, seeds)
    eps: list[dict] = []
    progress.start()
    try:
        for s in seeds:
            t0 = time.perf_counter()
            log = rollout(su.env, su.policy, seed=s, controller=agent.name)
            m = score_episode(log, lead_in_s, su.kind, su.opts)
            eps.append(_save_episode(log, m, entry.id, s, out_dir, sink, t0))
            progress.step(entry.id)
    finally:
        su.env.close()
    return _finish_record(su.record, eps, time.perf_counter() - t_start)


def _evaluate_parallel(agent: Agent, entries: Sequence[SuiteEntry], seeds: range, aircraft: str,
                       env_overrides: Mapping[str, Any], lead_in_s: float,
                       init: dict[str, float], out_dir: Path | None, sink: Any,
                       progress: _Progress, *, workers: int, address: str | None,
                       backend: str) -> dict[str, dict]:
    """The records of `entries` with their episodes spread over `workers`; {id: record} in
    entry order. Files are written here, as the chunks come back."""
    backend = parallel.resolve_backend(backend, address)
    if backend == "processes":
        try:
            pickle.dumps(agent)
        except Exception as e:
            raise ValueError(f"cannot send the agent {agent.source!r} to worker processes ({e}): "
                             "pass a policy file, a controller name or a module-level factory") from None
    # Set up the first entry here, so that a bad policy or option fails with its own message
    # before anything is sent out.
    _setup(agent, entries[0], aircraft, env_overrides, lead_in_s, init, ()).env.close()
    size = max(1, min(len(seeds), math.ceil(len(seeds) * len(entries) / (4 * workers))))
    tasks = [(e, seeds[i:i + size]) for e in entries for i in range(0, len(seeds), size)]
    records: dict[str, dict] = {}
    eps: dict[str, dict[int, dict]] = {e.id: {} for e in entries}
    busy: dict[str, float] = {e.id: 0.0 for e in entries}
    progress.start()
    args = ((agent, e, list(chunk), aircraft, dict(env_overrides), lead_in_s, dict(init))
            for e, chunk in tasks)
    for i, (record, flown) in parallel.run_tasks(_fly_task, args, workers, backend, address,
                                                 preload=("flightrl.evaluation.runner",)):
        entry = tasks[i][0]
        records.setdefault(entry.id, record)
        for s, log, m, wall in flown:
            t0 = time.perf_counter() - wall  # wall_s: flying in the worker + writing here
            eps[entry.id][s] = _save_episode(log, m, entry.id, s, out_dir, sink, t0)
            busy[entry.id] += time.perf_counter() - t0
            progress.step(entry.id)
    out = {}
    for e in entries:
        rec = records[e.id]
        rec["seeds"] = list(seeds)
        # wall_s of an entry: its episodes' times summed over the workers (they overlap in time)
        out[e.id] = _finish_record(rec, [eps[e.id][s] for s in seeds], busy[e.id])
    return out


# -------------------------------------------------------------------------------- evaluate
def _one_entry(manoeuvre_spec: str | os.PathLike | Reference, wind: str, kind: str | None = None,
               options: Mapping[str, Any] | None = None,
               entry: str | None = None) -> tuple[SuiteEntry, Reference]:
    """The suite entry of a single-manoeuvre evaluation, and its reference."""
    ref = make(manoeuvre_spec)
    spec = os.fspath(manoeuvre_spec) if isinstance(manoeuvre_spec, os.PathLike) else ref.spec
    wind = make_wind(wind).spec
    label = spec if wind == "calm" else f"{spec}, wind {wind}"
    e = SuiteEntry(entry or entry_id(manoeuvre_spec), spec, label, wind, kind,
                   dict(options or {}), (kind or kind_of(ref)) not in ("flip", "inverted"))
    return e, ref


def evaluate(policy_or_controller_factory: AgentSource | Agent,
             manoeuvre_spec: str | os.PathLike | Reference,
             episodes: int = DEFAULT_EPISODES, seed: int = 0, aircraft: str = "quadrotor",
             wind: str = "calm", env_overrides: Mapping[str, Any] | None = None,
             lead_in_s: float = DEFAULT_LEAD_IN_S, kind: str | None = None,
             out_dir: str | os.PathLike | None = None, rerun: Any = None,
             options: Mapping[str, Any] | None = None, init: Mapping[str, float] | None = None,
             progress: bool = False, entry: str | None = None, workers: int = 1,
             address: str | None = None, backend: str = "auto") -> dict:
    """Fly `episodes` seeded episodes of one manoeuvre and return its record
    (`flightrl.evaluation.report` describes it; it also has ``agent``: {kind, name}).

    kind: "tracking" | "step" | "flip" | "inverted", None = from the manoeuvre; options: extra
    `episode_metrics` opts; init: initial-offset bounds (pos m, att deg, vel m/s, rates rad/s,
    default `EVAL_INIT`); env_overrides: more `EnvConfig` fields; out_dir: where flight logs
    (and recordings) go, None = write nothing; rerun: None/"off", a RerunSink mode, a dict of
    RerunSink kwargs, or an open RerunSink. `entry`: the id used in file names.
    workers > 1 spreads the episodes over Ray workers or local processes (`address` joins a
    Ray cluster, `backend` is "auto" | "ray" | "processes"); the metrics are identical to the
    serial run's.
    """
    episodes, seed = check_episodes(episodes), check_seed(seed)
    check_workers(workers, address, backend)
    agent = resolve_agent(policy_or_controller_factory)
    e, _ = _one_entry(manoeuvre_spec, wind, kind, options, entry)
    out = Path(out_dir) if out_dir is not None else None
    seeds = range(seed, seed + episodes)
    overrides, bounds = dict(env_overrides or {}), init_bounds(init)
    sink, owned = _open_sink(rerun, out)
    bar = _Progress(episodes, progress)
    try:
        if workers > 1:
            rec = _evaluate_parallel(agent, [e], seeds, aircraft, overrides, lead_in_s, bounds,
                                     out, sink, bar, workers=workers, address=address,
                                     backend=backend)[e.id]
        else:
            rec = _evaluate_entry(agent, e, seeds, aircraft, overrides, lead_in_s, bounds, out,
                                  sink, bar)
        rec["agent"] = agent.info
        return rec
    finally:
        bar.close()
        if owned:
            sink.close()


def evaluate_lockstep(policy: BatchPolicy, manoeuvre_spec: str | Reference,
                      episodes: int = DEFAULT_EPISODES, seed: int = 0,
                      aircraft: str = "quadrotor", wind: str = "calm",
                      env_overrides: Mapping[str, Any] | None = None,
                      lead_in_s: float = DEFAULT_LEAD_IN_S,
                      init: Mapping[str, float] | None = None, controller: str = "policy") -> dict:
    """`evaluate` for a batched policy, `policy(obs (k, obs_dim)) -> actions (k, act_dim)`: the
    episodes fly side by side in this process with one policy call per step (a network's
    forward pass costs about the same for 8 observations as for 1). Same seeds, envs and scoring
    as `evaluate`; writes nothing. The trainer's periodic evaluation uses it."""
    episodes, seed = check_episodes(episodes), check_seed(seed)
    agent = resolve_agent(lambda env: policy)
    e, ref = _one_entry(manoeuvre_spec, wind)
    seeds = range(seed, seed + episodes)
    overrides, bounds = dict(env_overrides or {}), init_bounds(init)
    t_start = time.perf_counter()
    su = _setup(agent, e, aircraft, overrides, lead_in_s, bounds, seeds)
    envs = [su.env]
    try:
        envs += [_make_env(agent, e, ref, aircraft, overrides, lead_in_s, bounds)
                 for _ in seeds[1:]]
        logs = rollouts(envs, policy, list(seeds), controller=controller)
    finally:
        for env in envs:
            env.close()
    eps = [_save_episode(log, score_episode(log, lead_in_s, su.kind, su.opts), e.id, s, None,
                         None, t_start) for s, log in zip(seeds, logs, strict=True)]
    rec = _finish_record(su.record, eps, time.perf_counter() - t_start)
    rec["agent"] = agent.info
    return rec


def run_suite(policy_or_controller_factory: AgentSource | Agent,
              suite: str | Sequence[SuiteEntry] = "standard",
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
    episodes, seed = check_episodes(episodes), check_seed(seed)
    check_workers(workers, address, backend)
    agent = resolve_agent(policy_or_controller_factory)
    entries = select_entries(suite, only)
    if wind is not None:
        make_wind(wind)  # fail early on a bad spec
        entries = [dataclasses.replace(e, wind=wind) if make_wind(e.wind).is_calm else e
                   for e in entries]
    bounds = init_bounds(init)
    overrides = dict(env_overrides or {})
    out = Path(out_dir) if out_dir is not None else None
    seeds = range(seed, seed + episodes)
    result = new_result(command, aircraft, episodes, seed, lead_in_s, bounds, wind, env_overrides,
                        suite if isinstance(suite, str) else "custom")
    result["agent"] = agent.info
    t0 = time.perf_counter()
    sink, owned = _open_sink(rerun, out)
    bar = _Progress(episodes * len(entries), progress)
    later: list[SuiteEntry] = []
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
                later.append(e)
                continue
            result["manoeuvres"][e.id] = _evaluate_entry(agent, e, seeds, aircraft, overrides,
                                                         lead_in_s, bounds, out, sink, bar)
        if later:
            result["manoeuvres"].update(_evaluate_parallel(
                agent, later, seeds, aircraft, overrides, lead_in_s, bounds, out, sink, bar,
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
