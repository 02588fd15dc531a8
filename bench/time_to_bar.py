"""Wall-clock and steps to the hover bar: the default `flightrl train` from fresh processes,
against stable-baselines3 TD3 on `flightrl/QuadHover-v0` under the same evaluation protocol.

    python bench/time_to_bar.py --seeds 10 [--budget 60] [--sb3-seeds 3] [--full]
    python bench/time_to_bar.py --runs logs/hover-seed0 logs/hover-seed1 ...   # read runs only

The bar: the first training-time evaluation (either actor) with no crash and mean position
RMSE <= --rmse (0.10 m) over its episodes (8 for the default, from 1 m / 15 deg offsets, by the
`flightrl eval` protocol: a 2 s hover lead-in left out of the metrics). Wall-clock counts from
the moment the process is started to the end of that evaluation, so Python start-up, imports,
env construction and evaluation time are all inside it.

Each flightrl seed runs `flightrl train --seed S` (nothing else) in its own process; the run is
stopped with SIGINT once it reaches the bar, or after --budget s (with --full it runs to the
end, which also gives the final RMSE and the whole run's time). The SB3 baseline is TD3 with
its defaults on the registered env, evaluated every 2k of its steps or 10 s, whichever comes
first, with the same episodes, for the same budget. Results: bench/results/time_to_bar.md and time_to_bar.png (learning curves).

The host's speed is measured at the start and at the end of the sitting (`host_speed`: raw JSBSim
steps/s and the default agent's update time), so that sittings on a shared machine can be told
apart: the steps to the bar are the same under a seed, the seconds move with the host.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT_DIR = ROOT / "bench" / "results"
EVAL_INIT = {"pos": 1.0, "att": 15.0, "vel": 0.3, "rates": 0.3}


def read_evals(run: Path) -> list[dict]:
    path = run / "metrics.jsonl"
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:  # a line being written
            continue
        if row.get("kind") == "eval":
            rows.append(row)
    return rows


def at_bar(row: dict, rmse: float) -> bool:
    return row["crash_rate"] == 0.0 and row["pos_rmse_m"] <= rmse


def time_to_bar(run: Path, rmse: float, t0: float | None = None) -> dict:
    """Steps and seconds to the bar from a run's metrics.jsonl; t0 = process start (epoch s),
    else the trainer's own clock (`wall_s`) is used."""
    evals = read_evals(run)
    curve = [((r["time"] - t0) if t0 is not None else r.get("wall_s"), r["step"], r["pos_rmse_m"],
              r["crash_rate"]) for r in evals]
    for r in evals:
        if at_bar(r, rmse):
            wall = (r["time"] - t0) if t0 is not None else r.get("wall_s")
            later = [x for x in evals if x["step"] > r["step"]]  # the rounds after the bar's
            crashed = {x["step"] for x in later if x["crash_rate"] > 0}  # any actor crashed
            return {"run": run.name, "reached": True, "step": r["step"], "wall_s": wall,
                    "rmse": r["pos_rmse_m"], "curve": curve, "final": evals[-1],
                    "rounds_after": len({x["step"] for x in later}), "crashed_after": len(crashed)}
    return {"run": run.name, "reached": False, "curve": curve, "final": evals[-1] if evals else None}


