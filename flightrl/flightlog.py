"""Flight logs: one episode per ``.npz`` file, readable with numpy alone.

Schema version 1
================
A flight log is an uncompressed-or-deflated numpy ``.npz`` archive (``np.load(path)`` opens it;
no pickles). N is the number of steps. Arrays are float64 unless noted. Frames: world ENU (z up),
body FLU, quaternions (w, x, y, z) rotating body FLU into world ENU; SI units.

Required arrays
---------------
=================  ========  =====================================================
key                shape     meaning
=================  ========  =====================================================
``t``              (N,)      sim time of the step, s
``pos``            (N, 3)    position, m, ENU
``vel``            (N, 3)    velocity, m/s, ENU
``quat``           (N, 4)    attitude (w, x, y, z), body FLU -> world ENU
``rates``          (N, 3)    body rates p, q, r, rad/s, FLU
``action``         (N, A)    normalised action sent to the aircraft
``reward``         (N,)      reward of the step
``ref_pos``        (N, 3)    reference position, m, ENU
``ref_vel``        (N, 3)    reference velocity, m/s, ENU
``ref_quat``       (N, 4)    reference attitude (w, x, y, z)
``ref_rates``      (N, 3)    reference body rates, rad/s, FLU
``meta_json``      ()        0-d unicode array: the JSON metadata object below
=================  ========  =====================================================

Optional arrays
---------------
=======================  ===========  ==========================================
``lookahead``            (N, K, 3)    world positions of the K look-ahead points, m
``rotor_rpm``            (N, R)       rotor speeds, rpm
``wind``                 (N, 3)       wind velocity at the aircraft, m/s, ENU
``reward_term/<name>``   (N,)         one reward term (``<name>`` has no "/")
``extra/<name>``         (N, ...)     any per-step array, e.g. ``q_value``, ``td_error``
=======================  ===========  ==========================================

Metadata (``meta_json``)
------------------------
``schema_version`` (int, 1), ``flightrl_version`` (str), ``jsbsim_version`` (str, "" if
unknown), ``aircraft`` (str), ``manoeuvre`` (JSON: the manoeuvre spec), ``seed`` (int or null),
``wind_spec`` (JSON: the wind model spec), ``sim_rate_hz``, ``agent_rate_hz`` (float),
``initial_conditions`` (object of floats, human-facing ICs), ``initial_state`` (object: the
initial state), ``ic`` (object of floats/strings: the env/JSBSim ICs needed to re-simulate,
opaque), ``controller`` (str: controller or policy identity), ``episode_return`` (float),
``terminated``, ``truncated`` (bool), ``reason`` (str, "" if none), ``success`` (bool or null),
``action_names`` (list of A str, or empty), ``vehicle`` (object: geometry for visualisation,
e.g. ``kind``, ``arm_length_m``, ``rotor_radius_m``; see ``flightrl.viz.rerun``), ``events`` (list of objects
``{"t": s, "kind": "gust" | "phase" | ..., "message": str}``), ``extra`` (object, free form).

Readers accept any file whose ``schema_version`` is <= theirs and reject newer ones.

Loading checks every member's ``.npy`` header (dtype and shape) before it reads any data, so a
crafted file cannot make it allocate more than a real log of that size would: at most
``MAX_STEPS`` steps, ``MAX_META_BYTES`` of metadata and ``MAX_BYTES`` in all, and no more than
``MAX_EXPANSION`` times the file's size (plus ``EXPANSION_SLACK``) once decompressed.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.metadata
import json
import os
import sys
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import flightrl
from flightrl import atomic

SCHEMA_VERSION = 1

# Bounds checked on the headers of a file before anything is read (see the module docstring).
MAX_STEPS = 1_000_000  # the env's longest episode (flightrl.envs.flight_env.MAX_EPISODE_STEPS)
MAX_META_BYTES = 16 << 20
MAX_BYTES = 2 << 30  # all arrays, decompressed
MAX_EXPANSION = 50  # real logs decompress to ~3 times their size
EXPANSION_SLACK = 64 << 20

REQUIRED_ARRAYS = (
    "t", "pos", "vel", "quat", "rates", "action", "reward",
    "ref_pos", "ref_vel", "ref_quat", "ref_rates",
)
OPTIONAL_ARRAYS = ("lookahead", "rotor_rpm", "wind")
TERM_PREFIX = "reward_term/"
EXTRA_PREFIX = "extra/"
META_KEY = "meta_json"

# Trailing shape of each array (None: any size, checked for rank only).
_TRAILING: dict[str, tuple[int | None, ...]] = {
    "t": (), "pos": (3,), "vel": (3,), "quat": (4,), "rates": (3,), "action": (None,),
    "reward": (), "ref_pos": (3,), "ref_vel": (3,), "ref_quat": (4,), "ref_rates": (3,),
    "lookahead": (None, 3), "rotor_rpm": (None,), "wind": (3,),
}


@dataclass
class FlightLog:
    """One episode: per-step arrays (see the module docstring for shapes/units) and metadata."""

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    quat: np.ndarray
    rates: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    ref_pos: np.ndarray
    ref_vel: np.ndarray
    ref_quat: np.ndarray
    ref_rates: np.ndarray
    reward_terms: dict[str, np.ndarray] = field(default_factory=dict)
    lookahead: np.ndarray | None = None
    rotor_rpm: np.ndarray | None = None
    wind: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    # --- metadata (stored in meta_json) ---
    schema_version: int = SCHEMA_VERSION
    flightrl_version: str = flightrl.__version__
    jsbsim_version: str = ""
    aircraft: str = ""
    manoeuvre: Any = None
    seed: int | None = None
    wind_spec: Any = None
    sim_rate_hz: float = 0.0
    agent_rate_hz: float = 0.0
    initial_conditions: dict[str, float] = field(default_factory=dict)
    initial_state: dict[str, Any] = field(default_factory=dict)
    ic: dict[str, Any] = field(default_factory=dict)
    controller: str = ""
    episode_return: float = float("nan")
    terminated: bool = False
    truncated: bool = False
    reason: str = ""
    success: bool | None = None
    action_names: list[str] = field(default_factory=list)
    vehicle: dict[str, Any] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(np.shape(self.t)[0]) if np.ndim(self.t) else 0

    @property
    def n_actions(self) -> int:
        return int(np.shape(self.action)[1]) if np.ndim(self.action) == 2 else 0

    def meta(self) -> dict[str, Any]:
        """The metadata fields as a plain dict (what goes into ``meta_json``)."""
        return {name: getattr(self, name) for name in META_FIELDS}

    def arrays(self) -> dict[str, np.ndarray]:
        """All per-step arrays under their npz keys (optional ones only when present)."""
        out = {name: getattr(self, name) for name in REQUIRED_ARRAYS}
        for name in OPTIONAL_ARRAYS:
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        for name, value in self.reward_terms.items():
            out[TERM_PREFIX + name] = value
        for name, value in self.extras.items():
            out[EXTRA_PREFIX + name] = value
        return out

    def validate(self) -> None:
        """Check array shapes and metadata types; raise ValueError describing the first problem."""
        if np.ndim(self.t) != 1:
            raise ValueError(f"array 't' has shape {np.shape(self.t)}, expected (N,)")
        n = self.n_steps
        for key, value in self.arrays().items():
            arr = np.asarray(value)
            if arr.dtype.kind not in "fiub":
                raise ValueError(f"array {key!r} has non-numeric dtype {arr.dtype}")
            if key.startswith(EXTRA_PREFIX):
                if arr.ndim < 1 or arr.shape[0] != n:
                    raise ValueError(f"array {key!r} has shape {arr.shape}, expected ({n}, ...)")
                continue
            trailing = () if key.startswith(TERM_PREFIX) else _TRAILING[key]
            ok = arr.ndim == 1 + len(trailing) and arr.shape[0] == n and all(
                want is None or got == want for got, want in zip(arr.shape[1:], trailing, strict=True)
            )
            if not ok:
                expected = ", ".join([str(n)] + ["*" if w is None else str(w) for w in trailing])
                raise ValueError(
                    f"array {key!r} has shape {arr.shape}, expected ({expected}"
                    + (",)" if not trailing else ")")
                )
        for name in list(self.reward_terms) + list(self.extras):
            if not name or "/" in name:
                raise ValueError(f"bad array name {name!r} (empty or contains '/')")
        if self.action_names and len(self.action_names) != self.n_actions:
            raise ValueError(
                f"{len(self.action_names)} action_names for {self.n_actions} action columns"
            )
        if not isinstance(self.schema_version, int) or isinstance(self.schema_version, bool):
            raise ValueError(f"schema_version {self.schema_version!r} is not an int")
        if self.seed is not None and (
            not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool)
        ):
            raise ValueError(f"seed {self.seed!r} is not an int or None")
        if self.success is not None and not isinstance(self.success, (bool, np.bool_)):
            raise ValueError(f"success {self.success!r} is not a bool or None")
        for name in ("terminated", "truncated"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} {getattr(self, name)!r} is not a bool")
        if not isinstance(self.reason, str):
            raise ValueError(f"reason {self.reason!r} is not a str")


_ARRAY_FIELDS = set(REQUIRED_ARRAYS) | set(OPTIONAL_ARRAYS) | {"reward_terms", "extras"}
META_FIELDS: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(FlightLog) if f.name not in _ARRAY_FIELDS
)


# --------------------------------------------------------------------------------------------
# Files


def save(log: FlightLog, path: str | os.PathLike, *, compress: bool = True) -> Path:
    """Validate and write `log` to `path` atomically (`flightrl.atomic`); return the path."""
    path = Path(path)
    try:
        log.validate()
    except ValueError as e:
        raise ValueError(f"{path}: cannot save flight log ({e})") from None
    arrays = {k: np.asarray(v) for k, v in log.arrays().items()}
    arrays[META_KEY] = np.array(json.dumps(log.meta(), default=_json_default, sort_keys=True))
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic.savez(path, arrays, compress=compress)
    return path


def load(path: str | os.PathLike) -> FlightLog:
    """Read a flight log; ValueError naming the file if it is not a valid, supported one.

    The headers are checked first (see the module docstring): nothing is decompressed for a
    member whose dtype, shape or size is wrong."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such flight log")
    with _open_archive(path) as zf:
        headers = _read_headers(path, zf)
        if META_KEY not in headers:
            raise ValueError(f"{path}: not a flightrl flight log (no {META_KEY!r} entry)")
        meta = _read_meta(path, zf, headers[META_KEY])
        version = meta.get("schema_version")
        if not isinstance(version, int) or isinstance(version, bool) or version < 1:
            raise ValueError(f"{path}: not a flightrl flight log (schema_version {version!r})")
        if version > SCHEMA_VERSION:
            raise ValueError(
                f"{path}: schema version {version} is newer than this flightrl supports "
                f"({SCHEMA_VERSION})"
            )
        known = {k: h for k, h in headers.items() if k in _KNOWN or k.startswith(_PREFIXES)}
        for key in REQUIRED_ARRAYS:
            if key not in known:
                raise ValueError(f"{path}: missing array {key!r}")
        _check_sizes(path, known)
        kwargs: dict[str, Any] = {k: meta[k] for k in META_FIELDS if k in meta}
        # Placeholders of the declared dtypes and shapes (no memory): the log is validated
        # before a single array is read.
        _validated(path, kwargs, {k: np.broadcast_to(np.zeros((), h.dtype), h.shape)
                                  for k, h in known.items()})
        raw = {k: _read_member(path, zf, h) for k, h in known.items()}
    return _validated(path, kwargs, raw)


