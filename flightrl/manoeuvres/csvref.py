"""Trajectory CSV files: `load_csv(path) -> Reference` and `save_csv(ref, path)`.

Format: a header line, then one row per sample, columns in any order.
- required  t,x,y,z      t in s, starting at 0 and strictly increasing (irregular steps are
                          fine); x, y, z in m, ENU, relative to the start point.
- optional  yaw          ENU heading in rad.
- optional  qw,qx,qy,qz  attitude target (unit, within 1e-3); otherwise the attitude comes from
                          differential flatness of the position spline and the yaw.
- optional  vx,vy,vz     velocity in m/s (position then uses cubic Hermite interpolation).
- optional  p,q,r        body rates in rad/s.
Groups are all-or-nothing. Missing derivatives are taken from the interpolants: a C2 cubic spline
of position (or C1 Hermite with the given velocity), a C2 rotation spline on SO(3) for the
quaternions, a cubic spline of the unwrapped yaw. Unknown columns are ignored with one warning.
Errors are ValueError (FileNotFoundError for a missing file) reading `path:line: what is wrong`.
"""

from __future__ import annotations

import csv
import math
import os
import warnings
from array import array

import numpy as np

from flightrl import atomic
from flightrl.frames import quat_to_euler
from flightrl.manoeuvres.base import Reference, RefSample, wrap_angle
from flightrl.manoeuvres.flatness import flat_attitude

DEFAULT_MAX_ROWS = 2_000_000
REQUIRED = ("t", "x", "y", "z")
GROUPS = {
    "quaternion": ("qw", "qx", "qy", "qz"),
    "velocity": ("vx", "vy", "vz"),
    "body-rate": ("p", "q", "r"),
}
COLUMNS = ("t", "x", "y", "z", "yaw", "qw", "qx", "qy", "qz", "vx", "vy", "vz", "p", "q", "r")
QUAT_TOL = 1e-3


class CsvReference(Reference):
    """A Reference interpolated from trajectory samples (see the module docstring).

    t (N,) s; pos (N, 3) m; optional yaw (N,) rad, quat (N, 4) (w, x, y, z), vel (N, 3) m/s,
    rates (N, 3) rad/s. `path` (used as the spec) is the file it came from, if any.
    """

    name = "csv"

    def __init__(
        self,
        t: np.ndarray,
        pos: np.ndarray,
        yaw: np.ndarray | None = None,
        quat: np.ndarray | None = None,
        vel: np.ndarray | None = None,
        rates: np.ndarray | None = None,
        path: str = "<memory>",
    ):
        # scipy is imported here, not at the top: it costs ~0.5 s, and most runs read no CSV
        from scipy.interpolate import CubicHermiteSpline, CubicSpline, PchipInterpolator
        from scipy.spatial.transform import Rotation, RotationSpline

        self.path = path
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or len(t) < 2 or t[0] != 0.0 or np.any(np.diff(t) <= 0):
            raise ValueError(f"{path}: t must be 1-D, start at 0, strictly increase, >= 2 samples")
        self.duration = float(t[-1])
        with np.errstate(all="ignore"):
            if vel is not None:
                self._pos = CubicHermiteSpline(t, pos, vel)
            else:
                self._pos = CubicSpline(t, pos)
            self._yaw = None if yaw is None else CubicSpline(t, np.unwrap(yaw))
            self._rot = None
            if quat is not None:
                q = np.asarray(quat, dtype=float)
                q = q / np.linalg.norm(q, axis=-1, keepdims=True)
                self._rot = RotationSpline(t, Rotation.from_quat(q[:, [1, 2, 3, 0]]))
            self._rates = None if rates is None else PchipInterpolator(t, rates)
        polys = [self._pos, self._yaw, self._rates, getattr(self._rot, "interpolator", None)]
        if not all(np.all(np.isfinite(f.c)) for f in polys if f is not None):
            raise ValueError(
                f"{path}: the samples cannot be interpolated in double precision (t steps too "
                "small or values too large)"
            )
        present = set(REQUIRED) | ({"yaw"} if yaw is not None else set())
        for group, values in (("quaternion", quat), ("velocity", vel), ("body-rate", rates)):
            if values is not None:
                present.update(GROUPS[group])
        self.columns = [c for c in COLUMNS if c in present]  # the columns it was built from

    @property
    def spec(self) -> str:
        return self.path

    def _sample(self, t: np.ndarray) -> RefSample:
        pos, vel, acc = self._pos(t), self._pos(t, 1), self._pos(t, 2)
        if self._rot is not None:
            quat = self._rot(t).as_quat()[:, [3, 0, 1, 2]]
            rates = self._rot(t, 1)  # body-frame angular rate
            yaw = self._yaw(t) if self._yaw is not None else quat_to_euler(quat)[:, 2]
        else:
            yaw = self._yaw(t) if self._yaw is not None else np.zeros(len(t))
            yaw_rate = self._yaw(t, 1) if self._yaw is not None else np.zeros(len(t))
            quat, rates = flat_attitude(acc, self._pos(t, 3), yaw, yaw_rate)
        if self._rates is not None:
            rates = self._rates(t)
        return RefSample(t, pos, vel, acc, quat, rates, wrap_angle(yaw))


