"""Setpoint manoeuvres: hover and the (optionally smoothed) step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from flightrl.manoeuvres.base import RefSample, still_sample, wrap_angle
from flightrl.manoeuvres.flatness import flat_attitude
from flightrl.manoeuvres.params import Manoeuvre, param
from flightrl.manoeuvres.profiles import blend_move, min_snap


@dataclass
class Hover(Manoeuvre):
    """Hold the start point, level, heading 0 (east)."""

    name: ClassVar[str] = "hover"
    duration: float = param(10.0, "s", "how long to hold", low=0.0, strict=True)

    def _setup(self) -> None:
        pass

    def _sample(self, t: np.ndarray) -> RefSample:
        n = len(t)
        return still_sample(
            t, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros((n, 3)), np.zeros(n)
        )


@dataclass
class Step(Manoeuvre):
    """Setpoint step by (dx, dy, dz, dyaw) at time `at`, then hold (rise/overshoot).

    With smooth = 0 the target jumps (velocity and acceleration stay zero); smooth > 0 makes
    it a rest-to-rest 7th-order (min-snap) move of that duration, so the flatness body rates
    stay continuous, e.g. hover-translate-hover is
    `step:dx=5,dz=5,at=5,smooth=5,hold=5`.
    """

    name: ClassVar[str] = "step"
    dx: float = param(1.0, "m", "east offset")
    dy: float = param(0.0, "m", "north offset")
    dz: float = param(0.0, "m", "up offset")
    dyaw: float = param(0.0, "rad", "heading change (counter-clockwise)")
    at: float = param(1.0, "s", "time of the step", low=0.0)
    hold: float = param(
        5.0, "s", "hold after the step (or after the smoothed move)", low=0.0, strict=True
    )
    smooth: float = param(0.0, "s", "smooth transition time, 0 = true step", low=0.0)

    def _setup(self) -> None:
        self.duration = self.at + self.smooth + self.hold

    def _sample(self, t: np.ndarray) -> RefSample:
        s, s1, s2, s3 = (x[:, None] for x in blend_move(t, self.at, self.smooth, min_snap))
        d = np.array([self.dx, self.dy, self.dz])
        yaw, yaw_rate = self.dyaw * s[:, 0], self.dyaw * s1[:, 0]
        quat, rates = flat_attitude(d * s2, d * s3, yaw, yaw_rate)
        return RefSample(t, d * s, d * s1, d * s2, quat, rates, wrap_angle(yaw))
