"""Fuzzing the `flightrl` command line: hostile command lines end in exit code 0 or 2, never a
traceback, and a refusal is the one line `flightrl: error: ...`.

The command lines come from the strategies of bench/reliability.py (subcommands, flags,
manoeuvre / wind / --init specs, huge, negative and non-finite numbers, unicode, `../` paths,
directories, missing, empty and garbage files). Here they run in this process (`main(argv)`),
a small deterministic sample; the bench runs thousands, each in a child process with memory
and time bounds.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import os
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_reliability", ROOT / "bench" / "reliability.py")
bench = importlib.util.module_from_spec(_spec)
sys.modules.setdefault(_spec.name, bench)  # dataclasses look their module up there
_spec.loader.exec_module(bench)


def _in_process(argv: list[str], cwd: Path) -> tuple[int, str, str]:
    from flightrl.cli import main

    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(argv)
            except SystemExit as e:  # argparse: --help, usage errors
                rc = e.code
    finally:
        os.chdir(old)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory) -> Path:
    """The bench's fixture files (a policy, a flight log, a tiny run, garbage files, ...)."""
    def run(argv, cwd):
        rc, _, err = _in_process(argv, cwd)
        return rc, err
    return bench.make_fixtures(tmp_path_factory.mktemp("fixtures"), run=run)


@pytest.fixture(scope="module")
def run_case(fixtures, tmp_path_factory):
    """`run_case(argv) -> (exit code, stderr, files written outside the working directory)`:
    argv run in a fresh `<case>/d1/d2/w` holding the fixture files it names."""
    base = tmp_path_factory.mktemp("cases")
    counter = iter(range(10**9))

    def run(argv: list[str]):
        case = base / f"c{next(counter)}"
        work = case / "d1" / "d2" / "w"
        work.mkdir(parents=True)
        for name in bench.fixtures_for(argv):
            src = fixtures / name
            (shutil.copytree if src.is_dir() else shutil.copy)(src, work / name)
        before = bench._tree(case, work)
        rc, _, err = _in_process(argv, work)
        outside = sorted(bench._tree(case, work) - before)
        shutil.rmtree(case, ignore_errors=True)
        return rc, err, outside
    return run


# Cases a fuzz run found; each failed before its fix.
FOUND = [
    ["fly", "--bogus"],  # argparse's usage + `flightrl fly: error:` (two lines)
    ["eval", "--controller", "pid", "--manoeuvre", "hover", "--episodes", "x"],
    ["export", "policy.pt", "--samples", "0x10"],
    ["eval", "--manoeuvre", "hover"],  # the required --policy/--controller group
    [],  # no command: the help on stdout, and the error line
    ["é"],
]


@pytest.mark.parametrize("argv", FOUND, ids=[" ".join(a) or "(none)" for a in FOUND])
def test_usage_errors_are_one_line(run_case, argv):
    rc, err, outside = run_case(argv)
    assert bench.check_stderr(rc, err) == [], (argv, rc, err)
    assert rc == 2 and not outside


# 40 distinct command lines, drawn by hypothesis with a fixed seed: the same ones every run.
FUZZ_CASES = bench.draw_cases(40, seed=1)


@pytest.mark.parametrize("argv", FUZZ_CASES, ids=[f"{i}-{a[0] if a else ''}" for i, a in enumerate(FUZZ_CASES)])
def test_fuzz_cli(run_case, argv):
    rc, err, outside = run_case(argv)
    assert bench.check_stderr(rc, err) == [], (argv, rc, err)
    assert not outside, (argv, outside)


_RSS_BOUND_GB = [1.0]


