"""Training throughput of `flightrl train` against stable-baselines3 TD3 on the same env.

    python bench/train_throughput.py [--steps 6000] [--learning-starts 2000] [--hidden 64 64]
                                     [--repeats 3]

Both learners: QuadHover-v0 (the default training env), TD3, the same hidden sizes, batch 256,
one gradient step per env transition (UTD 1), 2 environments, 1 torch thread. flightrl runs its
default collection (one collector process that explores, steps both envs and writes the shared
replay buffer, `train.env_workers = 1`), and, as a second row, collection in the learner's own
process (`train.env_workers = 0`), which gives the same run bit for bit. SB3 runs
train_freq=1 and gradient_steps=2 per vector step, i.e. also one update per transition, with both
of its vector envs, SubprocVecEnv (one process per env) and DummyVecEnv (in-process); the ratio
is taken against the faster of the two in each repeat.
Throughput is counted over the learning phase only (from `learning_starts` to `steps`), from
timestamps taken inside each run. Also reports the update cost (ms) of each learner on a fixed
batch. Results: bench/results/train_throughput.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def flightrl_sps(steps: int, starts: int, hidden: list[int], seed: int, env_workers: int = 1) -> float:
    from flightrl.envs import EnvConfig
    from flightrl.training.config import merge
    from flightrl.training.offpolicy import DEFAULT_CONFIG, Trainer, resolve_config

    with tempfile.TemporaryDirectory() as tmp:
        cfg = resolve_config(None, {
            "train": {"steps": steps, "seed": seed, "envs": 2, "env_workers": env_workers, "eval_every": 10**9,
                      "checkpoint_every": 10**9, "log_every": 500, "save_buffer": False,
                      "logdir": tmp, "run": "bench"},
            # SB3's env: the registered QuadHover-v0, physics at EnvConfig's own rate
            "env": {"sim_hz": EnvConfig().sim_hz},
            "agent": {"hidden": hidden, "batch_size": 256, "learning_starts": starts,
                      "gradient_steps": 1.0, "critic_layer_norm": False,  # SB3 has no LN,
                      "q_max": math.inf, "trim_anchor": False},  # no cap and no trim anchor
        }, base=merge(DEFAULT_CONFIG, {}))
        Trainer(cfg, Path(tmp) / "bench", progress=False).run()
        rows = [json.loads(x) for x in (Path(tmp) / "bench" / "metrics.jsonl").read_text().splitlines()]
    stamps = {r["step"]: r["time"] for r in rows if r["kind"] == "train"}
    first = min(s for s in stamps if s >= starts)
    last = max(stamps)
    return (last - first) / (stamps[last] - stamps[first])


def sb3_sps(steps: int, starts: int, hidden: list[int], seed: int, vec: str = "subproc") -> float:
    import gymnasium as gym
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from flightrl.training.offpolicy import DEFAULT_CONFIG

    env_kwargs = {"action_scale": DEFAULT_CONFIG.env.action_scale}

    def make():
        import flightrl  # noqa: F401  (registers the ids in the worker process)

        return gym.make("flightrl/QuadHover-v0", **env_kwargs)

    venv = make_vec_env(make, n_envs=2, seed=seed,
                        vec_env_cls=SubprocVecEnv if vec == "subproc" else DummyVecEnv)

    class Stamp(BaseCallback):
        def __init__(self):
            super().__init__()
            self.t = {}

        def _on_step(self) -> bool:
            if self.num_timesteps >= starts and "start" not in self.t:
                self.t["start"] = (self.num_timesteps, time.perf_counter())
            self.t["end"] = (self.num_timesteps, time.perf_counter())
            return True

    model = TD3("MlpPolicy", venv, learning_starts=starts, batch_size=256, train_freq=1,
                gradient_steps=2, policy_kwargs={"net_arch": hidden}, seed=seed, verbose=0,
                device="cpu")
    cb = Stamp()
    model.learn(total_timesteps=steps, callback=cb)
    venv.close()
    (s0, t0), (s1, t1) = cb.t["start"], cb.t["end"]
    return (s1 - s0) / (t1 - t0)


def update_ms(hidden: list[int], n: int = 200) -> dict:
    """Median update cost of each learner on a filled buffer, ms per gradient step."""
    from stable_baselines3 import TD3

    from flightrl.agents.ddpg import DDPG, preset
    from flightrl.envs import FlightEnv

    env = FlightEnv()
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    agent = DDPG(obs_dim, act_dim, preset("td3", hidden=tuple(hidden), learning_starts=0), seed=0)
    buf = agent.make_buffer(10_000)
    rng = np.random.default_rng(0)
    for _ in range(10_000):
        buf.add(rng.normal(size=obs_dim), rng.uniform(-1, 1, act_dim), rng.normal(),
                rng.normal(size=obs_dim), False)
    times = []
    for i in range(2 * n):  # the first n warm up (a new process's first ~100 updates run ~2x slower)
        batch = buf.sample(256, rng)
        t0 = time.perf_counter()
        agent.update(batch)
        if i >= n:
            times.append(time.perf_counter() - t0)
    ours = statistics.median(times) * 1e3
    model = TD3("MlpPolicy", env, learning_starts=0, batch_size=256, policy_kwargs={"net_arch": hidden},
                verbose=0, device="cpu")
    model.learn(total_timesteps=300)  # fills SB3's buffer
    model.train(gradient_steps=n, batch_size=256)  # warm-up, as for flightrl
    times = []
    for _ in range(n // 10):
        t0 = time.perf_counter()
        model.train(gradient_steps=10, batch_size=256)
        times.append((time.perf_counter() - t0) / 10)
    return {"flightrl_update_ms": ours, "sb3_update_ms": statistics.median(times) * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--learning-starts", type=int, default=2000)
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    ours, here, subproc, dummy = [], [], [], []
    a = (args.steps, args.learning_starts, args.hidden)
    for r in range(args.repeats):  # interleaved, so drifting machine load hits all alike
        ours.append(flightrl_sps(*a, r))
        here.append(flightrl_sps(*a, r, env_workers=0))
        subproc.append(sb3_sps(*a, r, "subproc"))
        dummy.append(sb3_sps(*a, r, "dummy"))
        print(f"repeat {r}: flightrl {ours[-1]:.0f} steps/s (in-process collection {here[-1]:.0f}), "
              f"sb3 subproc {subproc[-1]:.0f}, dummy {dummy[-1]:.0f}", file=sys.stderr)
    upd = update_ms(args.hidden)
    best = [max(a, b) for a, b in zip(subproc, dummy, strict=True)]
    ratios = [a / b for a, b in zip(ours, best, strict=True)]
    res = {
        "command": "python " + " ".join(sys.argv), "hidden": args.hidden, "steps": args.steps,
        "learning_starts": args.learning_starts, "flightrl_sps": ours,
        "flightrl_in_process_sps": here,
        "sb3_subproc_sps": subproc, "sb3_dummy_sps": dummy,
        "ratio_median": statistics.median(ratios), "load_avg": os.getloadavg(), **upd,
    }

    def row(name, xs, ms=""):
        return f"| {name} | {statistics.median(xs):.0f} | {', '.join(f'{x:.0f}' for x in xs)} | {ms} |"

    lines = [
        "# Training throughput: flightrl TD3 vs stable-baselines3 TD3", "",
        f"Command: `{res['command']}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, 1 thread; "
        f"QuadHover-v0, hidden {args.hidden}, batch 256, UTD 1, 2 envs; learning phase "
        f"{args.learning_starts}-{args.steps} steps; {args.repeats} interleaved repeats; load "
        f"average at the end {res['load_avg'][0]:.1f}.", "",
        "| learner | steps/s (median) | all repeats | update ms (median) |", "|---|---|---|---|",
        row("flightrl (collector process, the default)", ours, f"{upd['flightrl_update_ms']:.2f}"),
        row("flightrl, collecting in-process (`env_workers = 0`)", here, f"{upd['flightrl_update_ms']:.2f}"),
        row("SB3 TD3, SubprocVecEnv", subproc, f"{upd['sb3_update_ms']:.2f}"),
        row("SB3 TD3, DummyVecEnv", dummy, f"{upd['sb3_update_ms']:.2f}"),
        "", f"**Ratio flightrl / best SB3: {res['ratio_median']:.2f}x** (median of per-repeat ratios "
        "against the faster SB3 vector env; target >= 2x).",
    ]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "train_throughput.md").write_text("\n".join(lines) + "\n")
    (out / "train_throughput.json").write_text(json.dumps(res, indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
