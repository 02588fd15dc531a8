"""Declared manoeuvre parameters: defaults, units, validation and the reproducible spec string.

A manoeuvre is a dataclass whose fields are made with `param(...)`; `Manoeuvre.__post_init__`
coerces and checks every value, then calls `_setup()`. Example:

    @dataclass
    class Circle(Manoeuvre):
        name: ClassVar[str] = "circle"
        radius: float = param(2.0, "m", "circle radius", low=0.0, strict=True)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from flightrl.manoeuvres.base import Reference

Value = float | int | str
PROBE_POINTS = 33  # times at which a new manoeuvre is sampled once, as a check


@dataclass(frozen=True)
class Param:
    """One parameter: default (its type is the parameter's type), unit, help and valid range."""

    default: Value
    unit: str
    help: str
    low: float | None = None
    high: float | None = None
    strict: bool = False  # True: the bounds themselves are excluded
    choices: tuple[str, ...] = ()

    @property
    def kind(self) -> type:
        return type(self.default)

    def range_text(self) -> str:
        """Human-readable valid values, e.g. 'a number > 0' or 'one of fixed, tangent'."""
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.kind is str:
            return "a text"
        kind = "an integer" if self.kind is int else "a number"
        low = None if self.low is None else format_value(self.low)
        high = None if self.high is None else format_value(self.high)
        if low is not None and high is not None:
            lo, hi = ("(", ")") if self.strict else ("[", "]")
            return f"{kind} in {lo}{low}, {high}{hi}"
        if low is not None:
            return f"{kind} {'>' if self.strict else '>='} {low}"
        if high is not None:
            return f"{kind} {'<' if self.strict else '<='} {high}"
        return kind

    def coerce(self, owner: str, name: str, value: Any) -> Value:
        """Convert `value` (a spec string or a Python value) to this parameter's type, or raise."""
        where = f"{owner}: {name}={value!r}"
        if self.kind is str and not self.choices:  # free text, checked by the manoeuvre
            text = str(value).strip()
            if not text:
                raise ValueError(f"{where} is empty; expected {self.range_text()}")
            return text
        if self.kind is str:
            text = str(value).strip().lower()
            if text not in self.choices:
                raise ValueError(f"{where} is not valid; valid choices: {', '.join(self.choices)}")
            return text
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{where} is not a number; expected {self.range_text()}") from None
        if not math.isfinite(number):
            raise ValueError(f"{where} is not finite; expected {self.range_text()}")
        if self.kind is int:
            if not number.is_integer():
                raise ValueError(f"{where} is not an integer; expected {self.range_text()}")
            number = int(number)
        too_low = self.low is not None and (
            number <= self.low if self.strict else number < self.low
        )
        too_high = self.high is not None and (
            number >= self.high if self.strict else number > self.high
        )
        if too_low or too_high:
            raise ValueError(f"{where} is out of range; expected {self.range_text()}")
        return number


def param(default: Value, unit: str, help: str, **limits: Any) -> Any:
    """A dataclass field carrying a `Param` (keyword limits: low, high, strict, choices)."""
    return dataclasses.field(
        default=default, metadata={"param": Param(default, unit, help, **limits)}
    )


def format_value(value: Value) -> str:
    """Shortest text that parses back to exactly `value` (2.0 -> '2', 0.1 -> '0.1')."""
    if isinstance(value, str):
        return value
    if isinstance(value, int):
        return str(value)
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


class Manoeuvre(Reference):
    """A parametric `Reference` declared as a dataclass of `param` fields.

    Subclasses set `name` and implement `_setup()` (derive the duration and anything cached) and
    `_sample(t)`.
    """

    name: ClassVar[str] = "manoeuvre"

    def __post_init__(self) -> None:
        for key, spec in self.params().items():
            setattr(self, key, spec.coerce(self.name, key, getattr(self, key)))
        # Parameters each within their range can still combine into a reference that overflows
        # (a 1e308 m circle) or divides by ~0 (a 1e-300 s flip): check that the set-up and a
        # probe of the reference compute without a floating-point error, before anything uses it.
        try:
            with np.errstate(over="raise", invalid="raise", divide="raise"):
                self._setup()
                if not math.isfinite(self.duration):
                    raise FloatingPointError(f"its duration is {self.duration} s")
                probe = self.sample(np.linspace(0.0, self.duration, PROBE_POINTS))
        except (FloatingPointError, OverflowError, ZeroDivisionError) as e:
            raise ValueError(f"{self.spec}: these parameters give no finite reference ({e})") from None
        if not all(np.all(np.isfinite(a)) for a in (probe.pos, probe.vel, probe.quat, probe.rates)):
            raise ValueError(f"{self.spec}: these parameters give no finite reference")

    def _setup(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    @classmethod
    def params(cls) -> dict[str, Param]:
        """The declared parameters, in declaration order."""
        return {
            f.name: f.metadata["param"] for f in dataclasses.fields(cls) if "param" in f.metadata
        }

    @classmethod
    def summary(cls) -> str:
        """First line of the class docstring."""
        return (cls.__doc__ or "").strip().splitlines()[0]

    @property
    def spec(self) -> str:
        """Full spec string; `make(ref.spec)` rebuilds an equal manoeuvre."""
        args = ",".join(f"{k}={format_value(getattr(self, k))}" for k in self.params())
        return f"{self.name}:{args}" if args else self.name


def parse_args(cls: type[Manoeuvre], arg_text: str, spec: str) -> dict[str, str]:
    """The raw `key=value,...` arguments of `spec` for manoeuvre `cls`, checked against its
    parameters (unknown or repeated keys raise ValueError naming them)."""
    valid = cls.params()
    args: dict[str, str] = {}
    for item in filter(None, (part.strip() for part in arg_text.split(","))):
        k, eq, v = item.partition("=")
        k, v = k.strip().lower(), v.strip()
        if not eq or not k or not v:
            raise ValueError(f"{cls.name}: bad argument {item!r} in spec {spec!r}; expected key=value")
        if k not in valid:
            raise ValueError(f"{cls.name} has no parameter {k!r}; valid parameters: {param_list(cls)}")
        if k in args:
            raise ValueError(f"{cls.name}: parameter {k!r} given twice in spec {spec!r}")
        args[k] = v
    return args


def from_spec(cls: type[Manoeuvre], spec: str) -> Manoeuvre:
    """`cls` built from a spec `name:key=value,...` whose name is `cls.name`."""
    return cls(**parse_args(cls, spec.partition(":")[2], spec))


def param_list(cls: type[Manoeuvre]) -> str:
    """'radius=2 m, speed=2 m/s, ...': the parameters of a manoeuvre with defaults and units."""
    items = []
    for key, p in cls.params().items():
        unit = f" {p.unit}" if p.unit else ""
        items.append(f"{key}={format_value(p.default)}{unit}")
    return ", ".join(items) if items else "(none)"
