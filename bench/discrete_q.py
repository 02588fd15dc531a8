"""Discrete-control Q-learning on the flight tasks: q-table, model-vi and dqn on both
discrete envs, and DDPG on the continuous-collective altitude task for comparison.

    python bench/discrete_q.py                      # everything (~15-20 min on 2 shared cores)
    python bench/discrete_q.py --only altitude      # runs whose name contains "altitude"
    python bench/discrete_q.py --report             # rewrite the .md from the JSON

Each run trains with `flightrl.training.discrete` (the code behind `flightrl train --algo ...`)
into logs/bench-discrete/<run>/, evaluating the greedy controller every `eval_every` decisions
on 10 episodes (seeds 10000+); steps to the bar = the first evaluation at the bar. The best
policy is then evaluated on 20 fresh episodes (seeds 0-19). Bars: altitude hold, every episode's
RMS altitude error over its last 5 s <= 0.1 m with no crash; waypoint course, 100 % of episodes
fly the whole course. Results: bench/results/discrete_q.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

from flightrl.agents.ddpg import DDPG, preset
from flightrl.envs.discrete import AltitudeConfig, QuadAltitudeDiscreteEnv
from flightrl.training.discrete import (
    ALT_BAR_M,
    evaluate_discrete,
    json_safe,
    load_discrete_policy,
    resolve_config,
    train,
)
from flightrl.training.offpolicy import MetricsLog

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"
ALT, WPT = "flightrl/QuadAltitudeDiscrete-v0", "flightrl/QuadWaypointsDiscrete-v0"
FINAL_EPISODES = 20

# name -> (env id, algo, steps, [agent] overrides)
RUNS = {
    "altitude-q-table": (ALT, "q-table", 30_000, {}),
    "altitude-model-vi": (ALT, "model-vi", 30_000, {"plan_every": 2_500}),
    "altitude-dqn": (ALT, "dqn", 30_000, {"eps_steps": 10_000}),
    "waypoints-q-table": (WPT, "q-table", 20_000, {"explore": "epsilon", "eps_steps": 15_000,
                                                   "eps_final": 0.1, "gamma": 0.95,
                                                   "eta_power": 0.6, "eta_min": 0.05}),
    # the same with twice the data and epsilon decaying over 30,000 decisions instead of 15,000
    "waypoints-q-table-40k": (WPT, "q-table", 40_000, {"explore": "epsilon", "eps_steps": 30_000,
                                                       "eps_final": 0.1, "gamma": 0.95,
                                                       "eta_power": 0.6, "eta_min": 0.05}),
    "waypoints-model-vi": (WPT, "model-vi", 20_000, {"explore": "epsilon", "eps_steps": 15_000,
                                                     "eps_final": 0.1, "gamma": 0.95,
                                                     "eta_power": 0.6, "eta_min": 0.05,
                                                     "plan_every": 2_500}),
    "waypoints-dqn": (WPT, "dqn", 20_000, {"gamma": 0.95, "eps_steps": 10_000}),
    "altitude-continuous-ddpg": (ALT, "ddpg", 30_000, {}),
}


def bar_reached(ev: dict) -> bool:
    return ev["success_rate"] >= 1.0


def run_discrete(name: str, env_id: str, algo: str, steps: int, agent: dict, logdir: Path,
                 eval_every: int) -> dict:
    overrides = {"train": {"algo": algo, "env_id": env_id, "steps": steps, "logdir": str(logdir),
                           "run": name, "eval_every": eval_every, "eval_episodes": 10,
                           "checkpoint_every": steps}, "agent": agent}
    t0 = time.perf_counter()
    train(overrides=overrides, progress=False)
    return summarize_run(name, env_id, algo, steps, logdir, time.perf_counter() - t0)


def summarize_run(name: str, env_id: str, algo: str, steps: int, logdir: Path, wall: float) -> dict:
    """The summary of a finished run directory: its eval curve and a final 20-episode eval."""
    run = logdir / name
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in rows if r["kind"] == "eval"]
    cfg = resolve_config(str(run / "config.toml"))
    policy = load_discrete_policy(run / ("policy.pt" if algo == "dqn" else "policy.npz"))
    final = evaluate_discrete(policy, env_id, cfg.env, FINAL_EPISODES, seed=0)
    return _summary(name, env_id, algo, steps, wall, evals, final, policy.extra.get("step"))


def run_ddpg(name: str, steps: int, logdir: Path, eval_every: int, seed: int = 0) -> dict:
    """DDPG (one critic, Gaussian noise, Huber loss, 64x64) on the same altitude task with a
    continuous collective: Box(-1, 1) over the same [min, max] thrust-level range."""
    torch.set_num_threads(1)
    env_cfg = AltitudeConfig(actions="continuous")
    env = QuadAltitudeDiscreteEnv(env_cfg)
    cfg = preset("ddpg", hidden=(64, 64), batch_size=128, critic_lr=1e-3, actor_lr=3e-4, gamma=0.98,
                 tau=0.005, loss="huber", learning_starts=1_000, sigma_init=0.3, sigma_final=0.05,
                 sigma_schedule="linear", sigma_steps=15_000)
    agent = DDPG(2, 1, cfg, seed=seed)
    buffer = agent.make_buffer(steps)
    run = logdir / name
    run.mkdir(parents=True, exist_ok=True)
    mlog = MetricsLog(run / "metrics.jsonl")
    obs, _ = env.reset(seed=seed * 1_000_003)
    evals, best, best_state = [], -math.inf, None
    t0 = time.perf_counter()

    def policy_of(actor):
        def policy(o):
            with torch.inference_mode():
                return actor(torch.as_tensor(np.asarray(o, np.float32)[None]))[0].numpy()
        return policy

    for step in range(1, steps + 1):
        a = agent.explore(obs[None], step)[0]
        nxt, r, term, trunc, _ = env.step(a)
        buffer.add(obs, a, r, nxt, term, trunc)
        agent.train_step(buffer, step)
        obs = nxt
        if term or trunc:
            obs, _ = env.reset()
        if step % eval_every == 0:
            ev = evaluate_discrete(policy_of(agent.actor), ALT, env_cfg, 10)
            row = {k: v for k, v in ev.items() if k != "episodes"}
            mlog.write("eval", step, wall_s=round(time.perf_counter() - t0, 1), **row)
            evals.append({"step": step, **row})
            score = 10 * ev["success_rate"] - ev["hold_rmse_m"]
            if score > best:
                best, best_state = score, (step, {k: v.clone() for k, v in agent.actor.state_dict().items()})
    wall = time.perf_counter() - t0
    mlog.close()
    env.close()
    agent.actor.load_state_dict(best_state[1])
    final = evaluate_discrete(policy_of(agent.actor), ALT, env_cfg, FINAL_EPISODES, seed=0)
    return _summary(name, ALT + " (actions=continuous)", "ddpg", steps, wall, evals, final, best_state[0])


def _summary(name, env_id, algo, steps, wall, evals, final, best_step) -> dict:
    curve = [{k: e.get(k) for k in ("step", "success_rate", "crash_rate", "mean_return", "hold_rmse_m",
                                    "hold_rmse_worst_m", "waypoints_reached", "q_gap_mean", "q_gap_max",
                                    "q_gap_rel", "greedy_agree", "visited_pairs") if k in e} for e in evals]
    first = next((e["step"] for e in evals if bar_reached(e)), None)
    return {"name": name, "env_id": env_id, "algo": algo, "steps": steps, "wall_s": round(wall, 1),
            "steps_to_bar": first, "best_step": best_step, "curve": curve,
            "final": {k: v for k, v in final.items() if k != "episodes"},
            "final_bar": bar_reached(final)}


# ------------------------------------------------------------------------------------- report
def _f(v, d=3):
    if v is None:
        return "-"
    if isinstance(v, float):
        return "inf" if math.isinf(v) else f"{v:.{d}f}"
    return str(v)


def report(doc: dict) -> str:
    out = ["# Discrete-control Q-learning on the flight tasks", "",
           f"Command: `{doc['command']}` ({doc['date']}, {doc['machine']}; "
           f"total {doc['wall_s'] / 60:.1f} min wall on a shared 2-core machine, one run at a time). "
           "Everything below is one seed per configuration (seed 0), so read it as one sample, "
           "not a distribution.", "",
           "Bars: **altitude hold**: every episode's RMS altitude error over its last 5 s "
           f"<= {ALT_BAR_M} m and no crash (episodes of 10 s from up to 1 m / 0.3 m/s vertical "
           "offsets); **waypoint course**: 100 % of episodes fly all 3 waypoints (radius 0.3 m) "
           "within 20 s. `steps to bar` = env decisions until the first evaluation (10 episodes, "
           "seeds 10000+) at the bar; `final` = the best policy by those evaluations on 20 fresh "
           f"episodes (seeds 0-{FINAL_EPISODES - 1}). Decisions are 10 Hz (altitude) and 2 Hz "
           "(waypoints); one decision is 5 or 25 inner-loop steps of 50 Hz over JSBSim at 500 Hz.", "",
           "## Summary", "",
           "| run | env | algo | decisions | wall s | steps to bar | final success | final hold RMSE mean / worst (m) | final waypoints reached | final bar |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["runs"]:
        f = r["final"]
        rmse = f"{_f(f.get('hold_rmse_m'))} / {_f(f.get('hold_rmse_worst_m'))}" if "hold_rmse_m" in f else "-"
        out.append(f"| {r['name']} | `{r['env_id'].split('/')[-1]}` | {r['algo']} | {r['steps']:,} | "
                   f"{r['wall_s']:.0f} | {_f(r['steps_to_bar'])} | {f['success_rate']:.0%} | {rmse} | "
                   f"{_f(f.get('waypoints_reached'), 2)} | {'**yes**' if r['final_bar'] else 'no'} |")
    out += ["", "## Learning curves (greedy controller, 10 evaluation episodes)", ""]
    for r in doc["runs"]:
        alt = "hold_rmse_m" in (r["curve"][0] if r["curve"] else {})
        out += [f"### {r['name']}", ""]
        if alt:
            out += ["| decisions | success | crash | hold RMSE mean (m) | worst (m) | return |", "|---|---|---|---|---|---|"]
            out += [f"| {c['step']:,} | {c['success_rate']:.0%} | {c['crash_rate']:.0%} | {_f(c['hold_rmse_m'])} | "
                    f"{_f(c['hold_rmse_worst_m'])} | {_f(c['mean_return'], 1)} |" for c in r["curve"]]
        else:
            out += ["| decisions | success | crash | waypoints reached | return |", "|---|---|---|---|---|"]
            out += [f"| {c['step']:,} | {c['success_rate']:.0%} | {c['crash_rate']:.0%} | "
                    f"{_f(c['waypoints_reached'], 2)} | {_f(c['mean_return'], 2)} |" for c in r["curve"]]
        out.append("")
    out += ["## The two-stage view: model-vi vs Q-learning on the same data", "",
            "In a model-vi run, every transition of the exploratory controller goes both into the "
            "count model (solved by value iteration) and into a Q-learning table. Over the visited "
            "(x, u) pairs: mean and max |Q_vi - Q_ql|, the mean gap relative to mean |Q_vi|, and the "
            "fraction of visited states where the two greedy actions agree.", "",
            "| run | decisions | visited pairs | mean gap | max gap | relative | greedy agree |",
            "|---|---|---|---|---|---|---|"]
    for r in doc["runs"]:
        if r["algo"] != "model-vi":
            continue
        for c in r["curve"]:
            out.append(f"| {r['name']} | {c['step']:,} | {c.get('visited_pairs', '-')} | {_f(c.get('q_gap_mean'))} | "
                       f"{_f(c.get('q_gap_max'))} | {_f(c.get('q_gap_rel'))} | {_f(c.get('greedy_agree'))} |")
    out += ["", doc.get("notes", "")]
    return "\n".join(out).rstrip() + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default="", help="run only the runs whose name contains this")
    ap.add_argument("--logdir", default="logs/bench-discrete")
    ap.add_argument("--report", action="store_true", help="only rewrite the .md from the JSON")
    ap.add_argument("--out", default=str(RESULTS / "discrete_q"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.report:
        doc = json.loads(out.with_suffix(".json").read_text())
        out.with_suffix(".md").write_text(report(doc))
        return 0
    logdir = Path(args.logdir)
    doc = {"command": "python " + shlex.join(["bench/discrete_q.py", *(argv if argv is not None else sys.argv[1:])]),
           "date": time.strftime("%Y-%m-%d"), "machine": "2 CPU cores, shared", "runs": []}
    if out.with_suffix(".json").is_file() and args.only:  # keep the other runs' results
        old = json.loads(out.with_suffix(".json").read_text())
        doc["runs"] = [r for r in old["runs"] if args.only not in r["name"]]
        doc["notes"] = old.get("notes", "")
    for name, (env_id, algo, steps, agent) in RUNS.items():
        if args.only not in name:
            continue
        if (logdir / name).exists():
            raise SystemExit(f"{logdir / name} exists: remove it or pass another --logdir")
        every = 5_000 if steps > 30_000 else 2_500  # evaluations (10 episodes each)
        print(f"== {name}: {algo} on {env_id}, {steps:,} decisions", file=sys.stderr, flush=True)
        r = run_ddpg(name, steps, logdir, every) if algo == "ddpg" else \
            run_discrete(name, env_id, algo, steps, agent, logdir, every)
        r["agent_overrides"] = agent
        print(json.dumps({k: r[k] for k in ("name", "wall_s", "steps_to_bar", "final")}), file=sys.stderr, flush=True)
        doc["runs"] = [x for x in doc["runs"] if x["name"] != name] + [r]
        order = list(RUNS)
        doc["runs"].sort(key=lambda x: order.index(x["name"]) if x["name"] in order else 99)
        doc["wall_s"] = sum(x["wall_s"] for x in doc["runs"])
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_suffix(".json").write_text(json.dumps(json_safe(doc), indent=1) + "\n")
        out.with_suffix(".md").write_text(report(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
