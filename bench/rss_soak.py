"""Resident memory over a long run: does RSS stay flat once the replay buffer is allocated?

    nice -n 19 python bench/rss_soak.py [--steps 300000] [--every 5000] [--out bench/results/rss_soak.json]

One process does what a long training run does to memory, without the learner: steps a
quadrotor and an rc-heli env (alternating episode by episode) into replay buffers allocated up
front for all `--steps` transitions, resets at every episode end, records *every* episode with
Rerun (render_mode="rerun", save mode; each .rrd is deleted once written so the disk does not
fill), and every `--recreate` episodes closes both envs and builds new ones (new JSBSim
FGFDMExec, new Rerun sink). Half the episodes fly random actions (they crash within ~1 s: many
resets), half fly the hover command (full-length episodes).

Every `--every` steps it samples RSS (/proc/self/statm), threads, open file descriptors, the
live Simulator and Rerun RecordingStream objects (gc), and writes them all to the JSON. The
summary gives the RSS right after the buffers were allocated, after a warm-up, at the end,
and the least-squares slope over the samples after the warm-up (MiB per 100k steps).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flightrl.agents.replay import ReplayBuffer  # noqa: E402
from flightrl.envs import FlightEnv  # noqa: E402
from flightrl.sim.jsbsim import Simulator  # noqa: E402

PAGE = os.sysconf("SC_PAGE_SIZE")
AIRCRAFT = ("quadrotor", "rc-heli")


def rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE / 2**20


def threads() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("Threads:"):
                return int(line.split()[1])
    return -1


def live(cls_name: str) -> int:
    return sum(1 for o in gc.get_objects() if type(o).__name__ == cls_name)


def make_env(aircraft: str, rrd_dir: Path, k: int, record: bool = True) -> FlightEnv:
    if not record:
        return FlightEnv(aircraft=aircraft, manoeuvre="hover:duration=10")
    return FlightEnv(aircraft=aircraft, manoeuvre="hover:duration=10",
                     render_mode="rerun",
                     render_kwargs={"mode": "save", "directory": str(rrd_dir),
                                    "name": f"{aircraft}-{k}"})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300_000)
    ap.add_argument("--every", type=int, default=5_000, help="sample RSS every N env steps")
    ap.add_argument("--warmup", type=int, default=30_000, help="steps before the flatness fit")
    ap.add_argument("--recreate", type=int, default=100, help="new envs every N episodes (0: never)")
    ap.add_argument("--no-rerun", action="store_true", help="do not record episodes (attribution)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "rss_soak.json"))
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    rrd_dir = Path(tempfile.mkdtemp(prefix="rss_soak_rrd_"))
    t0 = time.perf_counter()
    rss_start = rss_mib()
    generation = 0
    envs = {a: make_env(a, rrd_dir, generation, not args.no_rerun) for a in AIRCRAFT}
    buffers = {a: ReplayBuffer(e.observation_space.shape[0], e.action_space.shape[0],
                               args.steps, n_envs=1) for a, e in envs.items()}
    rss_allocated = rss_mib()
    buffer_mib = sum(b.nbytes for b in buffers.values()) / 2**20
    samples = []
    step = episodes = recordings = created = 0
    created = len(envs)

    def sample() -> None:
        samples.append({
            "step": step, "t_s": round(time.perf_counter() - t0, 1), "rss_mib": round(rss_mib(), 1),
            "episodes": episodes, "recordings": recordings, "envs_created": created,
            "threads": threads(), "fds": len(os.listdir("/proc/self/fd")),
            "live_simulators": live(Simulator.__name__), "live_rerun_streams": live("RecordingStream"),
        })
        print(json.dumps(samples[-1]), flush=True)

    sample()
    while step < args.steps:
        aircraft = AIRCRAFT[episodes % 2]
        env, buf = envs[aircraft], buffers[aircraft]
        random_policy = (episodes // 2) % 2 == 0
        obs, _ = env.reset(seed=int(rng.integers(2**31)))
        done = False
        while not done and step < args.steps:
            action = rng.uniform(-1, 1, env.n_act) if random_policy else np.zeros(env.n_act)
            next_obs, r, term, trunc, _ = env.step(action)
            buf.add(obs[None], action[None].astype(np.float32), np.array([r]), next_obs[None],
                    np.array([term]), np.array([trunc]))
            obs, done = next_obs, term or trunc
            step += 1
            if step % args.every == 0:
                sample()
        episodes += 1
        if done and not args.no_rerun:  # .rrd files are finished on a worker thread; drop those done
            recordings += 1
            for p in rrd_dir.glob("*.rrd"):
                p.unlink(missing_ok=True)
        if args.recreate and episodes % args.recreate == 0:
            for e in envs.values():
                e.close()
            generation += 1
            envs = {a: make_env(a, rrd_dir, generation, not args.no_rerun) for a in AIRCRAFT}
            created += len(envs)
    for e in envs.values():
        e.close()
    gc.collect()
    step_final = step
    sample()
    shutil.rmtree(rrd_dir, ignore_errors=True)

    fit = [s for s in samples if s["step"] >= args.warmup]
    x = np.array([s["step"] for s in fit], float)
    y = np.array([s["rss_mib"] for s in fit], float)
    slope = float(np.polyfit(x, y, 1)[0] * 100_000) if len(fit) >= 3 else float("nan")
    summary = {
        "steps": step_final, "episodes": episodes, "recordings": recordings,
        "envs_created": created, "wall_s": round(time.perf_counter() - t0, 1),
        "rss_start_mib": round(rss_start, 1), "rss_after_buffers_mib": round(rss_allocated, 1),
        "buffers_mib": round(buffer_mib, 1),
        "rss_after_warmup_mib": fit[0]["rss_mib"] if fit else None,
        "rss_end_mib": samples[-1]["rss_mib"], "rss_max_mib": max(s["rss_mib"] for s in samples),
        "growth_after_warmup_mib": round(samples[-1]["rss_mib"] - fit[0]["rss_mib"], 1) if fit else None,
        "slope_mib_per_100k_steps": round(slope, 2),
        "threads_first_last": [samples[0]["threads"], samples[-1]["threads"]],
        "fds_first_last": [samples[0]["fds"], samples[-1]["fds"]],
        "live_simulators_max": max(s["live_simulators"] for s in samples),
        "live_rerun_streams_max": max(s["live_rerun_streams"] for s in samples),
    }
    out = {
        "command": "nice -n 19 python bench/rss_soak.py " + " ".join(sys.argv[1:]),
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "cpus": os.cpu_count()},
        "args": vars(args), "summary": summary, "samples": samples,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
