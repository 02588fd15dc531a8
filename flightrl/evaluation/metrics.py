"""Tracking metrics for evaluation episodes (pure numpy).

`track(log, lead_in_s)` is the `Track` of a flight log (`flightrl.flightlog.FlightLog`).
`episode_metrics(track, kind, **opts)` turns one episode (a `Track`) into a flat dict; `aggregate`
combines the dicts of many episodes (the `eval.json` record of a manoeuvre) and `format_table`
prints them. All means are over samples, so the track should be logged at a fixed rate. Metrics
whose inputs are missing from the track (e.g. no quaternions) are left out of the dict.

Per-episode keys (unit in brackets):

Always (kind = "tracking", "step", "flip" or "inverted"):
- ``pos_rmse_m`` [m]: RMS of the 3-D position error |pos - ref_pos|.
- ``pos_rmse_x_m``, ``pos_rmse_y_m``, ``pos_rmse_z_m`` [m]: RMS error per ENU axis.
- ``pos_max_m`` [m], ``pos_p95_m`` [m], ``pos_mean_m`` [m]: max, 95th percentile, mean of the 3-D error.
- ``pos_max_h_m``, ``pos_max_v_m`` [m]: max horizontal (x-y) and max vertical (|z|) error.
- ``att_rms_deg``, ``att_max_deg`` [deg]: geodesic attitude error 2 arccos|<q, q_ref>|, RMS and max.
- ``tilt_rms_deg``, ``tilt_max_deg`` [deg]: angle between the body z axes (thrust directions).
- ``vel_rmse_mps`` [m/s]: RMS of the 3-D velocity error.
- ``rate_rmse_radps`` [rad/s]: RMS of the 3-D body-rate error.
- ``effort`` [action units^2]: mean over steps of |u - u_hover|^2 (squared L2 norm over channels).
- ``du_mean`` [action units]: mean over steps of |u_k - u_(k-1)| (L2 norm over channels).
- ``sat_frac`` [1]: fraction of steps with any channel within 0.1 % of its bound, i.e.
  |2 u - (high + low)| / (high - low) >= 0.999.
- ``duration_s`` [s]: t[-1] - t[0] of the (windowed) track.
- ``crashed`` [0/1]: the env's crash flag, also set when the positions contain NaN/inf (the track
  is then cut before the first bad row, and reason defaults to "nan").
- ``success`` [0/1]: kinds "tracking"/"step": not crashed and pos_mean_m < success_threshold
  (default 0.6 m), and, when given, pos_max_h_m <= max_horizontal_m and pos_max_v_m <=
  max_vertical_m (bounds in the style of ADS-33E-PRF, e.g. +-3 ft horizontal and +-2 ft vertical
  for the hover) and (kind "step") step_settle_s <= max_settle_s; kinds "flip" / "inverted":
  the success below.
- ``reason`` [str]: termination reason ("" when none); the only non-float value.
- ``recovery_s`` [s] (with opt event_t): time from event_t until the 3-D error is back inside
  recovery_band (default 0.2 m) for good (0 if it never left, NaN if not back by the end).
- ``post_event_max_m`` [m] (with opt event_t): max 3-D error after event_t.

kind = "step" (opts axis "x"/"y"/"z"/"yaw", t_step, band, ss_window): the response is normalised
with the commanded levels y0 (reference just before the step) and yf (final reference); yaw is
the Z-Y-X Euler yaw in degrees, unwrapped.
- ``step_rise_s`` [s]: time from 10 % to 90 % of the step (linear interpolation between samples).
- ``step_overshoot_pct`` [%]: max(0, peak of (y - y0) / (yf - y0) - 1) * 100 after the step.
- ``step_settle_s`` [s]: time from the step until |y - yf| stays within band (default 0.1 m,
  5 deg for yaw); NaN if still outside at the end.
- ``step_sse`` [m, deg for yaw]: |mean(y) - yf| over the last ss_window s (default 1 s).
- opt max_settle_s (s, default None): also require step_settle_s <= it for success (NaN fails).

kind = "flip" (opts t_start, t_end: the manoeuvre window in s, required; after, radius,
max_alt_loss, hover_point):
- ``flip_alt_loss_m`` [m]: z(t_start) - min z over [t_start, t_end] (>= 0).
- ``flip_peak_rate_radps`` [rad/s]: max |body rate| over the window.
- ``flip_end_pos_err_m`` [m], ``flip_end_vel_err_mps`` [m/s]: |pos - ref_pos| and |vel - ref_vel|
  (ref_vel = 0 if absent) at t_end + after (default 0.5 s); NaN if the track ends before.
- ``flip_end_dist_m`` [m]: distance at t_end + after from hover_point (default ref_pos there).
- opt turns: [(start, end)] s of each separate turn (a flip with gaps between its turns):
  ``flip_turn_alt_loss_max_m`` [m], the most height a turn loses, from its start to the next
  turn's (the last: to t_end), and ``flips_done``, the turns the track reached.
- ``success``: not crashed, flip_end_dist_m <= radius (default 0.5 m), flip_alt_loss_m <=
  max_alt_loss (default 1.0 m) and, when given, flip_turn_alt_loss_max_m <= max_turn_alt_loss.

kind = "inverted" (opts t_start, t_end: the reference's upside-down hold in s, required;
max_tilt_deg default 30, rmse default 0.5 m). "Upside down" means the body z axis is within
max_tilt_deg of world down (tilt from inverted = arccos(-z_b . e_z)).
- ``inverted_s`` [s]: time upside down during [t_start, t_end] (samples x the sample period).
- ``inverted_tilt_max_deg`` [deg]: max tilt from inverted over [t_start, t_end].
- ``inverted_pos_rmse_m`` [m]: RMS 3-D position error over [t_start, t_end] (NaN if no samples).
- ``success``: not crashed, the track covers [t_start, t_end], every sample in it is upside down
  and inverted_pos_rmse_m <= rmse. (An upright hover near the point is not a success.)

kind = "aerobatic" (a helicopter piece: tic-toc, loop, hurricane, funnels; opts t_start, t_end:
the piece between its hovers in s, required; after, radius, max_alt_loss, max_upside_down_s):
- ``alt_loss_m`` [m]: z(t_start) - min z over [t_start, t_end] (>= 0): height lost below the entry.
- ``end_dist_m`` [m], ``end_att_deg`` [deg]: position and attitude error from the reference at
  t_end + after (default 0.5 s); NaN if the track ends before.
- ``upside_down_s`` [s], ``ref_upside_down_s`` [s]: time in [t_start, t_end] with the body z axis
  below the horizontal, flown and in the reference.
- ``piece_att_rms_deg`` [deg]: RMS attitude error (geodesic) from the reference over
  [t_start, t_end].
- ``success``: not crashed, pos_mean_m < success_threshold, end_dist_m <= radius (default 1 m),
  alt_loss_m <= max_alt_loss (default 2 m) and, when given, upside_down_s <= max_upside_down_s
  and piece_att_rms_deg <= max_att_rms_deg (a piece defined by its attitude, e.g. the tic-toc:
  holding the point upright is not flying it).

kind = "autorotation" (opts t_cut: the engine cut in s, required; min_rpm (rpm, required),
max_touchdown_speed (default 1 m/s), max_touchdown_tilt_deg (default 20)). The touchdown is the
env's ground contact, which ends the episode (the crash height, just above the skids).
- ``touchdown_speed_mps`` [m/s]: |vertical speed| at the touchdown (NaN without one).
- ``touchdown_h_speed_mps`` [m/s]: horizontal speed there. ``touchdown_tilt_deg`` [deg]: tilt
  of the body z axis from world up there.
- ``rpm_min`` [rpm]: lowest main-rotor speed from t_cut to the end. ``descent_rate_mps`` [m/s]:
  the fastest sink rate after t_cut.
- ``success``: a touchdown with touchdown_speed_mps <= max_touchdown_speed, the tilt <=
  max_touchdown_tilt_deg and rpm_min >= min_rpm. ``crashed`` is 0 for a touchdown within the
  speed and tilt bounds (the ground contact is the landing), 1 for any other end by a crash.

kind = "airshow" (a show of pieces; opts pieces: one dict per piece, {"name", "kind", "t0", "t1",
"opts"}: its metric kind, its span [t0, t1] in s and its own options, required):
- ``pieces_ok``: the number of pieces that are a success by their own rules, each scored on the
  track over its span as if it were flown alone; ``piece<k>_success`` (k from 1) each.
- ``success``: not crashed, pos_mean_m < success_threshold and every piece a success.

Common opts: success_threshold (m), max_horizontal_m, max_vertical_m (m, default None: no bound), window (t0, t1) in s (every metric is computed on that part
of the track only), event_t (s), recovery_band (m), sat_level (default 0.999).

`aggregate` returns {"n_episodes", "success_count", "success_rate", "crash_count", "crash_rate",
"reasons": {reason: count of crashed episodes}, "metrics": {key: {"mean", "ci95", "worst", "n"}}},
where ci95 is the half-width of the 95 % t-interval of the mean (NaN for n < 2), worst is the max
(the min for ``success``) and n counts the finite values used (NaNs are left out).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace

import numpy as np

from flightrl.flightlog import FlightLog
from flightrl.frames import geodesic_angle, quat_to_euler, quat_to_rotmat, tilt_angle

KINDS = ("tracking", "step", "flip", "inverted", "aerobatic", "autorotation", "airshow")
HIGHER_IS_BETTER = frozenset({"success"})

_COMMON_OPTS = {"success_threshold": 0.6, "window": None, "event_t": None, "recovery_band": 0.2,
                "sat_level": 0.999, "max_horizontal_m": None, "max_vertical_m": None}
_KIND_OPTS = {
    "tracking": {},
    "step": {"axis": "x", "t_step": None, "band": None, "ss_window": 1.0, "max_settle_s": None},
    "flip": {"t_start": None, "t_end": None, "after": 0.5, "radius": 0.5, "max_alt_loss": 1.0,
             "hover_point": None, "turns": None, "max_turn_alt_loss": None},
    "inverted": {"t_start": None, "t_end": None, "max_tilt_deg": 30.0, "rmse": 0.5},
    "aerobatic": {"t_start": None, "t_end": None, "after": 0.5, "radius": 1.0, "max_alt_loss": 2.0,
                  "max_upside_down_s": None, "max_att_rms_deg": None},
    "autorotation": {"t_cut": None, "min_rpm": None, "max_touchdown_speed": 1.0,
                     "max_touchdown_tilt_deg": 20.0},
    "airshow": {"pieces": None},
}
_AXES = ("x", "y", "z", "yaw")


@dataclass
class Track:
    """One episode's logged arrays, N samples at a fixed rate; ENU/FLU, SI units.

    t (N,) s; pos, ref_pos (N, 3) m; vel, ref_vel (N, 3) m/s; quat, ref_quat (N, 4) (w, x, y, z)
    body -> world; rates, ref_rates (N, 3) rad/s body FLU; rotor_rpm (N, R) rpm (helicopters);
    action (N, A); hover_action (A,);
    action_low / action_high: bounds, scalars or (A,); crashed: the env's flag; reason: the
    termination reason.
    """

    t: np.ndarray
    pos: np.ndarray
    ref_pos: np.ndarray
    vel: np.ndarray | None = None
    ref_vel: np.ndarray | None = None
    quat: np.ndarray | None = None
    ref_quat: np.ndarray | None = None
    rates: np.ndarray | None = None
    ref_rates: np.ndarray | None = None
    rotor_rpm: np.ndarray | None = None
    action: np.ndarray | None = None
    hover_action: np.ndarray | None = None
    action_low: float | np.ndarray = -1.0
    action_high: float | np.ndarray = 1.0
    crashed: bool = False
    reason: str = ""

    _WIDTH = {"pos": 3, "ref_pos": 3, "vel": 3, "ref_vel": 3, "quat": 4, "ref_quat": 4,
              "rates": 3, "ref_rates": 3}

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float)
        if self.t.ndim != 1 or self.t.size == 0:
            raise ValueError(f"Track.t must be a non-empty 1-D array, got shape {self.t.shape}")
        n = self.t.size
        for name, width in self._WIDTH.items():
            a = getattr(self, name)
            if a is None:
                continue
            a = np.asarray(a, dtype=float)
            if a.shape != (n, width):
                raise ValueError(f"Track.{name} has shape {a.shape}, expected ({n}, {width})")
            setattr(self, name, a)
        if self.action is not None:
            a = np.asarray(self.action, dtype=float)
            if a.ndim == 1:
                a = a[:, None]
            if a.ndim != 2 or a.shape[0] != n:
                raise ValueError(f"Track.action has shape {a.shape}, expected ({n}, A)")
            self.action = a
        if self.rotor_rpm is not None:
            self.rotor_rpm = np.asarray(self.rotor_rpm, dtype=float).reshape(n, -1)
        if self.hover_action is not None:
            self.hover_action = np.atleast_1d(np.asarray(self.hover_action, dtype=float))
        self.action_low = np.asarray(self.action_low, dtype=float)
        self.action_high = np.asarray(self.action_high, dtype=float)
        if np.any(self.action_high <= self.action_low):
            raise ValueError(f"action_high {self.action_high} must exceed action_low {self.action_low}")

    def __len__(self) -> int:
        return self.t.size

    def select(self, mask: np.ndarray | slice) -> Track:
        """A copy holding only the samples in `mask` (bounds and flags kept)."""
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        for name in ("t", *self._WIDTH, "action", "rotor_rpm"):
            if kw[name] is not None:
                kw[name] = kw[name][mask]
        return Track(**kw)

    def window(self, t0: float, t1: float) -> Track:
        """The samples with t0 <= t <= t1 (s)."""
        mask = (self.t >= t0) & (self.t <= t1)
        if not mask.any():
            raise ValueError(f"window ({t0}, {t1}) s holds no samples of t in [{self.t[0]}, {self.t[-1]}]")
        return self.select(mask)


def track(log: FlightLog, lead_in_s: float = 0.0) -> Track:
    """The metrics view of a flight log, without the first `lead_in_s` seconds."""
    tr = Track(
        t=log.t, pos=log.pos, ref_pos=log.ref_pos, vel=log.vel, ref_vel=log.ref_vel,
        quat=log.quat, ref_quat=log.ref_quat, rates=log.rates, ref_rates=log.ref_rates,
        rotor_rpm=log.rotor_rpm, action=log.action, hover_action=np.zeros(log.action.shape[1]),
        crashed=bool(log.terminated), reason=log.reason,
    )
    if lead_in_s > 0:
        tr = tr.window(lead_in_s, float(log.t[-1]) + 1.0)
    return tr


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _rms_norm(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e * e, axis=-1))))


def _interp_rows(t: np.ndarray, a: np.ndarray, tq: float) -> np.ndarray:
    return np.array([np.interp(tq, t, a[:, j]) for j in range(a.shape[1])])


def _first_crossing(t: np.ndarray, r: np.ndarray, level: float) -> float:
    """First time r reaches `level` from below, interpolated; NaN if never."""
    idx = np.flatnonzero(r >= level)
    if idx.size == 0:
        return float("nan")
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - r[i - 1]) * (t[i] - t[i - 1]) / (r[i] - r[i - 1]))


def _time_inside_for_good(t: np.ndarray, err: np.ndarray, band: float) -> float:
    """Time at which err enters <= band for the last time (interpolated); t[0] if never outside."""
    out = np.flatnonzero(err > band)
    if out.size == 0:
        return float(t[0])
    j = int(out[-1])
    if j == len(t) - 1:
        return float("nan")
    return float(t[j] + (err[j] - band) * (t[j + 1] - t[j]) / (err[j] - err[j + 1]))


def _check_opts(kind: str, opts: dict) -> dict:
    if kind not in KINDS:
        raise ValueError(f"kind={kind!r}; valid: {list(KINDS)}")
    valid = {**_COMMON_OPTS, **_KIND_OPTS[kind]}
    bad = sorted(set(opts) - set(valid))
    if bad:
        raise ValueError(f"unknown option(s) {bad} for kind={kind!r}; valid: {sorted(valid)}")
    return {**valid, **opts}


def _tracking(tr: Track, o: dict) -> dict[str, float | str]:
    e = tr.pos - tr.ref_pos
    en = np.linalg.norm(e, axis=1)
    m: dict[str, float | str] = {
        "pos_rmse_m": _rms(en),
        "pos_rmse_x_m": _rms(e[:, 0]),
        "pos_rmse_y_m": _rms(e[:, 1]),
        "pos_rmse_z_m": _rms(e[:, 2]),
        "pos_max_m": float(en.max()),
        "pos_p95_m": float(np.percentile(en, 95)),
        "pos_mean_m": float(en.mean()),
        "pos_max_h_m": float(np.linalg.norm(e[:, :2], axis=1).max()),
        "pos_max_v_m": float(np.abs(e[:, 2]).max()),
    }
    if tr.quat is not None and tr.ref_quat is not None:
        att = np.degrees(geodesic_angle(tr.quat, tr.ref_quat))
        tilt = np.degrees(tilt_angle(tr.quat, tr.ref_quat))
        m.update(att_rms_deg=_rms(att), att_max_deg=float(att.max()),
                 tilt_rms_deg=_rms(tilt), tilt_max_deg=float(tilt.max()))
    if tr.vel is not None and tr.ref_vel is not None:
        m["vel_rmse_mps"] = _rms_norm(tr.vel - tr.ref_vel)
    if tr.rates is not None and tr.ref_rates is not None:
        m["rate_rmse_radps"] = _rms_norm(tr.rates - tr.ref_rates)
    if tr.action is not None:
        u = tr.action
        if tr.hover_action is not None:
            m["effort"] = float(np.mean(np.sum((u - tr.hover_action) ** 2, axis=1)))
        m["du_mean"] = float(np.mean(np.linalg.norm(np.diff(u, axis=0), axis=1))) if len(u) > 1 else 0.0
        s = np.abs(2.0 * u - (tr.action_high + tr.action_low)) / (tr.action_high - tr.action_low)
        m["sat_frac"] = float(np.mean(np.any(s >= o["sat_level"], axis=1)))
    m["duration_s"] = float(tr.t[-1] - tr.t[0])
    m["crashed"] = float(tr.crashed)
    m["success"] = float(
        not tr.crashed
        and m["pos_mean_m"] < o["success_threshold"]
        and (o["max_horizontal_m"] is None or m["pos_max_h_m"] <= o["max_horizontal_m"])
        and (o["max_vertical_m"] is None or m["pos_max_v_m"] <= o["max_vertical_m"])
    )
    m["reason"] = tr.reason
    if o["event_t"] is not None:
        after = tr.t >= o["event_t"]
        if not after.any():
            raise ValueError(f"event_t={o['event_t']} s is after the end of the track ({tr.t[-1]} s)")
        t_in = _time_inside_for_good(tr.t[after], en[after], o["recovery_band"])
        m["recovery_s"] = t_in - o["event_t"] if np.isnan(t_in) else max(0.0, t_in - o["event_t"])
        m["post_event_max_m"] = float(en[after].max())
    return m


def _axis_values(tr: Track, axis: str) -> tuple[np.ndarray, np.ndarray]:
    if axis not in _AXES:
        raise ValueError(f"axis={axis!r}; valid: {list(_AXES)}")
    if axis == "yaw":
        if tr.quat is None or tr.ref_quat is None:
            raise ValueError("axis='yaw' needs Track.quat and Track.ref_quat")
        y = np.degrees(np.unwrap(quat_to_euler(tr.quat)[:, 2]))
        r = np.degrees(np.unwrap(quat_to_euler(tr.ref_quat)[:, 2]))
        return y, r
    i = _AXES.index(axis)
    return tr.pos[:, i], tr.ref_pos[:, i]


def _step(tr: Track, o: dict) -> dict[str, float]:
    y, ref = _axis_values(tr, o["axis"])
    t = tr.t
    if o["t_step"] is None:
        moved = np.flatnonzero(np.abs(ref - ref[0]) > 1e-6 * max(1.0, float(np.abs(ref).max())))
        if moved.size == 0:
            raise ValueError(f"no step found in the reference on axis={o['axis']!r}; give t_step")
        k = int(moved[0])
    else:
        k = int(np.searchsorted(t, o["t_step"], side="left"))
        if not 0 < k < len(t):
            raise ValueError(f"t_step={o['t_step']} s must lie inside the track ({t[0]}, {t[-1]}] s")
    y0, yf = float(ref[k - 1]), float(ref[-1])
    amp = yf - y0
    if abs(amp) < 1e-9:
        raise ValueError(f"step on axis={o['axis']!r} has zero amplitude (y0 = yf = {y0})")
    ts, ys = t[k:], y[k:]
    r = (ys - y0) / amp
    band = o["band"] if o["band"] is not None else (5.0 if o["axis"] == "yaw" else 0.1)
    t_settle = _time_inside_for_good(ts, np.abs(ys - yf), band)
    last = t >= t[-1] - o["ss_window"]
    return {
        "step_rise_s": _first_crossing(ts, r, 0.9) - _first_crossing(ts, r, 0.1),
        "step_overshoot_pct": max(0.0, float(r.max()) - 1.0) * 100.0,
        "step_settle_s": t_settle - float(t[k]),
        "step_sse": abs(float(y[last].mean()) - yf),
    }


def _flip(tr: Track, o: dict) -> dict[str, float]:
    t0, t1 = o["t_start"], o["t_end"]
    if t0 is None or t1 is None or not t1 > t0:
        raise ValueError(f"kind='flip' needs opts t_start < t_end (s), got t_start={t0}, t_end={t1}")
    t = tr.t
    if not t[0] <= t0 <= t[-1]:
        raise ValueError(f"t_start={t0} s is outside the track [{t[0]}, {t[-1]}] s")
    z0 = float(np.interp(t0, t, tr.pos[:, 2]))
    win = (t >= t0) & (t <= t1)
    z_min = min(z0, float(tr.pos[win, 2].min())) if win.any() else z0
    m = {"flip_alt_loss_m": z0 - z_min}
    if o["turns"]:  # separate turns: the height each loses from its own entry to the next one's
        starts = [float(a) for a, _ in o["turns"]] + [t1]
        losses = []
        for a, b in zip(starts[:-1], starts[1:], strict=True):
            if not a <= t[-1]:
                break  # the track ended (a crash) before this turn
            za = float(np.interp(a, t, tr.pos[:, 2]))
            span = (t >= a) & (t <= b)
            losses.append(za - min(za, float(tr.pos[span, 2].min())) if span.any() else 0.0)
        m["flip_turn_alt_loss_max_m"] = max(losses) if losses else float("nan")
        m["flips_done"] = float(len(losses))
    if tr.rates is not None:
        m["flip_peak_rate_radps"] = float(np.linalg.norm(tr.rates[win], axis=1).max()) if win.any() else 0.0
    tc = t1 + o["after"]
    if tc <= t[-1]:
        p = _interp_rows(t, tr.pos, tc)
        p_ref = _interp_rows(t, tr.ref_pos, tc)
        m["flip_end_pos_err_m"] = float(np.linalg.norm(p - p_ref))
        if tr.vel is not None:
            v_ref = _interp_rows(t, tr.ref_vel, tc) if tr.ref_vel is not None else 0.0
            m["flip_end_vel_err_mps"] = float(np.linalg.norm(_interp_rows(t, tr.vel, tc) - v_ref))
        hover = p_ref if o["hover_point"] is None else np.asarray(o["hover_point"], dtype=float)
        m["flip_end_dist_m"] = float(np.linalg.norm(p - hover))
    else:
        m["flip_end_pos_err_m"] = m["flip_end_dist_m"] = float("nan")
        if tr.vel is not None:
            m["flip_end_vel_err_mps"] = float("nan")
    m["success"] = float(
        not tr.crashed
        and m["flip_end_dist_m"] <= o["radius"]  # False for NaN
        and m["flip_alt_loss_m"] <= o["max_alt_loss"]
        and (o["max_turn_alt_loss"] is None or m["flip_turn_alt_loss_max_m"] <= o["max_turn_alt_loss"])
    )
    return m


def _inverted(tr: Track, o: dict) -> dict[str, float]:
    t0, t1 = o["t_start"], o["t_end"]
    if t0 is None or t1 is None or not t1 > t0:
        raise ValueError(f"kind='inverted' needs opts t_start < t_end (s), got t_start={t0}, t_end={t1}")
    if tr.quat is None:
        raise ValueError("kind='inverted' needs Track.quat")
    t = tr.t
    win = (t >= t0) & (t <= t1)
    dt = float(t[-1] - t[0]) / (len(t) - 1) if len(t) > 1 else 0.0
    if not win.any():
        return {"inverted_s": 0.0, "inverted_tilt_max_deg": float("nan"),
                "inverted_pos_rmse_m": float("nan"), "success": 0.0}
    z_up = quat_to_rotmat(tr.quat[win])[:, 2, 2]  # body z . world up: -1 when upside down
    tilt = np.degrees(np.arccos(np.clip(-z_up, -1.0, 1.0)))
    upside_down = tilt < o["max_tilt_deg"]
    rmse = _rms_norm(tr.pos[win] - tr.ref_pos[win])
    covered = t[-1] >= t1 - 0.5 * dt
    return {
        "inverted_s": float(upside_down.sum()) * dt,
        "inverted_tilt_max_deg": float(tilt.max()),
        "inverted_pos_rmse_m": rmse,
        "success": float(not tr.crashed and covered and bool(upside_down.all())
                         and rmse <= o["rmse"]),
    }


def _upside_down_s(t: np.ndarray, quat: np.ndarray, win: np.ndarray, dt: float) -> float:
    """Time in s of the window's samples with the body z axis below the horizontal."""
    return float(np.sum(quat_to_rotmat(quat[win])[:, 2, 2] < 0.0)) * dt if win.any() else 0.0


