"""The reliability bench: runs tests/test_reliability.py and counts its outcomes per case
table, then fuzzes the `flightrl` command line, each case a child process.

    python bench/reliability.py [--cases 2000] [--seed 0] [--workers 2] [--timeout 30]
                                [--mode fork|subprocess] [--budget-s 0] [--no-tables]
                                [--out bench/results/reliability.md]
    python bench/reliability.py --make-fixtures DIR   # the files a reproduction needs, in DIR

Part 1, the case tables: `pytest -m "not slow" tests/test_reliability.py` in a child with
`--junitxml`; every test case's outcome is read back from that file and counted per group
(the test function; a table-driven one is named by its table, e.g. BAD_CONFIGS, and the
number of its cases that ran is compared with the table's length).

Part 2, the CLI fuzz: hypothesis strategies (`CASES`) draw command lines over the subcommands,
their flags and spec strings: manoeuvre specs (`circle:radius=...`), winds (`steady:...`,
`dryden:...`, `gust:...`, `+`-combined), `--init` strings, numbers (huge, negative, nan, inf,
1e308, 1e-300, non-ASCII digits), unicode, empty strings, `../` paths, directories, missing,
empty and garbage files where a policy, trajectory, config or flight log is expected. The
bench imports the CLI once (torch, numpy, JSBSim: `PRELOAD`), then forks one child per case
(`--mode fork`, the default; `--mode subprocess` runs each as a fresh `python -m flightrl.cli
ARGV` instead, an import of torch each). Each child leads its own process group (setsid), has
its working directory a fresh `<case>/d1/d2/w` holding the fixture files it names, TMPDIR
`<case>/tmp`, stdin /dev/null, stdout and stderr to files in `<case>`, an address-space limit
(RLIMIT_AS, `--rlimit-gb`, default 2.5; in fork mode beyond what the bench has mapped when it
forks, about 1 GB of imports a fresh interpreter maps too) and a time bound (`--timeout`). A
case fails when:

- the exit code is not 0 or 2 (a signal, an abort, exit 1 from an escaped exception);
- stderr contains "Traceback";
- with exit code 2, stderr is not exactly one line starting with `flightrl: error:`;
- its peak RSS (`ru_maxrss` of the child from wait4) is over `--max-rss-gb` (default 2);
- it ran past the time bound (a case that times out is run once more on its own afterwards,
  and counts as failed only if it times out again);
- it wrote anything under `<case>` outside its working directory (the `../` paths), other
  than under the output its command line names (`--out ../../out`, `--video`), or left files
  in its TMPDIR.

The counts come from the outcomes, and every failure is written with a command line that
reproduces it. Train cases use a tiny config (`tiny.toml`: 1 env, 8 hidden units) and at most
300 steps; no valid `train --steps` count above 300 is drawn (a count up to `MAX_STEPS` is a
long run, not an error; one above it is refused), nor for `export --rollout-steps`. Fly, eval and replay
cases keep episodes short and few, but huge, negative and non-finite values of every option are
drawn too: those must be refused quickly, before anything is allocated. Half the cases are
tame (every value valid and quick), so that runs that get past the checks are common too.
Nothing reaches Ray: `eval --workers` goes with `--backend processes`, and `sweep` only gets
files or numbers it refuses (a local Ray instance takes longer to start than a case may run,
and its daemons would outlive a killed case). Entries torch and onnxruntime themselves leave
in TMPDIR (`LIBRARY_TEMP`, one per user) are counted in the report, not as failures.
"""

from __future__ import annotations

import argparse
import atexit
import concurrent.futures as futures
import dataclasses
import io
import json
import math
import os
import platform
import re
import resource
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import types
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from flightrl.manoeuvres import MANOEUVRES  # noqa: E402  (numpy only: the parent stays small)
from flightrl.sim.wind import _MODELS as WIND_MODELS  # noqa: E402
from flightrl.training.loop import MAX_STEPS  # noqa: E402  (train --steps above it: refused)

OUT_MD = ROOT / "bench" / "results" / "reliability.md"
CLI = [sys.executable, "-m", "flightrl.cli"]

# ======================================================================================
# Fixture files a case may name (created once, copied into the case's working directory)
# ======================================================================================
TINY_TOML = """\
[train]
steps = 200
envs = 1
env_workers = 0
eval_every = 100000
eval_episodes = 1
checkpoint_every = 100000
log_every = 100
save_buffer = false
buffer_size = 1000

[env]
manoeuvre = "hover:duration=1"

[agent]
hidden = [8]
batch_size = 16
learning_starts = 50
"""
TRAJ_CSV = "t,x,y,z\n0,0,0,0\n0.5,0.2,0,0\n1,0.4,0,0.1\n1.5,0.4,0,0.1\n"
SWEEP_TOML = '[sweep]\nmax_concurrent = 1\n[base]\nconfig = "tiny.toml"\n[grid.agent]\nactor_lr = [1e-3]\n'

# name -> how it is made (see make_fixtures)
FIXTURES = ("policy.pt", "heli.pt", "flight.npz", "tiny.toml", "traj.csv", "garbage.bin",
            "garbage.pt", "garbage.npz", "garbage.csv", "garbage.toml", "empty.pt", "empty.csv",
            "empty.toml", "text.rrd", "sweep.toml", "evaldir", "adir", "run", "é.csv")


def _run_child(argv: list[str], cwd: Path) -> tuple[int, str]:
    proc = subprocess.run(CLI + argv, cwd=cwd, env={**os.environ, "PYTHONPATH": str(ROOT)},
                          capture_output=True, text=True, timeout=300)
    return proc.returncode, proc.stderr


def make_fixtures(dest: Path, run=_run_child) -> Path:
    """Write the fixture files into `dest` (a real policy, a flight log, an eval directory, a
    finished tiny training run, garbage and empty files, a directory). `run(argv, cwd) ->
    (exit code, stderr)` runs a `flightrl` command (default: a child process)."""
    dest = Path(dest).resolve()
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "policies" / "quad-hover.pt", dest / "policy.pt")
    shutil.copy(ROOT / "policies" / "heli-hover.pt", dest / "heli.pt")
    (dest / "tiny.toml").write_text(TINY_TOML)
    (dest / "traj.csv").write_text(TRAJ_CSV)
    (dest / "é.csv").write_text(TRAJ_CSV)
    rnd = bytes((i * 7919 + 13) % 256 for i in range(4096))  # deterministic garbage
    for name in ("garbage.bin", "garbage.pt", "garbage.npz", "garbage.csv", "garbage.toml"):
        (dest / name).write_bytes(rnd)
    for name in ("empty.pt", "empty.csv", "empty.toml"):
        (dest / name).write_bytes(b"")
    (dest / "text.rrd").write_text("not a recording\n")
    (dest / "sweep.toml").write_text(SWEEP_TOML)
    (dest / "adir").mkdir(exist_ok=True)
    work = dest / ".make"
    work.mkdir(exist_ok=True)
    for argv in (
        ["fly", "--manoeuvre", "hover:duration=0.5", "--out", str(work / "fly")],
        ["eval", "--controller", "pid", "--manoeuvre", "hover:duration=0.5", "--episodes", "1",
         "--out", str(dest / "evaldir")],
        ["train", "--config", str(dest / "tiny.toml"), "--steps", "100", "--run", "run",
         "--no-progress"],
    ):
        rc, err = run(argv, work)
        if rc != 0:
            raise RuntimeError(f"fixture command failed: flightrl {shlex.join(argv)}\n{err}")
    (flight,) = (work / "fly" / "flights").glob("*.npz")
    shutil.copy(flight, dest / "flight.npz")
    shutil.move(str(work / "logs" / "run"), dest / "run")
    shutil.rmtree(work)
    return dest


