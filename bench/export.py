"""Inference time per call of an exported policy: torch, onnxruntime and the compiled C header.

    python bench/export.py [--policy policies/quad-hover.pt policies/quad-track.pt]
                           [--blocks 2000] [--block-us 50] [--rounds 10]

Each policy is exported with `flightrl export` (ONNX and C, into a temporary folder; the parity
numbers in the table are that export's own checks). One call = one observation in, one action
out, as a flight computer runs the policy at the agent rate. Every runtime is timed the same
way: blocks of consecutive calls on logged observations (the export's rollout, cycled), each
block about ``--block-us`` long (short, so that few are cut by another process on a shared
machine; a single call for torch), the per-call time of a block = its time / calls, and the
median (and 90th percentile) over ``--blocks`` blocks, microseconds; the runtimes take turns
in ``--rounds`` rounds, in a rotating order, so load drift hits each alike. All
single-threaded:

    torch Policy        ``policy(obs)``, numpy in and out (what `flightrl eval` calls)
    torch module        the actor ``nn.Sequential`` on a (1, D) tensor under inference_mode
    onnxruntime         ``session.run`` on a (1, D) float32 array, CPU provider, 1 thread
    C -O2               ``flightrl_policy`` in a C driver (clock_gettime around each block),
                        built with the header's documented flags
    C -O3 -march=native the same driver, optimised for this CPU

Results: bench/results/export.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from flightrl.agents import export as ex
from flightrl.cli.export import build_env, export_policy, parity_sets

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_POLICIES = ("policies/quad-hover.pt", "policies/quad-track.pt")
NATIVE_FLAGS = ("-std=c99", "-O3", "-march=native")

_C_TIMER = r"""/* Times flightrl_policy: blocks of PER calls, prints the per-call time (ns) of each block. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{header}"

static double now_ns(void)
{{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return 1e9 * (double)t.tv_sec + (double)t.tv_nsec;
}}

int main(int argc, char **argv)
{{
    long blocks = atol(argv[1]), per = atol(argv[2]), n = 0, cap = 4096, b, i;
    float (*obs)[FLIGHTRL_OBS_DIM] = malloc(sizeof *obs * cap);  /* the driver may; the header does not */
    float action[FLIGHTRL_ACT_DIM];
    volatile float sink = 0.0f;
    if (argc < 3 || obs == NULL) return 2;
    while (n < cap && fread(obs[n], sizeof obs[n], 1, stdin) == 1) ++n;
    if (n == 0) return 2;
    for (i = 0; i < 1000; ++i) {{ flightrl_policy(obs[i % n], action); sink += action[0]; }}
    for (b = 0; b < blocks; ++b) {{
        double t0 = now_ns();
        for (i = 0; i < per; ++i) {{
            flightrl_policy(obs[(b * per + i) % n], action);
            sink += action[0];
        }}
        printf("%.3f\n", (now_ns() - t0) / (double)per);
    }}
    free(obs);
    return sink == 12345.0f;
}}
"""


def block_size(call, obs: np.ndarray, target_us: float) -> int:
    """Calls per timed block so that a block takes about ``target_us`` (at least 1)."""
    n = len(obs)
    for i in range(500):
        call(obs[i % n])
    xs = []
    for i in range(200):
        t0 = time.perf_counter_ns()
        call(obs[i % n])
        xs.append((time.perf_counter_ns() - t0) / 1e3)
    return max(1, int(target_us / max(statistics.median(xs), 1e-3)))


def time_blocks(call, obs: np.ndarray, blocks: int, per: int) -> list[float]:
    """Per-call microseconds of each block of ``per`` calls of ``call(obs[i])``."""
    n = len(obs)
    for i in range(200):
        call(obs[i % n])
    out = []
    for b in range(blocks):
        rows = [obs[(b * per + i) % n] for i in range(per)]
        t0 = time.perf_counter_ns()
        for x in rows:
            call(x)
        out.append((time.perf_counter_ns() - t0) / per / 1e3)
    return out


def c_timer(header: Path, flags: tuple[str, ...], tmp: Path):
    """``run(obs, blocks, per) -> per-call us of each block`` of the header built with ``flags``."""
    src = tmp / "timer.c"
    src.write_text(_C_TIMER.format(header=header.name))
    exe = tmp / ("timer" + "".join(f.replace("=", "_") for f in flags))
    warnings = ex.compile_c([src], exe, header.parent, flags=flags)
    if warnings.strip():
        print(warnings, file=sys.stderr)

    def run(obs: np.ndarray, blocks: int, per: int) -> list[float]:
        proc = subprocess.run([str(exe), str(blocks), str(per)], input=obs[:4096].tobytes(),
                              capture_output=True, check=True)
        return [float(x) / 1e3 for x in proc.stdout.decode().split()]

    return run


def bench_policy(path: Path, blocks: int, block_us: float, rounds: int, tmp: Path) -> dict:
    """Export ``path`` (onnx, c) and time every runtime, interleaved over ``rounds``."""
    out_dir = tmp / path.stem
    t0 = time.perf_counter()
    onnx = export_policy(path, "onnx", out_dir)
    t_onnx = time.perf_counter() - t0
    t0 = time.perf_counter()
    c = export_policy(path, "c", out_dir)
    t_c = time.perf_counter() - t0
    policy = ex.read_policy(path)
    actor = ex.actor_of(policy)
    env, _ = build_env(policy, str(path))
    logged = next(s for s in parity_sets(env, policy, 2000, 2000, 2.0, 0) if s.name == "logged").obs
    env.close()

    module = policy.module
    x = torch.zeros(1, actor.obs_dim)

    def torch_module(o):
        x.copy_(torch.from_numpy(o).view(1, -1))
        with torch.inference_mode():
            return module(x)

    session = ex.onnx_runner(onnx.model, threads=1).session
    buf = np.zeros((1, actor.obs_dim), np.float32)

    def ort_call(o):
        buf[0] = o
        return session.run(["action"], {"obs": buf})

    c_o2 = c_timer(c.model, ex.C_FLAGS, tmp)
    c_native = c_timer(c.model, NATIVE_FLAGS, tmp)
    calls = {"torch Policy": policy, "torch module": torch_module, "onnxruntime": ort_call}
    per_block = {name: block_size(call, logged, block_us) for name, call in calls.items()}
    for name, timer in (("C -O2", c_o2), ("C -O3 -march=native", c_native)):
        per_block[name] = max(1, int(block_us / max(statistics.median(timer(logged, 200, 1)), 1e-3)))
    runs = {name: (lambda n, c=call, k=per_block[name]: time_blocks(c, logged, n, k))
            for name, call in calls.items()}
    runs["C -O2"] = lambda n: c_o2(logged, n, per_block["C -O2"])
    runs["C -O3 -march=native"] = lambda n: c_native(logged, n, per_block["C -O3 -march=native"])
    rows: dict[str, list[float]] = {name: [] for name in runs}
    names = list(runs)
    n = max(1, blocks // rounds)
    for k in range(rounds):  # rotating order: load drift on a shared machine hits all alike
        for name in names[k % len(names):] + names[:k % len(names)]:
            rows[name] += runs[name](n)
    native = ex.c_runner(c.model, flags=NATIVE_FLAGS)  # the timed-only build, checked here
    try:
        native_diff = float(np.abs(native(logged) - policy(logged)).max())
    finally:
        native.cleanup()
    return {"path": path, "actor": actor, "rows": rows, "onnx": onnx, "c": c, "per_block": per_block,
            "native_diff": native_diff,
            "export_s": {"onnx": t_onnx, "c": t_c}, "logged": len(logged)}


def _q(xs: list[float], q: float) -> float:
    return float(np.quantile(np.asarray(xs), q))


def report(results: list[dict], argv: list[str], blocks: int, block_us: float, rounds: int) -> str:
    cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                if ln.startswith("model name")), platform.processor()) if Path("/proc/cpuinfo").exists() else platform.processor()
    import onnxruntime

    cc_version = subprocess.run([ex.find_c_compiler() or "cc", "--version"], capture_output=True,
                                text=True).stdout.splitlines()[0]
    lines = [
        "# Exported policy: inference time per call",
        "",
        f"Command: `{' '.join(['python', 'bench/export.py', *argv])}`",
        "",
        f"One observation in, one action out per call; median (and p90) over {blocks} timed blocks "
        f"of calls (each about {block_us:g} us long: 1 call for torch) on logged observations, "
        f"the runtimes interleaved in {rounds} rounds, "
        f"single-threaded, microseconds. Machine: {cpu}, "
        f"{os.cpu_count()} CPUs shared with other work (load {os.getloadavg()[0]:.1f} at the end). "
        f"torch {torch.__version__}, onnxruntime {onnxruntime.__version__}, {cc_version}.",
        "",
    ]
    for r in results:
        a = r["actor"]
        sizes = {"onnx": r["onnx"].model.stat().st_size, "c": r["c"].model.stat().st_size}
        lines += [
            f"## `{r['path'].relative_to(ROOT) if r['path'].is_relative_to(ROOT) else r['path']}`: "
            f"{a.obs_dim} -> {' -> '.join(map(str, a.hidden))} -> {a.act_dim}, {a.activation}, "
            f"{a.n_params:,} parameters",
            "",
            "| runtime | median us/call | p90 us/call | calls/block | file |",
            "|---|---:|---:|---:|---|",
        ]
        for name, xs in r["rows"].items():
            file = (f"{r['onnx'].model.name} ({sizes['onnx'] / 1024:.1f} kB)" if name == "onnxruntime"
                    else f"{r['c'].model.name} ({sizes['c'] / 1024:.1f} kB source)" if name.startswith("C")
                    else f"{r['path'].name}")
            lines.append(f"| {name} | {statistics.median(xs):.2f} | {_q(xs, 0.9):.2f} | "
                         f"{r['per_block'][name]} | {file} |")
        lines += ["", "Parity with the torch actor (the exports' own checks; max |action difference|):", "",
                  "| export | logged | random (+-2 envelope) | full bounds (+-100) | torch vs itself, full bounds |",
                  "|---|---:|---:|---:|---:|"]
        for fmt in ("onnx", "c"):
            p = r[fmt].parity
            lines.append(f"| {fmt} | {p['logged']['max_abs_diff']:.1e} ({p['logged']['observations']}) | "
                         f"{p['random']['max_abs_diff']:.1e} ({p['random']['observations']}) | "
                         f"{p['full_bounds']['max_abs_diff']:.1e} | "
                         f"{p['full_bounds']['torch_self_diff']:.1e} |")
        lines += ["", f"The `-O3 -march=native` build (timed only above) on the {r['logged']} logged "
                      f"observations: max |diff| {r['native_diff']:.1e}.",
                  "", f"Export wall time (rollout, export, checks): onnx {r['export_s']['onnx']:.1f} s, "
                      f"c {r['export_s']['c']:.1f} s.", ""]
    lines += [
        "## Reading the numbers",
        "",
        "- The C header is the only export that fits a microcontroller (no heap, stack 2 x the "
        "widest layer x 4 bytes). It computes each dot product as a plain loop of float32 "
        "sums in index order: the fastest here for the 64x64 actor, while for the 128x128 one "
        "(3x the multiply-adds) onnxruntime's kernels are faster than the loop built with the "
        "header's flags. `-O3 -march=native` is the same source built for this CPU.",
        "- onnxruntime's time is mostly its per-call overhead (input binding, graph walk): "
        "the 128x128 actor costs little more than the 64x64 one.",
        "- torch's eager calls pay Python and dispatcher overhead per layer (6 modules); "
        "`Policy.__call__` adds the numpy conversions. Fine at 50 Hz, but it needs Python and "
        "libtorch on the vehicle.",
        "- Parity: over observations a flight produces every export agrees with torch to a few "
        "1e-6 (the gate is 1e-5). At the env's clip bounds (+-100 m, m/s, rad/s per element), "
        "pre-activations reach ~1e3 and float32 rounding alone moves the action by up to ~1e-4: "
        "torch against itself (a batch against one row at a time) differs by as much as the "
        "exports do, so that set is held to 1e-3, which still catches a wrong weight or "
        "activation (those give differences of 0.01-1).",
        "- The machine is shared: medians of short blocks are robust to the other processes, "
        "the p90 column less so.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", nargs="+", default=list(DEFAULT_POLICIES))
    ap.add_argument("--blocks", type=int, default=2000)
    ap.add_argument("--block-us", type=float, default=50.0)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "export.md"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    results = []
    with tempfile.TemporaryDirectory(prefix="flightrl-bench-export-") as tmp:
        for p in args.policy:
            path = Path(p) if Path(p).is_absolute() else ROOT / p
            r = bench_policy(path, args.blocks, args.block_us, args.rounds, Path(tmp))
            for name, xs in r["rows"].items():
                print(f"{path.name:20s} {name:20s} median {statistics.median(xs):8.2f} us  "
                      f"p90 {_q(xs, 0.9):8.2f} us")
            results.append(r)
        text = report(results, argv, args.blocks, args.block_us, args.rounds)
    Path(args.out).write_text(text + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