def _aerobatic(tr: Track, o: dict, pos_mean: float) -> dict[str, float]:
    t0, t1 = o["t_start"], o["t_end"]
    if t0 is None or t1 is None or not t1 > t0:
        raise ValueError(f"kind='aerobatic' needs opts t_start < t_end (s), got t_start={t0}, "
                         f"t_end={t1}")
    t = tr.t
    if not t[0] <= t0 <= t[-1]:
        raise ValueError(f"t_start={t0} s is outside the track [{t[0]}, {t[-1]}] s")
    win = (t >= t0) & (t <= t1)
    z0 = float(np.interp(t0, t, tr.pos[:, 2]))
    m = {"alt_loss_m": z0 - (min(z0, float(tr.pos[win, 2].min())) if win.any() else z0)}
    tc = t1 + o["after"]
    m["end_dist_m"] = m["end_att_deg"] = float("nan")
    if tc <= t[-1]:
        k = int(np.searchsorted(t, tc))
        m["end_dist_m"] = float(np.linalg.norm(tr.pos[k] - tr.ref_pos[k]))
        if tr.quat is not None and tr.ref_quat is not None:
            m["end_att_deg"] = float(np.degrees(geodesic_angle(tr.quat[k], tr.ref_quat[k])))
    dt = float(t[-1] - t[0]) / (len(t) - 1) if len(t) > 1 else 0.0
    if tr.quat is not None:
        m["upside_down_s"] = _upside_down_s(t, tr.quat, win, dt)
    if tr.ref_quat is not None:
        m["ref_upside_down_s"] = _upside_down_s(t, tr.ref_quat, win, dt)
    m["piece_att_rms_deg"] = float("nan")
    if tr.quat is not None and tr.ref_quat is not None and win.any():
        err = geodesic_angle(tr.quat[win], tr.ref_quat[win])
        m["piece_att_rms_deg"] = float(np.degrees(np.sqrt(np.mean(err**2))))
    limit, att_limit = o["max_upside_down_s"], o["max_att_rms_deg"]
    m["success"] = float(
        not tr.crashed and pos_mean < o["success_threshold"]
        and m["end_dist_m"] <= o["radius"] and m["alt_loss_m"] <= o["max_alt_loss"]
        and (limit is None or m.get("upside_down_s", math.inf) <= limit)
        and (att_limit is None or m["piece_att_rms_deg"] <= att_limit))
    return m