# ======================================================================================
# Strategies: command lines
# ======================================================================================
HUGE = ["1e308", "-1e308", "1e309", "inf", "-inf", "nan", "NaN", "1e-300", "-1e-300",
        "9223372036854775808", "18446744073709551617", "1" + "0" * 30, "-" + "9" * 25]
GARBAGE = ["", " ", "x", "é", "１２", "٣", "1_000", "+5", "5e", "0x10", "1,5", "--", "-",
           "a\nb", "😀", "null", "None", "true", "\t", "\x7f"]  # (argv cannot hold a NUL)


def numbers(valid: list[str], *, finite_only_huge: bool = False) -> st.SearchStrategy[str]:
    """A number option's value: one of `valid`, a huge / negative / non-finite one, garbage."""
    huge = [h for h in HUGE if not finite_only_huge or h.lstrip("-").isdigit()]
    ok = st.sampled_from(valid)
    return st.one_of(ok, ok, ok, st.sampled_from(huge), st.sampled_from(GARBAGE),
                     st.integers(-10, 10).map(str),
                     st.floats(allow_nan=True, allow_infinity=True).map(repr))


SMALL_INT = ["0", "1", "2", "3", "-1", "-0"]
PATHS = ["missing.pt", "nodir/missing.npz", "adir", "adir/", ".", "..", "../x", "../../x.pt",
         "../../../y", "", " ", "é.pt", "a\nb", "/dev/null", "/dev/zero", "/dev/urandom",
         "/nonexistent/x", "-", "garbage.bin", "empty.pt", "x" * 300, "adir/" * 40 + "x"]
OUTS = ["out", "adir", "adir/sub", "../out", "../../out", "../../../out", "garbage.bin",
        "garbage.bin/x", "/dev/null", "/dev/null/x", "", "é", ".", "x" * 300, "a/b/c/d/e"]


def _spec_value() -> st.SearchStrategy[str]:
    return st.one_of(
        st.sampled_from(["0", "-0", "1", "-1", "0.5", "2", "3", "1e308", "1e309", "inf", "-inf",
                         "nan", "1e-300", "1e9", "", " ", "x", "é", "tangent", "fixed", "centre",
                         "outward", "2,", "1_0", "１"]),
        st.floats(0.01, 3.0).map(lambda v: f"{v:.3g}"))


@st.composite
def manoeuvre_specs(draw) -> str:
    """A manoeuvre spec: name[:k=v,...] with the name's own keys mostly, or a path."""
    kind = draw(st.integers(0, 9))
    if kind == 0:
        return draw(st.sampled_from(["traj.csv", "garbage.csv", "empty.csv", "missing.csv", "adir",
                                     "adir.csv", "é.csv", "../traj.csv", "policy.pt", "TRAJ.CSV",
                                     "flight.npz", "/dev/null", ""]))
    name = draw(st.sampled_from(list(MANOEUVRES) + ["loop", "", " hover", "HOVER", "Figure_Eight"]))
    keys = list(MANOEUVRES[name].params()) if name in MANOEUVRES else ["duration"]
    items = draw(st.lists(st.tuples(st.sampled_from(keys + ["bogus", "", "duration"]),
                                    st.sampled_from(["=", "=", "=", "", "=="]), _spec_value()),
                          max_size=4))
    body = ",".join(k + eq + v for k, eq, v in items)
    sep = draw(st.sampled_from([":", ":", ":", "", "::"])) if body else draw(st.sampled_from(["", ":"]))
    return name + sep + body


@st.composite
def wind_specs(draw) -> str:
    """A wind spec: one to three models joined with '+', their own keys mostly."""
    terms = []
    for _ in range(draw(st.integers(1, 3))):
        name = draw(st.sampled_from(list(WIND_MODELS) + ["gale", "", "Steady"]))
        keys = list(WIND_MODELS[name].params) if name in WIND_MODELS else ["speed"]
        items = draw(st.lists(st.tuples(st.sampled_from(keys + ["bogus"]),
                                        st.sampled_from(["=", "=", ""]),
                                        st.one_of(_spec_value(), st.sampled_from(
                                            ["light", "moderate", "severe", "1e16", "1e+16", "90",
                                             "360", "-720"]))),
                              max_size=3))
        body = ",".join(k + eq + v for k, eq, v in items)
        terms.append(name + (":" + body if body else ""))
    return "+".join(terms)


@st.composite
def init_specs(draw) -> str:
    """An `--init` string: pos=1,att=15 and the like."""
    items = draw(st.lists(st.tuples(st.sampled_from(["pos", "att", "vel", "rates", "yaw", "", " pos"]),
                                    st.sampled_from(["=", "=", "", "=="]),
                                    numbers(["0", "0.5", "1", "15", "3"])), max_size=4))
    return ",".join(k + eq + v for k, eq, v in items)


# Values each option takes that are valid and quick: half of the `_flags` draws use only these,
# so that runs that get past the checks (and fly, train, plot, export) are common too.
VALID = {
    "--manoeuvre": ["hover:duration=0.5", "circle:radius=1,laps=0.2,hold=0", "step:dx=0.5,hold=0.5",
                    "flip:n=1", "figure-eight:period=3,laps=0.3,hold=0", "traj.csv", "é.csv",
                    "power-loop:radius=1,loops=0.3,hold=0", "pirouette:turns=0.2"],
    "--wind": ["calm", "steady:speed=3,dir=90", "dryden:severity=light", "gust:speed=4,at=0.2",
               "steady:speed=2+gust:speed=3,at=0.1", "breeze:max=2"],
    "--init": ["pos=1,att=15", "pos=0", "att=30,vel=1", "rates=0.5"],
    "--aircraft": ["quadrotor", "rc-heli"], "--seed": ["0", "1", "7", "4294967296"],
    "--origin-agl": ["2", "5", "10"], "--episodes": ["1", "2"], "--workers": ["1", "2"],
    "--backend": ["processes"], "--lead-in": ["0", "0.5"], "--envs": ["1", "2"],
    "--out": ["out", "adir/sub", "é"], "--video": ["v.gif"], "--controller": ["pid"],
    "--speed": ["1", "2"], "--limit": ["1", "2"], "--envelope": ["1", "0.5"],
    "--compare": ["evaldir"], "--algo": ["td3", "ddpg"], "--run": ["r", "é"],
    "--prefill": ["flight.npz", "evaldir/flights"], "--resume": ["run"],
    "--env": ["flightrl/QuadAltitudeDiscrete-v0"],
}


