"""A general tracking policy against the PID on CSV references it never saw.

Every position-defined entry of the standard suite (Q0-Q7: hover in wind, steps, circles,
figure-eights, helix, power loops, barrel roll, Matty flip) is written to a CSV file with
`save_csv` (100 Hz: t, x, y, z, yaw, quaternion, velocity, body rates) and flown from that file,
with the entry's wind and success options, by the policy and by the PID baseline. The CSV
references go through the same loader a user's file does; the policy was trained on random
references ("random" manoeuvre), never on these files.

    python bench/general_tracking.py --policy policies/quad-track.pt --episodes 5

Writes <out>.md (the table) and <out>.json (the summary); the CSV files, the full eval.json of
each learner and its flight logs go to --work (default logs/general_tracking).
Bar: success >= 80 % over all episodes of the position-defined entries.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from flightrl import atomic
from flightrl.evaluation.evaluate import STANDARD_SUITE, run_suite
from flightrl.manoeuvres import make, save_csv


def csv_entries(directory: Path) -> list:
    """The position-defined standard-suite entries, each re-pointed at its own CSV file."""
    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for e in STANDARD_SUITE:
        if not e.position_defined:
            continue
        path = directory / f"{e.id}.csv"
        save_csv(make(e.spec), path, rate_hz=100.0)
        out.append(dataclasses.replace(e, spec=str(path)))
    return out


def _row(entry_id: str, rec: dict) -> tuple[str, str]:
    if rec.get("error"):
        return "error", "-"
    agg = rec["aggregate"]
    rmse = agg["metrics"].get("pos_rmse_m", {}).get("mean", float("nan"))
    return f"{agg['success_count']}/{agg['n_episodes']}", f"{rmse:.3f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="policy .pt file (flightrl train's policy.pt)")
    p.add_argument("--episodes", type=int, default=5, help="episodes per entry (default 5)")
    p.add_argument("--seed", type=int, default=0, help="first episode seed (default 0)")
    p.add_argument("--out", default="bench/results/general_tracking",
                   help="output prefix (default bench/results/general_tracking)")
    p.add_argument("--work", default="logs/general_tracking",
                   help="CSV files, eval.json and flight logs (default logs/general_tracking)")
    p.add_argument("--no-pid", action="store_true", help="skip the PID baseline")
    args = p.parse_args(argv)
    out, work = Path(args.out), Path(args.work)
    entries = csv_entries(work / "csv")
    command = "python bench/general_tracking.py " + " ".join(argv if argv is not None else sys.argv[1:])
    results = {}
    for name, agent in [("policy", args.policy)] + ([] if args.no_pid else [("pid", "pid")]):
        t0 = time.perf_counter()
        results[name] = run_suite(agent, entries, episodes=args.episodes, seed=args.seed,
                                  out_dir=work / name, progress=True, command=command)
        print(f"{name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    lines = [
        "# General tracking policy on CSV references it never saw", "",
        f"- command: `{command}`",
        f"- policy: `{args.policy}`; {args.episodes} episodes per entry from seed {args.seed}, "
        f"the suite's default offsets and winds; references flown from `{work}/csv/*.csv`",
        "- bar: success >= 80 % of the position-defined episodes", "",
        "| id | reference | policy success | policy RMSE m | PID success | PID RMSE m |",
        "|---|---|---|---|---|---|",
    ]
    for e in entries:
        pol = _row(e.id, results["policy"]["manoeuvres"][e.id])
        pid = _row(e.id, results["pid"]["manoeuvres"][e.id]) if "pid" in results else ("-", "-")
        lines.append(f"| {e.id} | {e.label} | {pol[0]} | {pol[1]} | {pid[0]} | {pid[1]} |")
    lines.append("")
    for name, res in results.items():
        s = res["position_defined"]
        rate = s["success_count"] / max(s["n_episodes"], 1)
        lines.append(f"- **{name}**: {s['success_count']}/{s['n_episodes']} episodes "
                     f"({100 * rate:.0f} %), {s['entries_all_success']}/{s['entries']} entries "
                     "with every episode a success")
    text = "\n".join(lines) + "\n"
    atomic.write_bytes(out.with_suffix(".md"), text.encode())
    summary = {k: v["position_defined"] for k, v in results.items()} | {"command": command}
    atomic.write_bytes(out.with_suffix(".json"), json.dumps(summary, indent=1).encode())
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