def _autorotation(tr: Track, o: dict) -> dict[str, float]:
    if o["t_cut"] is None or o["min_rpm"] is None:
        raise ValueError("kind='autorotation' needs opts t_cut (s) and min_rpm (rpm)")
    t = tr.t
    after = t >= o["t_cut"]
    down = tr.crashed and tr.reason == "ground contact"
    m: dict[str, float] = {"touchdown_speed_mps": float("nan"),
                           "touchdown_h_speed_mps": float("nan"),
                           "touchdown_tilt_deg": float("nan")}
    if down:
        m["touchdown_speed_mps"] = abs(float(tr.vel[-1, 2])) if tr.vel is not None else math.nan
        m["touchdown_h_speed_mps"] = (float(np.linalg.norm(tr.vel[-1, :2]))
                                      if tr.vel is not None else math.nan)
        if tr.quat is not None:
            up = float(quat_to_rotmat(tr.quat[-1:])[0, 2, 2])
            m["touchdown_tilt_deg"] = float(np.degrees(np.arccos(np.clip(up, -1.0, 1.0))))
    rpm = tr.rotor_rpm[after, 0] if tr.rotor_rpm is not None and after.any() else np.array([])
    m["rpm_min"] = float(rpm.min()) if rpm.size else float("nan")
    if tr.vel is not None and after.any():
        m["descent_rate_mps"] = max(0.0, -float(tr.vel[after, 2].min()))
    landed = bool(down and m["touchdown_speed_mps"] <= o["max_touchdown_speed"]
                  and m["touchdown_tilt_deg"] <= o["max_touchdown_tilt_deg"])
    m["crashed"] = float(tr.crashed and not landed)
    m["success"] = float(landed and m["rpm_min"] >= o["min_rpm"])
    return m