@dataclass(frozen=True)
class _Header:
    member: zipfile.ZipInfo
    version: tuple[int, int]
    shape: tuple[int, ...]
    fortran: bool
    dtype: np.dtype

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape, dtype=object)) * self.dtype.itemsize


_KNOWN = set(REQUIRED_ARRAYS) | set(OPTIONAL_ARRAYS)
_PREFIXES = (TERM_PREFIX, EXTRA_PREFIX)
_HEADER_READERS = {(1, 0): np.lib.format.read_array_header_1_0,
                   (2, 0): np.lib.format.read_array_header_2_0}


def _open_archive(path: Path) -> zipfile.ZipFile:
    try:
        with open(path, "rb") as f:
            magic = f.read(6)
    except OSError as e:
        raise ValueError(f"{path}: not a flightrl flight log ({_why(e)})") from None
    if magic == b"\x93NUMPY":
        raise ValueError(f"{path}: not a flightrl flight log (a .npy array, not an npz archive)")
    try:
        return zipfile.ZipFile(path)
    except Exception as e:  # BadZipFile, truncated central directory, ...
        raise ValueError(f"{path}: not a flightrl flight log ({_why(e)})") from None


def _read_headers(path: Path, zf: zipfile.ZipFile) -> dict[str, _Header]:
    """The .npy header of every member (magic, dtype, shape), reading nothing else."""
    out: dict[str, _Header] = {}
    for info in zf.infolist():
        if not info.filename.endswith(".npy"):
            raise ValueError(f"{path}: not a flightrl flight log (member {info.filename!r} is "
                             "not a .npy array)")
        key = info.filename[:-4]
        try:
            with zf.open(info) as fp:
                version = np.lib.format.read_magic(fp)
                reader = _HEADER_READERS.get(version)
                if reader is None:
                    raise ValueError(f"unsupported .npy format version {version}")
                shape, fortran, dtype = reader(fp)
        except Exception as e:  # bad magic, bad header, zlib / CRC errors, truncation
            raise ValueError(f"{path}: not a flightrl flight log (corrupt archive: member "
                             f"{key!r}: {_why(e)})") from None
        if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None:
            raise ValueError(f"{path}: array {key!r} has dtype {dtype}, not a plain numeric one")
        out[key] = _Header(info, version, tuple(int(d) for d in shape), bool(fortran), dtype)
    return out