def _fake_cli(argv: list[str]) -> int:
    """A stand-in for the CLI, to see that the forked runner catches what it should."""
    what = argv[0]
    if what == "ok":
        print("fine")
        return 0
    if what == "refuse":
        print("flightrl: error: no such thing", file=sys.stderr)
        return 2
    if what == "raise":
        raise RuntimeError("escaped")
    if what == "exit3":
        raise SystemExit(3)
    if what == "grow":  # touched memory to 0.1 GB past the RSS bound, under the AS limit
        block = b"x" * int((_RSS_BOUND_GB[0] - _status_gb("VmRSS") + 0.1) * (1 << 30))
        return 0 if block else 2
    if what == "huge":  # past the address-space limit: MemoryError in the child
        block = b"x" * (16 << 30)
        return 0 if block else 2
    if what == "sleep":
        import time
        time.sleep(60)
        return 0
    if what == "escape":
        Path("../../escaped.txt").write_text("x")
        return 0
    if what == "asked":  # --out ../../o: written where the command line says
        Path(argv[2]).mkdir()
        (Path(argv[2]) / "f.txt").write_text("x")
        return 0
    raise AssertionError(what)


def test_forked_runner_bounds_and_checks_each_case(tmp_path):
    fixtures = tmp_path / "fixtures"
    fixtures.mkdir()
    names = ["ok", "refuse", "raise", "exit3", "grow", "huge", "sleep", "escape"]
    reported = []
    _RSS_BOUND_GB[0] = _status_gb("VmRSS") + 0.2
    argvs = [[n] for n in names] + [["asked", "--out", "../../o"]]
    results = bench.run_cases_forked(list(enumerate(argvs)), fixtures, tmp_path,
                                     timeout=6, rlimit_gb=_RSS_BOUND_GB[0] + 1,
                                     max_rss_gb=_RSS_BOUND_GB[0],
                                     target=_fake_cli, on_result=reported.append)
    by = {r.argv[0]: r for r in results}
    assert sorted(by) == sorted(names + ["asked"])
    assert by["ok"].ok and by["ok"].rc == 0
    assert by["refuse"].ok and by["refuse"].rc == 2
    assert by["raise"].rc == 1 and "traceback on stderr" in by["raise"].problems
    assert "RuntimeError: escaped" in by["raise"].stderr
    assert by["exit3"].problems == ["exit code 3"]
    assert by["grow"].rc == 0 and any(p.startswith("peak RSS") for p in by["grow"].problems)
    assert by["huge"].rc == 1 and "MemoryError" in by["huge"].stderr
    assert by["sleep"].timed_out and by["sleep"].wall_s < 15
    assert any(p.startswith("wrote outside its working directory: d1/escaped.txt")
               for p in by["escape"].problems)
    assert by["asked"].ok, by["asked"].problems
    assert not any(tmp_path.glob("c*")), "case directories are removed"
    assert reported == results


def test_forked_child_runs_in_its_own_directories(tmp_path):
    fixtures = tmp_path / "fixtures"
    fixtures.mkdir()
    def where(argv):
        import tempfile
        out_file = Path(os.environ["CHECK_OUT"])
        out_file.write_text("\n".join([os.getcwd(), tempfile.gettempdir(), repr(sys.stdin.read()),
                                       str(os.getsid(0) == os.getpid())]))
        return 0

    os.environ["CHECK_OUT"] = str(tmp_path / "where.txt")
    try:
        (r,) = bench.run_cases_forked([(7, ["where"])], fixtures, tmp_path / "runs", timeout=10,
                                      rlimit_gb=4, max_rss_gb=4, target=where)
    finally:
        del os.environ["CHECK_OUT"]
    cwd, tmp, stdin, own_group = (tmp_path / "where.txt").read_text().splitlines()
    assert r.ok, r.problems
    assert cwd == str(tmp_path / "runs" / "c00007" / "d1" / "d2" / "w")
    assert tmp == str(tmp_path / "runs" / "c00007" / "tmp")
    assert stdin == "''" and own_group == "True"


def _status_gb(key: str) -> float:
    """This process's VmRSS (resident memory) now, GB: a forked child starts with it."""
    with open("/proc/self/status") as f:
        kb = next(int(line.split()[1]) for line in f if line.startswith(key + ":"))
    return kb / (1 << 20)
