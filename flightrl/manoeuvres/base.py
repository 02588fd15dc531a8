"""The reference-trajectory contract that every manoeuvre, CSV file and env shares."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RefSample:
    """Reference samples at N times. ENU world, FLU body, SI units, relative to the start point.

    pos, vel, acc: (N, 3) in m, m/s, m/s^2.   quat: (N, 4) (w, x, y, z), body FLU -> world ENU.
    rates: (N, 3) body rates p, q, r in rad/s.   yaw: (N,) ENU heading in rad.
    """

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    quat: np.ndarray
    rates: np.ndarray
    yaw: np.ndarray


class Reference:
    """A time-indexed target. Subclasses implement `_sample` for t already clipped to [0, duration].

    `sample(t)` takes a scalar or an array of times in seconds and always returns (N, ...) arrays.
    Outside [0, duration] the reference holds its end points (every manoeuvre starts and ends at
    hover), so look-ahead past the end is well defined. Velocity, acceleration and rates are zero
    outside the interval. Quaternions q and -q are the same attitude: compare them with
    `frames.geodesic_angle`, not component-wise. `spec` is a string that `manoeuvres.make`
    turns back into an equal reference.
    """

    name: str = "reference"
    duration: float = 0.0

    @property
    def spec(self) -> str:
        return self.name

    def sample(self, t) -> RefSample:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tc = np.clip(t, 0.0, self.duration)
        s = self._sample(tc)
        outside = (t < 0.0) | (t > self.duration)
        if outside.any():
            vel, acc, rates = s.vel.copy(), s.acc.copy(), s.rates.copy()
            vel[outside] = 0.0
            acc[outside] = 0.0
            rates[outside] = 0.0
            s = RefSample(t, s.pos, vel, acc, s.quat, rates, s.yaw)
        return s

    def _sample(self, t: np.ndarray) -> RefSample:  # pragma: no cover - abstract
        raise NotImplementedError

    def phases(self) -> list[tuple[float, str]]:
        """The manoeuvre's phases as (t, text), t in s on the reference's clock (0 = its start),
        in time order: when a flip, a lap or a roll-over starts and ends. Empty here (a reference
        without named phases)."""
        return []

    def events(self) -> list[tuple[float, str, float]]:
        """Property writes the env applies as the reference is flown: (t, property, value) with
        t in s on the reference's clock, the JSBSim property name and its value, in time order
        (e.g. the engine cut of an autorotation). Empty here."""
        return []


def inverted_crossings(ref: Reference, t0: float, t1: float, n: int = 2001) -> list[tuple[float, bool]]:
    """Times in s in [t0, t1] when the reference's body z axis crosses the horizontal, and
    whether it goes upside down (True: tilt rises past 90 deg) or upright again (False)."""
    t = np.linspace(t0, t1, n)
    q = ref.sample(t).quat
    up = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)  # world z component of body z
    upright = up > 0.0
    out = []
    for i in np.flatnonzero(upright[1:] != upright[:-1]):
        a, b = up[i], up[i + 1]
        tc = t[i] + (t[i + 1] - t[i]) * (a / (a - b) if a != b else 0.0)
        out.append((float(tc), bool(upright[i])))
    return out


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi) rad."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def still_sample(
    t: np.ndarray, pos: np.ndarray, quat: np.ndarray, rates: np.ndarray, yaw: np.ndarray
) -> RefSample:
    """A sample with zero velocity and acceleration (position held)."""
    n = len(t)
    zeros = np.zeros((n, 3))
    return RefSample(
        t,
        np.broadcast_to(pos, (n, 3)).copy(),
        zeros,
        zeros.copy(),
        np.broadcast_to(quat, (n, 4)).copy(),
        rates,
        wrap_angle(yaw),
    )
