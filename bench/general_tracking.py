"""A general tracking policy against the PID on reference families it never trained on.

The general tracker's benchmark on references it never saw, widened into a generalisation test. Every reference is written
to a CSV trajectory file (t, x, y, z, yaw, quaternion, velocity, body rates at 100 Hz, the format
`flightrl manoeuvres` prints) and flown from that file through the evaluation API that
`flightrl eval --trajectory FILE.csv` uses (`run_suite` on CSV entries), by the policy and by the
PID baseline, with the same episode seeds for both.

Families (`--families`, default all; `--per-family N` seeded references each, default 10):
- suite: the standard suite's position-defined entries (Q0-Q7, 23 fixed references with their
  own winds); not seeded, so only in the test set.
- minsnap: minimum-snap 7th-order splines (C6 at the knots, rest-to-rest) through 2-4 seeded
  random waypoints, at average speeds 0.7 / 1.0 / 1.3 / 1.6 m/s (the seed picks one).
- lissajous: Lissajous curves (frequency ratios 1:2 ... 3:4) with a small vertical term.
- circle3d: circles of radius 1-3 m with a vertical oscillation of 1-3 cycles per lap; heading
  fixed or facing the centre.
- spiral-climb, spiral-descend: spirals of changing radius, climbing 1-2 m or descending
  0.5-1 m, the heading along the path.
- pirouette: constant-rate yaw spins (0.6-1.5 rad/s, 1-2.5 turns); odd references translate
  1.5-3.5 m at the same time.
- yaw-sweep: chirped yaw-rate sweeps (amplitude 0.8-1.5 rad/s, 0.05 -> 0.4 Hz); odd references
  translate.
- yaw-step: 3-4 steps of +-90 deg yaw in place, each a 2-3 s min-jerk blend (<= 1.5 rad/s).

Every generated path starts and ends at rest (velocity, acceleration, jerk, yaw rate zero at
both ends: phase-warped curves ramp their phase rate with min-jerk ramps, the splines have
rest end constraints) and stays within `ENVELOPE`, the envelope the tracker was trained on
(configs/experiments/quad-track-v6.toml, `RandomReferences` with speed=5: speed <= 5 m/s, acceleration
<= 10 m/s^2, <= 4 m horizontally from the start, 1 m down / 2 m up, yaw rate <= 1.5 rad/s);
a draw outside it is redrawn from the same seeded generator.

Seeds: reference k of a family uses seed SET_BASE[set] + FAMILY_OFFSET[family] + k and the
episodes use seeds SET_BASE[set] + i (initial offset and wind), so that the test set (900000+)
and the validation set (950000+, `--set validation`, for checkpoint selection; no suite family)
are disjoint, and disjoint from training (env seeds 1000003 + step + i of the seed-1 run that
made quad-track.pt, 0..400k and 2000006+ of the others) and from its checkpoint selection
(episode seeds 10000+).

    python bench/general_tracking.py --policy policies/quad-track.pt --episodes 3

Writes <out>.md (command, per-family and per-reference tables), <out>.json (per-reference
summary) and <out>.png (policy/PID RMSE ratio per family); the CSV files and each learner's
eval.json (flight logs with --flights) go to --work (default logs/general_tracking).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from flightrl import atomic
from flightrl.manoeuvres import Reference, RefSample, flat_attitude, make, save_csv
from flightrl.manoeuvres.base import wrap_angle
from flightrl.manoeuvres.profiles import PhaseProfile, blend_move, min_jerk, min_snap


def _eval_api():
    """(STANDARD_SUITE, SuiteEntry, run_suite), wherever the evaluation package keeps them."""
    for mod in ("flightrl.evaluation.evaluate", "flightrl.evaluation.suites",
                "flightrl.evaluation.runner", "flightrl.evaluation"):
        try:
            m = __import__(mod, fromlist=["_"])
        except ImportError:
            continue
        found = {n: getattr(m, n, None) for n in ("STANDARD_SUITE", "SuiteEntry", "run_suite")}
        if all(v is not None for v in found.values()):
            return found["STANDARD_SUITE"], found["SuiteEntry"], found["run_suite"]
    suite = entry = run = None
    for mod in ("flightrl.evaluation.suites", "flightrl.evaluation.runner",
                "flightrl.evaluation.evaluate", "flightrl.evaluation"):
        try:
            m = __import__(mod, fromlist=["_"])
        except ImportError:
            continue
        suite = suite or getattr(m, "STANDARD_SUITE", None)
        entry = entry or getattr(m, "SuiteEntry", None)
        run = run or getattr(m, "run_suite", None)
    if suite is None or entry is None or run is None:
        raise ImportError("flightrl.evaluation: STANDARD_SUITE, SuiteEntry or run_suite not found")
    return suite, entry, run


# ------------------------------------------------------------------------------- envelope
@dataclasses.dataclass(frozen=True)
class Envelope:
    """The bounds every generated reference stays within (SI units, relative to the start)."""

    speed: float = 5.0  # m/s, peak |v| (RandomReferences speed=5: curves and circles)
    accel: float = 10.0  # m/s^2, peak |a| (RandomReferences accel=10)
    extent: float = 4.0  # m, peak horizontal distance from the start (random curves <= 4 m)
    down: float = 1.0  # m below the start (random curves: down 1 m; steps dz >= -1 m)
    up: float = 2.0  # m above the start (random curves: up 2 m)
    yaw_rate: float = 1.5  # rad/s


ENVELOPE = Envelope()
SET_BASE = {"test": 900_000, "validation": 950_000}
FAMILY_OFFSET = {"minsnap": 1000, "lissajous": 2000, "circle3d": 3000, "spiral-climb": 4000,
                 "spiral-descend": 5000, "pirouette": 6000, "yaw-sweep": 7000, "yaw-step": 8000}
FAMILIES = ("suite", *FAMILY_OFFSET)
_GRID_HZ = 50.0  # envelope checks
_MAX_TRIES = 200


def family_seeds(family: str, set_name: str = "test", n: int = 10) -> list[int]:
    """The reference seeds of a generated family in a set."""
    if family not in FAMILY_OFFSET:
        raise ValueError(f"{family!r} is not a seeded family; seeded: {', '.join(FAMILY_OFFSET)}")
    if not 0 <= n <= 1000:
        raise ValueError(f"at most 1000 references per family, got {n}")
    return [SET_BASE[set_name] + FAMILY_OFFSET[family] + k for k in range(n)]


# ------------------------------------------------------------------------------ reference
Channels = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class Generated(Reference):
    """A reference from `fn(t) -> (pos, vel, acc, jerk (N, 3), yaw, yaw_rate (N,))`; attitude
    and body rates follow by differential flatness. `info`: its parameters, for the tables."""

    def __init__(self, name: str, duration: float, fn: Callable[[np.ndarray], Channels],
                 info: dict):
        self.name, self.duration, self._fn, self.info = name, float(duration), fn, info

    def channels(self, t) -> Channels:
        return self._fn(np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration))

    def _sample(self, t: np.ndarray) -> RefSample:
        p, v, a, j, yaw, yaw_rate = self._fn(t)
        quat, rates = flat_attitude(a, j, yaw, yaw_rate)
        return RefSample(t, p, v, a, quat, rates, wrap_angle(yaw))


def peaks(ref: Generated, hz: float = _GRID_HZ) -> dict[str, float]:
    """Peak speed, acceleration, horizontal extent, descent, climb and yaw rate on a grid."""
    t = np.linspace(0.0, ref.duration, max(2, int(ref.duration * hz) + 1))
    p, v, a, _, _, yr = ref.channels(t)
    return {"speed": float(np.linalg.norm(v, axis=1).max()),
            "accel": float(np.linalg.norm(a, axis=1).max()),
            "extent": float(np.linalg.norm(p[:, :2], axis=1).max()),
            "down": float(max(0.0, -p[:, 2].min())), "up": float(max(0.0, p[:, 2].max())),
            "yaw_rate": float(np.abs(yr).max()),
            "avg_speed": float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() / ref.duration)}


def within(ref: Generated, env: Envelope = ENVELOPE) -> bool:
    pk = peaks(ref)
    return all(pk[k] <= getattr(env, k) for k in ("speed", "accel", "extent", "down", "up",
                                                  "yaw_rate"))


def _zeros(t: np.ndarray) -> np.ndarray:
    return np.zeros((len(t), 3))


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ------------------------------------------------------------------ phase-warped curves
PathFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


def _warp(path: PathFn, profile: PhaseProfile, heading: str = "fixed", yaw0: float = 0.0,
          rot: np.ndarray | None = None) -> Callable[[np.ndarray], Channels]:
    """A path p(theta) (value and 3 theta-derivatives, (N, 3)) flown along theta(t), rotated by
    `rot`. heading "fixed" (yaw0), "tangent" (along the horizontal path) or "centre" (yaw0 +
    theta: facing the centre of a circle parameterised by its angle)."""
    rot = np.eye(3) if rot is None else rot

    def fn(t: np.ndarray) -> Channels:
        th, w1, w2, w3 = (x[:, None] for x in profile(t))
        q0, q1, q2, q3 = (x @ rot.T for x in path(th[:, 0]))
        p = q0
        v = q1 * w1
        a = q2 * w1**2 + q1 * w2
        j = q3 * w1**3 + 3.0 * q2 * w1 * w2 + q1 * w3
        if heading == "tangent":
            yaw = np.arctan2(q1[:, 1], q1[:, 0])
            dyaw = (q1[:, 0] * q2[:, 1] - q1[:, 1] * q2[:, 0]) / np.maximum(
                q1[:, 0] ** 2 + q1[:, 1] ** 2, 1e-12)
            yaw_rate = dyaw * w1[:, 0]
        elif heading == "centre":
            yaw, yaw_rate = yaw0 + th[:, 0], w1[:, 0].copy()
        else:
            yaw, yaw_rate = np.full(len(t), yaw0), np.zeros(len(t))
        return p, v, a, j, yaw, yaw_rate

    return fn


def _harmonic_path(axes: Sequence[Sequence[tuple[float, float, float]]]) -> PathFn:
    """Per axis a sum of A sin(f theta + phi) - A sin(phi) (zero at theta = 0)."""

    def path(th: np.ndarray):
        out = [np.zeros((len(th), 3)) for _ in range(4)]
        for i, terms in enumerate(axes):
            for amp, f, phi in terms:
                arg = f * th + phi
                s, c = np.sin(arg), np.cos(arg)
                out[0][:, i] += amp * (s - math.sin(phi))
                out[1][:, i] += amp * f * c
                out[2][:, i] -= amp * f**2 * s
                out[3][:, i] -= amp * f**3 * c
        return tuple(out)

    return path


def _spiral_path(r0: float, r1: float, total: float, climb: float, mirror: bool) -> PathFn:
    """r(theta) = r0 + (r1 - r0) theta / total around a centre at (-r0, 0); z = climb theta /
    total; `mirror` flips y (clockwise)."""
    s = (r1 - r0) / total
    sy = -1.0 if mirror else 1.0

    def path(th: np.ndarray):
        r = r0 + s * th
        c, n = np.cos(th), np.sin(th)
        x = [r * c - r0, s * c - r * n, -2 * s * n - r * c, -3 * s * c + r * n]
        y = [r * n, s * n + r * c, 2 * s * c - r * n, -3 * s * n - r * c]
        z = [climb * th / total, np.full_like(th, climb / total), np.zeros_like(th),
             np.zeros_like(th)]
        return tuple(np.stack([xi, sy * yi, zi], axis=1) for xi, yi, zi in zip(x, y, z, strict=True))

    return path


def _cruise_rate(path: PathFn, total: float, speed: float, heading: str, env: Envelope) -> float:
    """The phase rate that flies `path` at `speed` (peak), capped by the envelope (with margin
    for the ramps; `_warped_reference` checks the result)."""
    th = np.linspace(0.0, total, 2000)
    _, q1, q2, _ = path(th)
    v1 = np.linalg.norm(q1, axis=1).max()
    a2 = np.linalg.norm(q2, axis=1).max()
    w = min(speed, 0.95 * env.speed) / max(v1, 1e-9)
    w = min(w, math.sqrt(0.8 * env.accel / max(a2, 1e-9)))
    if heading == "tangent":
        dyaw = np.abs((q1[:, 0] * q2[:, 1] - q1[:, 1] * q2[:, 0])
                      / np.maximum(q1[:, 0] ** 2 + q1[:, 1] ** 2, 1e-12)).max()
        w = min(w, 0.95 * env.yaw_rate / max(dyaw, 1e-9))
    elif heading == "centre":
        w = min(w, 0.95 * env.yaw_rate)
    return w


def _warped_reference(name: str, path: PathFn, total: float, speed: float, ramp: float,
                      heading: str, yaw0: float, rot: np.ndarray, info: dict,
                      env: Envelope) -> Generated | None:
    """The warped curve at the highest phase rate <= the cruise rate that fits the envelope,
    with 1 s of hover at the end; None if none does."""
    w = _cruise_rate(path, total, speed, heading, env)
    for _ in range(20):
        profile = PhaseProfile(total, w, ramp)
        ref = Generated(name, profile.end + 1.0, _warp(path, profile, heading, yaw0, rot), info)
        if within(ref, env):
            return ref
        w *= 0.9
    return None


# ------------------------------------------------------------------------------ min snap
def min_snap_coeffs(waypoints: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Coefficients (m, 8, 3) of the minimum-snap spline through m + 1 waypoints (3-D) with
    segment durations `times`: 7th-order pieces, rest (v = a = jerk = 0) at both ends, C6 at the
    interior knots (the Euler-Lagrange solution of min integral |snap|^2, fully determined)."""
    w = np.asarray(waypoints, dtype=float)
    m = len(times)
    if len(w) != m + 1:
        raise ValueError("need one more waypoint than segments")
    n = 8 * m
    A, b = np.zeros((n, n)), np.zeros((n, 3))
    fact = [math.factorial(k) for k in range(8)]

    def row(tau: float, d: int) -> np.ndarray:
        return np.array([fact[k] / fact[k - d] * tau ** (k - d) if k >= d else 0.0
                         for k in range(8)])

    r = 0
    for i, T in enumerate(times):
        A[r, 8 * i:8 * i + 8], b[r] = row(0.0, 0), w[i]
        A[r + 1, 8 * i:8 * i + 8], b[r + 1] = row(T, 0), w[i + 1]
        r += 2
    for d in (1, 2, 3):
        A[r, 0:8] = row(0.0, d)
        A[r + 1, 8 * (m - 1):8 * m] = row(times[-1], d)
        r += 2
    for i in range(m - 1):
        for d in range(1, 7):
            A[r, 8 * i:8 * i + 8] = row(times[i], d)
            A[r, 8 * (i + 1):8 * (i + 2)] = -row(0.0, d)
            r += 1
    return np.linalg.solve(A, b).reshape(m, 8, 3)


