"""Randomised references for training a general tracking policy.

- `RandomCurve` ("random-curve"): one smooth random path picked by `seed`: a sum of sines per
  axis, windowed so it starts and ends in hover at the start point, scaled to stay within
  peak speed, acceleration and extent limits. Attitude and rates follow from flatness.
- `RandomReferences` ("random"): a *distribution* of references. `draw(rng)` gives a new
  concrete reference: a random curve or a library manoeuvre (hover, step, circle,
  figure-eight, helix, power loop, barrel roll) with random parameters. `FlightEnv` draws a
  new one at every reset, from its own `np_random`, so seeded episodes stay reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from flightrl.manoeuvres.base import Reference, RefSample, wrap_angle
from flightrl.manoeuvres.flatness import flat_attitude
from flightrl.manoeuvres.params import Manoeuvre, from_spec, param
from flightrl.manoeuvres.paths import BarrelRoll, Circle, FigureEight, Helix, PowerLoop
from flightrl.manoeuvres.profiles import PhaseProfile, blend_there_and_back
from flightrl.manoeuvres.setpoints import Hover, Step

N_SINES = 3  # sines per axis
_GRID_HZ = 50.0  # grid on which the peak speed / acceleration / extent are measured


@dataclass
class RandomCurve(Manoeuvre):
    """Random smooth path (sum of sines, from and back to hover at the start); `seed` picks it."""

    name: ClassVar[str] = "random-curve"
    seed: int = param(0, "", "which curve", low=0)
    duration: float = param(20.0, "s", "length, including the ramps", low=0.0, strict=True)
    speed: float = param(3.0, "m/s", "peak speed", low=0.0)
    accel: float = param(8.0, "m/s^2", "peak acceleration", low=0.0)
    extent: float = param(3.0, "m", "peak horizontal distance from the start", low=0.0)
    down: float = param(1.0, "m", "deepest descent below the start", low=0.0)
    up: float = param(2.0, "m", "highest climb above the start", low=0.0)
    yaw_rate: float = param(0.5, "rad/s", "peak yaw rate (0 = heading held at 0)", low=0.0)
    min_period: float = param(3.0, "s", "shortest sine period", low=0.0, strict=True)
    max_period: float = param(15.0, "s", "longest sine period", low=0.0, strict=True)
    ramp: float = param(2.0, "s", "blend from and back to hover", low=0.0, strict=True)
    spin: float = param(0.0, "rad/s", "cruise rate of a steady heading turn on top (sign: "
                        "counter-clockwise +; 0 = none)", low=-3.0, high=3.0)

    def _setup(self) -> None:
        if self.duration < 2.0 * self.ramp:
            raise ValueError(f"random-curve: duration={self.duration:g} must be at least twice "
                             f"the ramp ({self.ramp:g} s)")
        if self.max_period < self.min_period:
            raise ValueError("random-curve: max_period must be >= min_period")
        rng = np.random.default_rng(self.seed)
        # (4 channels: x, y, z, yaw) x N_SINES angular frequencies, phases and amplitudes.
        self._w = 2.0 * np.pi / rng.uniform(self.min_period, self.max_period, (4, N_SINES))
        self._phi = rng.uniform(0.0, 2.0 * np.pi, (4, N_SINES))
        self._amp = rng.normal(size=(4, N_SINES)) / self._w  # 1/w: every sine similar in speed
        self._scale = np.ones(4)
        g = self._raw(np.arange(0.0, self.duration, 1.0 / _GRID_HZ))
        p, v, a = g[0][:, :3], g[1][:, :3], g[2][:, :3]
        horiz = np.linalg.norm(p[:, :2], axis=1).max()
        limits = [self.speed / max(np.linalg.norm(v, axis=1).max(), 1e-9),
                  self.accel / max(np.linalg.norm(a, axis=1).max(), 1e-9)]
        common = min(limits)
        sx = min(common, self.extent / max(horiz, 1e-9))
        z_lo, z_hi = -p[:, 2].min(), p[:, 2].max()
        sz = min(common, self.down / max(z_lo, 1e-9), self.up / max(z_hi, 1e-9))
        yaw_rate_peak = np.abs(g[1][:, 3]).max()
        self._scale = np.array([sx, sx, sz, self.yaw_rate / max(yaw_rate_peak, 1e-9)])
        # The spin: a heading that keeps turning at `spin` rad/s, with min-jerk rate ramps,
        # from half a ramp in to half a ramp before the end.
        self._spin = None
        if self.spin != 0.0:
            turning = self.duration - 2.0 * self.ramp
            self._spin = PhaseProfile(abs(self.spin) * turning, abs(self.spin), self.ramp,
                                      start=self.ramp / 2)

    def _raw(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """(value, d/dt, d2/dt2, d3/dt3) of the 4 windowed, scaled channels, each (N, 4)."""
        arg = t[:, None, None] * self._w + self._phi  # (N, 4, K)
        s, c = np.sin(arg), np.cos(arg)
        a, w = self._amp, self._w
        u0 = (a * np.sin(self._phi)).sum(-1)  # start value, subtracted so u(0) = 0
        u = [(a * s).sum(-1) - u0, (a * w * c).sum(-1), -(a * w**2 * s).sum(-1),
             -(a * w**3 * c).sum(-1)]
        # Window: 0 -> 1 over the first `ramp` s, back to 0 over the last.
        h = [x[:, None] for x in blend_there_and_back(t, 0.0, self.duration - self.ramp, self.ramp)]
        out = (h[0] * u[0],
               h[1] * u[0] + h[0] * u[1],
               h[2] * u[0] + 2 * h[1] * u[1] + h[0] * u[2],
               h[3] * u[0] + 3 * h[2] * u[1] + 3 * h[1] * u[2] + h[0] * u[3])
        return tuple(x * self._scale for x in out)

    def _sample(self, t: np.ndarray) -> RefSample:
        p, v, a, j = self._raw(t)
        yaw, yaw_rate = p[:, 3], v[:, 3]
        if self._spin is not None:
            phase, phase_rate, _, _ = self._spin(t)
            sense = math.copysign(1.0, self.spin)
            yaw, yaw_rate = yaw + sense * phase, yaw_rate + sense * phase_rate
        quat, rates = flat_attitude(a[:, :3], j[:, :3], yaw, yaw_rate)
        return RefSample(t, p[:, :3], v[:, :3], a[:, :3], quat, rates, wrap_angle(yaw))


class ReferenceDistribution:
    """A source of references: `draw(rng)` returns a new concrete `Reference`."""

    def draw(self, rng: np.random.Generator) -> Reference:  # pragma: no cover - abstract
        raise NotImplementedError


def _u(rng: np.random.Generator, low: float, high: float) -> float:
    return float(rng.uniform(low, high))


@dataclass
class RandomReferences(Manoeuvre, ReferenceDistribution):
    """A new random reference every episode: random curves (`curves` of them) and the library."""

    name: ClassVar[str] = "random"
    duration: float = param(20.0, "s", "episode length the references are made for", low=4.0)
    curves: float = param(0.4, "", "fraction of random curves (the rest: library)", low=0.0,
                          high=1.0)
    speed: float = param(4.0, "m/s", "peak speed of curves and circles", low=0.0, strict=True)
    accel: float = param(10.0, "m/s^2", "peak acceleration of the random curves", low=0.0,
                         strict=True)
    loops: float = param(0.15, "", "fraction of power loops and barrel rolls in the library",
                         low=0.0, high=1.0)
    seed: int = param(0, "", "seed of the reference that `sample` gives before any draw", low=0)
    yaw_rate: float = param(1.0, "rad/s", "highest peak yaw rate of the random curves' heading "
                            "oscillation", low=0.0, high=3.0)
    spin: float = param(0.0, "rad/s", "highest rate of a steady heading turn (pirouette) on the "
                        "random curves; 0 = none", low=0.0, high=3.0)
    spins: float = param(0.5, "", "fraction of the random curves that spin (with spin > 0)",
                         low=0.0, high=1.0)

    def _setup(self) -> None:
        self._current = self.draw(np.random.default_rng(self.seed))

    def _sample(self, t: np.ndarray) -> RefSample:
        return self._current.sample(t)

    def draw(self, rng: np.random.Generator) -> Reference:
        """One concrete reference (its `spec` rebuilds it); an episode of `duration` s ends
        the longer ones (circles, helices) part-way."""
        T = self.duration
        if rng.uniform() < self.curves:
            spec = (f"random-curve:seed={rng.integers(2**31)},duration={T:g},"
                    f"speed={_u(rng, 0.5, self.speed):.3f},accel={_u(rng, 2.0, self.accel):.3f},"
                    f"extent={_u(rng, 0.5, 4.0):.3f},yaw_rate={_u(rng, 0.0, self.yaw_rate):.3f},"
                    f"ramp={min(2.0, T / 4):g}")
            if self.spin > 0 and rng.uniform() < self.spins:  # no draw without spin: same stream
                spin = _u(rng, 0.3, max(self.spin, 0.3)) * (1.0 if rng.uniform() < 0.5 else -1.0)
                spec += f",spin={spin:.3f}"
            return from_spec(RandomCurve, spec)
        if rng.uniform() < self.loops:
            kind = "power-loop" if rng.uniform() < 0.6 else "barrel-roll"
            spec = (f"{kind}:radius={_u(rng, 1.2, 2.0):.3f},speed={_u(rng, 3.0, 5.0):.3f},"
                    f"hold={_u(rng, 0.5, 2.0):.3f}")
            if kind == "barrel-roll":
                spec += f",drift={_u(rng, -0.8, 0.8):.3f}"
            return from_spec(PowerLoop if kind == "power-loop" else BarrelRoll, spec)
        pick = rng.choice(["hover", "step", "circle", "figure-eight", "helix"],
                          p=[0.1, 0.3, 0.25, 0.2, 0.15])
        yaw = rng.choice(["fixed", "tangent", "centre", "outward"], p=[0.55, 0.15, 0.15, 0.15])
        if pick == "hover":
            spec = f"hover:duration={T:g}"
        elif pick == "step":
            smooth = 0.0 if rng.uniform() < 0.5 else _u(rng, 0.5, 3.0)
            dyaw = 0.0 if rng.uniform() < 0.5 else _u(rng, -math.pi, math.pi)
            at = _u(rng, 0.5, 3.0)
            spec = (f"step:dx={_u(rng, -1.5, 1.5):.3f},dy={_u(rng, -1.5, 1.5):.3f},"
                    f"dz={_u(rng, -1, 1):.3f},dyaw={dyaw:.4f},at={at:.3f},"
                    f"smooth={smooth:.3f},hold={max(T - at - smooth, 1.0):.3f}")
        elif pick == "circle":
            radius = _u(rng, 0.5, 3.0)
            speed = min(_u(rng, 0.5, self.speed), math.sqrt(12.0 * radius))  # <= 1.2 g
            spec = f"circle:radius={radius:.3f},speed={speed:.3f},laps=10,yaw={yaw}"
        elif pick == "figure-eight":
            spec = f"figure-eight:amplitude={_u(rng, 0.2, 2.5):.3f},period={_u(rng, 3, 12):.3f},laps=3"
        else:
            spec = (f"helix:radius={_u(rng, 1.0, 3.0):.3f},period={_u(rng, 6, 12):.3f},"
                    f"climb={_u(rng, 0.0, 0.7):.3f},turns=5,yaw={yaw}")
        return from_spec(_LIBRARY[pick], spec)



_LIBRARY = {"hover": Hover, "step": Step, "circle": Circle, "figure-eight": FigureEight, "helix": Helix}
