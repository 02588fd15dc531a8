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
