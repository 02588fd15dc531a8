"""Wall-time cost of Rerun recording on evaluation episodes, recording off vs ``--rerun save``.

    python bench/rerun_overhead.py [--episodes 10] [--rounds 2] [--manoeuvre figure-eight]

An eval episode is what `flightrl eval` does per episode: `rollout` with the PID controller,
the episode metrics, `flightlog.save`, and with recording `RerunSink.log_episode` (the .rrd is
finished on the sink's worker thread). Each episode seed is timed in three modes, in a rotating
order so that load drift on a shared machine hits every mode alike:

    off          no recording
    save         + sink.log_episode (what `eval --rerun save` blocks on)
    save+flush   + sink.flush() inside the timed region (the file is complete when it returns)

Overhead = median(mode) / median(off) - 1, and the median of the per-episode paired ratios.
The time inside `log_episode` and `flush` is reported too. Results go to
bench/results/rerun_overhead.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from flightrl import flightlog
from flightrl.control.registry import make_controller
from flightrl.envs import FlightEnv
from flightrl.envs.rollout import rollout
from flightrl.evaluation.metrics import episode_metrics, track
from flightrl.viz.rerun import RerunSink

MODES = ("off", "save", "save+flush")


def episode(env: FlightEnv, ctl, seed: int, out: Path, sink: RerunSink | None, flush: bool,
            parts: dict) -> float:
    """One eval episode; returns its wall time s and adds the recording calls' times to parts."""
    t0 = time.perf_counter()
    log = rollout(env, ctl, seed=seed, controller="pid")
    m = episode_metrics(track(log))
    log.success = bool(m["success"])
    name = f"pid_seed{seed}"
    flightlog.save(log, out / "flights" / f"{name}.npz")
    if sink is not None:
        t1 = time.perf_counter()
        sink.log_episode(log, name)
        t2 = time.perf_counter()
        parts.setdefault("log_episode", []).append(t2 - t1)
        if flush:
            sink.flush()
            parts.setdefault("flush", []).append(time.perf_counter() - t2)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=2, help="passes over the episode seeds")
    ap.add_argument("--manoeuvre", default="figure-eight")
    ap.add_argument("--out", default="bench/results")
    args = ap.parse_args()

    env = FlightEnv(manoeuvre=args.manoeuvre)
    ctl = make_controller("pid", env)
    times: dict[str, list[float]] = {m: [] for m in MODES}
    parts: dict[str, dict[str, list[float]]] = {m: {} for m in MODES}
    steps: list[int] = []
    with tempfile.TemporaryDirectory(prefix="rerun-overhead-") as tmp:
        tmp_path = Path(tmp)
        sink = RerunSink("save", directory=tmp_path / "rerun")
        episode(env, ctl, 999, tmp_path, sink, True, {})  # warm-up: imports, caches, the sink
        k = 0
        for r in range(args.rounds):
            for i in range(args.episodes):
                order = MODES[k % 3:] + MODES[:k % 3]
                k += 1
                for mode in order:
                    use = sink if mode != "off" else None
                    times[mode].append(episode(env, ctl, i, tmp_path / mode, use,
                                               mode == "save+flush", parts[mode]))
                if r == 0:
                    steps.append(flightlog.load(tmp_path / "off" / "flights" /
                                                f"pid_seed{i}.npz").n_steps)
        t0 = time.perf_counter()
        sink.close()
        close_s = time.perf_counter() - t0
        rrd_bytes = sum(p.stat().st_size for p in (tmp_path / "rerun").glob("*.rrd"))
        n_rrd = len(list((tmp_path / "rerun").glob("*.rrd")))

    med = {m: statistics.median(v) for m, v in times.items()}
    res = {
        "command": "python bench/rerun_overhead.py " + " ".join(sys.argv[1:]),
        "manoeuvre": args.manoeuvre, "episodes": args.episodes, "rounds": args.rounds,
        "steps_per_episode": statistics.median(steps) if steps else None,
        "median_s": med,
        "overhead_pct": {m: 100 * (med[m] / med["off"] - 1) for m in MODES[1:]},
        "paired_overhead_pct": {m: 100 * (statistics.median(
            a / b for a, b in zip(times[m], times["off"], strict=True)) - 1) for m in MODES[1:]},
        # Direct accounting, less noisy than wall-time differences on a loaded machine: the
        # median time spent inside the recording calls relative to a median episode.
        "accounted_pct": {m: 100 * sum(statistics.median(v) for v in parts[m].values())
                          / med["off"] for m in MODES[1:]},
        "median_call_ms": {f"{m}:{p}": 1e3 * statistics.median(v)
                           for m in MODES[1:] for p, v in parts[m].items()},
        "sink_close_s": close_s, "rrd_files": n_rrd,
        "rrd_kib_per_episode": rrd_bytes / 1024 / max(n_rrd, 1),
        "times_s": times,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "load_avg_1m": os.getloadavg()[0]},
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "rerun_overhead.json").write_text(json.dumps(res, indent=2) + "\n")
    (out / "rerun_overhead.md").write_text(report(res))
    print(report(res))
    return 0


def report(res: dict) -> str:
    n = res["episodes"] * res["rounds"]
    lines = [
        "# Rerun recording overhead on eval episodes",
        "",
        f"Command: `{res['command']}`",
        "",
        f"{res['episodes']} PID {res['manoeuvre']} episodes x {res['rounds']} rounds = {n} per "
        f"mode, {res['steps_per_episode']:.0f} steps each; modes interleaved in rotating order. "
        f"Machine: {res['machine']['cpus']} CPUs (shared), load {res['machine']['load_avg_1m']:.1f}"
        " at the end.",
        "",
        "| mode | median episode s | overhead (medians) | overhead (paired median) | "
        "in recording calls |",
        "|---|---:|---:|---:|---:|",
        f"| off | {res['median_s']['off']:.3f} | - | - | - |",
    ]
    for m in MODES[1:]:
        lines.append(f"| {m} | {res['median_s'][m]:.3f} | {res['overhead_pct'][m]:+.1f}% | "
                     f"{res['paired_overhead_pct'][m]:+.1f}% | {res['accounted_pct'][m]:.1f}% |")
    calls = ", ".join(f"{k} {v:.1f} ms" for k, v in res["median_call_ms"].items())
    lines += ["", f"Median time inside the recording calls: {calls}; final `sink.close()` "
              f"{res['sink_close_s'] * 1e3:.0f} ms; {res['rrd_kib_per_episode']:.0f} KiB per .rrd.",
              ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
