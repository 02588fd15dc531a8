"""The documentation names only things that exist.

README.md, CONTRIBUTING.md and docs/*.md are scanned for:
- environment ids (`flightrl/Name-v0`): registered with gymnasium by `import flightrl`, and
  every registered `flightrl/` id is in README.md's table;
- manoeuvre specs in code (`name:key=value,...`, `--manoeuvre NAME`, `manoeuvre = "NAME"`):
  the name is in `flightrl.manoeuvres.registry.MANOEUVRES` and the spec parses (a spec whose name
  is a wind model must parse as a wind instead);
- `flightrl COMMAND` command lines in code: a subcommand of the real parser;
- `--flags` in code: an option of some `flightrl` subcommand or of a bench/ script, unless the
  command line is another tool's (pip, pytest, rerun, ssh, ...);
- relative links `[text](path)`: the file or folder exists;
- no pointers to issue numbers, sessions, development stages or a notes/ folder.

The parser is the one `flightrl.cli.main` builds (captured in-process, no subprocess), so
commands registered by any module count, however main() loads them.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import io
import re
from pathlib import Path

import gymnasium as gym
import pytest

import flightrl  # noqa: F401  (registers the env ids)
from flightrl.manoeuvres.registry import MANOEUVRES, parse_spec
from flightrl.sim.wind import make_wind

ROOT = Path(__file__).resolve().parent.parent
DOCS = sorted({ROOT / "README.md", ROOT / "CONTRIBUTING.md", *(ROOT / "docs").glob("*.md")})

# Command lines of other tools: their flags are not flightrl's.
FOREIGN_TOOLS = {"pip", "pip3", "pytest", "rerun", "ssh", "git", "ruff", "uv", "nice", "cd", "ls",
                 "cat", "export", "docker", "tar", "cp", "mkdir", "rm"}
# Flags that are not flightrl's but may appear on a line of their own (e.g. in prose code spans).
FOREIGN_FLAGS = {"--upgrade", "--quiet", "--connect", "--web-viewer", "--help"}

ENV_ID = re.compile(r"flightrl/[A-Za-z0-9]+-v\d+")
FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.S | re.M)
SPAN = re.compile(r"`([^`\n]+)`")
# name:key=value[,key=value][+name:key=value...] at the start of a token
SPEC = re.compile(r"(?<![\w.:/-])([a-z][a-z0-9-]*):([a-z_][a-z0-9_]*=[^\s`'\"|)\]]*)")
MANOEUVRE_FLAG = re.compile(r"--manoeuvre[ =]([a-z][a-z0-9_-]*)(?![\w./])")
MANOEUVRE_KEY = re.compile(r"\bmanoeuvre\s*=\s*\"([^\"]+)\"")
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _read(path: Path) -> str:
    return path.read_text(encoding="utf-8")


def _code(text: str) -> list[str]:
    """The fenced blocks and inline code spans of a Markdown text."""
    blocks = FENCE.findall(text)
    rest = FENCE.sub("", text)
    return blocks + SPAN.findall(rest)


def _segments(code: str) -> list[str]:
    """One command each: lines split on &&, ;, | and a trailing comment removed."""
    out = []
    for line in code.splitlines():
        line = line.split(" #")[0]
        out += [s.strip() for s in re.split(r"&&|;|\|(?!\|)", line) if s.strip()]
    return out


def _command(segment: str) -> list[str]:
    """The words of a command line from its program on, without VAR=value and `nice [-n N]`
    prefixes; `python -m X ...` gives [X, ...]."""
    words = segment.split()
    while words and re.fullmatch(r"[A-Z_][A-Z0-9_]*=\S*", words[0]):
        words = words[1:]
    if words[:1] == ["nice"]:
        words = words[3:] if words[1:2] == ["-n"] else words[1:]
        return _command(" ".join(words))
    if words and words[0].startswith("python") and words[1:2] == ["-m"]:
        return words[2:]
    return words


def _tool(segment: str) -> str:
    """The program a command line runs (see `_command`)."""
    words = _command(segment)
    return words[0] if words else ""


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    """The parser `flightrl.cli.main` parses with, captured at its parse_known_args call (which
    parse_args makes too) and answered with an empty namespace, so main() goes on to print its
    usage; of several parsers (a pre-parser, say), the one with the most subcommands."""
    import flightrl.cli as cli

    seen: list[argparse.ArgumentParser] = []
    original = argparse.ArgumentParser.parse_known_args

    def capture(self, args=None, namespace=None):
        seen.append(self)
        return namespace or argparse.Namespace(), []

    argparse.ArgumentParser.parse_known_args = capture
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            cli.main([])
    except (Exception, SystemExit):  # whatever main() does with an empty namespace
        pass
    finally:
        argparse.ArgumentParser.parse_known_args = original
    if not seen:  # main() never parsed: build the parser the documented way
        if hasattr(cli, "_load_extra_commands"):
            cli._load_extra_commands()
        seen.append(cli.build_parser())
    return max(seen, key=lambda p: len(_subparsers(p)))


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    out = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out[name] = sub
                out.update({f"{name} {k}": v for k, v in _subparsers(sub).items()})
    return out


def _options(parser: argparse.ArgumentParser) -> set[str]:
    found = {s for a in parser._actions for s in a.option_strings}
    for sub in _subparsers(parser).values():
        found |= {s for a in sub._actions for s in a.option_strings}
    return found


def _bench_flags() -> set[str]:
    """Every --flag the bench/ scripts declare with add_argument (read, not run)."""
    flags = set()
    for path in (ROOT / "bench").glob("*.py"):
        for node in ast.walk(ast.parse(_read(path))):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_argument":
                flags |= {a.value for a in node.args
                          if isinstance(a, ast.Constant) and str(a.value).startswith("--")}
    return flags


def _where(path: Path) -> str:
    return str(path.relative_to(ROOT))


def test_docs_exist():
    assert (ROOT / "README.md").is_file() and list((ROOT / "docs").glob("*.md"))


def test_env_ids_are_registered():
    bad = [f"{_where(p)}: {i}" for p in DOCS for i in sorted(set(ENV_ID.findall(_read(p))))
           if i not in gym.registry]
    assert not bad, "unregistered env ids:\n" + "\n".join(bad)


def test_readme_lists_every_env_id():
    readme = _read(ROOT / "README.md")
    missing = [i for i in gym.registry if i.startswith("flightrl/") and i not in readme]
    assert not missing, f"README.md's environment table lacks {missing}"


def _spec_ok(name: str, spec: str) -> str | None:
    """None if `spec` is a valid manoeuvre (or wind) spec, else why not."""
    if name in MANOEUVRES:
        try:
            parse_spec(spec)
        except ValueError as e:
            return str(e)
        return None
    try:
        make_wind(spec)
    except ValueError:
        return f"{name!r} is neither a manoeuvre ({', '.join(MANOEUVRES)}) nor a wind model"
    return None


def test_manoeuvre_specs_exist():
    bad = []
    for path in DOCS:
        for code in _code(_read(path)):
            for m in SPEC.finditer(code):
                spec = m.group(0).rstrip(".,;:")
                why = _spec_ok(m.group(1), spec)
                if why:
                    bad.append(f"{_where(path)}: {spec}: {why}")
            for m in [*MANOEUVRE_FLAG.finditer(code), *MANOEUVRE_KEY.finditer(code)]:
                spec = m.group(1)
                if spec.lower().endswith(".csv"):
                    continue
                name = spec.split(":")[0].strip().lower().replace("_", "-")
                if name not in MANOEUVRES:
                    bad.append(f"{_where(path)}: {spec}: no manoeuvre {name!r}")
                elif ":" in spec and (why := _spec_ok(name, spec)):
                    bad.append(f"{_where(path)}: {spec}: {why}")
    assert not bad, "manoeuvre specs that do not parse:\n" + "\n".join(bad)


def test_cli_subcommands_exist(parser):
    commands = {k for k in _subparsers(parser) if " " not in k}
    bad = []
    for path in DOCS:
        for code in _code(_read(path)):
            for segment in _segments(code):
                words = _command(segment)
                if words[:1] not in (["flightrl"], ["flightrl.cli"]) or len(words) < 2:
                    continue
                name = words[1]
                if re.fullmatch(r"[a-z][a-z-]*", name) and name not in commands:
                    bad.append(f"{_where(path)}: flightrl {name} (in {segment!r})")
    assert not bad, f"unknown subcommands (flightrl has {sorted(commands)}):\n" + "\n".join(bad)


def test_cli_flags_exist(parser):
    known = _options(parser) | _bench_flags() | FOREIGN_FLAGS
    bad = []
    for path in DOCS:
        for code in _code(_read(path)):
            for segment in _segments(code):
                if _tool(segment) in FOREIGN_TOOLS:
                    continue
                bad += [f"{_where(path)}: {f} (in {segment!r})" for f in FLAG.findall(segment)
                        if f not in known]
    assert not bad, "flags no flightrl command or bench script has:\n" + "\n".join(bad)


def test_relative_links_resolve():
    bad = []
    for path in DOCS:
        for target in LINK.findall(_read(path)):
            if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
                continue  # a URL (https:, mailto:) or an anchor in the same page
            file = target.split("#")[0]
            if not (path.parent / file).exists():
                bad.append(f"{_where(path)}: {target}")
    assert not bad, "links to missing files:\n" + "\n".join(bad)


def test_no_pointers_to_the_development_history():
    """The docs say what a thing is, not which issue, session or stage made it."""
    history = re.compile(r"\b(?:issue|session|stage)[ -]#?\d+|\bnotes/", re.I)
    bad = [f"{_where(p)}: {m.group(0)!r}" for p in DOCS for m in history.finditer(_read(p))]
    assert not bad, "\n".join(bad)
