"""The averaging window (`train.average_rounds`) replayed on a run's kept rounds, for several K.

    python bench/average_rounds.py logs/RUN [logs/RUN ...] --k 5 8 12

Each run must have kept its rounds (`train.keep_policies = true`) with the target actor
evaluated. From the first round whose target actor was at the bar (no crash, RMSE <= --rmse),
every later round is flown again as the mean of the target actor's weights at the rounds since
then, the last K, by the training-time protocol (the run's eval episodes from seed 10000, its
manoeuvre and offsets). Prints, per K, each run's rounds after the bar that crashed and its last
round's RMSE (m).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import torch

from flightrl.agents.policy_file import load_policy
from flightrl.agents.weight_average import mean_weights
from flightrl.training.evaluator import evaluate_actor
from flightrl.training.loop import at_bar
from flightrl.training.offpolicy import eval_args, resolve_config


def kept_targets(run: Path) -> list[tuple[int, Path]]:
    rounds = [(int(re.fullmatch(r"policy-(\d+)-target\.pt", p.name).group(1)), p)
              for p in (run / "rounds").glob("policy-*-target.pt")]
    return sorted(rounds)


def replay(run: Path, k: int, rmse: float) -> list[tuple[int, float, float]]:
    """(step, RMSE m, crash rate) of the averaged rounds after the target actor's first at the bar."""
    cfg = resolve_config(str(run / "config.toml"))
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    target = {r["step"]: r for r in rows if r.get("kind") == "eval" and r.get("actor") == "target"}
    rounds = kept_targets(run)
    at = [i for i, (s, _) in enumerate(rounds) if s in target and at_bar(target[s], rmse)]
    if not at:
        return []
    bar = at[0]
    weights = [torch.load(p, weights_only=False)["state_dict"] for _, p in rounds]
    actor, args = load_policy(rounds[0][1]).module, eval_args(cfg)
    out = []
    for i in range(bar + 1, len(rounds)):
        actor.load_state_dict(mean_weights(weights[max(bar, i + 1 - k):i + 1]))
        ev = evaluate_actor(actor, *args)
        out.append((rounds[i][0], ev["pos_rmse_m"], ev["crash_rate"]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--k", type=int, nargs="+", default=[5, 8, 12], help="window sizes, rounds")
    ap.add_argument("--rmse", type=float, default=0.10, help="the bar's mean position RMSE, m")
    args = ap.parse_args()
    for k in args.k:
        crashed = total = 0
        for run in args.runs:
            out = replay(run, k, args.rmse)
            if not out:
                print(f"K={k} {run}: no kept target round at the bar")
                continue
            c = sum(1 for _, _, x in out if x > 0)
            crashed, total = crashed + c, total + len(out)
            print(f"K={k} {run}: {c} of {len(out)} rounds after the bar crashed; last "
                  f"{out[-1][1]:.3f} m; " + " ".join(f"{s // 1000}k:{r:.3f}{'X' if x else ''}"
                                                    for s, r, x in out), flush=True)
        print(f"K={k}: {crashed} of {total} rounds after the bar crashed")


if __name__ == "__main__":
    main()