def _spline_fn(coeffs: np.ndarray, times: np.ndarray) -> Callable[[np.ndarray], Channels]:
    knots = np.concatenate([[0.0], np.cumsum(times)])
    powers = np.arange(8)

    def fn(t: np.ndarray) -> Channels:
        seg = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(times) - 1)
        tau = np.clip(t - knots[seg], 0.0, times[seg])
        c = coeffs[seg]  # (N, 8, 3)
        out = []
        for d in range(4):
            k = powers[d:]
            f = np.array([math.factorial(int(x)) / math.factorial(int(x) - d) for x in k])
            basis = f * tau[:, None] ** (k - d)  # (N, 8 - d)
            out.append(np.einsum("nk,nkc->nc", basis, c[:, d:, :]))
        return (*out, np.zeros(len(t)), np.zeros(len(t)))

    return fn


MINSNAP_SPEEDS = (0.7, 1.0, 1.3, 1.6)


def gen_minsnap(seed: int, env: Envelope = ENVELOPE) -> Generated:
    rng = np.random.default_rng(seed)
    v_avg = MINSNAP_SPEEDS[seed % len(MINSNAP_SPEEDS)]
    for _ in range(_MAX_TRIES):
        n_wp = int(rng.integers(2, 5))
        pts = [np.zeros(3)]
        while len(pts) < n_wp + 1:
            r, az = 3.2 * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
            p = np.array([r * math.cos(az), r * math.sin(az), rng.uniform(-0.6, 1.6)])
            if np.linalg.norm(p - pts[-1]) >= 1.2:
                pts.append(p)
        wp = np.array(pts)
        d = np.linalg.norm(np.diff(wp, axis=0), axis=1)
        times = d.copy()
        times[0] *= 1.5
        times[-1] *= 1.5
        c = min_snap_coeffs(wp, times)
        fn = _spline_fn(c, times)
        tt = np.linspace(0.0, times.sum(), 4000)
        length = np.linalg.norm(np.diff(fn(tt)[0], axis=0), axis=1).sum()
        times = times * (length / v_avg) / times.sum()
        c = min_snap_coeffs(wp, times)
        dur = float(times.sum())
        info = {"waypoints": n_wp, "v_avg": v_avg}
        ref = Generated(f"minsnap-{seed}", dur, _spline_fn(c, times), info)
        if within(ref, env) and 6.0 <= dur <= 30.0:
            pk = peaks(ref)
            info["desc"] = (f"{n_wp} waypoints, avg {v_avg:.1f} m/s, peak {pk['speed']:.1f} m/s, "
                            f"{pk['accel']:.1f} m/s^2, {dur:.1f} s")
            return ref
    raise RuntimeError(f"minsnap seed {seed}: no draw within the envelope")


