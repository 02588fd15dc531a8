"""Attitude manoeuvres flown in place: flip, roll, pirouette and inverted hover.

The attitude is the target here and the position is held, so these are deliberately infeasible
for a pure thrust-vectoring vehicle (a quadrotor cannot hold altitude through a flip); that is
the point of the tests they drive.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from flightrl.frames import quat_from_axis_angle
from flightrl.manoeuvres.base import RefSample, inverted_crossings, still_sample
from flightrl.manoeuvres.params import Manoeuvre, param
from flightrl.manoeuvres.profiles import PhaseProfile, blend_move, blend_there_and_back


def _about_axis(
    t: np.ndarray,
    axis: tuple[float, float, float],
    angle: np.ndarray,
    rate: np.ndarray,
    yaw: np.ndarray | None = None,
) -> RefSample:
    """Level start attitude rotated by `angle` (rad) about a body axis, position held.

    rate: d(angle)/dt in rad/s; yaw: the heading to report (default 0).
    """
    axis_v = np.asarray(axis, dtype=float)
    quat = quat_from_axis_angle(axis_v, angle)  # q0 * exp(angle/2 axis) with q0 = identity
    yaw = np.zeros(len(t)) if yaw is None else yaw
    return still_sample(t, np.zeros(3), quat, rate[:, None] * axis_v, yaw)


@dataclass
class Flip(Manoeuvre):
    """In-place forward flip: n turns about body y (min-jerk angle), position held.

    q(t) = q0 * exp(1/2 th(t) e_y) with th going 0 -> 2 pi n (positive about FLU +y is nose down,
    i.e. a forward flip). With gap = 0 the n turns are one min-jerk move over n * flip_time s;
    with gap > 0 each turn is its own min-jerk move of flip_time s, and the turns are gap s of
    level hover apart (time to climb back what a turn lost).
    """

    name: ClassVar[str] = "flip"
    axis: ClassVar[tuple[float, float, float]] = (0.0, 1.0, 0.0)
    n: int = param(1, "", "number of full turns", low=1)
    flip_time: float = param(0.5, "s", "time per turn", low=0.0, strict=True)
    hold: float = param(1.0, "s", "hover before and after", low=0.0)
    gap: float = param(0.0, "s", "level hover between turns (0: the turns run into one)", low=0.0)

    def _setup(self) -> None:
        self.duration = 2.0 * self.hold + self.n * self.flip_time + (self.n - 1) * self.gap

    def turn_windows(self) -> list[tuple[float, float]]:
        """[start, end] of each separate turn in s (gap = 0: one window for all n turns)."""
        if self.gap == 0.0:
            return [(self.hold, self.hold + self.n * self.flip_time)]
        period = self.flip_time + self.gap
        return [(self.hold + k * period, self.hold + k * period + self.flip_time)
                for k in range(self.n)]

    def _sample(self, t: np.ndarray) -> RefSample:
        windows = self.turn_windows()
        turn = 2.0 * np.pi * self.n / len(windows)  # rad per window
        move = self.flip_time * self.n / len(windows)  # s per window (not t1 - t0: rounding)
        angle, rate = np.zeros(len(t)), np.zeros(len(t))
        for t0, _ in windows:
            s, s1, _, _ = blend_move(t, t0, move)
            angle, rate = angle + turn * s, rate + turn * s1
        return _about_axis(t, self.axis, angle, rate)

    def phases(self) -> list[tuple[float, str]]:
        """Start and end of the turns, and each time the reference is upside down."""
        t0, t1 = self.hold, self.duration - self.hold
        turns = f"{self.n} turn{'s' if self.n > 1 else ''}"
        out = [(t0, f"{self.name} starts ({turns} in {t1 - t0:g} s)")]
        for t, down in inverted_crossings(self, t0, t1, n=min(max(2001, 400 * self.n), 100_001)):
            out.append((t, f"{self.name}: {'upside down' if down else 'upright again'}"))
        return out + [(t1, f"{self.name} ends (hover {self.hold:g} s)")]


@dataclass
class Roll(Flip):
    """In-place roll: n turns about body x (right side down, min-jerk), position held.

    q(t) = q0 * exp(1/2 th(t) e_x) with th min-jerk 0 -> 2 pi n in n * flip_time s.
    """

    name: ClassVar[str] = "roll"
    axis: ClassVar[tuple[float, float, float]] = (1.0, 0.0, 0.0)


@dataclass
class Pirouette(Manoeuvre):
    """Yaw rotation in place (counter-clockwise), with min-jerk yaw-rate ramps."""

    name: ClassVar[str] = "pirouette"
    rate: float = param(1.0, "rad/s", "cruise yaw rate", low=0.0, strict=True)
    turns: float = param(1.0, "", "number of full turns", low=0.0, strict=True)
    ramp: float = param(1.0, "s", "yaw-rate ramp time at each end", low=0.0, strict=True)
    hold: float = param(1.0, "s", "hover before and after", low=0.0)

    def _setup(self) -> None:
        self._profile = PhaseProfile(2.0 * np.pi * self.turns, self.rate, self.ramp, self.hold)
        self.duration = self._profile.end + self.hold

    def _sample(self, t: np.ndarray) -> RefSample:
        yaw, yaw_rate, _, _ = self._profile(t)
        return _about_axis(t, (0.0, 0.0, 1.0), yaw, yaw_rate, yaw=yaw)

    def phases(self) -> list[tuple[float, str]]:
        """Start and end of the yaw turn."""
        turns = f"{self.turns:g} turn{'' if self.turns == 1 else 's'}"
        return [(self.hold, f"pirouette starts ({turns})"),
                (self._profile.end, "pirouette ends")]


@dataclass
class InvertedHover(Manoeuvre):
    """Helicopter inverted hover: min-jerk roll to upside down, hold, roll back."""

    name: ClassVar[str] = "inverted-hover"
    inverted_time: float = param(15.0, "s", "time held upside down", low=0.0)
    roll_time: float = param(1.5, "s", "duration of each roll-over", low=0.0, strict=True)
    hold: float = param(1.0, "s", "hover before and after", low=0.0)

    def _setup(self) -> None:
        self.duration = 2.0 * (self.hold + self.roll_time) + self.inverted_time

    def _sample(self, t: np.ndarray) -> RefSample:
        back = self.hold + self.roll_time + self.inverted_time
        s, s1, _, _ = blend_there_and_back(t, self.hold, back, self.roll_time)
        return _about_axis(t, (1.0, 0.0, 0.0), np.pi * s, np.pi * s1)

    def phases(self) -> list[tuple[float, str]]:
        """The roll-over into inverted flight, the inverted hold and the roll back."""
        back = self.hold + self.roll_time + self.inverted_time
        return [(self.hold, f"roll-over into inverted flight ({self.roll_time:g} s)"),
                (self.hold + self.roll_time, f"inverted hover ({self.inverted_time:g} s)"),
                (back, f"roll back upright ({self.roll_time:g} s)"),
                (back + self.roll_time, "upright hover")]
