"""Fixtures shared by the test files: running the `flightrl` command line in this process and
checking that a refused input gave the one-line error."""

from __future__ import annotations

import contextlib
import io

import pytest


def _run_cli(argv: list[str]) -> tuple[int, str, str]:
    from flightrl.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse: --help, usage errors
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1 and lines[0].startswith("flightrl: error: "), err
    return lines[0]


@pytest.fixture(scope="session")
def cli():
    """`cli(argv) -> (exit code, stdout, stderr)` of `flightrl <argv>`, run in this process."""
    return _run_cli


@pytest.fixture(scope="session")
def one_error_line():
    """`one_error_line(stderr) -> line`: asserts stderr is the single `flightrl: error: ...`
    line of a refused input (no traceback) and returns it."""
    return _one_error_line
