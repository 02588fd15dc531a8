"""Env throughput against raw JSBSim stepping of the same model, in the same run.

    python bench/env_throughput.py [--aircraft quadrotor] [--sim-hz 1000 500] [--repeats 7]

ratio = env steps/s x substeps / raw fdm.run() steps/s (1.0 = no wrapper overhead; target >= 0.8).
Each repeat times a block of env steps (hover policy: zero action, calm air, no resets inside the
block) and then the same number of raw `fdm.run()` calls on the same FDM; medians are reported.
Results go to bench/results/env_throughput.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from flightrl.envs import FlightEnv


def measure(aircraft: str, sim_hz: float, steps: int, repeats: int) -> dict:
    duration = steps * repeats / 50.0 + 10.0
    env = FlightEnv(aircraft=aircraft, manoeuvre=f"hover:duration={duration:g}", sim_hz=sim_hz,
                    init={"pos": 0.0, "att": 0.0, "vel": 0.0, "rates": 0.0})
    env.reset(seed=0)
    action = np.zeros(env.n_act, dtype=np.float32)
    fdm = env.sim.fdm
    env_sps, raw_sps, ratios = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            env.step(action)
        t_env = time.perf_counter() - t0
        n_raw = steps * env.substeps
        t0 = time.perf_counter()
        for _ in range(n_raw):
            fdm.run()
        t_raw = time.perf_counter() - t0
        env_sps.append(steps / t_env)
        raw_sps.append(n_raw / t_raw)
        ratios.append(steps * env.substeps / t_env / (n_raw / t_raw))
    t0 = time.perf_counter()
    for i in range(50):
        env.reset(seed=i)
    reset_ms = (time.perf_counter() - t0) / 50 * 1e3
    t0 = time.perf_counter()
    for _ in range(1000):
        fdm.reset_to_initial_conditions(0)
    ric_ms = (time.perf_counter() - t0)
    return {
        "aircraft": aircraft, "sim_hz": sim_hz, "agent_hz": env.config.agent_hz,
        "substeps": env.substeps, "steps_per_repeat": steps, "repeats": repeats,
        "env_steps_per_s": statistics.median(env_sps), "raw_steps_per_s": statistics.median(raw_sps),
        "ratio_median": statistics.median(ratios), "ratio_min": min(ratios), "ratio_max": max(ratios),
        "env_reset_ms": reset_ms, "reset_to_initial_conditions_ms": ric_ms,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--aircraft", default="quadrotor")
    ap.add_argument("--sim-hz", type=float, nargs="+", default=[1000.0, 500.0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args()
    rows = [measure(args.aircraft, hz, args.steps, args.repeats) for hz in args.sim_hz]
    cmd = "python " + " ".join(sys.argv)
    lines = [
        "# Env throughput vs raw JSBSim", "",
        f"Command: `{cmd}`  ", f"Machine: {platform.processor() or platform.machine()}, "
        f"Python {platform.python_version()}; medians of {args.repeats} repeats; load average "
        f"{os.getloadavg()[0]:.1f} at the end.", "",
        "| aircraft | sim Hz | substeps | env steps/s | raw fdm.run()/s | ratio (median, min-max) | env reset ms | reset_to_ic ms |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['aircraft']} | {r['sim_hz']:g} | {r['substeps']} | {r['env_steps_per_s']:.0f} | "
            f"{r['raw_steps_per_s']:.0f} | **{r['ratio_median']:.2f}** ({r['ratio_min']:.2f}-{r['ratio_max']:.2f}) | "
            f"{r['env_reset_ms']:.2f} | {r['reset_to_initial_conditions_ms']:.3f} |")
    lines += ["", "ratio = env steps/s x substeps / raw steps/s. The env reset includes the "
              "rotor spin-up at hover (prespin) that starts every episode with spinning rotors."]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"env_throughput{'' if args.aircraft == 'quadrotor' else '_' + args.aircraft}"
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    (out / f"{stem}.json").write_text(json.dumps({"command": cmd, "rows": rows}, indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
