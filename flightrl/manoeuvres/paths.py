"""Position-defined manoeuvres: circle, helix, figure-eight, funnels and the vertical loops.

Each is a curve c(phase) flown along a `PhaseProfile` (hold, min-jerk speed ramp in, cruise,
ramp out, hold), so position, velocity, acceleration and jerk are analytic and the manoeuvre
starts and ends at hover. Attitude and body rates come from differential flatness.
All paths start at the origin; circles run counter-clockwise seen from above.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from flightrl.manoeuvres.base import RefSample, inverted_crossings, wrap_angle
from flightrl.manoeuvres.flatness import G, flat_attitude
from flightrl.manoeuvres.params import Manoeuvre, param
from flightrl.manoeuvres.profiles import PhaseProfile

Curve = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # c, dc/dphi, d2c, d3c; (N, 3)
YAW_MODES = ("fixed", "tangent", "centre", "outward")


class PathManoeuvre(Manoeuvre):
    """A curve c(phase) flown with min-jerk ramps of the phase rate; attitude from flatness.

    Subclasses give `_plan()` -> (total phase, cruise phase rate), `_curve(phase)`, and
    optionally `yaw_gain` (yaw = yaw_gain * phase, rad per unit phase). They must declare
    `ramp` and `hold` parameters (s). `yaw_convention` (see `flatness.flat_attitude`) is "zyx"
    unless that comes close to its singularity on this path and "zxy" keeps a larger margin.
    """

    yaw_convention: str = "zyx"
    lap_word: ClassVar[str] = "lap"  # what one 2 pi of phase is called in `phases`
    ramp: float
    hold: float

    def _plan(self) -> tuple[float, float]:  # pragma: no cover - abstract
        raise NotImplementedError

    def _curve(self, phase: np.ndarray) -> Curve:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def yaw_gain(self) -> float:
        return 0.0

    def _setup(self) -> None:
        total, rate = self._plan()
        self._profile = PhaseProfile(total, rate, self.ramp, start=self.hold)
        self.duration = self._profile.end + self.hold
        self.yaw_convention = self._pick_yaw_convention()

    def _pick_yaw_convention(self) -> str:
        """'zyx' unless |y_c x z_b| drops below 0.5 on the path and 'zxy' does better."""
        ph, d1, d2, _ = (x[:, None] for x in self._profile(np.linspace(0, self.duration, 2001)))
        _, c1, c2, _ = self._curve(ph[:, 0])
        f = c2 * d1**2 + c1 * d2 + np.array([0.0, 0.0, G])
        zb = f / np.maximum(np.linalg.norm(f, axis=-1, keepdims=True), 1e-9)
        yaw = self.yaw_gain * ph[:, 0]
        xc = np.stack([np.cos(yaw), np.sin(yaw), 0.0 * yaw], axis=-1)
        yc = np.stack([-np.sin(yaw), np.cos(yaw), 0.0 * yaw], axis=-1)
        margin_zyx = np.linalg.norm(np.cross(yc, zb), axis=-1).min()
        margin_zxy = np.linalg.norm(np.cross(zb, xc), axis=-1).min()
        return "zyx" if margin_zyx >= 0.5 or margin_zyx >= margin_zxy else "zxy"

    def _sample(self, t: np.ndarray) -> RefSample:
        ph, d1, d2, d3 = (x[:, None] for x in self._profile(t))
        c0, c1, c2, c3 = self._curve(ph[:, 0])
        vel = c1 * d1
        acc = c2 * d1**2 + c1 * d2
        jerk = c3 * d1**3 + 3.0 * c2 * d1 * d2 + c1 * d3
        yaw = self.yaw_gain * ph[:, 0]
        quat, rates = flat_attitude(acc, jerk, yaw, self.yaw_gain * d1[:, 0], self.yaw_convention)
        return RefSample(t, c0, vel, acc, quat, rates, wrap_angle(yaw))

    def phases(self) -> list[tuple[float, str]]:
        """Start and end of the motion, each completed lap (2 pi of phase) and each time the
        reference is upside down."""
        prof = self._profile
        t = np.linspace(prof.start, prof.end, 4001)
        phase = prof(t)[0]
        laps = int(np.floor(prof.total / (2.0 * np.pi) + 1e-9))
        word = self.lap_word
        n = prof.total / (2.0 * np.pi)
        out = [(prof.start, f"{self.name} starts ({n:g} {word}{'' if n == 1 else 's'})")]
        for k in range(1, laps + 1):
            tk = float(np.interp(2.0 * np.pi * k, phase, t))
            if tk < prof.end - 1e-6:
                out.append((tk, f"{word} {k} of {laps} done"))
        out += [(tc, f"{self.name}: {'upside down' if down else 'upright again'}")
                for tc, down in inverted_crossings(self, prof.start, prof.end)]
        out.append((prof.end, f"{self.name} ends"))
        return sorted(out, key=lambda e: e[0])


def _stack(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1).astype(float)


def horizontal_circle(phase: np.ndarray, radius: float, centre_heading: float) -> Curve:
    """Counter-clockwise circle through the origin; the centre lies at `centre_heading` (rad).

    phase is the angle travelled (rad); at phase 0 the path heads centre_heading - pi/2.
    """
    a = centre_heading + phase
    c, s, z = np.cos(a), np.sin(a), np.zeros_like(a)
    r = radius
    return (
        _stack(r * (np.cos(centre_heading) - c), r * (np.sin(centre_heading) - s), z),
        _stack(r * s, -r * c, z),
        _stack(r * c, r * s, z),
        _stack(-r * s, r * c, z),
    )


def _centre_heading(yaw_mode: str) -> float:
    """Where the centre lies so that every yaw mode starts at heading 0 (east)."""
    return {"fixed": np.pi / 2, "tangent": np.pi / 2, "centre": 0.0, "outward": np.pi}[yaw_mode]


class _CirclePath(PathManoeuvre):
    """Shared circle geometry; subclasses give `yaw_mode` and radius/speed/laps parameters."""

    yaw_mode: ClassVar[str] = "fixed"
    radius: float
    speed: float
    laps: float

    @property
    def yaw_gain(self) -> float:
        return 0.0 if self.yaw_mode == "fixed" else 1.0

    def _plan(self) -> tuple[float, float]:
        return 2.0 * np.pi * self.laps, self.speed / self.radius

    def _curve(self, phase: np.ndarray) -> Curve:
        return horizontal_circle(phase, self.radius, _centre_heading(self.yaw_mode))


@dataclass
class Circle(_CirclePath):
    """Horizontal circle at constant speed, counter-clockwise, starting at heading 0.

    yaw: fixed (heading 0, centre north), tangent (nose along the path, centre north), centre
    (nose at the centre, centre east) or outward (tail at the centre, centre west).
    """

    name: ClassVar[str] = "circle"
    radius: float = param(2.0, "m", "circle radius", low=0.0, strict=True)
    speed: float = param(2.0, "m/s", "cruise path speed", low=0.0, strict=True)
    laps: float = param(3.0, "", "number of laps", low=0.0, strict=True)
    yaw: str = param("fixed", "", "heading mode", choices=YAW_MODES)
    ramp: float = param(2.0, "s", "speed ramp time at each end", low=0.0, strict=True)
    hold: float = param(1.0, "s", "hover before and after", low=0.0)

    @property
    def yaw_mode(self) -> str:  # type: ignore[override]
        return self.yaw


@dataclass
class NoseInFunnel(_CirclePath):
    """Helicopter nose-in funnel: circle, nose at the centre, pitch ~ atan(v^2/(r g))."""

    name: ClassVar[str] = "nose-in-funnel"
    yaw_mode: ClassVar[str] = "centre"
    radius: float = param(5.0, "m", "circle radius", low=0.0, strict=True)
    speed: float = param(5.3, "m/s", "cruise path speed", low=0.0, strict=True)
    laps: float = param(4.0, "", "number of laps", low=0.0, strict=True)
    ramp: float = param(2.0, "s", "speed ramp time at each end", low=0.0, strict=True)
    hold: float = param(1.0, "s", "hover before and after", low=0.0)


@dataclass
class TailInFunnel(NoseInFunnel):
    """Helicopter tail-in funnel: circle, tail at the centre, pitch ~ atan(v^2/(r g))."""

    name: ClassVar[str] = "tail-in-funnel"
    yaw_mode: ClassVar[str] = "outward"


@dataclass
class Helix(PathManoeuvre):
    """Climbing circle (helix), counter-clockwise, starting at heading 0."""

    name: ClassVar[str] = "helix"
    lap_word: ClassVar[str] = "turn"
    radius: float = param(2.0, "m", "radius", low=0.0, strict=True)
    period: float = param(8.0, "s", "time per lap at cruise", low=0.0, strict=True)
    climb: float = param(0.5, "m/s", "climb rate at cruise (negative descends)")
    turns: float = param(3.0, "", "number of turns", low=0.0, strict=True)
    yaw: str = param("fixed", "", "heading mode", choices=YAW_MODES)
    ramp: float = param(2.0, "s", "speed ramp time at each end", low=0.0, strict=True)
    hold: float = param(1.0, "s", "hover before and after", low=0.0)

    @property
    def yaw_gain(self) -> float:
        return 0.0 if self.yaw == "fixed" else 1.0

    def _plan(self) -> tuple[float, float]:
        return 2.0 * np.pi * self.turns, 2.0 * np.pi / self.period

    def _curve(self, phase: np.ndarray) -> Curve:
        c0, c1, c2, c3 = horizontal_circle(phase, self.radius, _centre_heading(self.yaw))
        rise = self.climb * self.period / (2.0 * np.pi)  # m per rad
        c0[:, 2] = rise * phase
        c1[:, 2] = rise
        return c0, c1, c2, c3


@dataclass
class FigureEight(PathManoeuvre):
    """Gerono figure-eight x = A (cos th - 1), y = (A/2) sin 2th from the origin, yaw 0."""

    name: ClassVar[str] = "figure-eight"
    amplitude: float = param(2.0, "m", "half-width A along x", low=0.0, strict=True)
    period: float = param(12.0, "s", "time per lap at cruise", low=0.0, strict=True)
    laps: float = param(1.0, "", "number of laps", low=0.0, strict=True)
    ramp: float = param(2.0, "s", "speed ramp time at each end", low=0.0, strict=True)
    hold: float = param(1.0, "s", "hover before and after", low=0.0)

    def _plan(self) -> tuple[float, float]:
        return 2.0 * np.pi * self.laps, 2.0 * np.pi / self.period

    def _curve(self, phase: np.ndarray) -> Curve:
        a, c, s = self.amplitude, np.cos(phase), np.sin(phase)
        c2, s2, z = np.cos(2 * phase), np.sin(2 * phase), np.zeros_like(phase)
        return (
            _stack(a * (c - 1.0), 0.5 * a * s2, z),
            _stack(-a * s, a * c2, z),
            _stack(-a * c, -2.0 * a * s2, z),
            _stack(a * s, -4.0 * a * c2, z),
        )


@dataclass
class PowerLoop(PathManoeuvre):
    """Vertical loop in the x-z plane: forward, up and over (inverted at the top)."""

    name: ClassVar[str] = "power-loop"
    lap_word: ClassVar[str] = "loop"
    radius: float = param(1.5, "m", "loop radius", low=0.0, strict=True)
    speed: float = param(4.5, "m/s", "cruise path speed", low=0.0, strict=True)
    loops: int = param(1, "", "number of loops", low=1)
    ramp: float = param(1.0, "s", "speed ramp time at each end", low=0.0, strict=True)
    hold: float = param(1.0, "s", "hover before and after", low=0.0)

    @property
    def drift_speed(self) -> float:
        return 0.0

    def _plan(self) -> tuple[float, float]:
        return 2.0 * np.pi * self.loops, self.speed / self.radius

    def _curve(self, phase: np.ndarray) -> Curve:
        r, c, s = self.radius, np.cos(phase), np.sin(phase)
        drift = self.drift_speed * self.radius / self.speed  # m per rad of loop phase
        z = np.zeros_like(phase)
        return (
            _stack(r * s, drift * phase, r * (1.0 - c)),
            _stack(r * c, drift, r * s),
            _stack(-r * s, z, r * c),
            _stack(-r * c, z, -r * s),
        )


@dataclass
class BarrelRoll(PowerLoop):
    """Power loop plus a steady lateral (north, +y) drift."""

    name: ClassVar[str] = "barrel-roll"
    drift: float = param(0.5, "m/s", "lateral drift speed at cruise")

    @property
    def drift_speed(self) -> float:
        return self.drift


@dataclass
class MattyFlip(PowerLoop):
    """Power loop with a yaw ramp 0 -> pi at the top -> 2 pi at the bottom, each loop."""

    name: ClassVar[str] = "matty-flip"

    @property
    def yaw_gain(self) -> float:
        return 1.0