_LISSAJOUS = ((1, 2), (2, 1), (3, 2), (2, 3), (3, 4), (4, 3), (1, 3))


def gen_lissajous(seed: int, env: Envelope = ENVELOPE) -> Generated:
    rng = np.random.default_rng(seed)
    for _ in range(_MAX_TRIES):
        fa, fb = _LISSAJOUS[int(rng.integers(len(_LISSAJOUS)))]
        ax, ay, az = rng.uniform(1.0, 2.0), rng.uniform(0.8, 2.0), rng.uniform(0.0, 0.5)
        delta = rng.uniform(0.0, 2 * math.pi)
        path = _harmonic_path([[(ax, fa, delta)], [(ay, fb, 0.0)],
                               [(az, int(rng.integers(1, 3)), rng.uniform(0, 2 * math.pi))]])
        period = rng.uniform(8.0, 16.0)  # s per 2 pi of phase, before the envelope caps
        speed = 2 * math.pi / period * float(np.linalg.norm(path(np.linspace(0, 2 * math.pi, 500))[1], axis=1).max())
        ramp = rng.uniform(1.5, 2.5)
        laps = float(rng.choice([1.0, 1.5]))
        ref = _warped_reference(f"lissajous-{seed}", path, 2 * math.pi * laps, speed, ramp,
                                "fixed", 0.0, _rot_z(rng.uniform(-math.pi, math.pi)), {}, env)
        if ref is not None and ref.duration <= 30.0:
            pk = peaks(ref)
            ref.info.update(ratio=f"{fa}:{fb}", desc=(
                f"{fa}:{fb}, A {ax:.1f} x {ay:.1f} x {az:.1f} m, {laps:g} laps, peak "
                f"{pk['speed']:.1f} m/s, {pk['accel']:.1f} m/s^2, {ref.duration:.1f} s"))
            return ref
    raise RuntimeError(f"lissajous seed {seed}: no draw within the envelope")