def _fail(path: str, line: int, message: str) -> ValueError:
    return ValueError(f"{path}:{line}: {message}")


def _decoded_lines(f, path: str):
    """Yield the lines of a binary file as text, failing with the line number on bad UTF-8."""
    for number, raw in enumerate(f, 1):
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise _fail(path, number, "not UTF-8 text") from None
        yield text.removeprefix("\ufeff") if number == 1 else text


def _read_header(path: str, row: list[str], line: int) -> tuple[list[str], dict[str, int]]:
    names = [cell.strip().lower() for cell in row]
    index: dict[str, int] = {}
    for i, name in enumerate(names):
        if not name:
            raise _fail(path, line, f"column {i + 1} of the header has an empty name")
        if name in index:
            raise _fail(path, line, f"duplicate column name {name!r}")
        index[name] = i
    missing = [c for c in REQUIRED if c not in index]
    if missing:
        raise _fail(
            path,
            line,
            f"missing required column(s) {', '.join(missing)}; the header "
            f"must contain t, x, y, z (found: {', '.join(names)})",
        )
    for group, cols in GROUPS.items():
        have = [c for c in cols if c in index]
        if have and len(have) != len(cols):
            lacking = [c for c in cols if c not in index]
            raise _fail(
                path,
                line,
                f"{group} columns are only partly given: have "
                f"{', '.join(have)}, missing {', '.join(lacking)}",
            )
    extra = [n for n in names if n not in COLUMNS]
    if extra:
        warnings.warn(
            f"{path}: ignoring unknown column(s) {', '.join(extra)}; known columns: "
            f"{', '.join(COLUMNS)}",
            stacklevel=3,
        )
    return names, {n: i for n, i in index.items() if n in COLUMNS}


