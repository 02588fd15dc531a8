"""Manoeuvre names and spec strings: `make("figure-eight:amplitude=2,period=8")`.

Spec grammar: `name[:key=value[,key=value...]]`, or a path ending in `.csv` (loaded with
`load_csv`) or `.toml` (an airshow program, `sequence.load_program`). Names are case-insensitive and `_` may stand for `-`.
"""

from __future__ import annotations

import difflib
import os

from flightrl.manoeuvres.aerobatics import Hurricane, Loop, TicToc
from flightrl.manoeuvres.attitude import Flip, InvertedHover, Pirouette, Roll
from flightrl.manoeuvres.autorotation import Autorotation
from flightrl.manoeuvres.base import Reference
from flightrl.manoeuvres.csvref import load_csv
from flightrl.manoeuvres.hq import Vertical
from flightrl.manoeuvres.params import Manoeuvre, format_value, parse_args
from flightrl.manoeuvres.paths import (
    BarrelRoll,
    Circle,
    FigureEight,
    Helix,
    MattyFlip,
    NoseInFunnel,
    PowerLoop,
    TailInFunnel,
)
from flightrl.manoeuvres.randomized import RandomCurve, RandomReferences
from flightrl.manoeuvres.sequence import Airshow, load_program
from flightrl.manoeuvres.setpoints import Hover, Step

MANOEUVRES: dict[str, type[Manoeuvre]] = {
    cls.name: cls
    for cls in (
        Hover,
        Step,
        Circle,
        FigureEight,
        Helix,
        PowerLoop,
        BarrelRoll,
        MattyFlip,
        Flip,
        Roll,
        NoseInFunnel,
        TailInFunnel,
        Pirouette,
        InvertedHover,
        TicToc,
        Loop,
        Hurricane,
        Autorotation,
        Airshow,
        Vertical,
        RandomCurve,
        RandomReferences,
    )
}
Airshow.library = MANOEUVRES


def parse_spec(spec: str) -> tuple[type[Manoeuvre], dict[str, str]]:
    """Split `name:key=value,...` into the manoeuvre class and raw string arguments."""
    text = spec.strip()
    name, _, arg_text = text.partition(":")
    key = name.strip().lower().replace("_", "-")
    if key not in MANOEUVRES:
        close = difflib.get_close_matches(key, MANOEUVRES, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(
            f"unknown manoeuvre {name.strip()!r} in spec {spec!r}{hint}; valid names: "
            f"{', '.join(MANOEUVRES)} (or a path ending in .csv)"
        )
    cls = MANOEUVRES[key]
    return cls, parse_args(cls, arg_text, spec)


def make(spec: str | os.PathLike | Reference) -> Reference:
    """A `Reference` from a spec string, a .csv or .toml path, or an existing Reference
    (returned as is)."""
    if isinstance(spec, Reference):
        return spec
    text = os.fspath(spec) if isinstance(spec, os.PathLike) else spec
    if isinstance(text, str) and text.strip().lower().endswith(".toml"):
        return load_program(text.strip())
    if isinstance(spec, os.PathLike) or str(spec).strip().lower().endswith(".csv"):
        return load_csv(os.fspath(spec) if isinstance(spec, os.PathLike) else str(spec).strip())
    if not isinstance(spec, str):
        raise ValueError(f"manoeuvre spec must be a string, path or Reference, got {spec!r}")
    cls, args = parse_spec(spec)
    return cls(**args)


def describe() -> str:
    """Readable listing of every manoeuvre, its summary and its parameters (defaults, units)."""
    lines = ["Manoeuvres (spec: name:key=value,...  or a path to a .csv trajectory):", ""]
    for name, cls in MANOEUVRES.items():
        lines.append(f"{name:<16} {cls.summary()}")
        for key, p in cls.params().items():
            default = f"{format_value(p.default)} {p.unit}".strip()
            lines.append(f"    {key:<14} = {default:<12} {p.help}; {p.range_text()}")
        lines.append("")
    lines.append(
        "csv              A trajectory file: t,x,y,z [,yaw] [,qw,qx,qy,qz] [,vx,vy,vz] [,p,q,r]"
    )
    lines.append("toml             An airshow file: gap = S and [[piece]] tables (name = ..., "
                 "parameters)")
    return "\n".join(lines)
