"""`flightrl sweep`: seed and hyperparameter sweeps on Ray Tune.

    flightrl sweep --config sweep.toml [--address ADDR] [--max-concurrent N] [--resume]

Every trial is an ordinary `flightrl train` run directory, `<logdir>/<sweep>/<trial>/`, so
`flightrl eval --policy .../policy.pt` and `flightrl replay .../eval` work on it unchanged.
Ray Tune schedules the trials (on a local Ray instance it starts itself, or on the cluster at
`--address`); each trial reports its periodic evaluations to Tune, which can stop poor ones
early (ASHA or the median rule). At the end it prints, and writes as `results.json` (and
`results.md`), a table per configuration: the seeds that reached the bar, steps and time to the
bar (median and worst over the seeds; a seed that never reached it counts as "never"), and the
final evaluation; the best trial's policy is copied to `best_policy.pt`.

The sweep file (TOML; unknown keys are errors that name the file and list the valid keys):

    [sweep]
    name = "hover-lr"                  # output: <logdir>/<name>/ (default: the file's stem)
    base = "configs/quad-hover.toml"   # base training config, relative to this file
                                       # (default: flightrl train's embedded default)
    logdir = "logs"
    seeds = [0, 1, 2]                  # every configuration runs with every seed
    samples = 1                        # random draws of [random] (each crossed with [grid])
    search_seed = 0                    # seed of those draws (the trial list is reproducible)
    max_concurrent = 0                 # concurrent trials; 0 = the CPUs Ray has

    [stop]
    steps = 50000                      # env steps per trial (train.steps)
    at_bar = true                      # end a trial at its first evaluation at the bar

    [bar]                              # the success bar, on a training-time evaluation
    success_rate = 1.0                 # at least
    crash_rate = 0.0                   # at most
    pos_rmse_m = 0.10                  # at most (also pos_rmse_worst_m, pos_max_m, att_rms_deg)

    [scheduler]
    kind = "fifo"                      # fifo (run every trial out) | asha | median
    metric = "score"                   # score (10 x success - RMSE, max) | pos_rmse_m | success_rate
    grace_steps = 20000                # no early stop before this many steps
    reduction_factor = 2               # ASHA

    [train]                            # fixed overrides of the base config, as in `flightrl train`
    eval_every = 5000
    [env]
    [agent]

    [grid.agent]                       # every combination of these values
    actor_lr = [1e-4, 3e-4]
    [random.agent]                     # `samples` draws of these
    critic_lr = { loguniform = [1e-4, 1e-3] }   # also uniform = [a, b], randint = [a, b], choice = [...]

A configuration is one point of [grid] x [random]; it runs once per seed. Trials are named
`c<k>-s<seed>`. Each trial runs with `min(train.torch_threads, CPUs // concurrency)` torch
threads (at least 1), so torch threads x concurrent trials <= the CPUs Ray was given; Ray also
reserves CPUs / concurrency for each trial.

Resume: `--resume` continues an interrupted sweep (Ctrl-C stops it, prints the table so far
and exits with 130; a failed trial gives exit code 1). A trial that finished (or was stopped by the
scheduler) left `done.json` in its run directory and is not run again; an unfinished one resumes
from its last checkpoint (`flightrl train --resume`). The trial list is stored in `sweep.json`:
a sweep file that no longer gives the same trials is refused.

On a cluster (`--address`), flightrl must be installed on every node and `logdir` must be on a
file system every node sees (trials write their run directories where they run).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import shutil
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightrl import atomic
from flightrl.training.config import load_toml, merge
from flightrl.training.loop import EvalResult, Hooks
from flightrl.training.offpolicy import TrainConfig, Trainer, eval_score, resolve_config

SCHEMA = "flightrl.sweep/1"
# Eval metrics the bar and the scheduler can use, and which way is better.
METRICS = {"score": "max", "success_rate": "max", "crash_rate": "min", "pos_rmse_m": "min",
           "pos_rmse_worst_m": "min", "pos_max_m": "min", "att_rms_deg": "min"}
SCHEDULERS = ("fifo", "asha", "median")
DISTRIBUTIONS = ("uniform", "loguniform", "randint", "choice")
# Set by the sweep itself, per trial: not allowed in [train], [grid] or [random].
_RESERVED = {"train.seed": "use [sweep] seeds", "train.run": "trials are named by the sweep",
             "train.logdir": "use [sweep] logdir",
             "train.torch_threads": "set it in [train]; the sweep caps it at CPUs // concurrency"}


@dataclass
class SweepSettings:
    name: str = ""
    base: str = ""
    logdir: str = "logs"
    seeds: tuple[int, ...] = (0,)
    samples: int = 1
    search_seed: int = 0
    max_concurrent: int = 0


@dataclass
class StopSettings:
    steps: int = 0  # 0 = the base config's train.steps
    at_bar: bool = True


@dataclass
class SchedulerSettings:
    kind: str = "fifo"
    metric: str = "score"
    grace_steps: int = 0  # 0 = two evaluation intervals
    reduction_factor: int = 2


@dataclass
class Trial:
    name: str
    config_id: str
    seed: int
    params: dict[str, Any]  # dotted key -> value (the configuration, without the seed)


@dataclass
class Sweep:
    path: Path
    settings: SweepSettings
    stop: StopSettings
    bar: dict[str, float]
    scheduler: SchedulerSettings
    fixed: dict  # nested overrides: {"train": {...}, "env": {...}, "agent": {...}}
    trials: list[Trial] = field(default_factory=list)

    @property
    def dir(self) -> Path:
        return Path(self.settings.logdir) / self.settings.name

    def base_config(self) -> str | None:
        return self.settings.base or None

    def trial_overrides(self, trial: Trial, torch_threads: int | None = None) -> dict:
        o = json.loads(json.dumps(self.fixed))  # a deep copy
        if self.stop.steps:
            o.setdefault("train", {})["steps"] = self.stop.steps
        for key, value in trial.params.items():
            _set(o, key, value)
        o.setdefault("train", {}).update(seed=trial.seed, run=trial.name, logdir=str(self.dir.resolve()))
        if torch_threads is not None:
            o["train"]["torch_threads"] = torch_threads
        return o

    def trial_config(self, trial: Trial, torch_threads: int | None = None) -> TrainConfig:
        return resolve_config(self.base_config(), self.trial_overrides(trial, torch_threads))


def _set(d: dict, dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split(".")
    for p in parents:
        d = d.setdefault(p, {})
    d[leaf] = value


def _flatten(d: dict, prefix: str = "", depth: int = 0, distributions: bool = False) -> dict[str, Any]:
    """{"agent": {"lr": x}} -> {"agent.lr": x}. With `distributions`, a one-key table of a list
    below the section level ({ loguniform = [a, b] }) is a value, not a table."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        leaf = distributions and depth >= 1 and isinstance(v, dict) and len(v) == 1 \
            and isinstance(next(iter(v.values())), list)
        if isinstance(v, dict) and not leaf:
            out.update(_flatten(v, key, depth + 1, distributions))
        else:
            out[key] = v
    return out


