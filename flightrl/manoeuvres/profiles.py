"""Smooth time profiles: the minimum-jerk (quintic) blend and a ramped constant-rate phase.

Both return the value and its first three time derivatives so that a path flown along them has
analytic velocity, acceleration and jerk (the jerk gives the body rates through flatness).
"""

from __future__ import annotations

import numpy as np


def min_jerk(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rest-to-rest quintic s(u) = 10u^3 - 15u^4 + 6u^5 and its u-derivatives s', s'', s'''.

    u is clipped to [0, 1]; s goes 0 -> 1 with s' = s'' = 0 at both ends.
    """
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    inside = (u > 0.0) & (u < 1.0)
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    s1 = 30.0 * u**2 * (1.0 - u) ** 2
    s2 = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    s3 = np.where(inside, 60.0 - 360.0 * u + 360.0 * u**2, 0.0)
    return s, s1, s2, s3


def min_snap(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rest-to-rest septic s(u) = 35u^4 - 84u^5 + 70u^6 - 20u^7 and s', s'', s'''.

    Like `min_jerk`, but the third derivative is zero at both ends too, so a position move along
    it has continuous flatness body rates.
    """
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    s = u**4 * (35.0 - 84.0 * u + 70.0 * u**2 - 20.0 * u**3)
    s1 = 140.0 * u**3 * (1.0 - u) ** 3
    s2 = 420.0 * u**2 * (1.0 - u) ** 2 * (1.0 - 2.0 * u)
    s3 = 840.0 * u * (1.0 - u) * (5.0 * u**2 - 5.0 * u + 1.0)
    return s, s1, s2, s3


def blend_move(
    t: np.ndarray, start: float, duration: float, shape=min_jerk
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Blend 0 -> 1 over [start, start + duration] s, with d/dt, d2/dt2, d3/dt3.

    shape: `min_jerk` or `min_snap`. duration 0 gives a true step at `start` (derivatives zero).
    """
    t = np.asarray(t, dtype=float)
    if duration <= 0.0:
        s = (t >= start).astype(float)
        z = np.zeros_like(t)
        return s, z, z, z.copy()
    s, s1, s2, s3 = shape((t - start) / duration)
    return s, s1 / duration, s2 / duration**2, s3 / duration**3


def blend_there_and_back(
    t: np.ndarray, start: float, back: float, duration: float, shape=min_jerk
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """0 -> 1 over [start, start + duration] s and 1 -> 0 over [back, back + duration] s (back >=
    start + duration), with d/dt, d2/dt2, d3/dt3: the difference of two `blend_move`s."""
    there = blend_move(t, start, duration, shape)
    again = blend_move(t, back, duration, shape)
    return tuple(a - b for a, b in zip(there, again, strict=True))


class PhaseProfile:
    """A phase (rad or m) that runs 0 -> total at a cruise rate, with min-jerk rate ramps.

    The rate follows rate * s(u) over `ramp` s at the start, cruises, then mirrors down, so the
    phase rate, its acceleration and its jerk are all continuous and zero at both ends. If the
    total is too short for two full ramps, the ramps shrink to total / rate each (no cruise).
    The motion runs from `start` to `end` = start + total / rate + ramp (seconds).
    """

    def __init__(self, total: float, rate: float, ramp: float, start: float = 0.0):
        if total <= 0.0 or rate <= 0.0 or ramp <= 0.0:
            raise ValueError(
                f"PhaseProfile needs total, rate, ramp > 0, got {total}, {rate}, {ramp}"
            )
        self.total, self.rate, self.start = float(total), float(rate), float(start)
        self.ramp = min(float(ramp), self.total / self.rate)
        self.end = self.start + self.total / self.rate + self.ramp

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Phase and its first three time derivatives at times t (s)."""
        t = np.asarray(t, dtype=float)
        w, tr = self.rate, self.ramp
        # Ramp in: rate = w s(u), phase = w tr S(u) with S(u) = 2.5u^4 - 3u^5 + u^6 (S(1) = 1/2).
        u = np.clip((t - self.start) / tr, 0.0, 1.0)
        s, s1, s2, _ = min_jerk(u)
        big_s = u**4 * (2.5 - 3.0 * u + u**2)
        # Ramp out, mirrored: v runs 1 -> 0 as t -> end.
        v = np.clip((self.end - t) / tr, 0.0, 1.0)
        r, r1, r2, _ = min_jerk(v)
        big_r = v**4 * (2.5 - 3.0 * v + v**2)

        cruise_t = t - self.start - tr
        phase = np.where(cruise_t < 0.0, w * tr * big_s, w * tr / 2 + w * cruise_t)
        rate = np.where(cruise_t < 0.0, w * s, w)
        acc = np.where(cruise_t < 0.0, w * s1 / tr, 0.0)
        jerk = np.where(cruise_t < 0.0, w * s2 / tr**2, 0.0)
        out = t > self.end - tr
        phase = np.where(out, self.total - w * tr * big_r, phase)
        rate = np.where(out, w * r, rate)
        acc = np.where(out, -w * r1 / tr, acc)
        jerk = np.where(out, w * r2 / tr**2, jerk)
        return phase, rate, acc, jerk
