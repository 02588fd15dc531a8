"""The airshow: manoeuvres flown one after another, with hover transitions between them.

Spec: `airshow:program=PIECE+PIECE+...,gap=1`, each PIECE a manoeuvre spec whose parameters are
separated by `;` instead of `,` (e.g. `airshow:program=flip:flip_time=1+loop:speed=8;radius=5`),
or a TOML file (`make("show.toml")`) with an optional top-level `gap` (s) and one `[[piece]]`
table per piece: its `name` and its parameters. Each piece starts where the one before ended
(positions are offset by its end point) after `gap` s of hover there; the events of each
piece (e.g. an engine cut) move with it. An autorotation ends on the ground, so it may only be
the last piece.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import tomllib

from flightrl.manoeuvres.base import Reference, RefSample
from flightrl.manoeuvres.params import Manoeuvre, format_value, param, parse_args

MAX_PIECES = 100
DEFAULT_PROGRAM = "flip+roll+tic-toc+loop+tail-in-funnel+inverted-hover"


def _pieces(program: str) -> list[Manoeuvre]:
    """The manoeuvres of a program text `PIECE+PIECE+...` (parameters separated by `;`)."""
    texts = [p.strip() for p in program.split("+")]
    if not 1 <= len(texts) <= MAX_PIECES or not all(texts):
        raise ValueError(f"airshow: program={program!r} must be 1 to {MAX_PIECES} manoeuvre "
                         "specs joined by '+', e.g. flip+roll:flip_time=1+loop")
    out = []
    for k, text in enumerate(texts):
        spec = text.replace(";", ",")
        name, _, arg_text = spec.partition(":")
        cls = Airshow.library.get(name.strip().lower().replace("_", "-"))
        if cls is None or cls is Airshow or hasattr(cls, "draw"):
            valid = [n for n, c in Airshow.library.items() if c is not Airshow
                     and not hasattr(c, "draw")]
            raise ValueError(f"airshow: piece {k + 1} ({text!r}) is not a single manoeuvre; "
                             f"valid pieces: {', '.join(valid)}")
        ref = cls(**parse_args(cls, arg_text, spec))
        if ref.name == "autorotation" and k != len(texts) - 1:
            raise ValueError(f"airshow: piece {k + 1} is an autorotation, which ends on the "
                             "ground: it may only be the last piece")
        out.append(ref)
    return out


def _piece_text(ref: Manoeuvre) -> str:
    return ref.spec.replace(",", ";")


@dataclass
class Airshow(Manoeuvre):
    """Airshow: manoeuvres in sequence (program=a+b+..., parameters split by ;), hover between."""

    name: ClassVar[str] = "airshow"
    program: str = param(DEFAULT_PROGRAM, "",
                         "pieces joined by +, each a spec with its parameters split by ;")
    gap: float = param(1.0, "s", "hover between pieces", low=0.0)
    # name -> class of every manoeuvre a piece may name (filled by `flightrl.manoeuvres.registry`)
    library: ClassVar[dict[str, type[Manoeuvre]]] = {}

    def _setup(self) -> None:
        self.pieces = _pieces(self.program)
        self.program = "+".join(_piece_text(p) for p in self.pieces)  # canonical: spec round-trips
        starts, offsets, t, end = [], [], 0.0, np.zeros(3)
        for p in self.pieces:
            starts.append(t)
            offsets.append(end.copy())
            end = end + p.sample(p.duration).pos[0]
            t += p.duration + self.gap
        self.starts, self.offsets = np.array(starts), np.array(offsets)
        self.duration = float(t - self.gap)

    def piece_at(self, t: float) -> int:
        """Index of the piece flown (or the hover after it) at time t, s."""
        return int(np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0,
                           len(self.pieces) - 1))

    def _sample(self, t: np.ndarray) -> RefSample:
        idx = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.pieces) - 1)
        n = len(t)
        out = {k: np.zeros((n, w)) for k, w in
               (("pos", 3), ("vel", 3), ("acc", 3), ("quat", 4), ("rates", 3))}
        yaw = np.zeros(n)
        for k in np.unique(idx):
            m = idx == k
            s = self.pieces[k].sample(t[m] - self.starts[k])
            for key in out:
                out[key][m] = getattr(s, key)
            out["pos"][m] += self.offsets[k]
            yaw[m] = s.yaw
        return RefSample(t, out["pos"], out["vel"], out["acc"], out["quat"], out["rates"], yaw)

    def phases(self) -> list[tuple[float, str]]:
        """Each piece's start and its own phases, on the show's clock."""
        out = []
        for k, (p, t0) in enumerate(zip(self.pieces, self.starts, strict=True)):
            out.append((float(t0), f"piece {k + 1} of {len(self.pieces)}: {p.name}"))
            out += [(float(t0) + t, text) for t, text in p.phases()]
        return sorted(out, key=lambda e: e[0])

    def events(self) -> list[tuple[float, str, float]]:
        """The pieces' events, on the show's clock."""
        return [(float(t0) + t, prop, v) for p, t0 in zip(self.pieces, self.starts, strict=True)
                for t, prop, v in p.events()]


def load_program(path: str | os.PathLike) -> Reference:
    """An `Airshow` from a TOML file: optional `gap` (s) and `[[piece]]` tables, each with its
    `name` and parameters. Unknown top-level keys and pieces without a name are errors."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"airshow file {path!r} does not exist")
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a valid TOML file ({e})") from None
    bad = sorted(set(data) - {"gap", "piece"})
    if bad:
        raise ValueError(f"{path}: unknown key(s) {bad}; valid: gap, piece")
    pieces = data.get("piece")
    if not isinstance(pieces, list) or not pieces:
        raise ValueError(f"{path}: needs at least one [[piece]] table with a name")
    texts = []
    for k, piece in enumerate(pieces):
        if not isinstance(piece, dict) or not isinstance(piece.get("name"), str):
            raise ValueError(f"{path}: [[piece]] {k + 1} needs name = \"MANOEUVRE\"")
        args = [f"{key}={format_value(v) if isinstance(v, int | float) else v}"
                for key, v in piece.items() if key != "name"]
        texts.append(piece["name"] + (":" + ";".join(args) if args else ""))
    gap = data.get("gap", Airshow.params()["gap"].default)
    try:
        return Airshow(program="+".join(texts), gap=gap)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