def gen_circle3d(seed: int, env: Envelope = ENVELOPE) -> Generated:
    rng = np.random.default_rng(seed)
    for _ in range(_MAX_TRIES):
        radius = rng.uniform(1.0, 1.95)  # the far side is 2 r from the start
        k = int(rng.integers(1, 4))
        az = rng.uniform(0.3, 1.0)
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        # x = r cos(theta) - r, y = sign r sin(theta), z = az sin(k theta)
        path = _harmonic_path([[(radius, 1.0, math.pi / 2)], [(sign * radius, 1.0, 0.0)],
                               [(az, float(k), 0.0)]])
        heading = "centre" if rng.uniform() < 0.5 else "fixed"
        speed = rng.uniform(1.0, 4.0)
        laps = float(rng.choice([1.5, 2.0, 2.5]))
        ramp = rng.uniform(1.5, 2.5)
        yaw0 = math.pi if heading == "centre" else 0.0  # centre at -x: facing it
        if heading == "centre" and sign < 0:
            continue  # "centre" yaw = yaw0 + theta is for counter-clockwise circles
        ref = _warped_reference(f"circle3d-{seed}", path, 2 * math.pi * laps, speed, ramp,
                                heading, yaw0, np.eye(3), {}, env)
        if ref is not None and ref.duration <= 30.0:
            pk = peaks(ref)
            ref.info["desc"] = (f"r {radius:.1f} m, z {az:.1f} m x {k}/lap, {laps:g} laps, "
                                f"yaw {heading}, peak {pk['speed']:.1f} m/s, {ref.duration:.1f} s")
            return ref
    raise RuntimeError(f"circle3d seed {seed}: no draw within the envelope")


def _gen_spiral(seed: int, climb: bool, env: Envelope) -> Generated:
    rng = np.random.default_rng(seed)
    for _ in range(_MAX_TRIES):
        r0 = rng.uniform(1.0, 2.0)
        r1 = rng.uniform(1.0, 2.0)
        if abs(r0 - r1) < 0.4:
            continue  # a spiral, not a helix
        turns = rng.uniform(1.0, 2.0)
        height = rng.uniform(1.0, 1.9) if climb else -rng.uniform(0.5, 0.95)
        mirror = bool(rng.uniform() < 0.5)
        total = 2 * math.pi * turns
        path = _spiral_path(r0, r1, total, height, mirror)
        speed, ramp = rng.uniform(1.0, 3.0), rng.uniform(1.5, 2.5)
        ref = _warped_reference(f"spiral-{seed}", path, total, speed, ramp, "tangent", 0.0,
                                _rot_z(rng.uniform(-math.pi, math.pi)), {}, env)
        if ref is not None and ref.duration <= 30.0:
            pk = peaks(ref)
            ref.info["desc"] = (f"r {r0:.1f} -> {r1:.1f} m, {turns:.1f} turns, "
                                f"{'up' if climb else 'down'} {abs(height):.1f} m, "
                                f"{'cw' if mirror else 'ccw'}, peak {pk['speed']:.1f} m/s, "
                                f"yaw rate {pk['yaw_rate']:.2f} rad/s, {ref.duration:.1f} s")
            return ref
    raise RuntimeError(f"spiral seed {seed}: no draw within the envelope")


def gen_spiral_climb(seed: int, env: Envelope = ENVELOPE) -> Generated:
    return _gen_spiral(seed, True, env)


def gen_spiral_descend(seed: int, env: Envelope = ENVELOPE) -> Generated:
    return _gen_spiral(seed, False, env)


# ------------------------------------------------------------------------ yaw families
def _translation(rng: np.random.Generator, start: float, duration: float):
    """A rest-to-rest straight move (min-snap blend) of 1.5-3.5 m in a random direction."""
    dist, az = rng.uniform(1.5, 3.5), rng.uniform(-math.pi, math.pi)
    d = np.array([dist * math.cos(az), dist * math.sin(az), rng.uniform(-0.5, 0.8)])

    def move(t: np.ndarray):
        s = blend_move(t, start, duration, min_snap)
        return tuple(x[:, None] * d for x in s)

    return move, float(np.linalg.norm(d))