def run_flightrl(seed: int, rmse: float, budget: float, full: bool, logdir: Path,
                 config: Path | None = None) -> dict:
    tag = f"ttb-{config.stem}" if config else "ttb"
    name = f"{tag}-seed{seed}"  # under ./logs of the repository root
    run = logdir / name
    if run.exists():
        import shutil

        shutil.rmtree(run)
    cmd = [sys.executable, "-m", "flightrl.cli", "train", "--seed", str(seed), "--run", name,
           "--no-progress"] + (["--config", str(config.resolve())] if config else [])
    t0 = time.time()
    proc = subprocess.Popen(cmd, cwd=logdir.parent, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    reached_at = None
    while proc.poll() is None:
        time.sleep(0.2)
        if reached_at is None and any(at_bar(r, rmse) for r in read_evals(run)):
            reached_at = time.time()
            if not full:
                proc.send_signal(signal.SIGINT)
        if not full and time.time() - t0 > budget:
            proc.send_signal(signal.SIGINT)
            break
    try:
        proc.wait(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
    res = time_to_bar(run, rmse, t0)
    res["total_s"] = time.time() - t0
    res["seed"] = seed
    return res


def run_sb3(seed: int, rmse: float, budget: float, eval_every: int = 2_000,
            eval_every_s: float = 10.0) -> dict:
    """TD3 with SB3's defaults on flightrl/QuadHover-v0, evaluated by the flightrl protocol every
    `eval_every` of its env steps or `eval_every_s` s of wall-clock since the last round,
    whichever comes first: its 400x300 networks run ~60 steps/s, so steps alone would give it
    one round a minute. The rounds' time counts in its budget, as flightrl's does."""
    t0 = time.time()
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback

    import flightrl
    from flightrl.envs import ENV_IDS

    torch.set_num_threads(1)
    evaluate = _evaluate_fn()
    defaults = ENV_IDS["flightrl/QuadHover-v0"]
    env = gym.make("flightrl/QuadHover-v0")
    model = TD3("MlpPolicy", env, seed=seed, verbose=0, device="cpu")
    curve: list[tuple] = []
    state = {"reached": None, "last_round": time.time()}

    class Eval(BaseCallback):
        def _on_step(self) -> bool:
            due = (self.num_timesteps % eval_every == 0
                   or time.time() - state["last_round"] >= eval_every_s)
            if not due:
                return time.time() - t0 < budget
            policy = lambda obs: model.predict(obs, deterministic=True)[0]  # noqa: E731
            rec = evaluate(lambda _env: policy, defaults["manoeuvre"], episodes=8, seed=10_000,
                           aircraft="quadrotor", init=EVAL_INIT)
            agg = rec["aggregate"]
            row = (time.time() - t0, self.num_timesteps, agg["metrics"]["pos_rmse_m"]["mean"],
                   agg["crash_rate"])
            curve.append(row)
            state["last_round"] = time.time()
            if row[3] == 0.0 and row[2] <= rmse:
                state["reached"] = row
                return False
            return time.time() - t0 < budget

    model.learn(total_timesteps=10_000_000, callback=Eval())
    del flightrl, np
    r = state["reached"]
    return {"run": f"sb3-td3-seed{seed}", "seed": seed, "reached": r is not None,
            "wall_s": r[0] if r else None, "step": r[1] if r else None, "curve": curve,
            "total_s": time.time() - t0, "steps": model.num_timesteps}


def _evaluate_fn():
    try:
        from flightrl.evaluation.runner import evaluate
    except ImportError:
        from flightrl.evaluation.evaluate import evaluate
    return evaluate


def host_speed(repeats: int = 5) -> dict:
    """This host's speed now, best of `repeats`: raw `fdm.run()` calls/s of the default env's
    model at its physics rate, and ms per update of the default agent on a random batch."""
    import timeit

    import numpy as np
    import torch

    from flightrl.agents.anchor import anchor_spec
    from flightrl.agents.ddpg import DDPG
    from flightrl.envs import FlightEnv
    from flightrl.training.offpolicy import resolve_config

    cfg = resolve_config()
    torch.set_num_threads(cfg.train.torch_threads)  # as the trainer
    env = FlightEnv(config=cfg.env)
    env.reset(seed=0)
    fdm = env.sim.fdm
    raw = 5000 / min(timeit.repeat(fdm.run, number=5000, repeat=repeats))
    obs_dim = env.observation_space.shape[0]
    agent = DDPG(obs_dim, env.n_act, cfg.agent, seed=0,
                 anchor=anchor_spec(env.obs_layout) if cfg.agent.trim_anchor else None)
    env.close()
    buffer = agent.make_buffer(4096)
    rng = np.random.default_rng(0)
    for _ in range(4096):
        obs = rng.normal(size=obs_dim).astype(np.float32)
        buffer.add(obs, rng.uniform(-1, 1, env.n_act).astype(np.float32), np.float32(1.0), obs,
                   np.zeros(1, bool))
    batches = list(buffer.sample(200 * cfg.agent.batch_size, agent.sample_rng).split(200))

    def updates():
        for batch in batches:
            agent.update(batch)

    update_ms = min(timeit.repeat(updates, number=1, repeat=repeats)) / len(batches) * 1e3
    return {"jsbsim_steps_per_s": raw, "update_ms": update_ms}


def host_line(start: dict, end: dict) -> str:
    return (f"Host speed at the start / end of the sitting (`host_speed`, best of 5): raw JSBSim "
            f"{start['jsbsim_steps_per_s'] / 1e3:.0f}k / {end['jsbsim_steps_per_s'] / 1e3:.0f}k "
            f"steps/s, the default agent's update {start['update_ms']:.2f} / "
            f"{end['update_ms']:.2f} ms.")


def pid_rmse() -> float:
    """The PID's mean position RMSE (m) on the training-time evaluation's 8 episodes."""
    rec = _evaluate_fn()("pid", "hover:duration=10", episodes=8, seed=10_000, aircraft="quadrotor",
                         init=EVAL_INIT)
    return rec["aggregate"]["metrics"]["pos_rmse_m"]["mean"]


def plot(results: list[dict], sb3: list[dict], path: Path, rmse: float,
         pid: float | None = None) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(8, 5), dpi=110)
    grid = np.linspace(0, max([c[0] for r in results + sb3 for c in r["curve"]] + [1.0]), 200)
    interp = []
    for r in results:
        t = [c[0] for c in r["curve"]]
        y = [c[2] for c in r["curve"]]
        if not t:
            continue
        ax.plot(t, y, color="tab:blue", alpha=0.3, lw=1)
        interp.append(np.interp(grid, t, y, left=np.nan, right=y[-1]))
    if interp:
        curves = np.array(interp)
        started = ~np.isnan(curves).all(axis=0)  # the median from the first evaluation on
        ax.plot(grid[started], np.nanmedian(curves[:, started], axis=0), color="tab:blue", lw=2.5,
                label=f"flightrl default, median of {len(interp)} seeds")
    for i, r in enumerate(sb3):
        t = [c[0] for c in r["curve"]]
        y = [c[2] for c in r["curve"]]
        ax.plot(t, y, color="tab:red", alpha=0.7, lw=1.5, marker="o", ms=4,
                label="SB3 TD3 (defaults)" if i == 0 else None)
    ax.axhline(rmse, color="k", ls="--", lw=1, label=f"bar: {rmse} m, no crash")
    if pid is not None:
        ax.axhline(pid, color="tab:green", ls=":", lw=1.5, label=f"PID, the same episodes: {pid:.3f} m")
    ax.set_yscale("log")
    ax.set_xlabel("wall-clock from process start, s")
    ax.set_ylabel("eval position RMSE, m (8 episodes)")
    ax.set_title("Hover: learning curves against wall-clock (2 cores)")
    ax.legend(loc="lower left")  # the upper right is where a baseline still far from the bar is
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True


def table(results: list[dict], sb3: list[dict], args) -> str:
    lines = ["| run | reached | steps to bar | wall s to bar | rounds after it that crashed | "
             "final eval RMSE m | whole run s |", "|---|---|---|---|---|---|---|"]
    for r in results + sb3:
        fin = r.get("final")
        final = f"{fin['pos_rmse_m']:.3f}" if fin else "-"
        if r["reached"]:
            crashed = (f"{r['crashed_after']} of {r['rounds_after']}" if r.get("rounds_after")
                       else "-")
            lines.append(f"| {r['run']} | yes | {r['step']} | {r['wall_s']:.1f} | {crashed} | "
                         f"{final} | {r.get('total_s', 0):.0f} |")
        else:
            lines.append(f"| {r['run']} | **no** (in {r.get('total_s', 0):.0f} s) | - | - | - | "
                         f"{final} | {r.get('total_s', 0):.0f} |")
    walls = [r["wall_s"] for r in results if r["reached"]]
    if results:
        n = len(results)
        med = statistics.median([r["wall_s"] if r["reached"] else float("inf") for r in results])
        worst = max([r["wall_s"] if r["reached"] else float("inf") for r in results])
        lines += ["", f"flightrl: {len(walls)}/{n} seeds at the bar; median {med:.1f} s, worst {worst:.1f} s."]
        after = [r for r in results if r.get("rounds_after")]
        if after:
            lines.append(f"Rounds after the bar that crashed: {sum(r['crashed_after'] for r in after)} "
                         f"of {sum(r['rounds_after'] for r in after)} over {len(after)} seeds "
                         "(the rounds that were flown: with --full, the whole run).")
    for r in sb3:
        lines.append(f"SB3 TD3 seed {r['seed']}: " + (f"{r['wall_s']:.1f} s ({r['step']} steps)"
                                                    if r["reached"] else sb3_not_reached(r)))
    return "\n".join(lines)


def sb3_not_reached(r: dict) -> str:
    """'not reached in N s', with the steps it ran and its best evaluation round."""
    head = f"not reached in {r['total_s']:.0f} s ({r.get('steps', '?')} steps"
    curve = r["curve"]
    if not curve:
        return head + ", no evaluation round)"
    best = min(curve, key=lambda c: (c[3], c[2]))  # fewest crashes, then the lowest RMSE
    rounds = f"{len(curve)} evaluation round" + ("s" if len(curve) > 1 else "")
    return (f"{head}, {rounds}; the best: RMSE {best[2]:.3f} m, crash rate {best[3]:.0%}, "
            f"at {best[1]} steps)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10, help="flightrl seeds 0..N-1 (default 10)")
    ap.add_argument("--sb3-seeds", type=int, default=1, help="SB3 TD3 seeds (default 1; 0 = none)")
    ap.add_argument("--budget", type=float, default=60.0, help="s per run before it is stopped")
    ap.add_argument("--rmse", type=float, default=0.10, help="bar: mean eval position RMSE, m")
    ap.add_argument("--full", action="store_true", help="run each flightrl seed to its end")
    ap.add_argument("--runs", nargs="*", type=Path, help="only read these existing run dirs")
    ap.add_argument("--out", type=Path, default=OUT_DIR / "time_to_bar.md")
    ap.add_argument("--config", type=Path, help="train this config instead of the embedded default")
    ap.add_argument("--first-seed", type=int, default=0, help="flightrl seeds start here")
    args = ap.parse_args()
    if args.runs:
        print(table([time_to_bar(r, args.rmse) for r in args.runs], [], args))
        return
    logdir = ROOT / "logs"
    host_start = host_speed()
    results = []
    for s in range(args.first_seed, args.first_seed + args.seeds):
        r = run_flightrl(s, args.rmse, args.budget, args.full, logdir, args.config)
        print(f"flightrl seed {s}: " + (f"{r['wall_s']:.1f} s, {r['step']} steps" if r["reached"]
                                        else f"not reached in {r['total_s']:.0f} s"), flush=True)
        results.append(r)
    sb3 = []
    for s in range(args.sb3_seeds):
        r = run_sb3(s, args.rmse, args.budget)
        print(f"sb3 seed {s}: " + (f"{r['wall_s']:.1f} s" if r["reached"] else "not reached"), flush=True)
        sb3.append(r)
    host_end = host_speed()
    pid = pid_rmse()
    png = args.out.with_suffix(".png")
    has_png = plot(results, sb3, png, args.rmse, pid)
    cmd = "python bench/time_to_bar.py " + " ".join(sys.argv[1:])
    text = "\n".join([
        "# Time to the hover bar", "",
        f"`{cmd}` on {os.cpu_count()} cores. The bar: the first training-time evaluation with no",
        f"crash and mean position RMSE <= {args.rmse} m (8 episodes from 1 m / 15 deg offsets).",
        "Wall-clock from process start to the end of that evaluation. The PID flies the same",
        f"episodes at {pid:.3f} m.", "", host_line(host_start, host_end), "",
        table(results, sb3, args), "",
        f"![learning curves]({png.name})" if has_png else "(matplotlib missing: no plot)", ""])
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
