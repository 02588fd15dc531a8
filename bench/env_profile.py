"""Where an env step's time goes: the physics and each part of the wrapper, timed apart.

    python bench/env_profile.py [--sim-hz 250 1000] [--number 4000]

Each part is timed with `timeit` (best of 5 repeats of --number calls) on a hovering quadrotor
in calm air: the whole `FlightEnv.step`, the physics alone (`fdm.run()` x substeps), and the
wrapper's parts: the action check, the control writes, the state read (`Sim.state`: JSBSim's
property reads and the frames), the property reads alone, and the observation with the reward
terms (`_observe`). "Rest of the step" is the step less the parts: its own bookkeeping, and the
physics running slower between Python work than in a tight loop. A loop of the controls, the
physics, the state and the observation alone tells the two apart: where it costs what the step
does, the rest is the physics slowed down by the Python work between its runs (its caches).
Writes bench/results/env_profile.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import timeit
from pathlib import Path

import numpy as np

from flightrl.envs import FlightEnv


def best_us(fn, number: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6


def profile(sim_hz: float, number: int) -> dict:
    env = FlightEnv(aircraft="quadrotor", manoeuvre="hover:duration=600", sim_hz=sim_hz,
                    init={"pos": 0.0, "att": 0.0, "vel": 0.0, "rates": 0.0})
    env.reset(seed=0)
    action = np.zeros(env.n_act, np.float32)
    for _ in range(200):
        env.step(action)
    fdm, n = env.sim.fdm, env.substeps
    state, act = env.sim.state(), [0.0] * env.n_act
    nodes = env._control_nodes
    getters = env.sim._state_getters

    def physics():
        for _ in range(n):
            fdm.run()

    def bare_step():  # the step's work without its bookkeeping
        for nd in nodes:
            nd.set_double_value(0.0)
        physics()
        env._observe(env.sim.state(), act)

    parts = {
        "env step": best_us(lambda: env.step(action), number),
        "physics": best_us(physics, number),
        "action check": best_us(lambda: env._check_action(action), number),
        "control writes": best_us(lambda: [nd.set_double_value(0.0) for nd in nodes], number),
        "state read": best_us(env.sim.state, number),
        "  of which property reads": best_us(lambda: [g() for g in getters], number),
        "observation and reward terms": best_us(lambda: env._observe(state, act), number),
        "controls, physics, state and observation in a loop": best_us(bare_step, number),
    }
    env.close()
    wrapper = parts["env step"] - parts["physics"]
    listed = sum(v for k, v in parts.items() if k not in ("env step", "physics")
                 and not k.startswith("  ") and not k.startswith("controls,"))
    parts["rest of the step"] = wrapper - listed
    return {"sim_hz": sim_hz, "substeps": n, "parts_us": parts, "wrapper_us": wrapper,
            "ratio": parts["physics"] / parts["env step"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-hz", type=float, nargs="+", default=[250.0, 1000.0])
    ap.add_argument("--number", type=int, default=4000, help="calls per repeat (1..1e6)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "env_profile.md")
    args = ap.parse_args()
    if not 1 <= args.number <= 1_000_000:
        ap.error("--number must be in 1..1000000")
    rows = [profile(hz, args.number) for hz in args.sim_hz]
    names = list(rows[0]["parts_us"])
    lines = ["# Where an env step's time goes", "",
             f"Command: `python {' '.join(sys.argv)}`  ",
             f"Machine: {platform.processor() or platform.machine()}, Python "
             f"{platform.python_version()}; best of 5 repeats of {args.number} calls; load average "
             f"{os.getloadavg()[0]:.1f} at the end.", "",
             "| part, us per agent step | " + " | ".join(f"{r['sim_hz']:g} Hz ({r['substeps']} substeps)"
                                                      for r in rows) + " |",
             "|---|" + "---|" * len(rows)]
    for name in names:
        lines.append(f"| {name} | " + " | ".join(f"{r['parts_us'][name]:.1f}" for r in rows) + " |")
    lines.append("| **the wrapper (step less physics)** | " + " | ".join(f"**{r['wrapper_us']:.1f}**" for r in rows) + " |")
    lines.append("| physics / step | " + " | ".join(f"{r['ratio']:.2f}" for r in rows) + " |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