def _read_meta(path: Path, zf: zipfile.ZipFile, h: _Header) -> dict[str, Any]:
    if h.dtype.kind != "U" or h.shape != () or h.nbytes > MAX_META_BYTES:
        raise ValueError(f"{path}: not a flightrl flight log (bad {META_KEY}: a {h.dtype} array "
                         f"of shape {h.shape}, expected a unicode scalar of at most "
                         f"{MAX_META_BYTES >> 20} MiB)")
    try:
        meta = json.loads(str(_read_member(path, zf, h)[()]))
    except (ValueError, TypeError, IndexError) as e:
        raise ValueError(f"{path}: not a flightrl flight log (bad {META_KEY}: {e})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: not a flightrl flight log ({META_KEY} is not an object)")
    return meta


def _check_sizes(path: Path, headers: Mapping[str, _Header]) -> None:
    """The bounds of the module docstring, on the declared shapes."""
    n = headers["t"].shape[0] if len(headers["t"].shape) == 1 else 0
    if n > MAX_STEPS:
        raise ValueError(f"{path}: {n:,} steps, more than a flight log may have ({MAX_STEPS:,})")
    total = sum(h.nbytes for h in headers.values())
    budget = min(MAX_BYTES, EXPANSION_SLACK + MAX_EXPANSION * path.stat().st_size)
    if total > budget:
        raise ValueError(f"{path}: not a flightrl flight log (its arrays would take "
                         f"{total / 2**20:,.0f} MiB, more than {budget / 2**20:,.0f} MiB for a "
                         "file of this size)")