VALID_PATH = {"policy": ["policy.pt", "heli.pt"], "flight": ["flight.npz", "evaldir/flights"],
              "plot": ["flight.npz", "evaldir", "evaldir/flights"], "config": ["tiny.toml"],
              "trajectory": ["traj.csv", "é.csv"]}


def pick(draw, tame: bool, valid: list[str], hostile: st.SearchStrategy[str]) -> str:
    """A value: from `valid` in a tame case, else from `hostile` (which may be valid too)."""
    return draw(st.sampled_from(valid)) if tame else draw(hostile)


def flags(draw, tame: bool, options: list[tuple[str, st.SearchStrategy[str]]],
          extra: list[str] = ()) -> list[str]:
    """A few of `options`, each with a drawn value (from `VALID` in a tame case); in a hostile
    case, sometimes a flag without its value or an unknown flag."""
    argv: list[str] = []
    chosen = draw(st.lists(st.sampled_from(range(len(options))), max_size=min(5, len(options)),
                           unique=True))
    for i in chosen:
        flag, values = options[i]
        if tame and flag in VALID:
            values = st.sampled_from(VALID[flag])
        form = draw(st.integers(0, 9))
        if form == 0 and not tame:
            argv.append(flag)  # value missing (or taken from the next flag)
        elif form == 1:
            argv.append(f"{flag}={draw(values)}")
        else:
            argv += [flag, draw(values)]
    for flag in extra:
        if draw(st.booleans()):
            argv.append(flag)
    if not tame and draw(st.integers(0, 19)) == 0:
        argv.append(draw(st.sampled_from(["--bogus", "-x", "--", "extra", "--help", "--hel"])))
    return argv


RERUN = st.sampled_from(["off", "save", "off", "serve", "connect", "bogus", ""])
# serve/connect only with a port or bind that is refused, or a dead viewer URL: nothing listens
DEAD_URL = "rerun+http://127.0.0.1:9/proxy"


def rerun_flags(draw, tame: bool) -> list[str]:
    if draw(st.integers(0, 3)):
        return []
    mode = draw(st.sampled_from(["off", "save"]) if tame else RERUN)
    if mode == "serve":
        bad = draw(st.sampled_from([["--port", "99999"], ["--port", "-1"], ["--port", "1e309"],
                                    ["--bind", "everywhere"], ["--bind", "é"], ["--port", "nan"]]))
        return ["--rerun", "serve", *bad]
    if mode == "connect":
        return ["--rerun", "connect", "--rerun-url",
                draw(st.sampled_from([DEAD_URL, "", "not a url", "http://[::1"]))]
    return ["--rerun", mode]


AIRCRAFT = st.sampled_from(["quadrotor", "quadrotor", "rc-heli", "ah1s", "blimp", "", "QUADROTOR", "é"])
SEEDS = numbers(["0", "1", "7", "4294967296"])
AGL = numbers(["2", "5", "0", "0.5", "-3"])
EPISODES = numbers(["1", "2", "0"])
WORKERS = numbers(["1", "2", "0"])


def _big_valid_int(text: str, top: float = float("inf")) -> bool:
    """A count argparse's int() takes that is over 300 (and at most `top`): a long, valid run."""
    try:
        return 300 < int(text) <= top
    except ValueError:
        return False


STEPS = st.one_of(st.integers(1, 300).map(str),
                  numbers(["0", "-1", "1", str(MAX_STEPS + 1)]).filter(
                      lambda v: not _big_valid_int(v, MAX_STEPS)))
ROLLOUT = numbers(["5", "0", "-1"]).filter(lambda v: not _big_valid_int(v))


@st.composite
def fly_cases(draw) -> list[str]:
    tame = draw(st.booleans())
    argv = ["fly", *flags(draw, tame, [
        ("--manoeuvre", manoeuvre_specs()), ("--aircraft", AIRCRAFT), ("--wind", wind_specs()),
        ("--seed", SEEDS), ("--origin-agl", AGL),
        ("--controller", st.sampled_from(["pid", "lqr", "", "PID"])),
        ("--video", st.sampled_from(["v.gif", "v.mp4", "v.avi", "", "adir", "../v.gif", "/dev/null"])),
        ("--out", st.sampled_from(OUTS))])]
    argv += rerun_flags(draw, tame)
    # a short episode unless the duration itself is what is fuzzed
    return argv + ["--duration", pick(draw, tame, ["0.3", "0.5", "1"],
                                      numbers(["0.2", "0.5", "1", "0"]))]


@st.composite
def eval_cases(draw) -> list[str]:
    tame = draw(st.booleans())
    if tame:
        who = draw(st.sampled_from([["--controller", "pid"], ["--policy", "policy.pt"],
                                    ["--policy", "heli.pt"]]))
    else:
        who = draw(st.sampled_from([["--controller", "pid"], ["--controller", "lqr"], [],
                                    ["--policy", draw(st.sampled_from(
                                        PATHS + ["garbage.pt", "flight.npz", "run/checkpoints/last.pt",
                                                 "text.rrd", "tiny.toml", "policy.pt"]))]]))
    what = draw(st.sampled_from(["manoeuvre", "manoeuvre", "trajectory"] + ([] if tame else ["suite", "none"])))
    argv = ["eval", *who]
    if what == "manoeuvre":
        argv += ["--manoeuvre", pick(draw, tame, VALID["--manoeuvre"], manoeuvre_specs())]
    elif what == "trajectory":
        argv += ["--trajectory", pick(draw, tame, VALID_PATH["trajectory"], st.sampled_from(
            ["traj.csv", "garbage.csv", "empty.csv", "adir", "missing.csv", "../traj.csv",
             "/dev/null", "/dev/zero", "policy.pt"]))]
    elif what == "suite":  # only with a filter that selects nothing, or nonsense: suites are long
        argv += ["--suite", draw(st.sampled_from(["standard", "bogus", "ah1s", "robustness"])),
                 "--only", draw(st.sampled_from(["zz", "é", "Q99", "zz,Q99", "", ",", " "]))]
    argv += flags(draw, tame, [
        ("--aircraft", AIRCRAFT), ("--episodes", EPISODES), ("--seed", SEEDS),
        ("--wind", wind_specs()), ("--init", init_specs()),
        ("--lead-in", numbers(["0", "0.5", "-1"])), ("--origin-agl", AGL),
        ("--out", st.sampled_from(OUTS)), ("--workers", WORKERS),
        ("--backend", st.sampled_from(["processes", "auto", "ray", "bogus"])),
        ("--address", st.sampled_from(["auto", "", "ray://127.0.0.1:9"]))])
    argv += rerun_flags(draw, tame)
    if not any(a.startswith("--episodes") for a in argv):
        argv += ["--episodes", "1"]
    return no_ray(argv)


def no_ray(argv: list[str]) -> list[str]:
    """`argv` kept off Ray (a local Ray instance takes longer to start than a case may run, and
    its daemons outlive a killed case): with --workers, --backend processes and no --address."""
    if not any(a.startswith("--workers") for a in argv):
        return argv
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a in ("--backend", "--address"):
            skip = True
            continue
        if not a.startswith(("--backend=", "--address=")):
            out.append(a)
    return out + ["--backend", "processes"]


