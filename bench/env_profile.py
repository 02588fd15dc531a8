"""Where an env step's time goes: the physics and each part of the wrapper, timed apart.

    python bench/env_profile.py [--sim-hz 250 1000] [--number 4000] [--rounds 3]

Each part is timed with `timeit` (best of 5 repeats of --number calls, and the best of --rounds
rounds of all parts) on a hovering quadrotor in calm air: the whole `FlightEnv.step`, the
physics alone (`fdm.run()` x substeps), and the wrapper's parts: the action check, the control
writes (the hover command the step writes for a zero action), the state read (`Sim.state`:
JSBSim's property reads and the frames), the property reads alone, and the observation with the
reward terms (`_observe`). A loop of only those parts and the physics tells where the rest goes:
its excess over the parts timed apart is the physics running slower between Python work than in
a tight loop (its caches); the step's excess over that loop is the step's own bookkeeping. Every
part leaves the vehicle hovering (checked at the end), so the physics does the same work in
each. Writes bench/results/env_profile.md.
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


def profile(sim_hz: float, number: int) -> tuple[dict, int]:
    """Each part's best us per agent step, and the substeps per agent step."""
    env = FlightEnv(aircraft="quadrotor", manoeuvre="hover:duration=600", sim_hz=sim_hz,
                    init={"pos": 0.0, "att": 0.0, "vel": 0.0, "rates": 0.0})
    env.reset(seed=0)
    action = np.zeros(env.n_act, np.float32)
    for _ in range(200):
        env.step(action)
    fdm, n = env.sim.fdm, env.substeps
    state, act = env.sim.state(), [0.0] * env.n_act
    nodes = env._control_nodes
    hover = env._hover_list  # what a zero action writes
    getters = env.sim._state_getters

    def controls():
        for nd, value in zip(nodes, hover, strict=True):
            nd.set_double_value(value)

    def physics():
        for _ in range(n):
            fdm.run()

    def bare_step():  # the step's work without its bookkeeping
        env._check_action(action)
        controls()
        physics()
        env._observe(env.sim.state(), act)

    parts = {
        "env step": best_us(lambda: env.step(action), number),
        "physics": best_us(physics, number),
        "action check": best_us(lambda: env._check_action(action), number),
        "control writes": best_us(controls, number),
        "state read": best_us(env.sim.state, number),
        "  of which property reads": best_us(lambda: [g() for g in getters], number),
        "observation and reward terms": best_us(lambda: env._observe(state, act), number),
        "the parts and the physics in a loop": best_us(bare_step, number),
    }
    agl = env.sim.state().agl
    env.close()
    if abs(agl - env.config.origin_agl) > 0.05:
        raise RuntimeError(f"the quadrotor left its hover (CG {agl:.2f} m up): the timings are of "
                           f"another flight state")
    return parts, n


LISTED = ("action check", "control writes", "state read", "observation and reward terms")


def summarise(sim_hz: float, substeps: int, parts: dict) -> dict:
    """The derived rows: the physics' slowdown in the loop, the step's bookkeeping, the wrapper."""
    listed = sum(v for k, v in parts.items() if k in LISTED)
    parts = dict(parts)
    parts["physics slowed by the Python between its runs"] = (
        parts["the parts and the physics in a loop"] - parts["physics"] - listed)
    parts["the step's own bookkeeping"] = parts["env step"] - parts["the parts and the physics in a loop"]
    wrapper = parts["env step"] - parts["physics"]
    return {"sim_hz": sim_hz, "substeps": substeps, "parts_us": parts, "wrapper_us": wrapper,
            "ratio": parts["physics"] / parts["env step"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-hz", type=float, nargs="+", default=[250.0, 1000.0])
    ap.add_argument("--number", type=int, default=4000, help="calls per repeat (1..1e6)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds of all parts, best kept (1..20)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "env_profile.md")
    args = ap.parse_args()
    if not 1 <= args.number <= 1_000_000:
        ap.error("--number must be in 1..1000000")
    if not 1 <= args.rounds <= 20:
        ap.error("--rounds must be in 1..20")
    rows = []
    for hz in args.sim_hz:  # the best of each part over the rounds: the host's noise only adds
        rounds = [profile(hz, args.number) for _ in range(args.rounds)]
        best = {k: min(parts[k] for parts, _ in rounds) for k in rounds[0][0]}
        rows.append(summarise(hz, rounds[0][1], best))
    names = list(rows[0]["parts_us"])
    lines = ["# Where an env step's time goes", "",
             f"Command: `python {' '.join(sys.argv)}`  ",
             f"Machine: {platform.processor() or platform.machine()}, Python "
             f"{platform.python_version()}; best of {args.rounds} rounds of 5 repeats of {args.number} "
             f"calls; load average "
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