# ------------------------------------------------------------------------------- the file
_TABLES = {"sweep": SweepSettings, "stop": StopSettings, "scheduler": SchedulerSettings}
_TOP = ("sweep", "stop", "bar", "scheduler", "train", "env", "agent", "grid", "random")


def _table(data: dict, name: str, cls, where: str):
    raw = data.get(name, {})
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: [{name}] must be a table")
    valid = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(raw) - set(valid))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(repr(k) for k in unknown)} in "
                         f"[{name}]; valid keys: {', '.join(valid)}")
    try:
        return merge(cls(), raw, name)
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


def load_sweep(path: str | os.PathLike) -> Sweep:
    """Read and check a sweep file; ValueError / FileNotFoundError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"sweep file not found: {path}")
    data = load_toml(path)
    where = str(path)
    unknown = sorted(set(data) - set(_TOP))
    if unknown:
        raise ValueError(f"{where}: unknown table(s) or key(s) {', '.join(repr(k) for k in unknown)}; "
                         f"valid: {', '.join('[' + t + ']' for t in _TOP)}")
    s: SweepSettings = _table(data, "sweep", SweepSettings, where)
    stop: StopSettings = _table(data, "stop", StopSettings, where)
    sched: SchedulerSettings = _table(data, "scheduler", SchedulerSettings, where)
    s = dataclasses.replace(s, name=s.name or path.stem)
    if s.base:
        base = Path(s.base)
        if not base.is_absolute():
            base = (path.parent / base) if (path.parent / base).is_file() or not base.is_file() else base
        if not base.is_file():
            raise FileNotFoundError(f"{where}: [sweep] base config not found: {s.base} "
                                    f"(relative paths are taken from the sweep file's folder)")
        s = dataclasses.replace(s, base=str(base.resolve()))
    checks = [
        (bool(s.name) and "/" not in s.name and s.name not in (".", ".."),
         f"[sweep] name must be a folder name, got {s.name!r}"),
        (len(s.seeds) >= 1 and all(x >= 0 for x in s.seeds), "[sweep] seeds must be a non-empty list of integers >= 0"),
        (len(set(s.seeds)) == len(s.seeds), f"[sweep] seeds has duplicates: {list(s.seeds)}"),
        (s.samples >= 1, f"[sweep] samples must be >= 1, got {s.samples}"),
        (s.max_concurrent >= 0, f"[sweep] max_concurrent must be >= 0, got {s.max_concurrent}"),
        (stop.steps >= 0, f"[stop] steps must be >= 0, got {stop.steps}"),
        (sched.kind in SCHEDULERS, f"[scheduler] kind must be one of {', '.join(SCHEDULERS)}, got {sched.kind!r}"),
        (sched.metric in METRICS, f"[scheduler] metric must be one of {', '.join(METRICS)}, got {sched.metric!r}"),
        (sched.grace_steps >= 0, f"[scheduler] grace_steps must be >= 0, got {sched.grace_steps}"),
        (sched.reduction_factor >= 2, f"[scheduler] reduction_factor must be >= 2, got {sched.reduction_factor}"),
    ]
    for ok, msg in checks:
        if not ok:
            raise ValueError(f"{where}: {msg}")
    bar_raw = data.get("bar", {"success_rate": 1.0, "crash_rate": 0.0, "pos_rmse_m": 0.10})
    if not isinstance(bar_raw, dict):
        raise ValueError(f"{where}: [bar] must be a table")
    bad = sorted(set(bar_raw) - (set(METRICS) - {"score"}))
    if bad:
        raise ValueError(f"{where}: unknown key(s) {', '.join(repr(k) for k in bad)} in [bar]; valid "
                         f"keys: {', '.join(k for k in METRICS if k != 'score')}")
    bar = {}
    for k, v in bar_raw.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{where}: [bar] {k} must be a number, got {v!r}")
        bar[k] = float(v)
    fixed = {k: data[k] for k in ("train", "env", "agent") if k in data}
    for key in _flatten(fixed):
        if key in _RESERVED and key != "train.torch_threads":
            raise ValueError(f"{where}: {key} cannot be set in a sweep file: {_RESERVED[key]}")
    if "steps" in fixed.get("train", {}):
        raise ValueError(f"{where}: train.steps: use [stop] steps")
    grid = _flatten(_section(data, "grid", where))
    rand = _flatten(_section(data, "random", where), distributions=True)
    for key in (*grid, *rand):
        if key.split(".")[0] not in ("train", "env", "agent"):
            raise ValueError(f"{where}: {key}: [grid] and [random] take [grid.train], [grid.env] or "
                             "[grid.agent] tables (the training config's sections)")
        if key in _RESERVED:
            raise ValueError(f"{where}: {key} cannot be swept: {_RESERVED[key]}")
    both = sorted(set(grid) & set(rand))
    if both:
        raise ValueError(f"{where}: {', '.join(both)} in both [grid] and [random]")
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ValueError(f"{where}: [grid] {key} must be a non-empty list of values, got {values!r}")
    for key, dist in rand.items():
        _check_distribution(key, dist, where)
    if s.samples > 1 and not rand:
        raise ValueError(f"{where}: [sweep] samples = {s.samples} needs a [random] table to draw from")
    sweep = Sweep(path=path, settings=s, stop=stop, bar=bar, scheduler=sched, fixed=fixed)
    sweep.trials = _trials(grid, rand, s)
    # Every trial's training config must resolve now, before any work starts.
    checked: set[str] = set()
    for t in sweep.trials:
        if t.config_id in checked:
            continue
        checked.add(t.config_id)
        try:
            sweep.trial_config(t)
        except ValueError as e:
            label = ", ".join(f"{k}={v}" for k, v in t.params.items()) or "the fixed settings"
            raise ValueError(f"{where}: configuration {t.config_id} ({label}): {e}") from None
    return sweep


def _section(data: dict, name: str, where: str) -> dict:
    raw = data.get(name, {})
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: [{name}] must be a table of tables, e.g. [{name}.agent]")
    return raw


def _check_distribution(key: str, dist: Any, where: str) -> None:
    if not isinstance(dist, dict) or len(dist) != 1 or next(iter(dist)) not in DISTRIBUTIONS:
        raise ValueError(f"{where}: [random] {key} must be one of "
                         + ", ".join(f"{{ {d} = [...] }}" for d in DISTRIBUTIONS) + f", got {dist!r}")
    kind, args = next(iter(dist.items()))
    if not isinstance(args, list) or not args:
        raise ValueError(f"{where}: [random] {key}: {kind} takes a list, got {args!r}")
    if kind == "choice":
        return
    if len(args) != 2 or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args) \
            or not args[0] < args[1]:
        raise ValueError(f"{where}: [random] {key}: {kind} takes [low, high] with low < high, got {args!r}")
    if kind == "loguniform" and args[0] <= 0:
        raise ValueError(f"{where}: [random] {key}: loguniform needs low > 0, got {args!r}")
    if kind == "randint" and not all(isinstance(a, int) for a in args):
        raise ValueError(f"{where}: [random] {key}: randint takes integers [low, high], got {args!r}")


def _draw(rng: np.random.Generator, dist: dict) -> Any:
    kind, args = next(iter(dist.items()))
    if kind == "uniform":
        return float(rng.uniform(args[0], args[1]))
    if kind == "loguniform":
        return float(math.exp(rng.uniform(math.log(args[0]), math.log(args[1]))))
    if kind == "randint":
        return int(rng.integers(args[0], args[1], endpoint=True))
    return args[int(rng.integers(len(args)))]


def _trials(grid: dict[str, list], rand: dict[str, dict], s: SweepSettings) -> list[Trial]:
    rng = np.random.default_rng(s.search_seed)
    draws = [{k: _draw(rng, d) for k, d in rand.items()} for _ in range(s.samples)] if rand else [{}]
    configs = []
    for combo in itertools.product(*grid.values()):
        for d in draws:
            configs.append({**dict(zip(grid, combo, strict=True)), **d})
    width = max(2, len(str(len(configs) - 1)))
    return [Trial(f"c{i:0{width}d}-s{seed}", f"c{i:0{width}d}", seed, params)
            for i, params in enumerate(configs) for seed in s.seeds]


# ----------------------------------------------------------------------------- the metrics
def at_bar(ev: dict, bar: dict[str, float]) -> bool:
    """Whether an eval row meets every threshold of the bar."""
    for key, limit in bar.items():
        v = ev.get(key)
        if v is None or not math.isfinite(v):
            return False
        if (v < limit) if METRICS[key] == "max" else (v > limit):
            return False
    return True


def _read_rows(run_dir: Path) -> list[dict]:
    path = run_dir / "metrics.jsonl"
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line torn by a kill
    return rows


def _clocked_evals(rows: list[dict]) -> list[dict]:
    """Eval rows with `train_s`: the trainer's clock summed over resumed sessions (each
    session's clock restarts at 0; a session ends at its last row)."""
    out, offset, start, last = [], 0.0, None, None
    for r in rows:
        if r["kind"] == "resume":
            if start is not None and last is not None:
                offset += max(0.0, last - start)
            start = last = None
            continue
        if r["kind"] == "eval" and "wall_s" in r:
            if start is None:
                start = r["time"] - r["wall_s"]
            out.append({**r, "train_s": round(offset + r["wall_s"], 1)})
        last = r.get("time", last)
    return out


