"""Manoeuvre references: the parametric library, spec strings and CSV trajectories.

from flightrl.manoeuvres import make
ref = make("figure-eight:amplitude=2,period=8")   # or make("path/to/traj.csv")
s = ref.sample(np.linspace(0, ref.duration, 500))  # RefSample of (N, ...) arrays
"""

from flightrl.manoeuvres.aerobatics import Hurricane, Loop, TicToc
from flightrl.manoeuvres.attitude import Flip, InvertedHover, Pirouette, Roll
from flightrl.manoeuvres.autorotation import Autorotation
from flightrl.manoeuvres.base import Reference, RefSample
from flightrl.manoeuvres.csvref import CsvReference, load_csv, save_csv
from flightrl.manoeuvres.flatness import flat_attitude
from flightrl.manoeuvres.params import Manoeuvre, Param
from flightrl.manoeuvres.paths import (
    BarrelRoll,
    Circle,
    FigureEight,
    Helix,
    MattyFlip,
    NoseInFunnel,
    PathManoeuvre,
    PowerLoop,
    TailInFunnel,
)
from flightrl.manoeuvres.randomized import RandomCurve, RandomReferences, ReferenceDistribution
from flightrl.manoeuvres.registry import MANOEUVRES, describe, make, parse_spec
from flightrl.manoeuvres.sequence import Airshow, load_program
from flightrl.manoeuvres.setpoints import Hover, Step

__all__ = [
    "MANOEUVRES",
    "Airshow",
    "Autorotation",
    "BarrelRoll",
    "Circle",
    "CsvReference",
    "FigureEight",
    "Flip",
    "Helix",
    "Hover",
    "Hurricane",
    "InvertedHover",
    "Loop",
    "Manoeuvre",
    "MattyFlip",
    "NoseInFunnel",
    "Param",
    "PathManoeuvre",
    "Pirouette",
    "PowerLoop",
    "RandomCurve",
    "RandomReferences",
    "RefSample",
    "Reference",
    "ReferenceDistribution",
    "Roll",
    "Step",
    "TailInFunnel",
    "TicToc",
    "describe",
    "flat_attitude",
    "load_csv",
    "load_program",
    "make",
    "parse_spec",
    "save_csv",
]
