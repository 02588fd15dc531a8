"""Dataclass configs from TOML: unknown keys and wrong types are errors that name the key.

`load_toml(path)` reads a config file. A file may start from another one:

    extends = "quad-track.toml"   # a path relative to this file
    [agent]
    actor_lr = 1e-4               # what differs from the base

loads the base first and lays this file's keys over it, table by table (a value, arrays
included, replaces the base's; a table merges key by key). Bases may extend bases, at most
`MAX_EXTENDS` files deep, never in a cycle. Tables and arrays nest at most `MAX_NESTING` levels.

`from_dict(cls, data, where)` builds a (possibly nested) dataclass from a dict, checking every
key and type; `to_toml(obj)` writes it back, so a run's `config.toml` is the full resolved config.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


MAX_EXTENDS = 8  # files in one `extends` chain, the config itself included
MAX_NESTING = 32  # levels of tables and arrays in a config file


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            text = f.read().removeprefix(b"\xef\xbb\xbf").decode("utf-8")  # a BOM (Notepad) is fine
        data = tomllib.loads(text)
    except FileNotFoundError:
        raise FileNotFoundError(f"config file not found: {path}") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: a directory, not a config file") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML: {e}") from None
    except RecursionError:  # the parser recurses per level: a deep array runs out of stack
        raise ValueError(f"{path}: not valid TOML: nested more than {MAX_NESTING} levels deep") from None
    if _depth(data) > MAX_NESTING:
        raise ValueError(f"{path}: tables and arrays nested more than {MAX_NESTING} levels deep")
    return data


def _depth(value: Any) -> int:
    """Levels of dicts and lists in `value` (iterative: no recursion limit to hit)."""
    deepest, todo = 0, [(value, 0)]
    while todo:
        v, d = todo.pop()
        if isinstance(v, dict):
            todo.extend((x, d + 1) for x in v.values())
        elif isinstance(v, list):
            todo.extend((x, d + 1) for x in v)
        else:
            continue
        deepest = max(deepest, d + 1)
    return deepest


def _overlay(base: dict, over: dict) -> dict:
    """`base` with `over` laid on it: tables merge key by key, every other value replaces."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _overlay(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_toml(path: str | Path) -> dict:
    """The TOML file at `path` as a dict, with its `extends` chain resolved (see the module
    doc). ValueError / FileNotFoundError naming the file."""
    path = Path(path)
    chain = [path]
    data = _read_toml(path)
    layers = [data]
    while "extends" in data:
        base = data.pop("extends")
        here = chain[-1]
        if not isinstance(base, str) or not base:
            raise ValueError(f"{here}: extends must be the path of a config file, got {base!r}")
        base_path = here.parent / base
        if any(base_path.resolve() == p.resolve() for p in chain):
            cycle = " -> ".join(str(p) for p in [*chain, base_path])
            raise ValueError(f"{here}: extends {base!r} makes a cycle: {cycle}")
        if len(chain) >= MAX_EXTENDS:
            raise ValueError(f"{path}: extends chain longer than {MAX_EXTENDS} files")
        try:
            data = _read_toml(base_path)
        except FileNotFoundError:
            raise FileNotFoundError(f"{here}: extends {base!r}: config file not found: {base_path}") from None
        chain.append(base_path)
        layers.append(data)
    out: dict = {}
    for layer in reversed(layers):
        out = _overlay(out, layer)
    return out


def _check(value: Any, tp: Any, key: str) -> Any:
    """Coerce/validate one value against a type hint; ValueError naming the key on mismatch."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _check(value, a, key)
            except ValueError as e:
                errors.append(str(e))
        raise ValueError(errors[0] if errors else f"{key}: bad value {value!r}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ValueError(f"{key}: expected a table, got {type(value).__name__}")
        return from_dict(tp, value, key)
    if origin is tuple or tp is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{key}: expected a list, got {value!r}")
        args = typing.get_args(tp)
        inner = args[0] if args else Any
        return tuple(_check(v, inner, f"{key}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{key}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{key}: expected a number, got {value!r}")
        if math.isnan(value):
            raise ValueError(f"{key}: must be a number, got nan")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{key}: expected a string, got {value!r}")
        return value
    return value


def from_dict(cls, data: dict, where: str = ""):
    """Build dataclass `cls` from `data`, recursing into nested dataclass fields."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        full = f"{where}.{key}" if where else key
        if key not in fields:
            raise ValueError(f"unknown config key {full!r}; valid keys here: {', '.join(fields)}")
        kwargs[key] = _check(value, hints[key], full)
    try:
        return cls(**kwargs)
    except ValueError as e:
        raise ValueError(f"{where or cls.__name__}: {e}") from None


def merge(base, data: dict, where: str = ""):
    """A copy of dataclass `base` with the (nested) keys in `data` replaced."""
    hints = typing.get_type_hints(type(base))
    fields = {f.name for f in dataclasses.fields(base)}
    changes = {}
    for key, value in data.items():
        full = f"{where}.{key}" if where else key
        if key not in fields:
            raise ValueError(f"unknown config key {full!r}; valid keys here: {', '.join(sorted(fields))}")
        current = getattr(base, key)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            changes[key] = merge(current, value, full)
        else:
            changes[key] = _check(value, hints[key], full)
    try:
        return dataclasses.replace(base, **changes)
    except ValueError as e:
        raise ValueError(f"{where or type(base).__name__}: {e}") from None


def to_toml(obj, table: str = "") -> str:
    """TOML text of a (nested) dataclass; None values are left out."""
    scalars, tables = [], []
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            tables.append(to_toml(v, f"{table}.{f.name}" if table else f.name))
        elif v is not None:
            scalars.append(f"{f.name} = {_toml_value(v)}")
    head = [f"[{table}]"] if table and scalars else []
    parts = ["\n".join(head + scalars)] if scalars else []
    return "\n\n".join(parts + tables)


_TOML_ESCAPES = {"\\": "\\\\", '"': '\\"', "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):  # a basic string: \\, \" and control characters escaped
        return '"' + "".join(_TOML_ESCAPES.get(c) or (f"\\u{ord(c):04x}" if ord(c) < 0x20 or c == "\x7f" else c)
                             for c in v) + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")
