"""Static figures (PNG, matplotlib) of flight logs, evaluation results and training runs.

What `flightrl plot PATH` draws, by what PATH is:

- a flight log (``.npz``, see `flightrl.flightlog`): `plot_flight`, one tall PNG: the 3-D path
  against the reference; the position error per axis and its norm (m) vs time; the attitude error
  (geodesic angle to the reference attitude, deg) and the tilt (angle of body z from vertical,
  deg); roll, pitch and unwrapped yaw (deg) against the reference, shown only while the tilt is
  below `EULER_MAX_TILT_DEG` (where Z-Y-X Euler angles are well defined); body rates (deg/s)
  against the reference; the actions, with the steps where one saturates (|a| >= 0.99) shaded.
- a directory of flight logs: `plot_flights`, one PNG per log (the first `limit` by name).
- an evaluation directory (``eval.json`` + ``flights/``, what `flightrl eval` writes):
  `eval_report`, a ``report.md`` with the summary table and one PNG per manoeuvre: the position
  and attitude error over the episodes (median line, min-max band) vs time; with a second
  evaluation directory both are overlaid (e.g. the PID baseline and a policy).
- a training run directory (``metrics.jsonl``): `plot_run`, learning curves vs environment steps
  and vs the trainer's wall-clock (s): episode return and reward terms, evaluation position RMSE
  and success rate, losses and Q values.

Matplotlib is used through its object API and Agg canvas (no pyplot, no display); it comes with
the ``plot`` extra: ``pip install 'flightrl[plot]'``. Times are s, positions m, angles deg.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flightrl import atomic, flightlog, frames

EULER_MAX_TILT_DEG = 60.0  # Euler angles are drawn only below this tilt
SATURATION = 0.99  # |action| at or above this counts as saturated
DEFAULT_LIMIT = 20  # flight logs plotted from one directory
_DPI = 100
_LEGEND = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0,
           "fontsize": 8, "frameon": False}
_XYZ = ("tab:red", "tab:green", "tab:blue")


class PlotError(ValueError):
    """A path `flightrl plot` cannot draw (the message says why, on one line)."""


# ------------------------------------------------------------------------------------ helpers
def _figure(width_in: float, height_in: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic.write(path, lambda f: fig.savefig(f, format="png", dpi=_DPI))
    fig.clear()
    return path


def _legend(ax) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, **_LEGEND)


def _spec_text(spec: Any, limit: int = 70) -> str:
    text = spec if isinstance(spec, str) else json.dumps(spec, sort_keys=True, default=str)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs (end exclusive) of the runs of True in `mask`."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[0::2].tolist(), d[1::2].tolist(), strict=True))


def _shade(ax, t: np.ndarray, mask: np.ndarray, label: str, color: str, alpha: float) -> None:
    """Shade the time spans where `mask` holds (each step covers half a step either side)."""
    if len(t) == 0:
        return
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    for k, (i, j) in enumerate(_spans(mask)):
        ax.axvspan(t[i] - 0.5 * dt, t[j - 1] + 0.5 * dt, color=color, alpha=alpha, lw=0,
                   label=label if k == 0 else None)


def _lead_in(log: flightlog.FlightLog) -> float:
    cfg = (log.ic or {}).get("env_config") or {}
    try:
        return max(0.0, float(cfg.get("lead_in_s") or 0.0))
    except (TypeError, ValueError):
        return 0.0


def tilt_deg(quat: np.ndarray) -> np.ndarray:
    """Angle between body z and world up, deg, of (w, x, y, z) attitudes (..., 4)."""
    r = frames.quat_to_rotmat(frames.quat_normalize(quat))
    return np.degrees(np.arccos(np.clip(r[..., 2, 2], -1.0, 1.0)))


def euler_deg(quat: np.ndarray, max_tilt_deg: float = EULER_MAX_TILT_DEG) -> np.ndarray:
    """Roll, pitch and unwrapped yaw (N, 3), deg; NaN where the tilt is >= `max_tilt_deg`.

    Z-Y-X Euler angles jump and lose meaning near pitch +-90 deg and when inverted; below the
    tilt bound they are well defined. Yaw is unwrapped within each shown stretch, and each
    stretch after a hidden one is shifted by whole turns to start nearest where the last ended.
    """
    q = frames.quat_normalize(np.asarray(quat, dtype=float))
    e = np.degrees(frames.quat_to_euler(q))
    shown = tilt_deg(q) < max_tilt_deg
    e[~shown] = np.nan
    prev = None
    for i, j in _spans(shown):
        yaw = np.degrees(np.unwrap(np.radians(e[i:j, 2])))
        if prev is not None:
            yaw -= 360.0 * np.round((yaw[0] - prev) / 360.0)
        e[i:j, 2] = yaw
        prev = yaw[-1]
    return e


def _track_errors(log: flightlog.FlightLog) -> tuple[np.ndarray, np.ndarray]:
    """Position error norm (m) and attitude error angle (deg) per step."""
    pos = np.linalg.norm(log.pos - log.ref_pos, axis=1)
    att = np.degrees(frames.geodesic_angle(frames.quat_normalize(log.quat),
                                           frames.quat_normalize(log.ref_quat)))
    return pos, att


# -------------------------------------------------------------------------------- flight log
def plot_flight(log: flightlog.FlightLog | str | os.PathLike, path: str | os.PathLike,
                title: str | None = None) -> Path:
    """Draw one flight log (a FlightLog or a ``.npz`` path) to the PNG `path`; return it."""
    from matplotlib.ticker import MaxNLocator

    if not isinstance(log, flightlog.FlightLog):
        log = flightlog.load(log)
    t = np.asarray(log.t, dtype=float)
    n = len(t)
    if n == 0:
        raise PlotError("the flight log has no steps")
    fig = _figure(11.0, 19.0)
    gs = fig.add_gridspec(6, 1, height_ratios=[2.2, 1, 1, 1, 1, 1])
    lead = _lead_in(log)
    err = log.pos - log.ref_pos
    pos_err, att_err = _track_errors(log)
    after = t >= lead if lead > 0 and t[-1] >= lead else np.ones(n, bool)
    rmse = float(np.sqrt(np.nanmean(pos_err[after] ** 2)))
    pmax = float(np.nanmax(pos_err[after]))
    status = f"crashed: {log.reason}" if log.terminated else ("truncated" if log.truncated else "")
    if log.success is not None:
        status = ("success" if log.success else "no success") + (f", {status}" if status else "")
    head = title or " / ".join(str(x) for x in (
        log.aircraft or "aircraft ?", _spec_text(log.manoeuvre), log.controller or "controller ?",
        f"seed {log.seed}") if x)
    fig.suptitle(f"{head}\n{n} steps, {t[-1]:.2f} s, return {log.episode_return:.1f}"
                 f"{', ' + status if status else ''}; position RMSE {rmse:.4f} m, max "
                 f"{pmax:.4f} m{' (after the lead-in)' if lead > 0 else ''}", fontsize=11)

    # 3-D path
    ax = fig.add_subplot(gs[0], projection="3d")
    ax.plot(*log.ref_pos.T, color="0.4", ls="--", lw=1.2, label="reference")
    ax.plot(*log.pos.T, color="tab:blue", lw=1.5, label="flown")
    ax.plot(*log.pos[0], "o", color="tab:green", ms=6, label="start")
    end_style = ("X", "tab:red", f"end ({log.reason})") if log.terminated else ("s", "k", "end")
    ax.plot(*log.pos[-1], end_style[0], color=end_style[1], ms=7, label=end_style[2])
    pts = np.concatenate([log.pos, log.ref_pos])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts):
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        mid, half = 0.5 * (lo + hi), 0.55 * (hi - lo)
        half = np.maximum(half, max(0.25 * half.max(), 1e-3))
        ax.set_xlim(mid[0] - half[0], mid[0] + half[0])
        ax.set_ylim(mid[1] - half[1], mid[1] + half[1])
        ax.set_zlim(mid[2] - half[2], mid[2] + half[2])
        ax.set_box_aspect(half)
    ax.set_xlabel("east m")
    ax.set_ylabel("north m")
    ax.set_zlabel("up m")
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    ax.set_title("path (world ENU)", fontsize=10)
    ax.legend(**_LEGEND)

    axes = [fig.add_subplot(gs[i]) for i in range(1, 6)]
    for a in axes[1:]:
        a.sharex(axes[0])
    # position error
    a = axes[0]
    for k, name in enumerate("xyz"):
        a.plot(t, err[:, k], color=_XYZ[k], lw=1.0,
               label=f"{name} error ({('east', 'north', 'up')[k]})")
    a.plot(t, pos_err, color="k", lw=1.3, label="|error|")
    a.axhline(0.0, color="0.7", lw=0.6)
    a.set_ylabel("position error m")
    # attitude error and tilt
    a = axes[1]
    a.plot(t, tilt_deg(log.quat), color="tab:orange", lw=2.4, alpha=0.7,
           label="tilt (body z from up)")
    a.plot(t, tilt_deg(log.ref_quat), color="tab:orange", lw=1.0, ls="--", label="reference tilt")
    a.plot(t, att_err, color="tab:purple", lw=1.2, label="attitude error (geodesic)")
    a.set_ylabel("angle deg")
    a.set_ylim(bottom=0.0)
    # Euler angles
    a = axes[2]
    e, e_ref = euler_deg(log.quat), euler_deg(log.ref_quat)
    for k, name in enumerate(("roll", "pitch", "yaw")):
        a.plot(t, e[:, k], color=_XYZ[k], lw=1.2, label=name)
        a.plot(t, e_ref[:, k], color=_XYZ[k], lw=1.0, ls="--", label=f"reference {name}")
    hidden = np.isnan(e[:, 0])
    if hidden.any():
        _shade(a, t, hidden, f"hidden: tilt >= {EULER_MAX_TILT_DEG:g} deg", "0.5", 0.15)
    a.set_ylabel("Euler Z-Y-X deg")
    # body rates
    a = axes[3]
    rates, ref_rates = np.degrees(log.rates), np.degrees(log.ref_rates)
    for k, name in enumerate(("p (roll rate)", "q (pitch rate)", "r (yaw rate)")):
        a.plot(t, rates[:, k], color=_XYZ[k], lw=1.0, label=name)
        a.plot(t, ref_rates[:, k], color=_XYZ[k], lw=1.0, ls="--", label=f"reference {name[0]}")
    a.set_ylabel("body rate deg/s")
    # actions
    a = axes[4]
    act = np.asarray(log.action, dtype=float)
    names = list(log.action_names) or [f"action {i}" for i in range(act.shape[1])]
    cmap = _colors(act.shape[1])
    sat = np.abs(act) >= SATURATION
    for k, name in enumerate(names):
        a.plot(t, act[:, k], color=cmap[k], lw=1.0,
               label=f"{name} (saturated {100.0 * sat[:, k].mean():.1f} %)")
    _shade(a, t, sat.any(axis=1), f"some |a| >= {SATURATION:g}", "tab:red", 0.15)
    if np.nanmax(np.abs(act), initial=0.0) > 0.5:  # the limits in view: draw them
        for y in (-1.0, 1.0):
            a.axhline(y, color="tab:red", lw=0.6, ls="--",
                      label="action limits" if y > 0 else None)
    a.set_ylabel("action (normalised)")
    a.set_xlabel("time s")

    for a in axes:
        if lead > 0 and t[0] < lead:
            a.axvspan(min(t[0], 0.0), lead, color="0.85", alpha=0.5, lw=0,
                      label="lead-in (hover)" if a is axes[0] else None)
        for k, ev in enumerate(log.events or []):
            try:
                te = float(ev.get("t"))
            except (TypeError, ValueError, AttributeError):
                continue
            a.axvline(te, color="tab:olive", lw=0.8, ls=":",
                      label=("events: " + ", ".join(sorted({str(e.get('kind', '?'))
                                                            for e in log.events})))
                      if a is axes[0] and k == 0 else None)
        if log.terminated:
            a.axvline(t[-1], color="tab:red", lw=1.0,
                      label=f"crash: {log.reason}" if a is axes[0] else None)
        a.grid(True, lw=0.4, alpha=0.5)
        _legend(a)
    return _save(fig, path)


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def plot_flights(paths: Sequence[str | os.PathLike], out_dir: str | os.PathLike,
                 limit: int = DEFAULT_LIMIT) -> list[Path]:
    """One PNG per flight log, ``<out_dir>/<stem>.png``, for the first `limit` paths."""
    out_dir = Path(out_dir)
    return [plot_flight(p, out_dir / f"{Path(p).stem}.png") for p in list(paths)[: max(0, limit)]]


# -------------------------------------------------------------------------------- evaluation
def load_eval(eval_dir: str | os.PathLike) -> dict:
    """An evaluation directory's ``eval.json`` as a dict (PlotError if missing or unreadable)."""
    path = Path(eval_dir) / "eval.json"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise PlotError(f"{eval_dir}: no eval.json (not a `flightrl eval` output directory)") from None
    except (OSError, ValueError) as e:
        raise PlotError(f"{path}: cannot read ({e})") from None
    if not isinstance(data, dict) or not isinstance(data.get("manoeuvres"), dict):
        raise PlotError(f"{path}: not a flightrl eval.json (no manoeuvres)")
    return data


