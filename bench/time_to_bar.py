"""Steps and wall-clock time to a success bar, read from training runs' metrics.jsonl.

    python bench/time_to_bar.py logs/hover-seed0 logs/hover-seed1 ... [--rmse 0.10]

A run reaches the bar at its first training-time evaluation (either actor) with every episode a
success, no crash and mean position RMSE <= --rmse. The wall time is the trainer's own clock at
that evaluation (`wall_s`), so it includes evaluation time. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def time_to_bar(run: Path, rmse: float) -> dict:
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if x.strip()]
    evals = [r for r in rows if r["kind"] == "eval"]
    best = min(evals, key=lambda r: (-r["success_rate"], r["pos_rmse_m"])) if evals else None
    for r in evals:
        if r["success_rate"] == 1.0 and r["crash_rate"] == 0.0 and r["pos_rmse_m"] <= rmse:
            return {"run": run.name, "reached": True, "step": r["step"], "wall_s": r.get("wall_s"),
                    "actor": r.get("actor"), "rmse": r["pos_rmse_m"], "best": best}
    return {"run": run.name, "reached": False, "best": best}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--rmse", type=float, default=0.10)
    args = ap.parse_args()
    print(f"| run | reached RMSE <= {args.rmse} m, 0 crashes | steps | wall s | actor | best eval (RMSE m, step) |")
    print("|---|---|---|---|---|---|")
    for run in args.runs:
        r = time_to_bar(run, args.rmse)
        b = r["best"]
        best = f"{b['pos_rmse_m']:.3f} at {b['step']} ({b.get('actor')})" if b else "-"
        if r["reached"]:
            print(f"| {r['run']} | yes | {r['step']} | {r['wall_s']} | {r['actor']} | {best} |")
        else:
            print(f"| {r['run']} | **no** | - | - | - | {best} |")


if __name__ == "__main__":
    main()
