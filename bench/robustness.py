"""Tables of the robustness suite: each reference's conditions side by side for several agents.

    python bench/robustness.py DIR [DIR ...]

Each DIR is the output of `flightrl eval --suite robustness` (its eval.json). For every
reference (RH hover, RF figure-eight, RX flip) this prints a Markdown table with one row per
condition (0 nominal ... 6 all together) and, for each agent that flew it, its successes out of
the episodes, its mean position RMSE (m) and a key metric: the mean of the max position error
(m) for the hover and the figure-eight, the mean distance from the hover point 0.5 s after the
flip (m) for the flip; crashes are listed with their reasons.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from flightrl.evaluation.suites import ROBUST_CONDITIONS

CONDITIONS = {cond: what for cond, what, _ in ROBUST_CONDITIONS}
REFERENCES = {"RH": ("hover 30 s", "pos_max_m", "pos max m"),
              "RF": ("figure-eight A 2 m, 8 s", "pos_max_m", "pos max m"),
              "RX": ("in-place flip", "flip_end_dist_m", "end dist m")}


def _agent(result: dict) -> str:
    name = result["agent"]["name"]
    return Path(name).stem if result["agent"]["kind"] == "policy" else name


def _cell(rec: dict | None, key: str) -> list[str]:
    if rec is None:
        return ["", "", ""]
    agg = rec["aggregate"]
    m = agg["metrics"]

    def mean(k: str) -> str:
        v = m.get(k, {}).get("mean")
        return "-" if v is None else f"{v:.3g}"

    ok = f"{agg['success_count']}/{agg['n_episodes']}"
    if agg["crash_count"]:
        ok += " (" + ", ".join(f"{n} {r}" for r, n in agg["reasons"].items()) + ")"
    return [ok, mean("pos_rmse_m"), mean(key)]


def tables(results: list[dict]) -> str:
    out = []
    for prefix, (title, key, label) in REFERENCES.items():
        flown = [r for r in results if any(i.startswith(prefix) for i in r["manoeuvres"])]
        if not flown:
            continue
        ids = sorted({i for r in flown for i in r["manoeuvres"] if i.startswith(prefix)})
        head = ["id", "condition"]
        for r in flown:
            a = _agent(r)
            head += [f"{a} success", f"{a} RMSE m", f"{a} {label}"]
        out += [f"### {prefix}: {title}", "", "| " + " | ".join(head) + " |",
                "|" + "---|" * len(head)]
        for i in ids:
            recs = [r["manoeuvres"].get(i) for r in flown]
            row = [i, CONDITIONS.get(i[len(prefix):], i)]
            for rec in recs:
                row += _cell(rec, key)
            out.append("| " + " | ".join(row) + " |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", help="output directories of flightrl eval --suite robustness")
    args = p.parse_args(argv)
    results = [json.loads((Path(d) / "eval.json").read_text()) for d in args.dirs]
    print(tables(results))


if __name__ == "__main__":
    main()