def trial_summary(run_dir: Path, bar: dict[str, float]) -> dict:
    """One trial from its run directory: status, when it reached the bar, its final and best
    evaluation (the better of the online and target actors at each evaluation)."""
    done_path = run_dir / "done.json"
    done = json.loads(done_path.read_text()) if done_path.is_file() else None
    evals = _clocked_evals(_read_rows(run_dir))
    status = done["status"] if done else ("incomplete" if evals or run_dir.is_dir() else "not started")
    reached = next((e for e in evals if at_bar(e, bar)), None)
    by_step: dict[int, dict] = {}
    for e in evals:  # the better actor per evaluation step
        if e["step"] not in by_step or eval_score(e) > eval_score(by_step[e["step"]]):
            by_step[e["step"]] = e
    final = by_step[max(by_step)] if by_step else None
    best = max(by_step.values(), key=eval_score) if by_step else None
    keep = ("success_rate", "crash_rate", "pos_rmse_m", "pos_rmse_worst_m", "pos_max_m",
            "att_rms_deg", "step", "actor")
    return {
        "status": status,
        "steps": (done or {}).get("step", final["step"] if final else 0),
        "bar_step": reached["step"] if reached else None,
        "bar_time_s": reached["train_s"] if reached else None,
        "final_eval": {k: final.get(k) for k in keep} if final else None,
        "best_eval": {k: best.get(k) for k in keep} if best else None,
        "best_score": eval_score(best) if best else None,
        "policy": str(run_dir / "policy.pt") if (run_dir / "policy.pt").is_file() else None,
    }