def episode_metrics(track: Track, kind: str = "tracking", **opts) -> dict[str, float | str]:
    """Metrics of one episode; keys and units are listed in the module docstring.

    kind: one of `KINDS`; opts as documented there. Unknown kinds or options
    raise ValueError listing the valid ones.
    """
    o = _check_opts(kind, opts)
    tr = track
    bad = ~np.all(np.isfinite(tr.pos), axis=1)
    if bad.any():
        first = int(np.argmax(bad))
        if first == 0:
            raise ValueError("Track.pos is not finite at its first sample; nothing to measure")
        tr = replace(tr.select(slice(0, first)), crashed=True, reason=tr.reason or "nan")
    if o["window"] is not None:
        tr = tr.window(*o["window"])
    m = _tracking(tr, o)
    if kind == "step":
        m.update(_step(tr, o))
        if o["max_settle_s"] is not None and not m["step_settle_s"] <= o["max_settle_s"]:
            m["success"] = 0.0  # also for NaN: never settled
    elif kind == "flip":
        m.update(_flip(tr, o))
    elif kind == "inverted":
        m.update(_inverted(tr, o))
    elif kind == "aerobatic":
        m.update(_aerobatic(tr, o, float(m["pos_mean_m"])))
    elif kind == "autorotation":
        m.update(_autorotation(tr, o))
    elif kind == "airshow":
        m.update(_airshow(tr, o, m))
    return m


