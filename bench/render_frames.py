"""Cost of FlightEnv(render_mode="rgb_array") video frames, and of having the mode on unused.

    python bench/render_frames.py [--frames 400] [--rounds 3] [--manoeuvre figure-eight]

Three measurements in one run, on a PID-flown episode:

1. ms per ``env.render()`` frame at 640 x 480 (the default `FrameRenderer` size): median, p95
   and mean over `--frames` frames (every step rendered, as ``RecordVideo`` does), with the
   first frame (the renderer and figure made, the background drawn) reported apart.
2. Env steps/s with ``render_mode=None`` vs ``render_mode="rgb_array"`` and never rendering
   (the cost of the mode being on while no frame is asked for), `--rounds` alternating rounds.
3. ms per frame to encode MP4 (`flightrl.viz.video.VideoWriter`, libx264).

Budget: at most 20 ms a frame. Results: bench/results/render_frames.{md,json}.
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

import numpy as np

from flightrl.control.registry import make_controller
from flightrl.envs import FlightEnv
from flightrl.viz.video import VideoWriter

BUDGET_MS = 20.0


def _fly(env: FlightEnv, steps: int, render: bool, seed: int = 0) -> tuple[list[float], list]:
    """Step `env` with the PID for `steps` steps (resetting at episode ends); per-render times."""
    ctl = make_controller("pid", env)
    obs, _ = env.reset(seed=seed)
    if hasattr(ctl, "reset"):
        ctl.reset()
    times, frames = [], []
    for _ in range(steps):
        obs, _, term, trunc, _ = env.step(ctl(obs))
        if render:
            t0 = time.perf_counter()
            frames.append(env.render())
            times.append(time.perf_counter() - t0)
        if term or trunc:
            obs, _ = env.reset(seed=seed)
            if hasattr(ctl, "reset"):
                ctl.reset()
    return times, frames


def steps_per_s(render_mode: str | None, manoeuvre: str, steps: int) -> float:
    env = FlightEnv(manoeuvre=manoeuvre, render_mode=render_mode)
    _fly(env, 50, render=False)  # warm up
    t0 = time.perf_counter()
    _fly(env, steps, render=False)
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=3000, help="env steps per throughput round")
    ap.add_argument("--manoeuvre", default="figure-eight")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)

    # 1. frames
    env = FlightEnv(manoeuvre=args.manoeuvre, render_mode="rgb_array")
    times, frames = _fly(env, args.frames + 1, render=True)
    redraws = env.unwrapped._frames.n_backgrounds
    env.close()
    shape = frames[0].shape
    first_ms, ms = 1e3 * times[0], [1e3 * t for t in times[1:]]
    frame = {"first_ms": first_ms, "median_ms": statistics.median(ms),
             "p95_ms": float(np.percentile(ms, 95)), "mean_ms": statistics.fmean(ms),
             "n": len(ms), "shape": list(shape), "background_draws": redraws}

    # 2. throughput, render_mode None vs "rgb_array" (not rendering), alternating
    sps: dict[str, list[float]] = {"None": [], "rgb_array": []}
    for r in range(args.rounds):
        order = (None, "rgb_array") if r % 2 == 0 else ("rgb_array", None)
        for mode in order:
            sps[str(mode)].append(steps_per_s(mode, args.manoeuvre, args.steps))
    med = {k: statistics.median(v) for k, v in sps.items()}
    off_cost = med["None"] / med["rgb_array"] - 1.0

    # 3. MP4 encoding
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mp4"
        t0 = time.perf_counter()
        with VideoWriter(path, fps=50) as w:
            for f in frames:
                w.append(f)
        enc_ms = 1e3 * (time.perf_counter() - t0) / len(frames)
        mp4_kib = path.stat().st_size / 1024

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    result = {"command": "python bench/render_frames.py " + " ".join(argv or sys.argv[1:]),
              "manoeuvre": args.manoeuvre, "frame": frame, "steps_per_s": sps,
              "steps_per_s_median": med, "mode_on_unused_cost": off_cost,
              "mp4_encode_ms_per_frame": enc_ms, "mp4_kib": mp4_kib,
              "frames_encoded": len(frames), "budget_ms": BUDGET_MS,
              "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                          "load_1min_end": load}}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "render_frames.json").write_text(json.dumps(result, indent=2) + "\n")
    verdict = "within" if frame["median_ms"] <= BUDGET_MS else "OVER"
    md = [
        "# FlightEnv rgb_array frames: cost per frame and with the mode on unused", "",
        f"Command: `{result['command'].strip()}`", "",
        f"PID on `{args.manoeuvre}`, {frame['n']} frames of {shape[1]} x {shape[0]} (every step "
        f"rendered, as RecordVideo does). Machine: {os.cpu_count()} CPUs (shared), load "
        f"{load:.1f} at the end.", "",
        "| measure | value |", "|---|---:|",
        f"| ms per frame, median | {frame['median_ms']:.2f} |",
        f"| ms per frame, p95 | {frame['p95_ms']:.2f} |",
        f"| ms per frame, mean | {frame['mean_ms']:.2f} |",
        f"| first frame ms (renderer made, background drawn) | {first_ms:.0f} |",
        f"| background redraws (view box changed), incl. the first | {redraws} |",
        f"| env steps/s, render_mode=None (median of {args.rounds}) | {med['None']:.0f} |",
        f"| env steps/s, render_mode=\"rgb_array\", not rendering | {med['rgb_array']:.0f} |",
        f"| cost of the mode on, unused | {100 * off_cost:+.1f}% |",
        f"| MP4 encode ms per frame (libx264) | {enc_ms:.2f} |",
        f"| MP4 size for {len(frames)} frames | {mp4_kib:.0f} KiB |", "",
        f"Budget {BUDGET_MS:g} ms a frame: median {verdict} budget.", "",
        "How: one matplotlib figure with 3-D axes is made at the first render; each frame "
        "updates the line data of the vehicle, trail, drop line and reference marker and blits "
        "them over the cached background (axes, panes, ticks, reference path), which is "
        "redrawn only when the view box changes. The text line is drawn every 10th frame and "
        "pasted back in between (text is the dearest artist); RGBA -> RGB goes through Pillow "
        "(numpy's strided slice copy is ~10x slower). With the mode on but no render() call "
        "the env does nothing extra (the renderer is made lazily), so steps/s differ by noise "
        "only.", "",
    ]
    (out / "render_frames.md").write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