def agent_label(data: dict) -> str:
    """A short name of the evaluated agent ("pid", a policy file's name, ...)."""
    agent = data.get("agent") or {}
    name = str(agent.get("name") or agent.get("kind") or "agent")
    return Path(name).name if ("/" in name or name.endswith(".pt")) else name


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}" if isinstance(x, (int, float)) else str(x)


def _table_rows(data: dict, label: str) -> list[list[str]]:
    rows = []
    for mid, rec in data["manoeuvres"].items():
        agg = rec.get("aggregate") or {}
        m = agg.get("metrics") or {}
        if not agg:
            rows.append([mid, label, _spec_text(rec.get("label", ""), 40), "error", "-", "-", "-",
                         "-", str(rec.get("error", ""))[:60]])
            continue

        def get(key, field="mean", m=m):
            return (m.get(key) or {}).get(field)

        reasons = ", ".join(f"{k} ({v})" for k, v in (agg.get("reasons") or {}).items()) or "-"
        rows.append([
            mid, label, _spec_text(rec.get("label", ""), 40),
            f"{agg.get('success_count', 0)}/{agg.get('n_episodes', 0)}",
            f"{100.0 * float(agg.get('crash_rate') or 0.0):.0f}%",
            f"{_fmt(get('pos_rmse_m'))} ± {_fmt(get('pos_rmse_m', 'ci95'), 2)}",
            _fmt(get("pos_max_m", "worst")), _fmt(get("att_rms_deg")), reasons,
        ])
    return rows