def _airshow(tr: Track, o: dict, show: dict) -> dict[str, float]:
    """Each piece scored by its own rules on its span of the track; success needs all of them."""
    if not o["pieces"]:
        raise ValueError("kind='airshow' needs opts pieces (one dict per piece)")
    out: dict[str, float] = {}
    for k, piece in enumerate(o["pieces"], start=1):
        ok = 0.0
        if float(tr.t[-1]) >= piece["t0"]:  # flown at least in part
            part = replace(tr.window(piece["t0"], piece["t1"]),
                           crashed=tr.crashed and float(tr.t[-1]) <= piece["t1"])
            try:
                ok = float(episode_metrics(part, piece["kind"], **piece["opts"])["success"])
            except ValueError:  # ended before the piece's own window: not flown
                ok = 0.0
        out[f"piece{k}_success"] = ok
    out["pieces_ok"] = float(sum(out.values()))
    out["success"] = float(bool(show["success"]) and out["pieces_ok"] == len(o["pieces"]))
    return out


# Student's t 0.975 quantile for 1..30 degrees of freedom (scipy.stats.t.ppf, 6 decimals).
_T975 = (12.706205, 4.302653, 3.182446, 2.776445, 2.570582, 2.446912, 2.364624, 2.306004,
         2.262157, 2.228139, 2.200985, 2.178813, 2.160369, 2.144787, 2.13145, 2.119905,
         2.109816, 2.100922, 2.093024, 2.085963, 2.079614, 2.073873, 2.068658, 2.063899,
         2.059539, 2.055529, 2.051831, 2.048407, 2.04523, 2.042272)
