"""The evaluation's outputs: the eval.json object, its summary tables, and the files.

eval.json (schema "flightrl.eval/1"; NaN and inf are written as null)
------------------------------------------------------------------------
Top level:
- ``schema`` (str), ``created`` (ISO-8601 local time), ``command`` (str: the equivalent
  `flightrl eval ...` command line, every option explicit; "" from the Python API),
  ``wall_s`` (s, total).
- ``versions``: {``flightrl``, ``jsbsim``, ``numpy``, ``python``, ``git`` (commit, "+dirty"
  when the tree had changes; "" if unknown)}; ``machine``: {``platform``, ``cpus``}.
- ``agent``: {``kind``: "controller" | "policy" | "factory", ``name``: str}.
- ``settings``: {``aircraft``, ``episodes`` (per entry), ``seed`` (first seed), ``lead_in_s`` (s),
  ``init`` ({pos m, att deg, vel m/s, rates rad/s}), ``wind`` (the --wind spec or null),
  ``env_overrides`` (object)}.
- ``suite``: the suite name, or null for a single manoeuvre.
- ``manoeuvres``: {entry id: manoeuvre record}, in run order.
- ``position_defined``: {``entries``, ``entries_all_success``, ``success_count``,
  ``n_episodes``} over the position-defined entries (errored entries count as failed).

Manoeuvre record (what `flightrl.evaluation.runner.evaluate` returns):
- ``id``, ``label`` (str), ``spec`` (the canonical manoeuvre spec, or the CSV path), ``wind``
  (canonical wind spec), ``kind`` ("tracking" | "step" | "flip" | "inverted"), ``position_defined`` (bool),
  ``agent`` ({kind, name}; only in what `evaluate` returns, eval.json has it at the top),
  ``metric_options`` (the opts given to `flightrl.evaluation.metrics.episode_metrics`, times in s of the
  episode clock, i.e. including the lead-in), ``headline`` (list of metric keys shown in the
  summary), ``seeds`` (list of int), ``wall_s`` (s), ``env`` (only for suite entries that
  have them: the entry's own `EnvConfig` overrides, e.g. ``{"randomize": {...}}``).
- ``aggregate``: `flightrl.evaluation.metrics.aggregate` of the episodes: ``n_episodes``,
  ``success_count``, ``success_rate``, ``crash_count``, ``crash_rate``, ``reasons`` {reason: n},
  ``metrics`` {key: {``mean``, ``ci95`` (95 % t half-width), ``worst``, ``n``}}.
- ``episodes``: one object per episode: ``seed``, ``steps``, ``terminated`` (bool), ``reason``
  (str), ``wall_s`` (s), ``flight_log`` / ``rrd`` (paths relative to the output directory, or
  null), ``metrics`` (the flat dict of `episode_metrics`; keys and units in
  `flightrl.evaluation.metrics`).
- ``error`` (str, suite only): the entry could not be set up (e.g. its reference failed to
  build); it then has no aggregate or episodes and counts as failed.

Files under the output directory: ``eval.json``, ``summary.md`` (the summary table in
Markdown with the command, date and machine), ``flights/<id>_seed<S>.npz`` (every episode,
`flightrl.flightlog` format) and, with ``--rerun save``, ``rerun/<agent>_<aircraft>_<id>_seed<S>
.rrd`` (`flightrl.evaluation.runner.recording_name`; a second run into the same directory
writes ``...-2.rrd`` rather than replacing a recording).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

import flightrl
from flightrl import atomic, flightlog
from flightrl.evaluation.metrics import format_table

SCHEMA = "flightrl.eval/1"

LABELS = {  # metric key -> (short label, unit)
    "vel_rmse_mps": ("vel RMSE", "m/s"), "rate_rmse_radps": ("rate RMSE", "rad/s"),
    "tilt_rms_deg": ("tilt RMS", "deg"), "effort": ("effort", ""),
    "recovery_s": ("recovery", "s"), "post_event_max_m": ("post-gust max", "m"),
    "step_rise_s": ("rise", "s"), "step_overshoot_pct": ("OS", "%"),
    "step_settle_s": ("settle", "s"), "step_sse": ("sse", ""),
    "flip_alt_loss_m": ("alt loss", "m"), "flip_end_dist_m": ("end dist", "m"),
    "flip_peak_rate_radps": ("peak rate", "rad/s"),
    "inverted_s": ("inverted", "s"), "inverted_tilt_max_deg": ("max tilt from inverted", "deg"),
    "inverted_pos_rmse_m": ("inverted RMSE", "m"),
    "pos_max_h_m": ("max horiz", "m"), "pos_max_v_m": ("max vert", "m"),
}
TABLE_METRICS = (
    "pos_rmse_m", "pos_rmse_x_m", "pos_rmse_y_m", "pos_rmse_z_m", "pos_max_m", "pos_p95_m",
    "pos_mean_m", "pos_max_h_m", "pos_max_v_m", "att_rms_deg", "att_max_deg", "tilt_rms_deg", "vel_rmse_mps", "rate_rmse_radps",
    "effort", "du_mean", "sat_frac", "recovery_s", "post_event_max_m", "step_rise_s",
    "step_overshoot_pct", "step_settle_s", "step_sse", "flip_alt_loss_m", "flip_peak_rate_radps",
    "flip_end_pos_err_m", "flip_end_vel_err_mps", "flip_end_dist_m", "inverted_s",
    "inverted_tilt_max_deg", "inverted_pos_rmse_m", "success",
)


def json_safe(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def _git_commit() -> str:
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    return head + ("+dirty" if dirty else "")


def versions() -> dict[str, str]:
    """Versions that identify an evaluation: flightrl, jsbsim, numpy, python, git commit."""
    return {"flightrl": flightrl.__version__, "jsbsim": flightlog.jsbsim_version(),
            "numpy": np.__version__, "python": platform.python_version(), "git": _git_commit()}


def machine() -> dict[str, Any]:
    """The machine an evaluation ran on: platform, processor, CPU count."""
    return {"platform": platform.platform(), "processor": platform.machine(), "cpus": os.cpu_count()}


def new_result(command: str, aircraft: str, episodes: int, seed: int, lead_in_s: float,
               init: dict, wind: str | None, env_overrides: Mapping[str, Any] | None,
               suite: str | None) -> dict:
    """The eval.json object before any entry has run (see the module docstring)."""
    return {
        "schema": SCHEMA,
        "created": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": command,
        "versions": versions(),
        "machine": machine(),
        "agent": {},
        "settings": {"aircraft": aircraft, "episodes": episodes, "seed": seed,
                     "lead_in_s": lead_in_s, "init": init, "wind": wind,
                     "env_overrides": dict(env_overrides or {})},
        "suite": suite,
        "manoeuvres": {},
        "wall_s": 0.0,
    }


def position_defined_summary(result: Mapping) -> dict[str, int]:
    """Success over the position-defined entries of a result (errored entries fail)."""
    recs = [r for r in result["manoeuvres"].values() if r.get("position_defined")]
    aggs = [r.get("aggregate") for r in recs]
    n_ep = result["settings"]["episodes"]
    return {
        "entries": len(recs),
        "entries_all_success": sum(1 for a in aggs if a and a["success_count"] == a["n_episodes"]),
        "success_count": sum(a["success_count"] for a in aggs if a),
        "n_episodes": sum(a["n_episodes"] if a else n_ep for a in aggs),
    }



def _g(v: float | None, digits: int = 3) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}g}"


def _mean(agg: Mapping, key: str) -> float | None:
    s = agg["metrics"].get(key)
    return None if s is None else s["mean"]


def _headline_text(rec: Mapping) -> str:
    agg = rec["aggregate"]
    parts = []
    for key in rec.get("headline", ()):
        s = agg["metrics"].get(key)
        if s is None:
            continue
        label, unit = LABELS.get(key, (key, ""))
        n_note = f" (n={s['n']})" if s["n"] < agg["n_episodes"] else ""
        parts.append(f"{label} {_g(s['mean'])}{(' ' + unit) if unit and unit != '%' else unit}{n_note}")
    return ", ".join(parts)


SUMMARY_COLUMNS = ("id", "reference", "success", "crash", "pos RMSE m (mean ± CI)", "pos max m",
                   "att RMS deg", "key metrics (mean)", "crash reasons")
MARKDOWN_EXTRA = ("spec", "wind")


def summary_rows(result: Mapping, extra: bool = False) -> list[tuple[str, ...]]:
    """One row per entry, columns `SUMMARY_COLUMNS` (+ `MARKDOWN_EXTRA` with extra=True);
    errored entries say so."""
    rows = []
    for rec in result["manoeuvres"].values():
        more = (rec["spec"], rec["wind"]) if extra else ()
        if "error" in rec:
            rows.append((rec["id"], rec["label"], "error", "-", "-", "-", "-",
                         f"ERROR: {rec['error']}", "-", *more))
            continue
        agg = rec["aggregate"]
        pos = agg["metrics"].get("pos_rmse_m", {})
        rmse = f"{_g(pos.get('mean'))} ± {_g(pos.get('ci95'))}" if pos else "-"
        reasons = ", ".join(f"{r}: {c}" for r, c in agg["reasons"].items()) or "-"
        rows.append((rec["id"], rec["label"], f"{agg['success_count']}/{agg['n_episodes']}",
                     f"{100 * agg['crash_rate']:.0f}%", rmse, _g(_mean(agg, "pos_max_m")),
                     _g(_mean(agg, "att_rms_deg")), _headline_text(rec), reasons, *more))
    return rows


def format_summary(result: Mapping, markdown: bool = False) -> str:
    """The one-row-per-entry summary table, plain text or Markdown (which adds spec and wind)."""
    rows = summary_rows(result, extra=markdown)
    if markdown:
        cols = SUMMARY_COLUMNS + MARKDOWN_EXTRA
        lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
        lines += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]
        return "\n".join(lines)
    table = [SUMMARY_COLUMNS, *rows]
    w = [max(len(r[i]) for r in table) for i in range(len(SUMMARY_COLUMNS))]
    fmt = lambda r: "  ".join(c.ljust(wi) for c, wi in zip(r, w, strict=True)).rstrip()  # noqa: E731
    return "\n".join([fmt(SUMMARY_COLUMNS), "-" * len(fmt(SUMMARY_COLUMNS)), *map(fmt, rows)])


def format_record(rec: Mapping) -> str:
    """The detailed per-metric table of one manoeuvre record (`metrics.format_table`)."""
    if "error" in rec:
        return f"{rec['id']}: ERROR: {rec['error']}"
    title = f"{rec['id']}: {rec['spec']} / wind {rec['wind']} / kind {rec['kind']}"
    return format_table({rec["id"]: rec["aggregate"]}, metrics=TABLE_METRICS, title=title)


def summary_markdown(result: Mapping, note: str = "") -> str:
    """summary.md: the summary table plus command, date, versions and machine."""
    v, mach, st = result["versions"], result["machine"], result["settings"]
    pdef = result.get("position_defined")
    lines = [f"# flightrl eval: {result['agent'].get('name', '?')} on "
             f"{result['suite'] or ', '.join(result['manoeuvres'])}", "",
             f"- command: `{result['command']}`" if result["command"] else "- command: (Python API)",
             f"- date: {result['created']}",
             f"- machine: {mach['platform']}, {mach['cpus']} CPUs; wall time {result['wall_s']:.0f} s",
             f"- versions: flightrl {v['flightrl']}, jsbsim {v['jsbsim']}, numpy {v['numpy']}, "
             f"python {v['python']}, git {v['git'] or '?'}",
             f"- protocol: {st['episodes']} episodes per entry, seeds {st['seed']}..{st['seed'] + st['episodes'] - 1}, "
             f"{st['lead_in_s']:g} s hover lead-in excluded from metrics, initial offset "
             + ", ".join(f"{k} {v:g}" for k, v in st["init"].items()) + " (m, deg, m/s, rad/s)"]
    if pdef:
        lines.append(f"- position-defined entries: {pdef['entries_all_success']}/{pdef['entries']} "
                     f"all-success, {pdef['success_count']}/{pdef['n_episodes']} episodes")
    if note:
        lines += ["", note]
    lines += ["", format_summary(result, markdown=True), ""]
    return "\n".join(lines)


def write_outputs(result: Mapping, out_dir: str | os.PathLike) -> Path:
    """Write eval.json and summary.md into out_dir (each atomically); return the eval.json path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "eval.json"
    atomic.write_text(path, json.dumps(json_safe(result), indent=1, allow_nan=False) + "\n")
    atomic.write_text(out / "summary.md", summary_markdown(result))
    return path
