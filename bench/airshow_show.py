"""The helicopter airshow flown by learned policies, against the PID.

Flies a show of airshow pieces on rc-heli with one policy for the whole show (`--policy`, by
default `policies/heli-show.pt`, distilled from the switcher by `flightrl distill`), with a
switcher file (`flightrl eval --policy SHOW.toml`: each piece flown by its own policy, the hover
gaps by the hover policy) and with the PID, on the same seeded episodes, and scores each show as
the airshow suite scores AS0: no crash, mean error under 1 m and every piece a success by its
own rule (the suite's AS1-AS9). Then it records episode 0 of the one policy to Rerun (`flightrl
replay --rerun save`, with the blueprint) and draws a still of it.

    python bench/airshow_show.py --episodes 20

Writes OUT.md (default bench/results/airshow_show.md), OUT.png (the still), OUT.rrd (the
recording), and the flights and eval.json files under --work (default logs/airshow_show).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# The learned pieces: flip, roll, loop, the two funnels, the hurricane and the inverted hover,
# 3 s of hover between them.
SHOW = ("airshow:program=flip:flip_time=1+roll:flip_time=1+loop:speed=8;radius=5"
        "+nose-in-funnel:radius=5;speed=5.3;laps=2+tail-in-funnel:radius=5;speed=5.3;laps=2"
        "+hurricane:radius=5;speed=10;laps=2+inverted-hover:inverted_time=5;roll_time=1.5,gap=3")


def _eval(who: list[str], show: str, episodes: int, out: Path) -> dict:
    cmd = [sys.executable, "-m", "flightrl.cli", "eval", *who, "--aircraft", "rc-heli",
           "--manoeuvre", show, "--episodes", str(episodes), "--lead-in", "2",
           "--out", str(out)]
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return json.loads((out / "eval.json").read_text())["manoeuvres"]["airshow"]


def _row(name: str, entry: dict, pieces: list[str]) -> str:
    eps = [e["metrics"] for e in entry["episodes"]]
    agg = entry["aggregate"]
    per_piece = [sum(int(m.get(f"piece{k + 1}_success", 0)) for m in eps) for k in range(len(pieces))]
    rmse = agg["metrics"]["pos_rmse_m"]["mean"]
    return (f"| {name} | **{agg['success_count']}/{agg['n_episodes']}** | {agg['crash_count']} | "
            + " | ".join(f"{n}/{len(eps)}" for n in per_piece) + f" | {rmse:.3f} |")


def _still(flight: Path, out_png: Path) -> float:
    """A still of the show, the moment it is furthest upside down, with the path flown so far."""
    from PIL import Image

    from flightrl import flightlog
    from flightrl.frames import quat_to_rotmat
    from flightrl.viz.video import FrameRenderer

    log = flightlog.load(flight)
    up_z = np.array([quat_to_rotmat(q)[2, 2] for q in log.quat])  # body z . world up
    i = int(np.argmin(up_z[: len(up_z) - 100]))  # upside down, not in the last 2 s
    r = FrameRenderer(960, 640, aircraft=log.aircraft, vehicle=log.vehicle)
    try:
        img = r.frame(log.pos[i], log.quat[i], ref_path=log.ref_pos, ref_pos=log.ref_pos[i],
                      trail=log.pos[: i + 1], t=float(log.t[i]))
    finally:
        r.close()
    Image.fromarray(img).save(out_png)
    return float(log.t[i])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="policies/heli-show.pt",
                   help="one policy for the whole show ('' = none)")
    p.add_argument("--switcher", default="shows/heli-switcher.toml", help="switcher file")
    p.add_argument("--show", default=SHOW, help="the airshow spec flown")
    p.add_argument("--episodes", type=int, default=20, help="seeded episodes per agent")
    p.add_argument("--out", default="bench/results/airshow_show", help="output prefix (.md, .png)")
    p.add_argument("--work", default="logs/airshow_show", help="eval directories and recording")
    args = p.parse_args()
    from flightrl.manoeuvres import make

    pieces = [piece.name for piece in make(args.show).pieces]
    work, out = ROOT / args.work, ROOT / args.out
    rows, first = [], None
    if args.policy:
        single = _eval(["--policy", args.policy], args.show, args.episodes, work / "policy")
        rows.append(_row(f"one policy (`{args.policy}`)", single, pieces))
        first = (work / "policy", single)
    learned = _eval(["--policy", args.switcher], args.show, args.episodes, work / "switcher")
    rows.append(_row(f"switcher (`{args.switcher}`), one policy per piece", learned, pieces))
    first = first or (work / "switcher", learned)
    pid = _eval(["--controller", "pid"], args.show, args.episodes, work / "pid")
    rows.append(_row("PID", pid, pieces))
    flight = first[0] / first[1]["episodes"][0]["flight_log"]  # relative to its eval
    subprocess.run([sys.executable, "-m", "flightrl.cli", "replay", str(flight), "--rerun", "save",
                    "--force", "--out", str(first[0])], check=True, cwd=ROOT,
                   stdout=subprocess.DEVNULL)
    rrd = out.with_suffix(".rrd")
    shutil.copyfile(sorted((first[0] / "rerun").glob("*.rrd"))[0], rrd)
    t_still = _still(flight, out.with_suffix(".png"))
    lines = [
        "# The helicopter airshow, flown by learned policies",
        "",
        f"- command: `python bench/airshow_show.py --episodes {args.episodes}`",
        f"- show: `{args.show}` (rc-heli, {args.episodes} seeded episodes, seeds 0-{args.episodes - 1}, "
        "2 s hover lead-in, the default eval offsets)",
        (f"- one policy: `flightrl eval --policy {args.policy}` (one network for the whole show, "
         "distilled from the switcher; policies/README.md has its command)" if args.policy else
         "- one policy: not flown"),
        f"- switcher: `flightrl eval --policy {args.switcher}` (each piece by its own policy, the "
        "hover gaps by the hover policy); baseline: the PID on the same episodes",
        "- a complete show: no crash, mean error < 1 m, and every piece a success by its own rule "
        "(the airshow suite's AS1-AS9: flips and rolls end within 1 m with < 2 m lost, funnels "
        "also never upside down with a mean error < 0.6 m, the inverted hover upside down "
        "throughout within 0.5 m RMS)",
        "",
        "| agent | complete shows | crashes | " + " | ".join(pieces) + " | pos RMSE m |",
        "|---|---|---|" + "---|" * len(pieces) + "---|",
        *rows,
        "",
        f"Recording of episode 0 of the {'one policy' if args.policy else 'switcher'} (blueprint included): `{rrd.relative_to(ROOT)}` "
        f"(`rerun {rrd.relative_to(ROOT)}`). Still at t = {t_still:.1f} s, the moment it is most "
        "upside down, with the path flown so far and the reference (dashed):",
        "",
        f"![the airshow, episode 0]({out.with_suffix('.png').name})",
    ]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