def _episode_logs(eval_dir: Path, rec: dict) -> list[flightlog.FlightLog]:
    logs = []
    for ep in rec.get("episodes") or []:
        rel = ep.get("flight_log")
        if not rel:
            continue
        path = eval_dir / rel
        if path.is_file():
            logs.append(flightlog.load(path))
    return logs


def _bands(logs: list[flightlog.FlightLog]) -> dict[str, np.ndarray]:
    """Per-time median, min and max over episodes of the position and attitude errors.

    The episodes are put on one time grid (the first episode's step, s); a step that an
    episode did not reach (it crashed earlier) is left out of that step's statistics.
    """
    t0 = min(float(lg.t[0]) for lg in logs)
    dts = [float(np.median(np.diff(lg.t))) for lg in logs if len(lg.t) > 1]
    dt = dts[0] if dts else 1.0
    n = 1 + max(int(round((float(lg.t[-1]) - t0) / dt)) for lg in logs)
    pos = np.full((len(logs), n), np.nan)
    att = np.full((len(logs), n), np.nan)
    for i, lg in enumerate(logs):
        idx = np.clip(np.round((lg.t - t0) / dt).astype(int), 0, n - 1)
        pos[i, idx], att[i, idx] = _track_errors(lg)
    out = {"t": t0 + dt * np.arange(n)}
    for name, arr in (("pos", pos), ("att", att)):
        ok = np.any(np.isfinite(arr), axis=0)
        med, lo, hi = (np.full(n, np.nan) for _ in range(3))
        med[ok] = np.nanmedian(arr[:, ok], axis=0)
        lo[ok], hi[ok] = np.nanmin(arr[:, ok], axis=0), np.nanmax(arr[:, ok], axis=0)
        out[name], out[name + "_lo"], out[name + "_hi"] = med, lo, hi
    return out