def _median_worst(values: list[float | None]) -> tuple[float | None, float | None]:
    """Median and worst with None ("never") as +inf; None where the answer is never."""
    xs = [math.inf if v is None else float(v) for v in values]
    if not xs:
        return None, None
    med, worst = statistics.median(xs), max(xs)
    return (None if math.isinf(med) else med), (None if math.isinf(worst) else worst)


def results_table(sweep: Sweep) -> dict:
    """The results object (results.json): per trial, per configuration, and the best trial."""
    trials = {}
    for t in sweep.trials:
        trials[t.name] = {"config": t.config_id, "seed": t.seed, **trial_summary(sweep.dir / t.name, sweep.bar)}
    configs = []
    for cid in dict.fromkeys(t.config_id for t in sweep.trials):
        members = [t for t in sweep.trials if t.config_id == cid]
        rows = [trials[t.name] for t in members]
        finals = [r["final_eval"] for r in rows if r["final_eval"]]
        steps_med, steps_worst = _median_worst([r["bar_step"] for r in rows])
        time_med, time_worst = _median_worst([r["bar_time_s"] for r in rows])
        rmse = [f["pos_rmse_m"] for f in finals if f.get("pos_rmse_m") is not None]
        configs.append({
            "config": cid, "params": members[0].params, "seeds": [t.seed for t in members],
            "reached_bar": sum(r["bar_step"] is not None for r in rows), "n_seeds": len(rows),
            "finished": sum(r["status"] in ("finished", "bar", "early-stopped") for r in rows),
            "steps_to_bar": {"median": steps_med, "worst": steps_worst},
            "time_to_bar_s": {"median": time_med, "worst": time_worst},
            "final": {
                "success_rate_mean": statistics.fmean([f["success_rate"] for f in finals]) if finals else None,
                "crash_rate_mean": statistics.fmean([f["crash_rate"] for f in finals]) if finals else None,
                "pos_rmse_m_median": statistics.median(rmse) if rmse else None,
                "pos_rmse_m_worst": max(rmse) if rmse else None,
            },
        })
    scored = [(r["best_score"], name) for name, r in trials.items()
              if r["best_score"] is not None and r["policy"]]
    best = None
    if scored:
        score, name = max(scored)
        best = {"trial": name, "config": trials[name]["config"], "score": score,
                "eval": trials[name]["best_eval"], "policy": trials[name]["policy"]}
    return {"schema": SCHEMA, "sweep": sweep.settings.name, "sweep_file": str(sweep.path),
            "bar": sweep.bar, "configs": configs, "trials": trials, "best": best}