@st.composite
def train_cases(draw) -> list[str]:
    tame = draw(st.booleans())
    argv = ["train", "--no-progress", "--config", pick(draw, tame, VALID_PATH["config"], st.sampled_from(
        ["tiny.toml"] * 4 + ["garbage.toml", "empty.toml", "missing.toml", "adir", "../tiny.toml",
                             "/dev/null", "", "policy.pt", "run/config.toml", "sweep.toml"]))]
    argv += ["--steps", pick(draw, tame, ["1", "50", "120", "300"], STEPS)]
    argv += flags(draw, tame, [
        ("--aircraft", AIRCRAFT), ("--manoeuvre", manoeuvre_specs()), ("--wind", wind_specs()),
        ("--origin-agl", AGL), ("--algo", st.sampled_from(["td3", "ddpg", "q-table", "dqn", "sac"])),
        ("--env", st.sampled_from(["flightrl/QuadAltitudeDiscrete-v0", "flightrl/QuadHover-v0",
                                   "bogus", ""])),
        ("--seed", SEEDS), ("--envs", numbers(["1", "2", "0", "257"])),
        ("--run", st.sampled_from(["r", "a/b", "..", ".", "", "é", "x" * 300, "-r", "../r"])),
        ("--resume", st.sampled_from(["run", "missing", "adir", "../run", "", "garbage.bin"])),
        ("--prefill", st.sampled_from(["flight.npz", "adir", "garbage.npz", "missing/*.npz", "*.npz",
                                       "", "evaldir/flights"]))])
    return argv + rerun_flags(draw, tame)


@st.composite
def replay_cases(draw) -> list[str]:
    tame = draw(st.booleans())
    path = pick(draw, tame, VALID_PATH["flight"], st.sampled_from(
        ["flight.npz"] * 2 + PATHS + ["garbage.npz", "text.rrd", "evaldir", "policy.pt", "tiny.toml"]))
    argv = ["replay", path, *flags(draw, tame, [("--out", st.sampled_from(OUTS)),
                                                ("--speed", numbers(["1", "2", "0", "-1"]))],
                                   extra=["--force", "--resimulate"])]
    return argv + rerun_flags(draw, tame)


@st.composite
def plot_cases(draw) -> list[str]:
    tame = draw(st.booleans())
    path = pick(draw, tame, VALID_PATH["plot"], st.sampled_from(
        ["flight.npz", "evaldir"] + PATHS + ["garbage.npz", "run", "tiny.toml"]))
    return ["plot", path, *flags(draw, tame, [
        ("--out", st.sampled_from(OUTS)),
        ("--compare", st.sampled_from(["evaldir", "adir", "missing", "garbage.bin", ""])),
        ("--limit", numbers(["1", "2", "0", "-1"]))])]


@st.composite
def export_cases(draw) -> list[str]:
    tame = draw(st.booleans())
    argv = ["export", pick(draw, tame, ["policy.pt"], st.sampled_from(
        ["policy.pt"] * 2 + PATHS + ["garbage.pt", "run/checkpoints/last.pt", "heli.pt", "flight.npz"]))]
    if tame or draw(st.integers(0, 9)):
        argv += ["--format", pick(draw, tame, ["c", "torchscript", "onnx"], st.sampled_from(
            ["c", "torchscript", "onnx", "C", "", "tflite"]))]
    argv += ["--samples", pick(draw, tame, ["10", "50"], numbers(["10", "50", "0", "-1"]))]
    argv += ["--rollout-steps", pick(draw, tame, ["5", "10"], ROLLOUT)]
    return argv + flags(draw, tame, [("--out", st.sampled_from(OUTS)),
                                     ("--envelope", numbers(["1", "0", "-1"])), ("--seed", SEEDS)])


def _positive_int(text: str) -> bool:
    try:
        return int(text) >= 1
    except ValueError:
        return False


NOT_POSITIVE = numbers(["0", "-1"]).filter(lambda v: not _positive_int(v))


@st.composite
def misc_cases(draw) -> list[str]:
    return draw(st.sampled_from([
        ["manoeuvres"], ["aircraft"], ["manoeuvres", "circle"], ["aircraft", "--bogus"], [],
        ["--help"], ["fyl"], ["é"], [""], ["--version"], ["train", "--help"], ["eval", "--help"],
        # sweep only where it is refused before Ray starts (a trial would outlast a case; an
        # empty sweep file is a valid sweep of the default config)
        ["sweep", "--config", draw(st.sampled_from(["garbage.toml", "missing.toml", "adir", "",
                                                    "policy.pt", "tiny.toml"]))],
        ["sweep", "--config", "sweep.toml", "--max-concurrent", draw(NOT_POSITIVE)],
        ["sweep", "--config", "sweep.toml", "--cpus", draw(NOT_POSITIVE)],
    ]))


# The subcommands' strategies and their shares of the cases.
GROUPS = {"fly": (fly_cases(), 0.18), "eval": (eval_cases(), 0.2), "train": (train_cases(), 0.17),
          "replay": (replay_cases(), 0.12), "plot": (plot_cases(), 0.1),
          "export": (export_cases(), 0.13), "misc": (misc_cases(), 0.1)}
CASES = st.one_of(*(s for s, _ in GROUPS.values()))


def _distinct(n: int, seed: int, strategy: st.SearchStrategy) -> list[list[str]]:
    out: list[list[str]] = []
    seen: set[tuple[str, ...]] = set()
    batch: list[list[str]] = []
    for attempt in range(20):
        batch.clear()

        @settings(max_examples=max(2 * (n - len(out)), 10), database=None, deadline=None,
                  phases=[Phase.generate], suppress_health_check=list(HealthCheck))
        @hypothesis_seed(seed * 1000 + attempt)
        @given(strategy)
        def collect(argv):
            batch.append(argv)

        collect()
        for argv in batch:
            if tuple(argv) not in seen:
                seen.add(tuple(argv))
                out.append(argv)
                if len(out) == n:
                    return out
    return out


def draw_cases(n: int, seed: int) -> list[list[str]]:
    """`n` distinct command lines, each subcommand its share (`GROUPS`), interleaved so that any
    prefix of the list is a mix (hypothesis, seeded: the same `n` and `seed` give the same list;
    a group with fewer distinct cases than its share gives fewer, and the others more)."""
    want = {g: max(1, round(n * w)) for g, (_, w) in GROUPS.items()}
    per = {g: _distinct(want[g], seed + k, s) for k, (g, (s, _)) in enumerate(GROUPS.items())}
    short = n - sum(map(len, per.values()))
    if short > 0:  # a group ran out of distinct cases (misc): the others make up the count
        full = {g: w for g, (_, w) in GROUPS.items() if len(per[g]) >= want[g]}
        for k, (g, (s, _)) in enumerate(GROUPS.items()):
            if g in full:
                extra = math.ceil(short * full[g] / sum(full.values()))
                per[g] = _distinct(want[g] + extra, seed + k, s)
    keyed = [((i + 0.5) / len(cases), g, argv) for g, cases in per.items()
             for i, argv in enumerate(cases)]
    return [argv for *_, argv in sorted(keyed, key=lambda t: t[:2])][:n]