def _still(t: np.ndarray):
    return tuple(_zeros(t) for _ in range(4))


def _yaw_reference(name: str, duration: float, yaw_fn, move, info: dict) -> Generated:
    def fn(t: np.ndarray) -> Channels:
        p, v, a, j = move(t)
        yaw, yaw_rate = yaw_fn(t)
        return p, v, a, j, yaw, yaw_rate

    return Generated(name, duration, fn, info)


def gen_pirouette(seed: int, env: Envelope = ENVELOPE) -> Generated:
    rng = np.random.default_rng(seed)
    for _ in range(_MAX_TRIES):
        rate = rng.uniform(0.6, min(1.5, env.yaw_rate))
        turns = rng.uniform(1.0, 2.5)
        ramp = rng.uniform(0.8, 2.0)
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        moving = seed % 2 == 1
        profile = PhaseProfile(2 * math.pi * turns, rate, ramp, start=1.0)
        duration = profile.end + 1.0
        move, dist = _translation(rng, 1.0, profile.end - 1.0) if moving else (_still, 0.0)

        def yaw_fn(t, profile=profile, sign=sign):
            y, r, _, _ = profile(t)
            return sign * y, sign * r

        ref = _yaw_reference(f"pirouette-{seed}", duration, yaw_fn, move, {})
        if within(ref, env):
            ref.info["desc"] = (f"{turns:.1f} turns at {rate:.2f} rad/s "
                                f"{'ccw' if sign > 0 else 'cw'}, "
                                + (f"moving {dist:.1f} m" if moving else "in place")
                                + f", {duration:.1f} s")
            return ref
    raise RuntimeError(f"pirouette seed {seed}: no draw within the envelope")


def gen_yaw_sweep(seed: int, env: Envelope = ENVELOPE) -> Generated:
    rng = np.random.default_rng(seed)
    amp = rng.uniform(0.8, env.yaw_rate)
    f0, f1 = rng.uniform(0.05, 0.1), rng.uniform(0.2, 0.4)
    sweep = rng.uniform(12.0, 18.0)
    ramp, hold = 2.0, 1.0
    duration = sweep + 2 * hold
    moving = seed % 2 == 1
    move, dist = _translation(rng, hold, sweep) if moving else (_still, 0.0)
    grid = np.linspace(0.0, duration, int(duration * 1000) + 1)

    def rate_of(t: np.ndarray) -> np.ndarray:
        u = np.clip(t - hold, 0.0, sweep)
        phase = 2 * math.pi * (f0 * u + (f1 - f0) * u**2 / (2 * sweep))
        window = min_jerk(u / ramp)[0] * min_jerk((sweep - u) / ramp)[0]
        return amp * window * np.sin(phase)

    r_grid = rate_of(grid)
    yaw_grid = np.concatenate([[0.0], np.cumsum(0.5 * (r_grid[1:] + r_grid[:-1]) * np.diff(grid))])

    def yaw_fn(t):
        return np.interp(t, grid, yaw_grid), rate_of(t)

    ref = _yaw_reference(f"yaw-sweep-{seed}", duration, yaw_fn, move, {})
    if not within(ref, env):
        raise RuntimeError(f"yaw-sweep seed {seed}: outside the envelope")
    ref.info["desc"] = (f"yaw rate +-{amp:.2f} rad/s, {f0:.2f} -> {f1:.2f} Hz, "
                        + (f"moving {dist:.1f} m" if moving else "in place")
                        + f", {duration:.1f} s")
    return ref


def gen_yaw_step(seed: int, env: Envelope = ENVELOPE) -> Generated:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 5))
    # min-jerk peak rate 1.875 (pi / 2) / T <= yaw_rate
    t_min = 1.875 * (math.pi / 2) / env.yaw_rate
    steps, t = [], 1.0
    for _ in range(n):
        d = rng.uniform(max(2.0, t_min), 3.0)
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        steps.append((t, d, sign * math.pi / 2))
        t += d + rng.uniform(2.0, 4.0)
    duration = t

    def yaw_fn(t):
        yaw, rate = np.zeros(len(t)), np.zeros(len(t))
        for start, d, dy in steps:
            s, s1, _, _ = blend_move(t, start, d, min_jerk)
            yaw += dy * s
            rate += dy * s1
        return yaw, rate

    ref = _yaw_reference(f"yaw-step-{seed}", duration, yaw_fn, _still, {})
    if not within(ref, env):
        raise RuntimeError(f"yaw-step seed {seed}: outside the envelope")
    signs = "".join("+" if dy > 0 else "-" for _, _, dy in steps)
    ref.info["desc"] = (f"{n} steps of 90 deg ({signs}) in {min(s[1] for s in steps):.1f}-"
                        f"{max(s[1] for s in steps):.1f} s, {duration:.1f} s")
    return ref


GENERATORS: dict[str, Callable[..., Generated]] = {
    "minsnap": gen_minsnap, "lissajous": gen_lissajous, "circle3d": gen_circle3d,
    "spiral-climb": gen_spiral_climb, "spiral-descend": gen_spiral_descend,
    "pirouette": gen_pirouette, "yaw-sweep": gen_yaw_sweep, "yaw-step": gen_yaw_step,
}


def generate(family: str, seed: int, env: Envelope = ENVELOPE) -> Generated:
    """The reference of a seeded family for a seed (deterministic)."""
    return GENERATORS[family](seed, env)


# ------------------------------------------------------------------------------- entries
@dataclasses.dataclass(frozen=True)
class Ref:
    """One benchmark reference: its suite entry (spec = the CSV path) and table data."""

    family: str
    id: str
    seed: int | None
    desc: str
    entry: object