def _fmt(v: float | None, unit: str = "", digits: int = 0) -> str:
    if v is None:
        return "never"
    return f"{v:,.{digits}f}{unit}"


def format_results(res: dict, markdown: bool = False) -> str:
    bar = ", ".join(f"{k} {'>=' if METRICS[k] == 'max' else '<='} {v:g}" for k, v in res["bar"].items())
    cols = ("config", "params", "at bar", "steps to bar (median / worst)",
            "time to bar s (median / worst)", "final success", "final pos RMSE m (median / worst)")
    rows = []
    for c in res["configs"]:
        f = c["final"]
        params = ", ".join(f"{k}={_short(v)}" for k, v in c["params"].items()) or "-"
        rmse = ("-" if f["pos_rmse_m_median"] is None
                else f"{f['pos_rmse_m_median']:.3f} / {f['pos_rmse_m_worst']:.3f}")
        rows.append((c["config"], params, f"{c['reached_bar']}/{c['n_seeds']}",
                     f"{_fmt(c['steps_to_bar']['median'])} / {_fmt(c['steps_to_bar']['worst'])}",
                     f"{_fmt(c['time_to_bar_s']['median'])} / {_fmt(c['time_to_bar_s']['worst'])}",
                     "-" if f["success_rate_mean"] is None else f"{f['success_rate_mean']:.0%}", rmse))
    b = res["best"]
    best = (f"best: {b['trial']} (score {b['score']:.3f}, pos RMSE {b['eval']['pos_rmse_m']:.3f} m "
            f"at step {b['eval']['step']:,})" if b else "best: none (no trial has evaluated yet)")
    unfinished = [n for n, t in res["trials"].items() if t["status"] not in ("finished", "bar", "early-stopped")]
    note = f"unfinished trials: {', '.join(unfinished)} (continue with --resume)" if unfinished else ""
    if markdown:
        lines = [f"# sweep {res['sweep']}", "", f"- sweep file: `{res['sweep_file']}`", f"- bar: {bar}",
                 f"- {best}", *([f"- {note}"] if note else []), "",
                 "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines) + "\n"
    table = [cols, *rows]
    w = [max(len(r[i]) for r in table) for i in range(len(cols))]
    fmt = lambda r: "  ".join(c.ljust(wi) for c, wi in zip(r, w, strict=True)).rstrip()  # noqa: E731
    return "\n".join([f"sweep {res['sweep']}: bar {bar}", fmt(cols), "-" * len(fmt(cols)),
                      *map(fmt, rows), best, *([note] if note else [])])


def _short(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def write_results(sweep: Sweep, failed: dict[str, str] | None = None) -> dict:
    """results.json, results.md and best_policy.pt in the sweep directory. `failed`: {trial:
    error} of this session's failed trials."""
    res = results_table(sweep)
    res["failed"] = dict(failed or {})
    d = sweep.dir
    if res["best"]:
        atomic.copy(res["best"]["policy"], d / "best_policy.pt")
        res["best"]["exported"] = str(d / "best_policy.pt")
    atomic.write_bytes(d / "results.json", (json.dumps(res, indent=1) + "\n").encode())
    atomic.write_bytes(d / "results.md", format_results(res, markdown=True).encode())
    return res


# ------------------------------------------------------------------------------ the trials
class TrialReporter(Hooks):
    """The run-loop hooks of a sweep trial: every evaluation goes to `report(step, metrics)`
    (the better of the round's actors, with its score, the best score so far and whether the
    bar was reached), and the trial stops at its first evaluation at the bar if `stop_at_bar`."""

    def __init__(self, bar: dict, stop_at_bar: bool, report):
        self.bar, self.stop_at_bar, self.report = bar, stop_at_bar, report
        self.reached_bar = False
        self._last_reported = -1

    def on_eval(self, step: int, result: EvalResult) -> None:
        if step <= self._last_reported:  # the final round repeats the last step's evaluation
            return
        self._last_reported = step
        candidates = result.candidates or [result.metrics]
        better = max(candidates, key=eval_score)
        self.reached_bar = self.reached_bar or any(at_bar(r, self.bar) for r in candidates)
        self.report(step, {**{k: v for k, v in better.items() if k in METRICS},
                           "score": eval_score(better), "best_score": result.best_score,
                           "bar_reached": self.reached_bar})

    def should_stop(self) -> bool:
        """At the bar (with stop_at_bar): leave the loop, checkpoint, no more evaluation."""
        return self.reached_bar and self.stop_at_bar


def run_trial(spec: dict, report=None) -> dict:
    """Run (or resume, or skip if done) one trial; `spec` as `_trial_spec` makes it.
    `report(step, metrics)` gets every evaluation. Writes done.json at the end."""
    run_dir = Path(spec["run_dir"])
    done = run_dir / "done.json"
    if done.is_file():
        return json.loads(done.read_text())
    report = report or (lambda step, metrics: None)
    resume = (run_dir / "checkpoints" / "last.pt").is_file()
    overrides = spec["overrides"]
    if resume:  # as `flightrl train --resume`: the run's own config.toml
        cfg = resolve_config(str(run_dir / "config.toml"),
                             {"train": {"torch_threads": overrides["train"]["torch_threads"]}})
    else:
        cfg = resolve_config(spec["base"], overrides)
        if run_dir.is_dir():  # an attempt killed before its first checkpoint: nothing to keep
            shutil.rmtree(run_dir)
    # A trial evaluates in its own process (no evaluation process forked from a Ray worker),
    # so that it stops at the very step its bar round was flown at.
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, eval_async=False))
    reporter = TrialReporter(spec["bar"], spec["stop_at_bar"], report)
    summary = Trainer(cfg, run_dir, resume=resume, progress=False, hooks=[reporter]).run()
    status = "bar" if reporter.reached_bar and spec["stop_at_bar"] else "finished"
    if summary["interrupted"]:
        raise RuntimeError(f"trial {run_dir.name} was interrupted by signal {summary['signal']}")
    info = {"status": status, "step": summary["step"], "reached_bar": reporter.reached_bar,
            "finished_at": time.time(), "resumed": resume}
    atomic.write_bytes(done, (json.dumps(info) + "\n").encode())
    return info