# ======================================================================================
# Running one case
# ======================================================================================
@dataclasses.dataclass
class Result:
    index: int
    argv: list[str]
    group: str
    rc: int | None
    wall_s: float
    peak_rss_mb: float
    timed_out: bool
    stderr: str
    problems: list[str]
    library_temp: list[str] = dataclasses.field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def group_of(argv: list[str]) -> str:
    return argv[0] if argv and argv[0] in ("fly", "eval", "train", "replay", "plot", "export",
                                           "sweep", "manoeuvres", "aircraft") else "misc"


def fixtures_for(argv: list[str]) -> list[str]:
    """The fixture names a command line mentions."""
    parts = {part for tok in argv for piece in tok.split("=") for part in piece.split("/")}
    return [name for name in FIXTURES if name in parts]


def _tree(path: Path, skip: Path) -> set[str]:
    out = set()
    for dirpath, dirnames, filenames in os.walk(path):
        d = Path(dirpath)
        if d == skip:
            dirnames[:] = []
            continue
        for name in dirnames + filenames:
            p = d / name
            if p != skip:
                out.add(str(p.relative_to(path)))
    return out


OUTPUT_FLAGS = ("--out", "--video")  # the options that name where a command writes


def named_outside(argv: list[str], case: Path, work: Path) -> list[str]:
    """The paths under `case` but outside `work` that `argv` names as its output itself
    (`--out ../../out`, `--video=../v.gif`): what a case writes there was asked for (relative
    to `case`)."""
    out = []
    for i, tok in enumerate(argv):
        flag, eq, value = tok.partition("=")
        if flag not in OUTPUT_FLAGS:
            continue
        piece = value if eq else (argv[i + 1] if i + 1 < len(argv) else "")
        if not piece or "\n" in piece:
            continue
        rel = os.path.relpath(os.path.normpath(work / piece), case)
        inside_case = rel != "." and not rel.startswith("..") and not os.path.isabs(rel)
        if inside_case and not (case / rel).resolve().is_relative_to(work.resolve()):
            out.append(rel)
    return out


def check_stderr(rc: int | None, err: str) -> list[str]:
    """The CLI contract's problems with an exit code and its stderr."""
    problems = []
    if rc not in (0, 2):
        problems.append(f"exit code {rc}")
    if "Traceback" in err:
        problems.append("traceback on stderr")
    if rc == 2:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        if len(lines) != 1 or not lines[0].startswith("flightrl: error: "):
            problems.append(f"exit 2 without exactly one error line ({len(lines)} lines on stderr)")
    return problems


# What torch and onnxruntime themselves leave in the temp directory, one per user (not per
# run): torch's compile cache folder (made when an optimiser is built) and onnxruntime's
# `.ses` file. Counted in the report, not failures.
LIBRARY_TEMP = re.compile(r"tmp/(torchinductor_[^/]+|\.ses)")


def _prepare(index: int, argv: list[str], fixtures: Path, base: Path) -> tuple[Path, Path, Path, set[str]]:
    """A fresh `<case>/d1/d2/w` holding the fixture files `argv` names, and `<case>/tmp`."""
    case = base / f"c{index:05d}"
    work = case / "d1" / "d2" / "w"
    tmp = case / "tmp"
    work.mkdir(parents=True)
    tmp.mkdir()
    for name in fixtures_for(argv):
        src = fixtures / name
        if src.is_dir():
            shutil.copytree(src, work / name)
        else:
            shutil.copy(src, work / name)
    return case, work, tmp, _tree(case, work)


def _verdict(index: int, argv: list[str], case: Path, work: Path, before: set[str], rc: int | None,
             wall: float, usage, timed_out: bool, timeout: float, max_rss_gb: float) -> Result:
    """Check one finished case (exit code, stderr, peak RSS, files left) and remove its directory."""
    err = (case / "stderr").read_bytes().decode("utf-8", "replace")
    peak_mb = usage.ru_maxrss / 1024
    problems = [] if timed_out else check_stderr(rc, err)
    if timed_out:
        problems.append(f"timed out after {timeout:g} s")
    if peak_mb > max_rss_gb * 1024:
        problems.append(f"peak RSS {peak_mb:.0f} MB > {max_rss_gb:g} GB")
    after = _tree(case, work)
    new = sorted(after - before - {"stdout", "stderr"})
    library = [p for p in new if LIBRARY_TEMP.fullmatch(p)]
    asked = named_outside(argv, case, work)
    outside = [p for p in new if p not in library
               and not any(p == a or p.startswith(a + "/") for a in asked)]
    if outside:
        problems.append("wrote outside its working directory: " + ", ".join(outside[:5]))
    shutil.rmtree(case, ignore_errors=True)
    return Result(index, argv, group_of(argv), rc, round(wall, 2), round(peak_mb, 1), timed_out,
                  err[-4000:], problems, library)


def run_case(index: int, argv: list[str], fixtures: Path, base: Path, timeout: float,
             rlimit_gb: float, max_rss_gb: float) -> Result:
    """Run `python -m flightrl.cli argv` (a fresh interpreter) in a fresh directory under
    `base`; check it. `--mode subprocess`; the default is `run_cases_forked`."""
    case, work, tmp, before = _prepare(index, argv, fixtures, base)
    out_path, err_path = case / "stdout", case / "stderr"
    limit = int(rlimit_gb * (1 << 30))

    def limit_memory():
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    env = {**os.environ, "PYTHONPATH": str(ROOT), "TMPDIR": str(tmp), "PYTHONUNBUFFERED": "1"}
    with open(out_path, "wb") as fo, open(err_path, "wb") as fe:
        t0 = time.perf_counter()
        proc = subprocess.Popen(CLI + argv, cwd=work, env=env, stdin=subprocess.DEVNULL,
                                stdout=fo, stderr=fe, preexec_fn=limit_memory,
                                start_new_session=True)
        timed_out, status, usage = False, None, None
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - t0 > timeout:
                timed_out = True
                _kill_group(proc.pid)
                _, status, usage = os.wait4(proc.pid, 0)
                break
            time.sleep(0.05)
        wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here: tell Popen
    _kill_group(proc.pid, grace=0)  # anything the case left running in its process group
    return _verdict(index, argv, case, work, before, proc.returncode, wall, usage, timed_out,
                    timeout, max_rss_gb)


# --------------------------------------------------------------------------------------
# The forked runner (the default): the parent imports what every case imports once, then
# forks one child per case.
# --------------------------------------------------------------------------------------
# Imported by the parent before it forks: the CLI and its parser (torch, numpy), JSBSim, the
# env, the trainer, the evaluation and export code. Not Rerun or onnxruntime: importing them
# starts threads (unsafe to fork) and reserves 1.5 GB of address space.
PRELOAD = ("flightrl.cli", "flightrl.sim.jsbsim", "flightrl.envs.flight_env",
           "flightrl.evaluation.fly", "flightrl.evaluation.runner", "flightrl.training.offpolicy",
           "flightrl.training.sweep", "flightrl.logs.replay", "flightrl.agents.export",
           "gymnasium", "matplotlib")


