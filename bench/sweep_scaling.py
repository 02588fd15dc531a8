"""Scaling of `flightrl sweep` and `flightrl eval --workers` on this machine.

    python bench/sweep_scaling.py [--steps 3000] [--rounds 2] [--eval-episodes 2]
                                  [--env-workers N] [--no-eval] [--tag NAME]

Each measurement is a fresh `flightrl` process, as a user runs it, timed on the wall clock:

1. Sweep: 4 short trials (the default hover config, `--steps` env steps each, 2 evaluations)
   run three ways: directly, one after the other, without Ray (`flightrl.training.sweep.run_trial` in
   one process: the baseline); `flightrl sweep --max-concurrent 1`; `--max-concurrent 2`.
   Ray's overhead = serial Ray sweep - direct; the concurrency speed-up = serial / concurrent.
2. Ray start-up alone: `import ray` + `ray.init` (local instance, 2 CPUs) + `ray.shutdown`.
3. Parallel eval: `flightrl eval --policy policies/quad-hover.pt --suite standard` serial,
   `--workers 2 --backend processes` and `--workers 2 --backend ray`; the eval.json numbers are
   checked to be identical.

Rounds rotate the order of the variants so that load drift on a shared machine hits each alike;
medians over rounds. Results: bench/results/sweep_scaling.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FLIGHTRL = [sys.executable, "-m", "flightrl.cli"]

SWEEP = """
[sweep]
name = "{name}"
logdir = "{logdir}"
seeds = [0, 1, 2, 3]

[stop]
steps = {steps}
at_bar = false

[train]
eval_every = {eval_every}
checkpoint_every = {steps}
eval_episodes = 2
{extra}

[agent]
learning_starts = 500
"""

DIRECT = """
import sys
from flightrl.training.sweep import load_sweep, run_trial, _trial_spec
sw = load_sweep(sys.argv[1])
for t in sw.trials:
    run_trial(_trial_spec(sw, t, 1))
"""

RAY_START = """
import time
t0 = time.perf_counter()
from flightrl.evaluation.parallel import start_ray
import ray
t1 = time.perf_counter()
start_ray(num_cpus=2)
t2 = time.perf_counter()
ray.shutdown()
t3 = time.perf_counter()
print(f"{t1 - t0} {t2 - t1} {t3 - t2}")
"""


def _run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _numbers(doc):
    if isinstance(doc, dict):
        return {k: _numbers(v) for k, v in doc.items() if k not in ("wall_s", "created", "command")}
    if isinstance(doc, list):
        return [_numbers(v) for v in doc]
    return doc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=3000, help="env steps per trial")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--eval-episodes", type=int, default=2, help="episodes per suite entry")
    ap.add_argument("--env-workers", type=int, default=None,
                    help="train.env_workers of the trials (default: the config's; 0 = one process per trial)")
    ap.add_argument("--no-eval", action="store_true", help="skip the parallel-eval part")
    ap.add_argument("--tag", default="", help="suffix of the results file name")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out_path = args.out or ROOT / "bench" / "results" / ("sweep_scaling" + (f"_{args.tag}" if args.tag else ""))
    extra = "" if args.env_workers is None else f"env_workers = {args.env_workers}"
    tmp = Path(tempfile.mkdtemp(prefix="sweep_scaling"))
    times: dict[str, list[float]] = {k: [] for k in (
        "direct", "sweep_c1", "sweep_c2", "ray_import", "ray_init", "ray_shutdown",
        "eval_serial", "eval_processes", "eval_ray")}
    identical = True
    try:
        for r in range(args.rounds):
            sweep_variants = ["direct", "sweep_c1", "sweep_c2"]
            k = r % 3
            for v in sweep_variants[k:] + sweep_variants[:k]:
                name = f"{v}-{r}"
                cfg = tmp / f"{name}.toml"
                cfg.write_text(SWEEP.format(name=name, logdir=tmp / "logs", steps=args.steps,
                                            eval_every=args.steps // 2, extra=extra))
                if v == "direct":
                    t = _run([sys.executable, "-c", DIRECT, str(cfg)])
                else:
                    t = _run([*FLIGHTRL, "sweep", "--config", str(cfg), "--cpus", "2",
                              "--max-concurrent", v[-1]])
                times[v].append(t)
                print(f"round {r} {v}: {t:.1f} s", file=sys.stderr)
            out = subprocess.run([sys.executable, "-c", RAY_START], check=True, cwd=ROOT,
                                 capture_output=True, text=True).stdout.split()
            for key, val in zip(("ray_import", "ray_init", "ray_shutdown"), out, strict=True):
                times[key].append(float(val))
            if args.no_eval:
                continue
            eval_variants = ["eval_serial", "eval_processes", "eval_ray"]
            k = r % 3
            docs = {}
            for v in eval_variants[k:] + eval_variants[:k]:
                o = tmp / f"{v}-{r}"
                cmd = [*FLIGHTRL, "eval", "--policy", "policies/quad-hover.pt", "--suite", "standard",
                       "--episodes", str(args.eval_episodes), "--out", str(o)]
                if v != "eval_serial":
                    cmd += ["--workers", "2", "--backend", v.removeprefix("eval_")]
                times[v].append(_run(cmd))
                docs[v] = _numbers(json.loads((o / "eval.json").read_text()))
                print(f"round {r} {v}: {times[v][-1]:.1f} s", file=sys.stderr)
                shutil.rmtree(o / "flights", ignore_errors=True)
            identical &= docs["eval_processes"] == docs["eval_serial"] == docs["eval_ray"]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    med = {k: statistics.median(v) for k, v in times.items() if v}
    ray_startup = med["ray_import"] + med["ray_init"] + med["ray_shutdown"]
    res = {
        "command": "python bench/sweep_scaling.py " + " ".join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d %H:%M"), "machine": f"{platform.platform()}, {os.cpu_count()} CPUs",
        "steps_per_trial": args.steps, "rounds": args.rounds, "eval_episodes": args.eval_episodes,
        "times_s": times, "median_s": med,
        "sweep_speedup_c2_vs_c1": med["sweep_c1"] / med["sweep_c2"],
        "ray_sweep_overhead_s": med["sweep_c1"] - med["direct"],
        "ray_startup_s": ray_startup,
        "env_workers": args.env_workers,
    }
    if not args.no_eval:
        res.update(eval_speedup_processes=med["eval_serial"] / med["eval_processes"],
                   eval_speedup_ray=med["eval_serial"] / med["eval_ray"], eval_identical=identical)
    out_path.with_suffix(".json").write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps({k: v for k, v in res.items() if k != "times_s"}, indent=1))


if __name__ == "__main__":
    main()