def _tune_trainable(config: dict) -> None:
    """The Ray Tune function trainable: one trial, its evaluations reported to Tune."""
    from ray import tune

    spec = config["spec"]
    # Every report carries every metric a scheduler may ask for (Tune checks): the final one
    # repeats the last evaluation; a trial without one reports the worst values.
    last = {k: (-1e9 if mode == "max" else 1e9) for k, mode in METRICS.items()}

    def report(step: int, metrics: dict) -> None:
        last.update(metrics)
        tune.report({**last, "step": step, "finished": False})

    info = run_trial(spec, report)
    tune.report({**last, "step": info.get("step", 0), "finished": True,
                 "bar_reached": bool(info.get("reached_bar"))})


def _trial_spec(sweep: Sweep, trial: Trial, torch_threads: int) -> dict:
    return {"name": trial.name, "run_dir": str((sweep.dir / trial.name).resolve()),
            "base": sweep.base_config(), "overrides": sweep.trial_overrides(trial, torch_threads),
            "bar": sweep.bar, "stop_at_bar": sweep.stop.at_bar}


# ---------------------------------------------------------------------------- the driver
def _sweep_record(sweep: Sweep) -> dict:
    return {"schema": SCHEMA, "name": sweep.settings.name, "sweep_file": str(sweep.path.resolve()),
            "trials": [dataclasses.asdict(t) for t in sweep.trials]}