def preload() -> None:
    """Import `PRELOAD` and build the CLI's parser (which imports its subcommands) here, once."""
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)
    from flightrl.cli import build_parser

    build_parser()


def _cli_main(argv: list[str]) -> int | None:
    from flightrl.cli import main

    return main(argv)


def _child(argv: list[str], case: Path, work: Path, tmp: Path, limit: int, target) -> None:
    """In the forked child: its own process group (setsid), the address-space limit, cwd
    `work`, TMPDIR `tmp`, stdin /dev/null, stdout and stderr to files in `case`; then
    `target(argv)` as the `flightrl` entry point runs it (an escaped exception: its traceback
    and exit code 1; SystemExit: its code), the atexit handlers, and `os._exit`. Never
    returns."""
    code = 70
    try:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the bench's own handler
        os.setsid()
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        os.chdir(work)
        os.environ["TMPDIR"] = str(tmp)
        tempfile.tempdir = None  # the parent's cached /tmp
        for fd, path, flags in ((0, os.devnull, os.O_RDONLY),
                                (1, case / "stdout", os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
                                (2, case / "stderr", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)):
            new = os.open(path, flags, 0o644)
            os.dup2(new, fd)
            os.close(new)
        # fresh text streams on those descriptors, as a new interpreter has (the parent's may be
        # another program's, e.g. pytest's capture)
        enc = getattr(sys.__stderr__, "encoding", None) or "utf-8"
        sys.stdin = sys.__stdin__ = io.TextIOWrapper(io.FileIO(0, "r", closefd=False), enc)
        sys.stdout = sys.__stdout__ = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), enc,
                                                       write_through=True)
        sys.stderr = sys.__stderr__ = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), enc,
                                                       "backslashreplace", write_through=True)
        # as `python -m flightrl.cli` has it: no __main__ file for multiprocessing to re-import
        sys.modules["__main__"] = types.ModuleType("__main__")
        sys.argv = ["flightrl", *argv]
        try:
            rc = target(argv)
            code = 0 if rc is None else int(rc)
        except SystemExit as e:
            if e.code is None or isinstance(e.code, int):
                code = e.code or 0
            else:
                print(e.code, file=sys.stderr)
                code = 1
        except BaseException:
            traceback.print_exc()
            code = 1
        atexit._run_exitfuncs()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                traceback.print_exc()
                code = code or 120
    except BaseException:
        try:
            traceback.print_exc()
        except BaseException:
            pass
    finally:
        os._exit(code)


def _mapped_gb() -> float:
    """This process's address space now (VmSize), GB: a forked child starts with all of it."""
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) for ln in f if ln.startswith("VmSize:")) / (1 << 20)


def run_cases_forked(cases: list[tuple[int, list[str]]], fixtures: Path, base: Path,
                     timeout: float, rlimit_gb: float, max_rss_gb: float, workers: int = 1,
                     on_result=None, should_stop=None, target=None) -> list[Result]:
    """Run each `(index, argv)` of `cases` in a child forked from this process, `workers` at a
    time, in a fresh directory under `base` (see `_child`); check each as `run_case` does. The
    exit status and peak RSS come from wait4; a case past `timeout` has its process group
    killed. Its address space (RLIMIT_AS) may grow by `rlimit_gb` beyond what this process has
    mapped when it forks (the imports the child starts with: a fresh interpreter maps them
    too).
    `on_result(result)` is called as each ends; `should_stop()` is asked before each start.
    `target(argv)` runs the command (default: `flightrl.cli.main`); call `preload()` first."""
    target = target or _cli_main
    limit = int((_mapped_gb() + rlimit_gb) * (1 << 30))
    pending = list(cases)
    running: dict[int, tuple] = {}
    results: list[Result] = []
    try:
        while pending or running:
            while pending and len(running) < workers and not (should_stop and should_stop()):
                index, argv = pending.pop(0)
                case, work, tmp, before = _prepare(index, argv, fixtures, base)
                for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
                    if stream is not None:
                        stream.flush()
                t0 = time.perf_counter()
                pid = os.fork()
                if pid == 0:
                    _child(argv, case, work, tmp, limit, target)
                running[pid] = (index, argv, case, work, before, t0)
            if should_stop and should_stop():
                pending.clear()
            if not running:
                break
            pid, status, usage = os.wait4(-1, os.WNOHANG)
            timed_out = False
            if not pid:
                late = [p for p, r in running.items() if time.perf_counter() - r[5] > timeout]
                if not late:
                    time.sleep(0.02)
                    continue
                pid, timed_out = late[0], True
                _kill_group(pid)
                _, status, usage = os.wait4(pid, 0)
            index, argv, case, work, before, t0 = running.pop(pid)
            wall = time.perf_counter() - t0
            _kill_group(pid, grace=0)  # anything the case left running in its process group
            r = _verdict(index, argv, case, work, before, os.waitstatus_to_exitcode(status), wall,
                         usage, timed_out, timeout, max_rss_gb)
            results.append(r)
            if on_result:
                on_result(r)
    finally:
        for pid in running:  # interrupted: leave nothing behind
            _kill_group(pid, grace=0)
            os.waitpid(pid, 0)
    return results