def plot_eval_manoeuvre(sets: Sequence[tuple[str, list[flightlog.FlightLog]]], path: Path,
                        title: str, lead_in_s: float = 0.0) -> Path:
    """Error bands vs time of one manoeuvre for one or more agents: [(label, logs), ...]."""
    fig = _figure(11.0, 7.0)
    axes = fig.subplots(2, 1, sharex=True)
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:purple")
    floor = {"pos": 1e-4, "att": 1e-4}  # m, deg: the log axes start here
    for k, (label, logs) in enumerate(sets):
        if not logs:
            continue
        b = _bands(logs)
        c = colors[k % len(colors)]
        for a, key in zip(axes, ("pos", "att"), strict=True):
            f = floor[key]
            a.fill_between(b["t"], np.maximum(b[key + "_lo"], f), np.maximum(b[key + "_hi"], f),
                           color=c, alpha=0.25, lw=0, label=f"{label}: min-max ({len(logs)} episodes)")
            a.plot(b["t"], np.maximum(b[key], f), color=c, lw=1.4, label=f"{label}: median")
            ends = [(float(lg.t[-1]), float(v)) for lg in logs if lg.terminated
                    for v in [_track_errors(lg)[0 if key == "pos" else 1][-1]]]
            if ends:
                te, ve = zip(*ends, strict=True)
                a.plot(te, np.maximum(ve, f), "X", color=c, ms=8, mec="k",
                       label=f"{label}: crash ({len(ends)})")
    axes[0].set_ylabel("position error m")
    axes[1].set_ylabel("attitude error deg (geodesic)")
    axes[1].set_xlabel("time s")
    for a in axes:
        a.set_yscale("log")
        if lead_in_s > 0:
            a.axvspan(0.0, lead_in_s, color="0.85", alpha=0.5, lw=0,
                      label="lead-in (left out of the metrics)")
        a.grid(True, which="both", lw=0.4, alpha=0.5)
        _legend(a)
    fig.suptitle(title, fontsize=11)
    return _save(fig, path)