def load_csv(path: str | os.PathLike, max_rows: int = DEFAULT_MAX_ROWS) -> CsvReference:
    """Load a trajectory CSV (streamed line by line; more than `max_rows` rows is refused)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: trajectory file not found")
    if os.path.isdir(path):
        raise ValueError(f"{path}: is a directory, expected a .csv trajectory file")
    names: list[str] | None = None
    used: dict[str, int] = {}
    cols: dict[str, array] = {}
    line, rows, t_prev = 0, 0, -math.inf
    try:
        with open(path, "rb") as f:
            reader = csv.reader(_decoded_lines(f, path))
            for row in reader:
                line = reader.line_num
                if not row or all(not cell.strip() for cell in row):
                    continue  # blank line
                if names is None:
                    names, used = _read_header(path, row, line)
                    cols = {n: array("d") for n in used}
                    continue
                rows += 1
                if rows > max_rows:
                    raise _fail(
                        path,
                        line,
                        f"more than {max_rows} data rows; refusing to load "
                        "(pass a larger max_rows to allow it)",
                    )
                if len(row) != len(names):
                    raise _fail(
                        path, line, f"expected {len(names)} fields as in the header, got {len(row)}"
                    )
                values = {}
                for name, i in used.items():
                    cell = row[i].strip()
                    try:
                        v = float(cell)
                    except ValueError:
                        raise _fail(
                            path, line, f"column {name!r}: {cell!r} is not a number"
                        ) from None
                    if not math.isfinite(v):
                        raise _fail(path, line, f"column {name!r}: {cell!r} is not finite")
                    values[name] = v
                t = values["t"]
                if rows == 1 and t != 0.0:
                    raise _fail(path, line, f"t must start at 0, got t={t!r}")
                if rows > 1 and not t > t_prev:
                    raise _fail(
                        path, line, f"t must be strictly increasing, got t={t!r} after t={t_prev!r}"
                    )
                t_prev = t
                if "qw" in values:
                    norm = math.sqrt(sum(values[c] ** 2 for c in GROUPS["quaternion"]))
                    if abs(norm - 1.0) > QUAT_TOL:
                        raise _fail(
                            path,
                            line,
                            f"quaternion (qw, qx, qy, qz) has norm {norm:.6g}; "
                            f"it must be unit within {QUAT_TOL:g}",
                        )
                for name, v in values.items():
                    cols[name].append(v)
    except csv.Error as err:
        raise _fail(path, line + 1, f"malformed CSV: {err}") from None
    if names is None:
        raise _fail(path, 1, "empty file; expected a header line with t, x, y, z")
    if rows < 2:
        raise _fail(path, max(line, 1), f"need at least 2 data rows, found {rows}")

    def group(names_: tuple[str, ...]) -> np.ndarray | None:
        if names_[0] not in cols:
            return None
        return np.stack([np.frombuffer(cols[n], dtype=float) for n in names_], axis=-1)

    try:
        return CsvReference(
            np.frombuffer(cols["t"], dtype=float).copy(),
            group(("x", "y", "z")),
            yaw=np.frombuffer(cols["yaw"], dtype=float).copy() if "yaw" in cols else None,
            quat=group(GROUPS["quaternion"]),
            vel=group(GROUPS["velocity"]),
            rates=group(GROUPS["body-rate"]),
            path=path,
        )
    except (ValueError, ArithmeticError) as err:
        message = str(err).removeprefix(f"{path}: ")
        raise ValueError(f"{path}: cannot interpolate the samples: {message}") from None


def save_csv(ref: Reference, path: str | os.PathLike, rate_hz: float = 100.0) -> None:
    """Sample `ref` on a uniform grid over [0, duration] (both ends included) and write a CSV.

    Columns: t,x,y,z,yaw,qw,qx,qy,qz,vx,vy,vz,p,q,r. Quaternion signs are made continuous and
    yaw is unwrapped. The file is written atomically (`flightrl.atomic`).
    """
    path = os.fspath(path)
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz={rate_hz!r} must be a positive number")
    if not ref.duration > 0:
        raise ValueError(f"cannot save {ref.name!r}: duration {ref.duration!r} s is not > 0")
    n = max(2, int(math.ceil(ref.duration * rate_hz - 1e-9)) + 1)
    t = np.linspace(0.0, ref.duration, n)
    s = ref.sample(t)
    quat = s.quat.copy()
    flips = np.sign(np.sum(quat[1:] * quat[:-1], axis=-1))
    quat[1:] *= np.cumprod(np.where(flips == 0, 1.0, flips))[:, None]
    data = np.column_stack([t, s.pos, np.unwrap(s.yaw), quat, s.vel, s.rates])

    def fill(f) -> None:
        f.write((",".join(COLUMNS) + "\n").encode())
        np.savetxt(f, data, fmt="%.12g", delimiter=",")

    atomic.write(path, fill)
