"""Scoring one evaluation episode: the metric kind of a reference, its metric options, and the
metrics of a flight log (`flightrl.evaluation.metrics`) without the hover lead-in.

Times in the options are on the episode clock (the lead-in included), as the flight log's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from flightrl.evaluation.metrics import episode_metrics, track
from flightrl.evaluation.suites import PIECE_RULES, SHOW_THRESHOLD
from flightrl.flightlog import FlightLog
from flightrl.manoeuvres import (
    Airshow,
    Autorotation,
    Flip,
    Hurricane,
    InvertedHover,
    Loop,
    Reference,
    Step,
    TicToc,
)
from flightrl.sim.aircraft import get_aircraft
from flightrl.sim.wind import make_wind


def kind_of(ref: Reference) -> str:
    """Metric kind of a reference: "step", "flip" (flips and rolls), "inverted" (inverted
    hover: success needs the hold flown upside down), "aerobatic" (tic-toc, loop, hurricane),
    "autorotation", "airshow" (every piece by its own rules) or "tracking"."""
    if isinstance(ref, Airshow):
        return "airshow"
    if isinstance(ref, Flip):
        return "flip"
    if isinstance(ref, TicToc | Loop | Hurricane):
        return "aerobatic"
    if isinstance(ref, Autorotation):
        return "autorotation"
    if isinstance(ref, InvertedHover):
        return "inverted"
    if isinstance(ref, Step):
        return "step"
    return "tracking"


def _step_axis(ref: Step) -> str:
    d = {"x": ref.dx, "y": ref.dy, "z": ref.dz}
    axis = max(d, key=lambda k: abs(d[k]))
    return axis if abs(d[axis]) > 0 or not ref.dyaw else "yaw"


def metric_options(ref: Reference, kind: str, lead_in_s: float, wind: str,
                   extra: Mapping[str, Any] | None = None,
                   aircraft: str | None = None) -> dict[str, Any]:
    """`episode_metrics` opts for a reference (times in s of the episode clock): the step time
    and axis, the flip window, the first gust's start, an autorotation's cut and the aircraft's
    minimum rotor speed; then `extra` on top."""
    o: dict[str, Any] = {}
    if kind == "step" and isinstance(ref, Step):
        o.update(axis=_step_axis(ref), t_step=lead_in_s + float(ref.at))
    elif kind == "flip" and isinstance(ref, Flip):
        windows = [(lead_in_s + a, lead_in_s + b) for a, b in ref.turn_windows()]
        o.update(t_start=windows[0][0], t_end=windows[-1][1])
        if len(windows) > 1:
            o["turns"] = windows
    elif kind == "inverted" and isinstance(ref, InvertedHover):
        t_in = lead_in_s + float(ref.hold) + float(ref.roll_time)  # rolled over: the hold starts
        o.update(t_start=t_in, t_end=t_in + float(ref.inverted_time))
    elif kind == "aerobatic":  # the piece between its hovers
        t0, t1 = (ref.window() if hasattr(ref, "window")
                  else (float(getattr(ref, "hold", 0.0)),
                        ref.duration - float(getattr(ref, "hold", 0.0))))
        o.update(t_start=lead_in_s + t0, t_end=lead_in_s + t1)
    elif kind == "autorotation" and isinstance(ref, Autorotation):
        o.update(t_cut=lead_in_s + float(ref.hold))
        if aircraft is not None:
            o["min_rpm"] = get_aircraft(aircraft).min_rpm
    elif kind == "airshow" and isinstance(ref, Airshow):
        o["success_threshold"] = SHOW_THRESHOLD
        o["pieces"] = []
        for piece, t0 in zip(ref.pieces, ref.starts, strict=True):
            start = lead_in_s + float(t0)
            rule_kind, rule = PIECE_RULES.get(piece.name, ("", {}))
            k = rule_kind or kind_of(piece)
            o["pieces"].append({"name": piece.name, "kind": k, "t0": start,
                                "t1": start + piece.duration,
                                "opts": metric_options(piece, k, start, "calm", rule, aircraft)})
    events = make_wind(wind).events
    if events and events[0].t_start < lead_in_s + ref.duration:
        o["event_t"] = float(events[0].t_start)  # the env applies wind on the episode clock
    o.update(extra or {})
    if kind in ("flip", "inverted") and ("t_start" not in o or "t_end" not in o):
        what = "flip/roll" if kind == "flip" else "inverted hover"
        raise ValueError(f"kind {kind!r} needs the {kind} window: {ref.spec!r} is not a {what}, "
                         "give options t_start and t_end (s)")
    return o


def crash_metrics(log: FlightLog) -> dict[str, float | str]:
    """The metrics of an episode with nothing to measure (its state was not finite from the
    first scored sample on, e.g. a blow-up at the first step): a failed crash."""
    t = np.asarray(log.t, float)
    duration = float(t[-1] - t[0]) if t.size and math.isfinite(t[-1] - t[0]) else 0.0
    return {"duration_s": duration, "crashed": 1.0, "success": 0.0, "reason": log.reason or "nan"}


def score_episode(log: FlightLog, lead_in_s: float, kind: str,
                  opts: Mapping[str, Any]) -> dict[str, float | str]:
    """Metrics without the lead-in. An episode that crashed before the step / flip / gust it is
    scored on gets the tracking metrics of what it flew and success 0; one whose state was not
    finite at its first scored sample gets `crash_metrics`."""
    tr = track(log, lead_in_s if float(log.t[-1]) >= lead_in_s else 0.0)
    if tr.crashed and not np.all(np.isfinite(tr.pos[0])):
        return crash_metrics(log)
    try:
        return episode_metrics(tr, kind, **opts)
    except ValueError:
        if not tr.crashed:
            raise
        keep = {k: v for k, v in opts.items() if k in ("success_threshold", "sat_level")}
        m = episode_metrics(tr, "tracking", **keep)
        m["success"] = 0.0
        return m