def build_references(families: Sequence[str], set_name: str, per_family: int,
                     directory: Path) -> list[Ref]:
    """Write every reference of `families` to directory/<id>.csv; the benchmark's entries."""
    standard_suite, suite_entry, _ = _eval_api()
    directory.mkdir(parents=True, exist_ok=True)
    out: list[Ref] = []
    for fam in families:
        if fam == "suite":
            if set_name != "test":
                continue  # fixed references: test set only
            for e in standard_suite:
                if not e.position_defined:
                    continue
                path = directory / f"{e.id}.csv"
                save_csv(make(e.spec), path, rate_hz=100.0)
                wind = "" if e.wind == "calm" else f", wind {e.wind}"
                out.append(Ref("suite", e.id, None, f"{e.label}{wind}",
                               dataclasses.replace(e, spec=str(path))))
            continue
        for k, seed in enumerate(family_seeds(fam, set_name, per_family)):
            ref = generate(fam, seed)
            rid = f"{fam}-{k:02d}"
            path = directory / f"{rid}.csv"
            save_csv(ref, path, rate_hz=100.0)
            out.append(Ref(fam, rid, seed, ref.info["desc"],
                           suite_entry(rid, str(path), f"{fam} seed {seed}")))
    return out


# ------------------------------------------------------------------------------ reporting
def _summary(rec: dict | None) -> dict:
    """Per-reference numbers of one learner: success, episodes, mean RMSE, crash reasons."""
    if rec is None or rec.get("error"):
        return {"success": 0, "n": 0, "rmse": None, "crashes": 0, "reasons": {},
                "error": (rec or {}).get("error", "missing")}
    agg = rec["aggregate"]
    rmse = agg["metrics"].get("pos_rmse_m", {}).get("mean")
    rmse = None if rmse is None or not math.isfinite(rmse) else round(float(rmse), 4)
    return {"success": int(agg["success_count"]), "n": int(agg["n_episodes"]), "rmse": rmse,
            "crashes": int(agg["crash_count"]), "reasons": dict(agg.get("reasons", {}))}


def _ratio(pol: dict, base: dict) -> float | None:
    if pol.get("rmse") is None or not base.get("rmse"):
        return None
    return round(pol["rmse"] / base["rmse"], 3)