def eval_report(eval_dir: str | os.PathLike, out_dir: str | os.PathLike,
                compare: str | os.PathLike | None = None) -> list[Path]:
    """``report.md`` (summary table, one figure per manoeuvre) for an evaluation directory.

    With `compare` (another evaluation directory, e.g. a policy against the PID baseline) the
    table has a row per agent and the figures overlay both; manoeuvres are matched by id.
    Returns the files written: the PNGs, then the report.
    """
    eval_dir, out_dir = Path(eval_dir), Path(out_dir)
    sets = [(eval_dir, load_eval(eval_dir))]
    if compare is not None:
        sets.append((Path(compare), load_eval(compare)))
    labels = [agent_label(d) for _, d in sets]
    if len(set(labels)) < len(labels):
        labels = [f"{lab} ({p.name})" for lab, (p, _) in zip(labels, sets, strict=True)]
    first = sets[0][1]
    lead = float((first.get("settings") or {}).get("lead_in_s") or 0.0)
    written: list[Path] = []
    md = ["# Evaluation report", ""]
    for lab, (p, d) in zip(labels, sets, strict=True):
        md.append(f"- **{lab}**: `{p}`" + (f", command `{d['command']}`" if d.get("command") else "")
                  + (f", {d['created']}" if d.get("created") else ""))
    md += ["", "| id | agent | reference | success | crash | pos RMSE m (mean ± CI) | "
           "pos max m (worst) | att RMS deg | crash reasons |",
           "|---|---|---|---|---|---|---|---|---|"]
    by_id = [_table_rows(d, lab) for lab, (_, d) in zip(labels, sets, strict=True)]
    ids = list(first["manoeuvres"])
    for d in (d for _, d in sets[1:]):
        ids += [m for m in d["manoeuvres"] if m not in ids]
    for mid in ids:
        for rows in by_id:
            md += ["| " + " | ".join(r) + " |" for r in rows if r[0] == mid]
    md.append("")
    for mid in ids:
        curves, missing = [], []
        for lab, (p, d) in zip(labels, sets, strict=True):
            rec = d["manoeuvres"].get(mid)
            logs = _episode_logs(p, rec) if rec else []
            (curves if logs else missing).append((lab, logs))
        md += [f"## {mid}", ""]
        if curves:
            rec = first["manoeuvres"].get(mid) or next(d["manoeuvres"][mid] for _, d in sets
                                                       if mid in d["manoeuvres"])
            png = plot_eval_manoeuvre(
                curves, out_dir / f"{_safe(mid)}.png",
                f"{mid}: {_spec_text(rec.get('label', ''))} / wind {rec.get('wind', '?')}",
                lead_in_s=lead)
            written.append(png)
            md += [f"![{mid}]({png.name})", ""]
        for lab, _ in missing:
            md += [f"- {lab}: no flight logs for this manoeuvre", ""]
    report = out_dir / "report.md"
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic.write_text(report, "\n".join(md))
    written.append(report)
    return written


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(name)) or "manoeuvre"