_Z975 = 1.959963984540054  # the normal 0.975 quantile


def t975(dof: int) -> float:
    """Student's t 0.975 quantile (the 95 % two-sided CI factor) for ``dof`` >= 1: a table to
    30, the Cornish-Fisher expansion in 1/dof above (relative error under 1e-7). Pure Python:
    scipy.stats takes 1-2 s to import and ~0.2 ms a call, in every evaluation round."""
    if dof < 1:
        raise ValueError(f"t975 needs dof >= 1, got {dof}")
    if dof <= len(_T975):
        return _T975[dof - 1]
    z = _Z975
    terms = ((z**3 + z) / 4, (5 * z**5 + 16 * z**3 + 3 * z) / 96,
             (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384,
             (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160)
    return z + sum(g / dof ** (k + 1) for k, g in enumerate(terms))


def aggregate(episodes: Sequence[Mapping[str, float | str]]) -> dict:
    """Mean, 95 % CI half-width, worst and count of every metric over episodes, plus outcomes."""
    if not episodes:
        raise ValueError("aggregate() needs at least one episode dict")
    n = len(episodes)
    keys: list[str] = []
    for ep in episodes:
        keys.extend(k for k in ep if k not in keys and k not in ("reason", "crashed", "success"))
    crashed = [bool(ep.get("crashed", 0.0)) for ep in episodes]
    success = [bool(ep.get("success", 0.0)) for ep in episodes]
    reasons: dict[str, int] = {}
    for ep, c in zip(episodes, crashed, strict=True):
        if c:
            r = str(ep.get("reason") or "unknown")
            reasons[r] = reasons.get(r, 0) + 1
    metrics = {}
    for k in keys:
        v = np.array([float(ep[k]) for ep in episodes if k in ep], dtype=float)
        v = v[np.isfinite(v)]
        if v.size == 0:
            metrics[k] = {"mean": float("nan"), "ci95": float("nan"), "worst": float("nan"), "n": 0}
            continue
        ci = (t975(v.size - 1) * float(v.std(ddof=1)) / np.sqrt(v.size)
              if v.size > 1 else float("nan"))
        worst = v.min() if k in HIGHER_IS_BETTER else v.max()
        metrics[k] = {"mean": float(v.mean()), "ci95": float(ci), "worst": float(worst), "n": int(v.size)}
    return {
        "n_episodes": n,
        "success_count": int(sum(success)),
        "success_rate": sum(success) / n,
        "crash_count": int(sum(crashed)),
        "crash_rate": sum(crashed) / n,
        "reasons": dict(sorted(reasons.items(), key=lambda kv: -kv[1])),
        "metrics": metrics,
    }


def _num(v: float) -> str:
    return "-" if not np.isfinite(v) else f"{v:.4g}"


def format_table(results: Mapping, metrics: Sequence[str] | None = None, title: str | None = None) -> str:
    """A plain-text table of aggregates: a block of rows per manoeuvre, one row per metric.

    results: one `aggregate` dict, or {manoeuvre id: aggregate dict}. metrics: the keys to show
    (default: all, in recorded order); keys a manoeuvre lacks are skipped.
    """
    aggs = {"": results} if "metrics" in results else dict(results)
    header = ("manoeuvre", "metric", "mean", "\u00b1 95% CI", "worst", "n")
    blocks: list[tuple[str, str, list[tuple[str, ...]]]] = []
    for name, agg in aggs.items():
        outcome = (f"success {agg['success_count']}/{agg['n_episodes']} "
                   f"({100 * agg['success_rate']:.0f}%), crashed {agg['crash_count']}")
        if agg["reasons"]:
            outcome += " (" + ", ".join(f"{r}: {c}" for r, c in agg["reasons"].items()) + ")"
        rows = []
        for k in metrics if metrics is not None else agg["metrics"]:
            s = agg["metrics"].get(k)
            if s is not None:
                rows.append(("", k, _num(s["mean"]), "\u00b1 " + _num(s["ci95"]), _num(s["worst"]), str(s["n"])))
        blocks.append((str(name), outcome, rows))
    all_rows = [header] + [r for _, _, rows in blocks for r in rows]
    w = [max(len(r[i]) for r in all_rows) for i in range(6)]
    w[0] = max(w[0], *(len(b[0]) for b in blocks))

    def fmt(r: Sequence[str]) -> str:
        return "  ".join([r[0].ljust(w[0]), r[1].ljust(w[1])] + [c.rjust(wi) for c, wi in zip(r[2:], w[2:], strict=True)])

    lines = [title] if title else []
    lines += [fmt(header), "-" * len(fmt(header))]
    for name, outcome, rows in blocks:
        lines.append(f"{name.ljust(w[0])}  {outcome}")
        lines += [fmt(r) for r in rows]
    return "\n".join(line.rstrip() for line in lines)