def _read_member(path: Path, zf: zipfile.ZipFile, h: _Header) -> np.ndarray:
    try:
        with zf.open(h.member) as fp:
            return np.lib.format.read_array(fp, allow_pickle=False)
    except Exception as e:  # CRC errors, zlib errors, truncated members
        raise ValueError(f"{path}: not a flightrl flight log (corrupt archive: "
                         f"{_why(e)})") from None


def _validated(path: Path, meta: dict[str, Any], raw: dict[str, np.ndarray]) -> FlightLog:
    kwargs = dict(meta)
    kwargs.update({k: raw[k] for k in REQUIRED_ARRAYS + OPTIONAL_ARRAYS if k in raw})
    kwargs["reward_terms"] = _prefixed(raw, TERM_PREFIX)
    kwargs["extras"] = _prefixed(raw, EXTRA_PREFIX)
    try:
        log = FlightLog(**kwargs)
        log.validate()
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: {e}") from None
    return log


def _prefixed(raw: Mapping[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {k[len(prefix):]: v for k, v in raw.items() if k.startswith(prefix)}


def _why(e: BaseException) -> str:
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (Path, os.PathLike)):
        return os.fspath(obj)
    raise TypeError(f"metadata value {obj!r} of type {type(obj).__name__} is not JSON-able")


@functools.lru_cache(maxsize=1)
def jsbsim_version() -> str:
    """Installed JSBSim Python package version, "" if none (does not import jsbsim)."""
    mod = sys.modules.get("jsbsim")
    if mod is not None and getattr(mod, "__version__", None):
        return str(mod.__version__)
    try:
        return importlib.metadata.version("jsbsim")
    except importlib.metadata.PackageNotFoundError:
        return ""


# --------------------------------------------------------------------------------------------
# Recording


class EpisodeRecorder:
    """Per-step buffer for one episode: preallocated numpy arrays that double when full.

    ``append`` costs about 3 us per step. The first step fixes the shapes (A actions, K look-ahead
    points, R rotors); an optional array or term first seen later is back-filled with NaN, one
    missing at a step stays NaN. Values are copied, so callers may reuse their arrays.
    """

    def __init__(self, capacity: int = 1024) -> None:
        self._capacity0 = max(int(capacity), 1)
        self.clear()

    def clear(self) -> None:
        """Drop everything recorded so far."""
        self._n = 0
        self._cap = 0
        self._bufs: dict[str, np.ndarray] = {}
        self._terms: dict[str, np.ndarray] = {}
        self._extras: dict[str, np.ndarray] = {}
        self._req: tuple[np.ndarray, ...] = ()

    def __len__(self) -> int:
        return self._n

    def append(
        self,
        *,
        t: float,
        pos: np.ndarray,
        vel: np.ndarray,
        quat: np.ndarray,
        rates: np.ndarray,
        action: np.ndarray,
        reward: float,
        ref_pos: np.ndarray,
        ref_vel: np.ndarray,
        ref_quat: np.ndarray,
        ref_rates: np.ndarray,
        reward_terms: Mapping[str, float] | None = None,
        lookahead: np.ndarray | None = None,
        rotor_rpm: np.ndarray | None = None,
        wind: np.ndarray | None = None,
        extras: Mapping[str, Any] | None = None,
    ) -> None:
        """Record one step (units and frames as in the module docstring)."""
        values = (t, pos, vel, quat, rates, action, reward, ref_pos, ref_vel, ref_quat, ref_rates)
        i = self._n
        if i >= self._cap:
            if not self._cap:
                self._start(values)
            else:
                self._grow()
        try:
            for buf, value in zip(self._req, values, strict=True):
                buf[i] = value
            if lookahead is not None:
                self._put(self._bufs, "lookahead", i, lookahead)
            if rotor_rpm is not None:
                self._put(self._bufs, "rotor_rpm", i, rotor_rpm)
            if wind is not None:
                self._put(self._bufs, "wind", i, wind)
            if reward_terms:
                for name, value in reward_terms.items():
                    self._put(self._terms, name, i, value)
            if extras:
                for name, value in extras.items():
                    self._put(self._extras, name, i, value)
        except (ValueError, TypeError) as e:
            msg = self._diagnose(values, e)
            raise ValueError(f"EpisodeRecorder.append step {i}: {msg}") from None
        self._n = i + 1

    def view(self, **meta: Any) -> FlightLog:
        """The steps so far as a FlightLog of views (no copy; valid until the next append)."""
        return self._log(copy=False, meta=meta)

    def finish(self, meta: Mapping[str, Any] | None = None, **more: Any) -> FlightLog:
        """Return the episode as a FlightLog (copied, validated) and clear the recorder.

        `meta` / `more` set metadata fields by name (see ``META_FIELDS``); versions are filled
        in, and ``episode_return`` defaults to the sum of the rewards.
        """
        fields = {**(meta or {}), **more}
        log = self._log(copy=True, meta=fields)
        if "episode_return" not in fields:
            log.episode_return = float(np.sum(log.reward))
        log.validate()
        self.clear()
        return log

    # -- internals --

    def _start(self, values: tuple) -> None:
        cap = self._capacity0
        self._cap = cap
        for name, value in zip(REQUIRED_ARRAYS, values, strict=True):
            self._bufs[name] = np.full((cap,) + np.shape(value), np.nan)
        self._req = tuple(self._bufs[name] for name in REQUIRED_ARRAYS)

    def _grow(self) -> None:
        cap = 2 * self._cap
        for group in (self._bufs, self._terms, self._extras):
            for name, buf in group.items():
                new = np.full((cap,) + buf.shape[1:], np.nan)
                new[: self._cap] = buf
                group[name] = new
        self._cap = cap
        self._req = tuple(self._bufs[name] for name in REQUIRED_ARRAYS)

    def _put(self, group: dict[str, np.ndarray], name: str, i: int, value: Any) -> None:
        buf = group.get(name)
        if buf is None:
            buf = group[name] = np.full((self._cap,) + np.shape(value), np.nan)
        buf[i] = value

    def _diagnose(self, values: tuple, err: Exception) -> str:
        for name, value, buf in zip(REQUIRED_ARRAYS, values, self._req, strict=True):
            if np.shape(value) != buf.shape[1:]:
                return f"{name} has shape {np.shape(value)}, expected {buf.shape[1:]}"
        return str(err)

    def _log(self, *, copy: bool, meta: Mapping[str, Any]) -> FlightLog:
        unknown = sorted(set(meta) - set(META_FIELDS))
        if unknown:
            raise ValueError(f"unknown flight-log metadata {unknown}; use extra={{...}}")
        n = self._n

        def cut(buf: np.ndarray) -> np.ndarray:
            return buf[:n].copy() if copy else buf[:n]

        if not self._cap:
            arrays = {name: np.zeros((0,) + _empty_trailing(name)) for name in REQUIRED_ARRAYS}
        else:
            arrays = {name: cut(self._bufs[name]) for name in REQUIRED_ARRAYS}
        for name in OPTIONAL_ARRAYS:
            if name in self._bufs:
                arrays[name] = cut(self._bufs[name])
        fields = dict(meta)
        fields.setdefault("jsbsim_version", jsbsim_version())
        return FlightLog(
            **arrays,
            reward_terms={k: cut(v) for k, v in self._terms.items()},
            extras={k: cut(v) for k, v in self._extras.items()},
            **fields,
        )


def _empty_trailing(name: str) -> tuple[int, ...]:
    return tuple(0 if d is None else d for d in _TRAILING[name])