def _kill_group(pid: int, grace: float = 3.0) -> None:
    """SIGTERM the case's process group (a clean stop), then SIGKILL what is left."""
    try:
        os.killpg(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.perf_counter() + grace
    while time.perf_counter() < deadline:
        try:
            os.killpg(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


# ======================================================================================
# Part 1: the case tables of tests/test_reliability.py
# ======================================================================================
TABLES = {  # test function -> the module-level table it is parametrized over
    "test_bad_actions_raise_value_error_saying_why": "BAD_ACTIONS",
    "test_coerced_actions": "GOOD_ACTIONS",
    "test_more_malformed_csv_files": "MORE_MALFORMED_CSV",
    "test_bad_config_is_one_line_naming_the_key_exit_2": "BAD_CONFIGS",
    "test_damaged_checkpoint_is_refused_naming_the_file": "CKPT_DAMAGE",
    "test_wrong_file_where_another_is_expected": "WRONG_FILE_CASES",
    "test_edited_policy_files_are_refused_without_allocating": "EDITED_POLICIES",
    "test_unknown_names_list_the_valid_ones": "UNKNOWN_NAMES",
    "test_out_of_range_options_are_one_line_exit_2": "BAD_OPTIONS",
}
TEST_FILE = "tests/test_reliability.py"
# The reported cases whose tests live beside the code they cover, run and counted with the tables.
ELSEWHERE = (
    "tests/test_train.py::test_sizes_past_their_limits_are_one_line_errors",  # sizes, lr = inf, depth
    "tests/test_train.py::test_a_run_name_is_one_folder_name",  # --run .. / .
    "tests/test_train.py::test_a_second_run_on_a_busy_directory_is_refused_naming_the_pid",
    "tests/test_train.py::test_the_lock_of_a_dead_process_is_taken_over",
    "tests/test_train.py::test_a_checkpoint_that_does_not_fit_is_refused_before_anything_is_loaded",
    "tests/test_train.py::test_orphan_replay_buffers_are_removed_when_a_run_resumes",
    "tests/test_train.py::test_a_double_ctrl_c_during_start_up_exits_quietly",
    "tests/test_collector.py::test_collecting_in_a_worker_gives_the_same_run_bit_for_bit",  # env_workers 2
    "tests/test_collector.py::test_a_killed_trainer_leaves_its_collector_quiet",
    "tests/test_env.py::test_raw_step_before_reset_says_to_reset_first",
    "tests/test_env.py::test_reset_refuses_a_bad_seed_with_value_error",
    "tests/test_flightlog.py::test_crafted_archive_is_refused_from_its_headers",
    "tests/test_rerun.py::test_serve_listens_on_localhost_unless_bound_elsewhere",
)


def table_lengths() -> dict[str, int]:
    """len() of each case table, read by importing the test module in a child process."""
    code = ("import importlib.util, json, sys\n"
            f"spec = importlib.util.spec_from_file_location('t', {str(ROOT / TEST_FILE)!r})\n"
            "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
            f"print(json.dumps({{n: len(getattr(m, n)) for n in {sorted(set(TABLES.values()))!r}}}))\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    if proc.returncode:
        raise RuntimeError(proc.stderr)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_tables(timeout: float = 1800) -> dict:
    """pytest on the reliability tests and `ELSEWHERE` (not the slow ones); outcomes per group
    from JUnit XML (a test of another file is its own group, named file::function)."""
    with tempfile.TemporaryDirectory() as d:
        xml = Path(d) / "junit.xml"
        cmd = [sys.executable, "-m", "pytest", "-q", "-m", "not slow", "-p", "no:cacheprovider",
               f"--junitxml={xml}", TEST_FILE, *ELSEWHERE]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
        wall = time.perf_counter() - t0
        groups: dict[str, Counter] = {}
        failures: list[dict] = []
        for tc in ET.parse(xml).getroot().iter("testcase"):
            name = tc.get("name", "")
            func = name.split("[")[0]
            where = tc.get("classname", "").replace(".", "/") + ".py"  # tests.test_x -> tests/test_x.py
            group = TABLES.get(func, func) if where == TEST_FILE else f"{where}::{func}"
            outcome = "passed"
            for tag in ("failure", "error", "skipped"):
                el = tc.find(tag)
                if el is not None:
                    outcome = {"failure": "failed", "error": "error", "skipped": "skipped"}[tag]
                    if tag != "skipped":
                        failures.append({"test": f"{where}::{name}",
                                         "message": (el.get("message") or "")[:300]})
                    break
            groups.setdefault(group, Counter())[outcome] += 1
    return {"command": "python -m pytest -q -m 'not slow' " + " ".join([TEST_FILE, *ELSEWHERE]),
            "rc": proc.returncode, "wall_s": round(wall, 1),
            "summary": (proc.stdout.strip().splitlines() or [""])[-1],
            "groups": {g: dict(c) for g, c in groups.items()}, "failures": failures}


# ======================================================================================
# Report
# ======================================================================================
def repro(argv: list[str]) -> str:
    fx = fixtures_for(argv)
    setup = (f"python bench/reliability.py --make-fixtures F  # then copy {', '.join(fx)} from F\n"
             if fx else "")
    return setup + "mkdir -p d1/d2/w && cd d1/d2/w && python -m flightrl.cli " + shlex.join(argv)


def write_md(path: Path, args, tables: dict | None, lengths: dict | None, results: list[Result],
             requested: int, fuzz_wall: float, reruns: dict[int, Result], stopped_early: bool) -> None:
    cmd = "python bench/reliability.py " + " ".join(args.cli_args)
    lines = ["# Reliability: hostile input, counted", "",
             "Made by [`bench/reliability.py`](../reliability.py) (its docstring says what each case "
             "checks):", "", "    " + cmd, "",
             f"Machine: {platform.machine()}, {os.cpu_count()} CPUs (shared with other work), "
             f"Python {platform.python_version()}.", ""]
    if tables is not None:
        lines += ["## 1. The case tables of tests/test_reliability.py, and the tests elsewhere", "",
                  f"`{tables['command']}`: {tables['summary']} (exit {tables['rc']}, "
                  f"{tables['wall_s']} s). Every test case's outcome, read from pytest's JUnit "
                  "XML; a table-driven test is named by its table, with the table's length beside "
                  "the cases that ran.", "",
                  "| group | table length | passed | failed | errors | skipped |",
                  "|---|---|---|---|---|---|"]
        for g, c in sorted(tables["groups"].items(), key=lambda kv: (kv[0] not in TABLES.values(), kv[0])):
            n = lengths.get(g, "") if lengths else ""
            lines.append(f"| {g} | {n} | {c.get('passed', 0)} | {c.get('failed', 0)} | "
                         f"{c.get('error', 0)} | {c.get('skipped', 0)} |")
        tot = Counter()
        for c in tables["groups"].values():
            tot.update(c)
        lines += [f"| **all** | | **{tot['passed']}** | **{tot['failed']}** | **{tot['error']}** | "
                  f"{tot['skipped']} |", ""]
        if lengths:
            short = [g for g, n in lengths.items()
                     if sum(tables["groups"].get(g, {}).values()) != n]
            if short:
                lines += ["Tables whose case count differs from the cases that ran: "
                          + ", ".join(short), ""]
        if tables["failures"]:
            lines += ["Failed:", ""]
            lines += [f"- `{f['test']}`: {f['message']}" for f in tables["failures"]]
            lines.append("")
    ran = len(results)
    failed = [r for r in results if not r.ok]
    lines += ["## 2. CLI fuzz", "",
              f"**{ran} command lines run** of {requested} requested"
              + (" (stopped at the time budget)" if stopped_early else "")
              + f", {args.workers} at a time ({args.mode} mode), in {fuzz_wall / 60:.1f} min; "
              f"hypothesis seed "
              f"{args.seed}. Limits: RLIMIT_AS {args.rlimit_gb:g} GB"
              + (f" beyond the bench's own {args.parent_vm_gb:.2f} GB mapped at the fork"
                 if args.mode == "fork" else "")
              + f", peak RSS {args.max_rss_gb:g} GB, "
              f"{args.timeout:g} s each.", "",
              "| group | run | passed | failed | exit 0 | exit 2 | median s | max peak RSS MB |",
              "|---|---|---|---|---|---|---|---|"]
    by = {}
    for r in results:
        by.setdefault(r.group, []).append(r)
    for g in sorted(by):
        rs = by[g]
        walls = sorted(r.wall_s for r in rs)
        lines.append(f"| {g} | {len(rs)} | {sum(r.ok for r in rs)} | {sum(not r.ok for r in rs)} | "
                     f"{sum(r.rc == 0 for r in rs)} | {sum(r.rc == 2 for r in rs)} | "
                     f"{walls[len(walls) // 2]:.1f} | {max(r.peak_rss_mb for r in rs):.0f} |")
    lines += [f"| **all** | **{ran}** | **{ran - len(failed)}** | **{len(failed)}** | "
              f"{sum(r.rc == 0 for r in results)} | {sum(r.rc == 2 for r in results)} | | "
              f"{max((r.peak_rss_mb for r in results), default=0):.0f} |", ""]
    if reruns:
        lines += [f"Timed out under load and passed when run again on their own: "
                  f"{sum(r.ok for r in reruns.values())} of {len(reruns)} (counted as passed).", ""]
    lib = Counter(p for r in results for p in r.library_temp)
    if lib:
        lines += ["Left in the case's TMPDIR by torch and onnxruntime themselves, one per user and "
                  "not per run (not counted as failures): "
                  + ", ".join(f"`{p.removeprefix('tmp/')}` ({n} cases)" for p, n in lib.most_common())
                  + ". torch makes its compile-cache folder when an optimiser is built (every "
                  "train), onnxruntime its `.ses` file at every ONNX export.", ""]
    if args.mode == "fork":
        lines += ["Each case is a child forked from the bench after it has imported the CLI (torch, "
                  "numpy, JSBSim: `PRELOAD`), in its own process group, working directory and TMPDIR. "
                  "Peak RSS is the child's `ru_maxrss` from wait4; it includes the "
                  f"{args.parent_rss_mb:.0f} MB the bench had resident when it forked.", ""]
    else:
        lines += ["Each case is a fresh `python -m flightrl.cli`. Peak RSS is the child's "
                  "`ru_maxrss` from wait4.", ""]
    lines += ["### Failures", ""]
    if not failed:
        lines += ["None.", ""]
    kinds = Counter(re.sub(r"\d[\d.]*", "N", p.split(" (")[0].split(": ")[0])
                    for r in failed for p in r.problems)
    if kinds:
        lines += ["| problem | cases |", "|---|---|"]
        lines += [f"| {k} | {n} |" for k, n in kinds.most_common()]
        lines.append("")
    for r in failed:
        tail = "\n".join(r.stderr.strip().splitlines()[-6:])
        lines += [f"**case {r.index}** ({r.group}): " + "; ".join(r.problems), "", "```",
                  repro(r.argv), "```", ""]
        if tail:
            lines += ["stderr (last lines):", "", "```", tail[-1500:], "```", ""]
    path.write_text("\n".join(lines).rstrip() + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=2000, help="fuzz command lines (default 2000)")
    ap.add_argument("--seed", type=int, default=0, help="hypothesis seed of the fuzz")
    ap.add_argument("--workers", type=int, default=2, help="cases run at a time (default 2)")
    ap.add_argument("--mode", choices=("fork", "subprocess"), default="fork",
                    help="each case a child forked from the bench after it has imported the CLI "
                         "(default), or a fresh `python -m flightrl.cli` (slower: an import each)")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds a case may run")
    ap.add_argument("--rlimit-gb", type=float, default=2.5,
                    help="RLIMIT_AS of each case, GB (fork mode: beyond what the bench has mapped)")
    ap.add_argument("--max-rss-gb", type=float, default=2.0, help="peak RSS a case may reach, GB")
    ap.add_argument("--budget-s", type=float, default=0.0,
                    help="stop starting fuzz cases after this many seconds (0: no limit)")
    ap.add_argument("--no-tables", action="store_true", help="skip part 1 (the pytest tables)")
    ap.add_argument("--out", default=str(OUT_MD), help="the Markdown report")
    ap.add_argument("--json", default=None, help="also write every result as JSON here")
    ap.add_argument("--make-fixtures", metavar="DIR", default=None,
                    help="only write the fixture files into DIR and exit")
    args = ap.parse_args(argv)
    args.cli_args = list(sys.argv[1:] if argv is None else argv)
    if args.make_fixtures:
        print(make_fixtures(Path(args.make_fixtures)))
        return 0
    tables = lengths = None
    if not args.no_tables:
        print("part 1: pytest", TEST_FILE, flush=True)
        lengths = table_lengths()
        tables = run_tables()
        print(f"  {tables['summary']} ({tables['wall_s']} s)", flush=True)
    def terminated(signum, frame):  # SIGTERM: the finally blocks end the cases, remove the files
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, terminated)
    base = Path(tempfile.mkdtemp(prefix="flightrl-reliability-"))
    results: list[Result] = []
    reruns: dict[int, Result] = {}
    stopped = False
    t0 = time.perf_counter()
    try:
        fixtures = make_fixtures(base / "fixtures")
        cases = draw_cases(args.cases, args.seed)
        print(f"part 2: {len(cases)} command lines, {args.workers} at a time", flush=True)
        runs = base / "runs"
        runs.mkdir()
        lock = threading.Lock()
        stop = threading.Event()

        def record(r: Result) -> None:
            with lock:
                results.append(r)
                if args.json:
                    with open(args.json + "l", "a") as f:
                        f.write(json.dumps(dataclasses.asdict(r)) + "\n")
                if len(results) % 50 == 0 or not r.ok:
                    bad = sum(not x.ok for x in results)
                    print(f"  {len(results)} run, {bad} failed"
                          + ("" if r.ok else f"  [{r.index}: {'; '.join(r.problems)}] "
                             f"{shlex.join(r.argv)}"), flush=True)

        def out_of_time() -> bool:
            if args.budget_s and time.perf_counter() - t0 > args.budget_s:
                stop.set()
            return stop.is_set()

        def one(i_argv):
            i, a = i_argv
            if out_of_time():
                return None
            try:
                r = run_case(i, a, fixtures, runs, args.timeout, args.rlimit_gb, args.max_rss_gb)
            except Exception as e:  # the bench's own trouble starting the case: a result too
                r = Result(i, a, group_of(a), None, 0.0, 0.0, False, "",
                           [f"the bench could not run it ({type(e).__name__}: {e})"])
            record(r)
            return r

        def again(r: Result) -> Result:
            if args.mode == "fork":
                return run_cases_forked([(r.index, r.argv)], fixtures, runs, args.timeout,
                                        args.rlimit_gb, args.max_rss_gb)[0]
            return run_case(r.index, r.argv, fixtures, runs, args.timeout, args.rlimit_gb,
                            args.max_rss_gb)

        args.parent_rss_mb = args.parent_vm_gb = 0.0
        if args.mode == "fork":
            preload()
            args.parent_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            args.parent_vm_gb = _mapped_gb()
            run_cases_forked(list(enumerate(cases)), fixtures, runs, args.timeout, args.rlimit_gb,
                             args.max_rss_gb, args.workers, on_result=record,
                             should_stop=out_of_time)
        else:
            with futures.ThreadPoolExecutor(args.workers) as pool:
                list(pool.map(one, enumerate(cases)))
        stopped = len(results) < len(cases)
        for r in [r for r in results if r.timed_out]:  # once more, alone
            second = again(r)
            reruns[r.index] = second
            if not second.timed_out:
                results[results.index(r)] = second
        results.sort(key=lambda r: r.index)
        fuzz_wall = time.perf_counter() - t0
        write_md(Path(args.out), args, tables, lengths, results, args.cases, fuzz_wall, reruns, stopped)
        if args.json:
            Path(args.json).write_text(json.dumps([dataclasses.asdict(r) for r in results], indent=1))
    finally:
        shutil.rmtree(base, ignore_errors=True)
    bad = sum(not r.ok for r in results)
    print(f"{len(results)} fuzz cases, {bad} failed; report: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