# ----------------------------------------------------------------------------------- training
def read_metrics(path: str | os.PathLike) -> list[dict]:
    """The rows of a ``metrics.jsonl`` (a line torn by a kill is skipped), each with ``wall_s``.

    ``wall_s`` is the trainer's wall-clock, s: eval rows carry it; other rows get it from their
    ``time`` (s since the epoch), with each resumed session continuing where the last one ended.
    """
    rows = []
    with open(path) as f:
        for line in f:
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict) and "kind" in row:
                rows.append(row)
    # Sessions are separated by "resume" rows; a session's clock starts at its first eval's
    # time - wall_s (or its first row's time when it has no eval).
    sessions: list[list[dict]] = [[]]
    for r in rows:
        if r["kind"] == "resume" and sessions[-1]:
            sessions.append([])
        sessions[-1].append(r)
    offset = 0.0
    for sess in sessions:
        times = [r["time"] for r in sess if isinstance(r.get("time"), (int, float))]
        if not times:
            continue
        start = next((r["time"] - r["wall_s"] for r in sess
                      if r["kind"] == "eval" and isinstance(r.get("wall_s"), (int, float))
                      and isinstance(r.get("time"), (int, float))), times[0])
        for r in sess:
            if isinstance(r.get("time"), (int, float)):
                r["wall_s"] = offset + max(0.0, r["time"] - start)
        offset += max(0.0, times[-1] - start)
    return rows


def _series(rows: Iterable[dict], key: str, x: str) -> tuple[np.ndarray, np.ndarray]:
    pts = [(r[x], r[key]) for r in rows
           if isinstance(r.get(key), (int, float)) and isinstance(r.get(x), (int, float))]
    if not pts:
        return np.zeros(0), np.zeros(0)
    a = np.asarray(pts, dtype=float)
    return a[:, 0], a[:, 1]