def _fmt(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _reasons(counter: dict) -> str:
    return ", ".join(f"{k} x{v}" for k, v in sorted(counter.items())) or "-"


def family_summary(rows: list[dict]) -> dict:
    """Per-family numbers from the per-reference rows."""
    out = {"refs": len(rows)}
    for who in ("policy", "pid"):
        got = [r[who] for r in rows if who in r]
        if not got:
            continue
        succ, n = sum(g["success"] for g in got), sum(g["n"] for g in got)
        rm = [g["rmse"] for g in got if g["rmse"] is not None]
        reasons: Counter = Counter()
        for g in got:
            reasons.update(g["reasons"])
        out[who] = {"success": succ, "n": n, "rate": round(succ / n, 3) if n else None,
                    "median_rmse": round(statistics.median(rm), 4) if rm else None,
                    "crashes": sum(g["crashes"] for g in got), "reasons": dict(reasons)}
    ratios = [r["ratio"] for r in rows if r.get("ratio") is not None]
    if ratios:
        q = np.quantile(ratios, [0.25, 0.5, 0.75])
        out["ratio"] = {"median": round(float(q[1]), 3), "q25": round(float(q[0]), 3),
                        "q75": round(float(q[2]), 3), "n": len(ratios),
                        "share_le_1": round(sum(x <= 1.0 for x in ratios) / len(ratios), 3)}
    return out


def plot(rows: list[dict], families: Sequence[str], path: Path, title: str) -> bool:
    """Strip + box plot of the policy/PID RMSE ratio per family (log scale, a line at 1)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed (pip install matplotlib): no plot", file=sys.stderr)
        return False
    fams = [f for f in families if any(r["family"] == f and r.get("ratio") for r in rows)]
    if not fams:
        return False
    data = [[r["ratio"] for r in rows if r["family"] == f and r.get("ratio")] for f in fams]
    fig, ax = plt.subplots(figsize=(1.1 * len(fams) + 2.5, 4.5), dpi=110)
    ax.boxplot(data, whis=(0, 100), widths=0.55, showfliers=False,
               medianprops={"color": "black"})
    rng = np.random.default_rng(0)
    for i, (f, d) in enumerate(zip(fams, data, strict=True), 1):
        ok = [r["policy"]["success"] == r["policy"]["n"]
              for r in rows if r["family"] == f and r.get("ratio")]
        x = i + rng.uniform(-0.15, 0.15, len(d))
        ax.scatter(x, d, s=18, c=["tab:blue" if o else "tab:red" for o in ok], zorder=3,
                   alpha=0.8)
    ax.axhline(1.0, color="grey", lw=1, ls="--")
    ax.set_yscale("log")
    ax.set_xticks(range(1, len(fams) + 1), fams, rotation=30, ha="right")
    ax.set_ylabel("position RMSE, policy / PID")
    ax.set_title(title, fontsize=10)
    ax.text(0.01, 0.98, "red: policy failed an episode", transform=ax.transAxes, va="top",
            fontsize=8, color="tab:red")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, format="png")
    plt.close(fig)
    tmp.replace(path)
    return True


def write_report(out: Path, meta: dict, rows: list[dict], families: Sequence[str],
                 png: bool) -> str:
    fams = [f for f in families if any(r["family"] == f for r in rows)]
    summaries = {f: family_summary([r for r in rows if r["family"] == f]) for f in fams}
    overall = family_summary(rows)
    gen = [r for r in rows if r["family"] != "suite"]
    has_pol = any("policy" in r for r in rows)
    has_pid = any("pid" in r for r in rows)
    lines = [
        "# General tracking policy on reference families it never trained on", "",
        f"- command: `{meta['command']}`",
        f"- policy: `{meta['policy']}`; baseline: `{meta['baseline']}`; set `{meta['set']}`; "
        f"{meta['episodes']} episodes per reference, seeds {meta['seed']}..."
        f"{meta['seed'] + meta['episodes'] - 1} for both (initial offset and wind); wind: "
        f"{meta['wind'] or 'calm (suite entries keep their own)'}",
        f"- references flown from CSV files (`{meta['work']}/csv/{meta['set']}/*.csv`, 100 Hz) "
        "with `run_suite`, as `flightrl eval --trajectory FILE.csv` does; reference seeds "
        f"{SET_BASE[meta['set']]} + family offset + k",
        f"- envelope of the generated references: {meta['envelope_text']}; all start and end "
        "at rest",
        "- test set: this benchmark (reference seeds 900000+); checkpoint selection uses "
        "`--set validation` (950000+, no suite family), never the test set",
        "- success: not crashed and mean position error < 0.6 m (the suite entries' own options);"
        " RMSE: mean over the episodes of the 3-D position RMSE after the 2 s lead-in "
        "(a crashed episode counts what it flew); ratio = policy RMSE / PID RMSE per reference",
        f"- wall time: {meta['wall_s']:.0f} s", "",
        "## Per family", "",
        "| family | refs | policy success | PID success | policy median RMSE m | PID median "
        "RMSE m | median ratio (IQR) | policy <= PID | policy crashes | PID crashes |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]

    def srow(name: str, s: dict) -> str:
        cells = [name, str(s["refs"])]
        for who in ("policy", "pid"):
            w = s.get(who)
            cells.append(f"{w['success']}/{w['n']} ({100 * w['rate']:.0f} %)" if w and w["n"]
                         else "-")
        for who in ("policy", "pid"):
            cells.append(_fmt((s.get(who) or {}).get("median_rmse")))
        r = s.get("ratio")
        cells.append(f"{r['median']:.2f} ({r['q25']:.2f}-{r['q75']:.2f})" if r else "-")
        cells.append(f"{100 * r['share_le_1']:.0f} %" if r else "-")
        for who in ("policy", "pid"):
            w = s.get(who)
            cells.append(_reasons(w["reasons"]) if w else "-")
        return "| " + " | ".join(cells) + " |"

    for f in fams:
        lines.append(srow(f, summaries[f]))
    if gen and len(fams) > 1:
        lines.append(srow("**generated (all but suite)**", family_summary(gen)))
    lines.append(srow("**all**", overall))
    if "suite" in summaries and "policy" in summaries["suite"]:
        w = summaries["suite"]["policy"]
        lines += ["", f"The general tracker's success bar (policy success >= 80 % of the suite's position-defined "
                  f"episodes): {w['success']}/{w['n']} ({100 * w['rate']:.0f} %), "
                  f"{'met' if w['rate'] >= 0.8 else 'not met'}."]
    hover = next((r for r in rows if r["id"] == "Q0" and r.get("ratio") is not None), None)
    if hover:
        lines += ["", f"Hover (Q0, {meta.get('wind') or 'calm'}): the policy holds {hover['policy']['rmse']:.3f} m "
                  f"RMSE, the PID {hover['pid']['rmse']:.3f} m. The policy's hover error is a floor "
                  "under its RMSE on every reference."]
    if png:
        lines += ["", f"![RMSE ratio per family]({Path(meta['out']).name}.png)"]
    ms = [r for r in rows if r["family"] == "minsnap" and r.get("ratio") is not None]
    if ms:
        lines += ["", "Minimum-snap references by average speed:", "",
                  "| avg speed m/s | refs | policy success | PID success | median ratio |",
                  "|---|---|---|---|---|"]
        for v in MINSNAP_SPEEDS:
            sub = [r for r in ms if r.get("v_avg") == v]
            if sub:
                s = family_summary(sub)
                lines.append(f"| {v:.1f} | {len(sub)} | {s['policy']['success']}/{s['policy']['n']}"
                             f" | {s['pid']['success']}/{s['pid']['n']} | {s['ratio']['median']:.2f} |")
    lines += ["", "## Per reference", "",
              "| family | id | seed | reference | policy success | policy RMSE m | PID success |"
              " PID RMSE m | ratio | crash reasons (policy; PID) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cells = [r["family"], r["id"], str(r["seed"] or "-"), r["desc"]]
        for who in ("policy", "pid"):
            w = r.get(who)
            cells += ([f"{w['success']}/{w['n']}", _fmt(w["rmse"])] if w else ["-", "-"])
        cells.append(_fmt(r.get("ratio"), 2))
        cells.append(f"{_reasons((r.get('policy') or {}).get('reasons', {}))}; "
                     f"{_reasons((r.get('pid') or {}).get('reasons', {}))}")
        lines.append("| " + " | ".join(cells) + " |")
    if not (has_pol and has_pid):
        lines += ["", "(one learner only: no ratios)"]
    text = "\n".join(lines) + "\n"
    atomic.write_bytes(out.with_suffix(".md"), text.encode())
    summary = {"schema": "flightrl.general_tracking/1", **{k: meta[k] for k in (
        "command", "policy", "baseline", "set", "episodes", "seed", "wind", "wall_s")},
        "envelope": dataclasses.asdict(ENVELOPE), "families": summaries, "overall": overall,
        "references": rows}
    atomic.write_bytes(out.with_suffix(".json"), _json_text(summary).encode())
    return text


def _json_text(summary: dict) -> str:
    """The summary as JSON with one family and one reference per line (small, diffable)."""

    def one(v) -> str:
        return json.dumps(v, separators=(",", ":"))

    parts = []
    for k, v in summary.items():
        if k == "families":
            inner = ",\n".join(f"  {json.dumps(f)}: {one(x)}" for f, x in v.items())
            parts.append(f' "families": {{\n{inner}\n }}')
        elif k == "references":
            inner = ",\n".join(f"  {one(_compact(r))}" for r in v)
            parts.append(f' "references": [\n{inner}\n ]')
        else:
            parts.append(f" {json.dumps(k)}: {one(v)}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def _compact(row: dict) -> dict:
    """A per-reference row for the JSON file: no zero crash counts or empty reasons."""
    out = dict(row)
    for who in ("policy", "pid"):
        if who in out:
            out[who] = {k: v for k, v in out[who].items()
                        if not (k == "crashes" or (k == "reasons" and not v))}
    return out


def _envelope_text(e: Envelope) -> str:
    return (f"speed <= {e.speed:g} m/s, acceleration <= {e.accel:g} m/s^2, <= {e.extent:g} m "
            f"horizontally from the start, {e.down:g} m down / {e.up:g} m up, yaw rate <= "
            f"{e.yaw_rate:g} rad/s (configs/experiments/quad-track-v6.toml: RandomReferences speed=5, "
            "accel 10, random curves extent 4 m, down 1 / up 2 m)")


# ----------------------------------------------------------------------------------- main
def _families(text: str | None, set_name: str) -> list[str]:
    if not text:
        return [f for f in FAMILIES if f != "suite" or set_name == "test"]
    fams = [f.strip() for f in text.split(",") if f.strip()]
    bad = [f for f in fams if f not in FAMILIES]
    if bad:
        raise SystemExit(f"unknown famil{'ies' if len(bad) > 1 else 'y'} {', '.join(bad)}; "
                         f"known: {', '.join(FAMILIES)}")
    if set_name != "test" and "suite" in fams:
        raise SystemExit("the suite family is fixed (no seeds): it is in the test set only")
    return fams


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default="policies/quad-track.pt",
                   help="policy .pt file (default policies/quad-track.pt)")
    p.add_argument("--controller", default="pid", help="baseline controller (default pid)")
    p.add_argument("--no-pid", action="store_true", help="skip the baseline")
    p.add_argument("--no-policy", action="store_true", help="skip the policy (baseline only)")
    p.add_argument("--families", help=f"comma-separated, of {', '.join(FAMILIES)} (default all)")
    p.add_argument("--per-family", type=int, default=10,
                   help="seeded references per family (default 10)")
    p.add_argument("--episodes", type=int, default=3, help="episodes per reference (default 3)")
    p.add_argument("--set", dest="set_name", choices=sorted(SET_BASE), default="test",
                   help="test (the benchmark, default) or validation (checkpoint selection)")
    p.add_argument("--seed", type=int, default=None,
                   help="first episode seed (default: the set's base, 900000 / 950000)")
    p.add_argument("--wind", default=None,
                   help="wind spec for every calm reference, e.g. dryden:severity=3 "
                        "(default: calm; the suite's wind entries keep their own)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    p.add_argument("--out", default="bench/results/general_tracking",
                   help="output prefix of .md/.json/.png (default bench/results/general_tracking)")
    p.add_argument("--work", default="logs/general_tracking",
                   help="CSV files and eval.json (default logs/general_tracking)")
    p.add_argument("--flights", action="store_true", help="also keep every flight log")
    p.add_argument("--report-only", action="store_true",
                   help="fly nothing: rewrite the report from the eval.json files in --work "
                        "(give the options of the run that wrote them)")
    args = p.parse_args(argv)
    if args.per_family < 1 or args.episodes < 1:
        raise SystemExit("--per-family and --episodes must be >= 1")
    if args.no_pid and args.no_policy:
        raise SystemExit("nothing to fly: --no-pid and --no-policy")
    families = _families(args.families, args.set_name)
    seed = SET_BASE[args.set_name] if args.seed is None else args.seed
    out, work = Path(args.out), Path(args.work)
    command = "python bench/general_tracking.py " + " ".join(argv if argv is not None else sys.argv[1:])
    _, _, run_suite = _eval_api()
    t0 = time.perf_counter()
    refs = build_references(families, args.set_name, args.per_family,
                            work / "csv" / args.set_name)
    print(f"{len(refs)} references in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    learners = ([] if args.no_policy else [("policy", args.policy)]) + (
        [] if args.no_pid else [("pid", args.controller)])
    results = {}
    if args.report_only:
        for name, _ in learners:
            path = work / args.set_name / name / "eval.json"
            results[name] = json.loads(path.read_text())
        command = next(iter(results.values()))["command"]
        learners = []
    for name, agent in learners:
        t1 = time.perf_counter()
        kw = {"workers": args.workers} | ({"backend": "processes"} if args.workers > 1 else {})
        res = run_suite(agent, [r.entry for r in refs], episodes=args.episodes, seed=seed,
                        wind=args.wind, out_dir=(work / args.set_name / name) if args.flights else None,
                        progress=True, command=command, **kw)
        if not args.flights:
            path = work / args.set_name / name / "eval.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic.write_bytes(path, json.dumps(res, default=_json_default).encode())
        results[name] = res
        print(f"{name}: {time.perf_counter() - t1:.0f} s", file=sys.stderr)
    rows = []
    for r in refs:
        row = {"family": r.family, "id": r.id, "seed": r.seed, "desc": r.desc}
        if r.family == "minsnap":
            row["v_avg"] = MINSNAP_SPEEDS[r.seed % len(MINSNAP_SPEEDS)]
        for name, res in results.items():
            row[name] = _summary(res["manoeuvres"].get(r.id))
        if "policy" in row and "pid" in row:
            row["ratio"] = _ratio(row["policy"], row["pid"])
        rows.append(row)
    meta = {"command": command, "policy": None if args.no_policy else args.policy,
            "baseline": None if args.no_pid else args.controller, "set": args.set_name,
            "episodes": args.episodes, "seed": seed, "wind": args.wind,
            "wall_s": round(sum(r.get("wall_s", 0.0) for r in results.values())
                            if args.report_only else time.perf_counter() - t0, 1),
            "work": str(work), "out": str(out),
            "envelope_text": _envelope_text(ENVELOPE)}
    png = False
    if "policy" in results and "pid" in results:
        png = plot(rows, FAMILIES, out.with_suffix(".png"),
                   f"{args.policy} vs {args.controller}, set {args.set_name}, "
                   f"{args.episodes} ep/ref, wind {args.wind or 'calm'}")
    text = write_report(out, meta, rows, FAMILIES, png)
    print(text)
    return 0


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


if __name__ == "__main__":
    raise SystemExit(main())