def _prepare_dir(sweep: Sweep, resume: bool) -> None:
    d = sweep.dir
    record_path = d / "sweep.json"
    record = _sweep_record(sweep)
    if record_path.is_file():
        if not resume:
            raise ValueError(f"sweep directory {d} already holds a sweep: continue it with --resume, "
                             "or give the sweep another [sweep] name")
        old = json.loads(record_path.read_text())
        if json.loads(json.dumps(old["trials"])) != json.loads(json.dumps(record["trials"])):
            old_names = [t["name"] for t in old["trials"]]
            raise ValueError(f"--resume: {sweep.path} no longer gives the trials of the sweep in {d} "
                             f"({len(old_names)} trials: {', '.join(old_names[:6])}"
                             f"{', ...' if len(old_names) > 6 else ''}): restore the file, or start "
                             "a new sweep under another name")
        return
    if resume:
        raise ValueError(f"--resume: no sweep to resume in {d} (no sweep.json); run without --resume")
    d.mkdir(parents=True, exist_ok=True)
    atomic.write_bytes(record_path, (json.dumps(record, indent=1) + "\n").encode())
    atomic.copy(sweep.path, d / "sweep.toml")


def _scheduler(sweep: Sweep, max_t: int, eval_every: int):
    sc = sweep.scheduler
    if sc.kind == "fifo":
        return None
    grace = sc.grace_steps or 2 * eval_every
    mode = METRICS[sc.metric]
    if sc.kind == "asha":
        from ray.tune.schedulers import ASHAScheduler

        # max_t past the last step: a trial that runs its steps out finishes by itself (and
        # marks itself done) rather than being stopped by ASHA at its last report.
        return ASHAScheduler(time_attr="step", metric=sc.metric, mode=mode, max_t=max(max_t, grace) + 1,
                             grace_period=grace, reduction_factor=sc.reduction_factor)
    from ray.tune.schedulers import MedianStoppingRule

    return MedianStoppingRule(time_attr="step", metric=sc.metric, mode=mode, grace_period=grace,
                              min_samples_required=2)


def _progress_callback(sweep: Sweep, n_total: int, n_done_before: int):
    from ray.tune import Callback

    class Progress(Callback):
        """One line per evaluation and per finished trial, on stderr."""

        def __init__(self):
            self.done = n_done_before
            self.t0 = time.perf_counter()

        def _line(self, text: str) -> None:
            el = time.perf_counter() - self.t0
            print(f"[{el:6.0f} s {self.done}/{n_total} done] {text}", file=sys.stderr, flush=True)

        def on_trial_start(self, iteration, trials, trial, **info):
            self._line(f"{trial.config['spec']['name']}: started")

        def on_trial_result(self, iteration, trials, trial, result, **info):
            if result.get("finished"):
                return
            self._line(f"{trial.config['spec']['name']}: step {result['step']:,}, eval success "
                       f"{result.get('success_rate', 0):.0%}, pos RMSE {result.get('pos_rmse_m', math.nan):.3f} m"
                       + (" (at the bar)" if result.get("bar_reached") else ""))

        def on_trial_complete(self, iteration, trials, trial, **info):
            self.done += 1
            name = trial.config["spec"]["name"]
            last = trial.last_result or {}
            if not last.get("finished"):  # stopped by the scheduler: a finished trial too
                run_dir = Path(trial.config["spec"]["run_dir"])
                marker = {"status": "early-stopped", "step": last.get("step", 0),
                          "reached_bar": bool(last.get("bar_reached")), "finished_at": time.time(),
                          "scheduler": sweep.scheduler.kind}
                run_dir.mkdir(parents=True, exist_ok=True)
                atomic.write_bytes(run_dir / "done.json", (json.dumps(marker) + "\n").encode())
                self._line(f"{name}: stopped early by {sweep.scheduler.kind} at step {marker['step']:,}")
            else:
                self._line(f"{name}: finished at step {last.get('step', 0):,}"
                           + (" (bar reached)" if last.get("bar_reached") else ""))

        def on_trial_error(self, iteration, trials, trial, **info):
            self.done += 1
            path = getattr(trial, "error_file", None) or ""
            try:
                err = _error_line(Path(path).read_text().strip().splitlines()) if path else ""
            except OSError:
                err = ""
            self._line(f"{trial.config['spec']['name']}: FAILED" + (f": {err}" if err else ""))

    return Progress()