def _smooth(y: np.ndarray, n: int) -> np.ndarray:
    """Running mean over `n` points (shorter at the start)."""
    if n <= 1 or len(y) < 3:
        return y
    c = np.cumsum(np.insert(np.nan_to_num(y), 0, 0.0))
    idx = np.arange(1, len(y) + 1)
    lo = np.maximum(idx - n, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def _actor_tag(actor: str) -> str:
    """A legend prefix for an evaluated actor; "average" (`train.average_rounds`) flies in the
    target actor's place from its first round at the bar on, so its line continues the target's."""
    if actor == "average":
        return "averaged target (from the bar on): "
    return f"{actor} actor: " if actor else ""


def plot_run(run_dir: str | os.PathLike, out_dir: str | os.PathLike) -> list[Path]:
    """Learning curves of a training run directory: ``<out_dir>/learning_curves.png``.

    Two columns, x = environment steps and x = the trainer's wall-clock (s); rows: episode return,
    reward terms, evaluation position RMSE (mean and worst episode, per evaluated actor),
    evaluation success and crash rate, positive learner diagnostics (critic loss, |TD error|;
    log scale), signed ones (actor loss, Q values). Checkpoints are marked on the return row.
    Rows with no data are left out.
    """
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    path = run_dir / "metrics.jsonl"
    if not path.is_file():
        raise PlotError(f"{run_dir}: no metrics.jsonl (not a training run directory)")
    rows = read_metrics(path)
    train = [r for r in rows if r["kind"] == "train"]
    evals = [r for r in rows if r["kind"] == "eval"]
    ckpts = [r for r in rows if r["kind"] == "checkpoint"]
    if not train and not evals:
        raise PlotError(f"{path}: no train or eval rows to plot")
    keys = sorted({k for r in train for k, v in r.items() if isinstance(v, (int, float))})
    actors = sorted({str(r.get("actor", "")) for r in evals})
    panels: list[tuple[str, list[tuple[list[dict], str, str, dict]], str]] = []

    def add(title, series, scale="linear"):
        series = [s for s in series if any(isinstance(r.get(s[1]), (int, float)) for r in s[0])]
        if series:
            panels.append((title, series, scale))

    ret_key = next((k for k in ("ep_return", "return", "episode_return") if k in keys), None)
    if ret_key:
        add("episode return (training episodes)", [(train, ret_key, "episode return", {})])
    add("reward terms (cost per step, before weights)",
        [(train, k, k.removeprefix("reward_"), {}) for k in keys if k.startswith("reward_")],
        "log")
    rmse = []
    for actor in actors:
        ev = [r for r in evals if str(r.get("actor", "")) == actor]
        tag = _actor_tag(actor)
        rmse += [(ev, "pos_rmse_m", f"{tag}position RMSE (mean)", {"marker": "o", "ms": 3}),
                 (ev, "pos_rmse_worst_m", f"{tag}position RMSE (worst episode)",
                  {"ls": "--", "marker": ".", "ms": 3})]
    add("evaluation position RMSE m", rmse, "log")
    rates = []
    for actor in actors:
        ev = [r for r in evals if str(r.get("actor", "")) == actor]
        tag = _actor_tag(actor)
        rates += [(ev, "success_rate", f"{tag}success rate", {"marker": "o", "ms": 3}),
                  (ev, "crash_rate", f"{tag}crash rate", {"ls": ":", "marker": ".", "ms": 3})]
    add("evaluation success", rates)
    # Learner diagnostics: positive ones (critic loss, |TD error|) on a log scale, signed ones
    # (actor loss, Q values; for DDPG/TD3 the actor loss is -Q) on a linear one.
    learner = [k for k in keys if "loss" in k or k.startswith(("q_", "td_")) or k == "q"]
    positive = [k for k in learner if all(r[k] > 0 for r in train
                                          if isinstance(r.get(k), (int, float)))]
    add("losses and |TD error| (positive)", [(train, k, k, {}) for k in positive], "log")
    add("Q values and signed losses", [(train, k, k, {}) for k in learner if k not in positive])
    fig = _figure(15.0, 2.6 * len(panels) + 1.0)
    axes = np.asarray(fig.subplots(len(panels), 2, squeeze=False))
    for i, (title, series, scale) in enumerate(panels):
        for j, x in enumerate(("step", "wall_s")):
            a = axes[i, j]
            for k, (src, key, label, style) in enumerate(series):
                xs, ys = _series(src, key, x)
                if not len(xs):
                    continue
                if scale == "log" and np.all(ys[np.isfinite(ys)] > 0):
                    a.set_yscale("log")
                c = _colors(len(series))[k]
                many = len(xs) > 60 and src is train
                if many:
                    a.plot(xs, ys, color=c, lw=0.6, alpha=0.3)
                    a.plot(xs, _smooth(ys, max(2, len(xs) // 50)), color=c, lw=1.4,
                           label=f"{label} (running mean)")
                else:
                    a.plot(xs, ys, color=c, lw=1.2, label=label, **style)
            if i == 0:
                marks = [r[x] for r in ckpts if isinstance(r.get(x), (int, float))]
                for k, xc in enumerate(marks):
                    a.axvline(xc, color="0.45", lw=0.7, ls="-.", alpha=0.6,
                              label="checkpoint" if k == 0 else None)
            a.set_title(title, fontsize=9)
            a.grid(True, which="both", lw=0.4, alpha=0.5)
            if i == len(panels) - 1:
                a.set_xlabel("environment steps" if j == 0 else "wall-clock s (trainer)")
            if j == 1:
                _legend(a)
        axes[i, 1].sharex(axes[0, 1])
        axes[i, 0].sharex(axes[0, 0])
    last = next((r for r in reversed(evals)), None)
    summary = ""
    if last:
        summary = (f"; last eval at step {last.get('step')}: success "
                   f"{100 * float(last.get('success_rate') or 0):.0f} %, position RMSE "
                   f"{_fmt(last.get('pos_rmse_m'))} m")
    fig.suptitle(f"training run {run_dir.resolve().name}: {len(train)} train rows, "
                 f"{len(evals)} evals{summary}", fontsize=11)
    return [_save(fig, out_dir / "learning_curves.png")]


# -------------------------------------------------------------------------------- dispatch
def kind_of(path: str | os.PathLike) -> str:
    """What `path` is: "flight" (a .npz), "eval" (eval.json), "run" (metrics.jsonl) or
    "flights" (a directory with .npz files, or with a ``flights/`` folder of them); PlotError
    otherwise."""
    p = Path(path)
    if p.is_file() and p.suffix == ".npz":
        return "flight"
    if p.is_dir():
        if (p / "eval.json").is_file():
            return "eval"
        if (p / "metrics.jsonl").is_file():
            return "run"
        if any(p.glob("*.npz")) or any((p / "flights").glob("*.npz")):
            return "flights"
    if not p.exists():
        raise PlotError(f"{path}: no such file or directory")
    raise PlotError(f"{path}: not a flight log (.npz), a directory of flight logs, an eval "
                    f"directory (eval.json) or a training run directory (metrics.jsonl)")


def plot_path(path: str | os.PathLike, out: str | os.PathLike | None = None,
              compare: str | os.PathLike | None = None,
              limit: int = DEFAULT_LIMIT) -> tuple[list[Path], list[str]]:
    """Draw whatever `path` is (see the module docstring) into `out`; return (files, notes).

    Default `out`: beside a flight log for a ``.npz``, else ``<path>/plots``. `compare` (an
    eval directory) is only for an eval directory.
    """
    p = Path(path)
    kind = kind_of(p)
    if compare is not None and kind != "eval":
        what = {"flight": "a flight log", "flights": "a flights directory", "run": "a run directory"}
        raise PlotError(f"--compare is for eval directories, and {path} is {what[kind]}")
    if compare is not None:
        kind_c = kind_of(compare)
        if kind_c != "eval":
            raise PlotError(f"--compare {compare}: not an eval directory (no eval.json)")
    notes: list[str] = []
    if kind == "flight":
        out_dir = Path(out) if out is not None else p.parent
        return [plot_flight(p, out_dir / f"{p.stem}.png")], notes
    out_dir = Path(out) if out is not None else p / "plots"
    if kind == "flights":
        logs = sorted(p.glob("*.npz")) or sorted((p / "flights").glob("*.npz"))
        if len(logs) > limit:
            notes.append(f"plotted the first {limit} of {len(logs)} flight logs by name "
                         f"(--limit N for more)")
        return plot_flights(logs, out_dir, limit), notes
    if kind == "eval":
        return eval_report(p, out_dir, compare), notes
    return plot_run(p, out_dir), notes
