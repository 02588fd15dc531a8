"""Helicopter aerobatics of the Stanford programme: the tic-toc, the loop and the hurricane.

- `TicToc` ("tic-toc"): an attitude target with the position held: pitch nose-up to `pitch`
  (min-jerk), rock `count` times about the lateral axis by +-`amplitude`, pitch back level.
- `Loop` ("loop"): hover, accelerate east to the entry `speed`, fly a vertical loop of `radius`
  (up and over, inverted at the top) at that speed, fly on at it, decelerate to hover. Attitude
  from differential flatness.
- `Hurricane` ("hurricane"): a fast backward funnel: a horizontal circle flown tail-first
  (nose pointing back along the path, so the centre lies on the body's right) at high bank.

Each starts and ends at level hover with heading 0 (east); `window()` gives the part between
the hovers, in s on the reference's clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from flightrl.frames import quat_from_axis_angle
from flightrl.manoeuvres.base import RefSample, still_sample
from flightrl.manoeuvres.params import Manoeuvre, param
from flightrl.manoeuvres.paths import Curve, NoseInFunnel, PathManoeuvre, _stack, horizontal_circle
from flightrl.manoeuvres.profiles import PhaseProfile, blend_there_and_back

_GRID_PER_M = 200  # samples per metre of loop arc on which the loop's position is integrated


@dataclass
class TicToc(Manoeuvre):
    """Tic-toc: pitched nose-up near vertical, rocking about the lateral axis, position held.

    theta(t) = pitch s(t) + amplitude sin(phi(t)) nose-up, q = exp(-theta/2 e_y): s is the
    min-jerk pitch-up over `entry` s (and back down at the end), phi runs 0 -> 2 pi count at
    2 pi / period rad/s with min-jerk rate ramps of period / 2 s.
    """

    name: ClassVar[str] = "tic-toc"
    amplitude: float = param(30.0, "deg", "rocking amplitude about the nose-up attitude",
                             low=0.0, high=90.0)
    period: float = param(1.0, "s", "time per rock (back and forth)", low=0.0, strict=True)
    count: int = param(4, "", "number of rocks", low=1)
    pitch: float = param(90.0, "deg", "nose-up attitude the rocking is about", low=0.0,
                         high=180.0)
    entry: float = param(1.5, "s", "pitch-up time (and pitch-down time)", low=0.0, strict=True)
    hold: float = param(1.0, "s", "hover before and after", low=0.0)

    def _setup(self) -> None:
        start = self.hold + self.entry
        self._rock = PhaseProfile(2.0 * np.pi * self.count, 2.0 * np.pi / self.period,
                                  0.5 * self.period, start=start)
        self._back = self._rock.end
        self.duration = self._back + self.entry + self.hold

    def window(self) -> tuple[float, float]:
        """(start, end) of the manoeuvre between the hovers, s."""
        return self.hold, self._back + self.entry

    def _sample(self, t: np.ndarray) -> RefSample:
        s, s1, _, _ = blend_there_and_back(t, self.hold, self._back, self.entry)
        phi, phi1, _, _ = self._rock(t)
        a, p = np.radians(self.amplitude), np.radians(self.pitch)
        theta = p * s + a * np.sin(phi)
        theta1 = p * s1 + a * np.cos(phi) * phi1
        axis = np.array([0.0, -1.0, 0.0])  # nose-up is negative about FLU +y
        quat = quat_from_axis_angle(axis, theta)
        return still_sample(t, np.zeros(3), quat, theta1[:, None] * axis, np.zeros(len(t)))

    def phases(self) -> list[tuple[float, str]]:
        """The pitch-up, the rocking and the pitch back down."""
        return [(self.hold, f"tic-toc: pitch up to {self.pitch:g} deg ({self.entry:g} s)"),
                (self._rock.start, f"tic-toc: {self.count} rocks of +-{self.amplitude:g} deg"),
                (self._back, f"tic-toc: pitch back down ({self.entry:g} s)"),
                (self._back + self.entry, "tic-toc ends (hover)")]


@dataclass
class Loop(PathManoeuvre):
    """Helicopter loop: accelerate to the entry speed, vertical loop, fly on, back to hover.

    The path is flown at the entry speed from `run` s before the loop to `run` s after it; the
    loop's flight-path angle gamma runs 0 -> 2 pi n over the arc with the curvature 1 / radius
    reached by min-jerk ramps over `radius` m of arc (so the attitude and rates stay smooth). It
    exits at the entry height, heading east, a few radii downstream.
    """

    name: ClassVar[str] = "loop"
    lap_word: ClassVar[str] = "loop"
    speed: float = param(8.0, "m/s", "entry (and loop) speed", low=0.0, strict=True)
    radius: float = param(5.0, "m", "loop radius (at the top, after the curvature ramps)",
                          low=0.0, strict=True)
    loops: int = param(1, "", "number of loops", low=1)
    run: float = param(1.0, "s", "straight flight at the entry speed before and after", low=0.0)
    ramp: float = param(3.0, "s", "acceleration (and deceleration) time", low=0.0, strict=True)
    hold: float = param(1.0, "s", "hover before and after", low=0.0)

    def _plan(self) -> tuple[float, float]:
        self._s_in = self.speed * (0.5 * self.ramp + self.run)  # arc length before the loop, m
        self._gamma = PhaseProfile(2.0 * np.pi * self.loops, 1.0 / self.radius, self.radius,
                                   start=self._s_in)
        s_out = self._gamma.end
        n = int(np.ceil((s_out - self._s_in) * _GRID_PER_M)) + 1
        self._grid = np.linspace(self._s_in, s_out, n)
        g, k, _, _ = self._gamma(self._grid)
        d1 = np.stack([np.cos(g), np.sin(g)], axis=-1)  # (dx/ds, dz/ds)
        d2 = k[:, None] * np.stack([-np.sin(g), np.cos(g)], axis=-1)
        h = np.diff(self._grid)[:, None]
        # Trapezoid with the end correction: 4th-order accurate integral of d1.
        steps = 0.5 * h * (d1[1:] + d1[:-1]) - h**2 / 12.0 * (d2[1:] - d2[:-1])
        self._xz = np.zeros((n, 2))
        self._xz[0, 0] = self._s_in
        self._xz[1:] = self._xz[0] + np.cumsum(steps, axis=0)
        self._d1 = d1
        self._exit = self._xz[-1]
        return s_out + self._s_in, self.speed

    def window(self) -> tuple[float, float]:
        """(start, end) of the loop itself on the reference's clock, s."""
        t = np.linspace(self._profile.start, self._profile.end, 20001)
        s = self._profile(t)[0]
        return (float(np.interp(self._s_in, s, t)), float(np.interp(self._gamma.end, s, t)))

    def _curve(self, phase: np.ndarray) -> Curve:
        s = np.asarray(phase, dtype=float)
        g, k, k1, _ = self._gamma(s)
        c, sn = np.cos(g), np.sin(g)
        zero = np.zeros_like(s)
        # Position: straight before, Hermite interpolation of the integrated arc, straight after.
        j = np.clip(np.searchsorted(self._grid, s) - 1, 0, len(self._grid) - 2)
        s0, s1 = self._grid[j], self._grid[j + 1]
        h = s1 - s0
        u = np.clip((s - s0) / h, 0.0, 1.0)[:, None]
        h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
        h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
        xz = (h00 * self._xz[j] + h10 * h[:, None] * self._d1[j] + h01 * self._xz[j + 1]
              + h11 * h[:, None] * self._d1[j + 1])
        before, after = s < self._s_in, s > self._gamma.end
        x = np.where(before, s, np.where(after, self._exit[0] + s - self._gamma.end, xz[:, 0]))
        z = np.where(before | after, np.where(after, self._exit[1], 0.0), xz[:, 1])
        return (_stack(x, zero, z), _stack(c, zero, sn), _stack(-k * sn, zero, k * c),
                _stack(-k1 * sn - k * k * c, zero, k1 * c - k * k * sn))

    def phases(self) -> list[tuple[float, str]]:
        """Acceleration, the loop (with its upside-down part) and the deceleration."""
        t0, t1 = self.window()
        out = [(self._profile.start, f"loop: accelerate to {self.speed:g} m/s"),
               (t0, f"loop starts ({self.loops} loop{'s' if self.loops > 1 else ''}, "
                    f"r {self.radius:g} m)")]
        out += [e for e in super().phases() if "upside down" in e[1] or "upright" in e[1]]
        out += [(t1, "loop ends"), (self._profile.end - self.ramp, "loop: decelerate to hover")]
        return sorted(out, key=lambda e: e[0])


@dataclass
class Hurricane(NoseInFunnel):
    """Hurricane: fast backward funnel, a circle flown tail-first, bank ~ atan(v^2/(r g)).

    Counter-clockwise seen from above; the nose points back along the path (heading = path
    heading + pi), so the centre (south of the start) lies on the body's right.
    """

    name: ClassVar[str] = "hurricane"
    yaw_mode: ClassVar[str] = "backward"
    radius: float = param(5.0, "m", "circle radius", low=0.0, strict=True)
    speed: float = param(10.0, "m/s", "cruise path speed", low=0.0, strict=True)
    laps: float = param(3.0, "", "number of laps", low=0.0, strict=True)
    ramp: float = param(2.0, "s", "speed ramp time at each end", low=0.0, strict=True)
    hold: float = param(1.0, "s", "hover before and after", low=0.0)

    def _curve(self, phase: np.ndarray) -> Curve:
        # At phase 0 the path heads west (centre heading - pi/2 = pi) and the nose east.
        return horizontal_circle(phase, self.radius, -0.5 * np.pi)

    def window(self) -> tuple[float, float]:
        """(start, end) of the motion, s."""
        return self._profile.start, self._profile.end