def run_sweep(config: str | os.PathLike, address: str | None = None,
              max_concurrent: int | None = None, resume: bool = False,
              cpus: int | None = None) -> dict:
    """Run (or resume) the sweep of a sweep file; returns the results object (results.json)."""
    sweep = load_sweep(config)
    if max_concurrent is not None and max_concurrent < 1:
        raise ValueError(f"--max-concurrent must be >= 1, got {max_concurrent}")
    if cpus is not None and (cpus < 1 or address):
        raise ValueError("--cpus must be >= 1 and applies to a local Ray instance only (not with --address)")
    from flightrl.evaluation.parallel import RAY_EXTRA, quiet_ray, ray_installed

    if not ray_installed():
        raise ValueError(f"flightrl sweep runs on Ray Tune: {RAY_EXTRA}")
    quiet_ray()
    try:
        import ray  # noqa: F401
        from ray import tune
    except ImportError as e:
        raise ValueError(f"flightrl sweep needs Ray Tune ({e}): pip install \"flightrl[ray]\"") from None
    _prepare_dir(sweep, resume)
    todo = [t for t in sweep.trials if not (sweep.dir / t.name / "done.json").is_file()]
    n_done = len(sweep.trials) - len(todo)
    n_cfg = len({t.config_id for t in sweep.trials})
    print(f"sweep {sweep.settings.name}: {len(sweep.trials)} trials ({n_cfg} configurations x "
          f"{len(sweep.settings.seeds)} seeds) in {sweep.dir}"
          + (f"; {n_done} already finished, not rerun" if n_done else ""), file=sys.stderr)
    failed: dict[str, str] = {}
    if todo:
        failed = _run_on_tune(sweep, todo, n_done, address, max_concurrent, cpus, tune)
    res = write_results(sweep, failed)
    print(format_results(res))
    for name, err in failed.items():
        print(f"FAILED {name}: {err} (the trial's log: {sweep.dir / name}; rerun with --resume)")
    print(f"results: {sweep.dir / 'results.json'}"
          + (f"; best policy: {res['best']['exported']}" if res["best"] else ""))
    return res


def _run_on_tune(sweep: Sweep, todo: list[Trial], n_done: int, address: str | None,
                 max_concurrent: int | None, cpus: int | None, tune) -> dict[str, str]:
    """Run the trials on Tune; returns {trial: first line of its error} for failed ones."""
    import ray

    from flightrl.evaluation.parallel import ray_cpus, start_ray

    owned = start_ray(address, num_cpus=cpus or (None if address else os.cpu_count()))
    try:
        n_cpus = ray_cpus()
        conc = max_concurrent or sweep.settings.max_concurrent or n_cpus
        conc = max(1, min(conc, len(todo)))
        cap = max(1, n_cpus // conc)
        threads = {t.name: max(1, min(sweep.trial_config(t).train.torch_threads, cap)) for t in todo}
        print(f"Ray: {n_cpus} CPUs{' at ' + address if address else ' (local instance)'}; "
              f"{conc} concurrent trial(s) x {max(threads.values())} torch thread(s) "
              f"(at most CPUs // concurrency = {cap})"
              + ("; more trials than CPUs: they share cores" if conc > n_cpus else ""), file=sys.stderr)
        specs = {t.name: _trial_spec(sweep, t, threads[t.name]) for t in todo}
        cfgs = [sweep.trial_config(t) for t in todo]
        scheduler = _scheduler(sweep, max(c.train.steps for c in cfgs),
                               min(c.train.eval_every for c in cfgs))
        trainable = tune.with_resources(_tune_trainable, {"cpu": n_cpus / conc})
        tuner = tune.Tuner(
            trainable,
            param_space={"spec": tune.grid_search([specs[t.name] for t in todo])},
            tune_config=tune.TuneConfig(
                max_concurrent_trials=conc, reuse_actors=True, scheduler=scheduler,
                trial_name_creator=lambda tr: tr.config["spec"]["name"],
                trial_dirname_creator=lambda tr: tr.config["spec"]["name"]),
            run_config=tune.RunConfig(
                name=f"session-{time.strftime('%Y%m%d-%H%M%S')}",
                storage_path=str((sweep.dir / ".tune").resolve()), verbose=0,
                callbacks=[_progress_callback(sweep, len(sweep.trials), n_done)],
                failure_config=tune.FailureConfig(max_failures=0)),
        )
        grid = tuner.fit()
        failed = {}
        for r in grid:
            if r.error is not None:
                msg = str(getattr(r.error, "cause", None) or r.error).strip().splitlines()
                failed[r.config["spec"]["name"]] = _error_line(msg)
        return failed
    finally:
        if owned:
            ray.shutdown()


def _error_line(lines: list[str]) -> str:
    """The informative line of a (Ray-wrapped) error: its last 'SomeError: ...' line."""
    for line in reversed(lines):
        if "Error: " in line or "Exception: " in line:
            return line.strip()
    return lines[-1].strip() if lines else "unknown error"


__all__ = ["load_sweep", "run_sweep", "run_trial", "results_table", "trial_summary"]
