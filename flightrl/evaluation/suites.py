"""The evaluation suites: tables of references (with their wind and success rules) as data.

`STANDARD_SUITE` (Q0-Q8, quadrotor), `RC_HELI_SUITE` (H0-H5, rc-heli), `AIRSHOW_SUITE` (AS0-AS9,
the helicopter airshow and its pieces, rc-heli), `AH1S_SUITE` (A0-A4, ADS-33-style hover tasks,
ah1s) and `ROBUSTNESS_SUITE` (RH, RF, RX: hover, figure-eight and flip
under mass, motor, latency and sensor perturbations, quadrotor) are lists of `SuiteEntry`;
`SUITES` names them ("standard", "rc-heli", "airshow", "ah1s", "robustness") and `SUITE_AIRCRAFT` gives
each one's default aircraft. A suite is easy to
extend: add an entry, or pass your own list to `flightrl.evaluation.runner.run_suite`.
`position_defined` marks the references defined by a position (all but the in-place flips,
rolls and the inverted hover). `DEFAULT_HEADLINE` is the summary's key metrics of each metric
kind, for entries that name none.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from flightrl.sim.aircraft import RC_HELI


@dataclass(frozen=True)
class SuiteEntry:
    """One reference of a suite. `spec`: manoeuvre spec; `wind`: wind spec; `kind`: metric kind
    (None: from the manoeuvre); `options`: extra `episode_metrics` opts (e.g. a stricter
    success_threshold in m); `position_defined`: the reference is a position to track (False
    for attitude-only references such as in-place flips); `headline`: the metric keys shown in
    the summary (empty: a default by kind); `env`: `EnvConfig` overrides the entry flies with,
    on top of the agent's and the caller's (e.g. {"randomize": {...}}: a fixed perturbation,
    `flightrl.envs.randomize`)."""

    id: str
    spec: str
    label: str
    wind: str = "calm"
    kind: str | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    position_defined: bool = True
    headline: tuple[str, ...] = ()
    env: Mapping[str, Any] = field(default_factory=dict)


_W_STEADY3 = "steady:speed=3"
_W_DRYDEN = "dryden:w20=25,severity=3"
_W_GUST = "gust:speed=4,at=12"  # env clock: 10 s after the 2 s lead-in
_REC = ("recovery_s", "post_event_max_m")

STANDARD_SUITE: list[SuiteEntry] = [
    SuiteEntry("Q0", "hover:duration=30", "hover 30 s"),
    SuiteEntry("Q1a", "hover:duration=30", "hover, steady 3 m/s", _W_STEADY3),
    SuiteEntry("Q1b", "hover:duration=30", "hover, steady 6 m/s", "steady:speed=6"),
    SuiteEntry("Q1c", "hover:duration=30", "hover, Dryden W20 25 ft/s sev 3", _W_DRYDEN),
    SuiteEntry("Q1d", "hover:duration=30", "hover, Dryden W20 50 ft/s sev 4",
               "dryden:w20=50,severity=4"),
    SuiteEntry("Q1e", "hover:duration=30", "hover, 1-cos gust 4 m/s at 10 s", _W_GUST, headline=_REC),
    SuiteEntry("Q1f", "hover:duration=30", "hover, steady 3 + Dryden 25 + gust 4",
               f"{_W_STEADY3}+{_W_DRYDEN}+{_W_GUST}", headline=_REC),
    # Steps hold 8 s so that settling (0.1 m band) and the steady-state error can be measured.
    SuiteEntry("Q2a", "step:dx=1,hold=8", "step dx = +1 m"),
    SuiteEntry("Q2b", "step:dx=0,dz=1,hold=8", "step dz = +1 m"),
    SuiteEntry("Q2c", "step:dx=0,dz=-1,hold=8", "step dz = -1 m"),
    SuiteEntry("Q2d", f"step:dx=0,dyaw={math.pi / 2:.6f},hold=8", "step dyaw = 90 deg"),
    SuiteEntry("Q3a", "circle:radius=2,speed=1,laps=3", "circle r 2 m, 1 m/s",
               headline=("tilt_rms_deg", "effort")),
    SuiteEntry("Q3b", "circle:radius=2,speed=2,laps=3", "circle r 2 m, 2 m/s",
               headline=("tilt_rms_deg", "effort")),
    SuiteEntry("Q3c", "circle:radius=2,speed=4,laps=3", "circle r 2 m, 4 m/s",
               headline=("tilt_rms_deg", "effort")),
    SuiteEntry("Q4a", "figure-eight:amplitude=2,period=12", "figure-eight A 2 m, 12 s"),
    SuiteEntry("Q4b", "figure-eight:amplitude=2,period=8", "figure-eight A 2 m, 8 s"),
    SuiteEntry("Q4c", "figure-eight:amplitude=2,period=5", "figure-eight A 2 m, 5 s"),
    # 0.6 m would pass by hovering in place on a 0.2 m figure: success needs < 0.1 m.
    SuiteEntry("Q4d", "figure-eight:amplitude=0.2,period=3", "figure-eight A 0.2 m, 3 s",
               options={"success_threshold": 0.1}),
    SuiteEntry("Q5", "helix:radius=2,period=8,climb=0.5,turns=3", "helix r 2 m, 8 s/lap, 0.5 m/s"),
    SuiteEntry("Q6a", "power-loop:radius=1.5,speed=4.5,loops=1", "power loop x1",
               headline=("rate_rmse_radps",)),
    SuiteEntry("Q6b", "power-loop:radius=1.5,speed=4.5,loops=3", "power loop x3",
               headline=("rate_rmse_radps",)),
    SuiteEntry("Q7a", "barrel-roll:radius=1.5,speed=4.5,drift=0.5", "barrel roll",
               headline=("rate_rmse_radps",)),
    SuiteEntry("Q7b", "matty-flip:radius=1.5,speed=4.5", "Matty flip",
               headline=("rate_rmse_radps",)),
    SuiteEntry("Q8a", "flip:n=1", "in-place flip x1", position_defined=False),
    SuiteEntry("Q8b", "flip:n=2", "in-place flip x2", position_defined=False),
    SuiteEntry("Q8c", "flip:n=3", "in-place flip x3", position_defined=False),
    SuiteEntry("Q8d", "roll:n=1", "in-place roll x1", position_defined=False),
    # Ten consecutive flips (5 s of flipping): back within 1 m, under 0.3 m of height lost per flip.
    SuiteEntry("Q8e", "flip:n=10", "in-place flip x10", options={"radius": 1.0, "max_alt_loss": 3.0},
               position_defined=False),
    # The same ten flips 0.5 s apart: each turn may lose at most 0.3 m from its own entry, and
    # the series at most 1 m below where it began (the height is climbed back between turns).
    SuiteEntry("Q8f", "flip:n=10,gap=0.5", "in-place flip x10, 0.5 s apart",
               options={"max_turn_alt_loss": 0.3}, position_defined=False),
]

# Small RC helicopter (H0-H5), on rc-heli. Flip/roll success by the helicopter bar: back within
# 1 m of the hover point, less than 2 m of height lost.
_HELI_FLIP = {"radius": 1.0, "max_alt_loss": 2.0}
RC_HELI_SUITE: list[SuiteEntry] = [
    SuiteEntry("H0", "hover:duration=15", "hover 15 s"),
    SuiteEntry("H1", "step:dx=5,dz=5,at=5,smooth=5,hold=5",
               "hover-translate-hover to (5, 0, 5) m"),
    # 4 laps of 2 pi 5 m in 15 s of cruise: 8.4 m/s (bank ~55 deg), plus the 2 s speed ramps.
    SuiteEntry("H2a", "nose-in-funnel:radius=5,speed=8.4,laps=4", "nose-in funnel r 5 m, 4 rev in 15 s",
               headline=("tilt_rms_deg", "vel_rmse_mps")),
    # What policies/heli-funnel.pt was trained on (configs/heli-funnel.toml): 5.3 m/s, ~24 s.
    SuiteEntry("H2b", "nose-in-funnel:radius=5,speed=5.3,laps=4", "nose-in funnel r 5 m, 5.3 m/s",
               headline=("tilt_rms_deg", "vel_rmse_mps")),
    SuiteEntry("H3", "tail-in-funnel:radius=5,speed=5.3,laps=4", "tail-in funnel r 5 m, 5.3 m/s",
               headline=("tilt_rms_deg", "vel_rmse_mps")),
    # One turn in 1 s, as configs/heli-roll.toml trains it.
    SuiteEntry("H4a", "flip:n=1,flip_time=1", "in-place flip, 1 s", options=_HELI_FLIP,
               position_defined=False),
    SuiteEntry("H4b", "roll:n=1,flip_time=1", "in-place roll, 1 s", options=_HELI_FLIP,
               position_defined=False),
    # Success: upside down (body z within 30 deg of down) for the whole 15 s hold and position
    # RMSE over the hold <= 0.5 m (kind "inverted", flightrl.evaluation.metrics).
    SuiteEntry("H5", "inverted-hover:inverted_time=15,roll_time=1.5", "inverted hover 15 s",
               options={"max_tilt_deg": 30.0, "rmse": 0.5}, position_defined=False),
]

# The helicopter airshow on rc-heli (AS0-AS9): the whole show, then each piece alone with its own
# success rule. "Height lost" is below the piece's entry height; "upside down" is the body z axis
# below the horizontal; the end state is 0.5 s after the piece (before its exit hover ends).
_PIECE = {"radius": 1.0, "max_alt_loss": 2.0}  # end within 1 m of the reference, < 2 m lost
_UPRIGHT = {**_PIECE, "max_upside_down_s": 0.0}  # ... and never upside down
_SHOW = ("flip:flip_time=1+roll:flip_time=1+tic-toc+loop:speed=8;radius=5"
         "+tail-in-funnel:radius=5;speed=5.3;laps=2+hurricane:radius=5;speed=10;laps=2"
         "+inverted-hover:inverted_time=5;roll_time=1.5")
AIRSHOW_SUITE: list[SuiteEntry] = [
    # The whole show, the pieces 1 s of hover apart: a complete show is no crash, a mean error
    # under 1 m over its ~75 s (SHOW_THRESHOLD) and every piece a success by its own rule
    # (AS1-AS9, PIECE_RULES).
    SuiteEntry("AS0", f"airshow:program={_SHOW},gap=1", "airshow: 7 pieces",
               headline=("pieces_ok", "pos_max_m", "att_rms_deg")),
    # Flip and roll, one turn in 1 s: the rc-heli bar (end within 1 m, < 2 m of height lost).
    SuiteEntry("AS1", "flip:n=1,flip_time=1", "flip, 1 s", options=_HELI_FLIP,
               position_defined=False),
    SuiteEntry("AS2", "roll:n=1,flip_time=1", "roll, 1 s", options=_HELI_FLIP,
               position_defined=False),
    # Tic-toc, 4 rocks of +-30 deg about 90 deg nose-up, 1 s each: attitude-defined with the point
    # held; end within 1 m, < 2 m lost, and the attitude flown within 30 deg RMS of the piece's
    # (holding the point upright is not a tic-toc; its reference is upside down at the far rocks).
    SuiteEntry("AS3", "tic-toc:amplitude=30,period=1,count=4", "tic-toc 4 x +-30 deg",
               kind="aerobatic", options={**_PIECE, "max_att_rms_deg": 30.0},
               position_defined=False,
               headline=("alt_loss_m", "end_dist_m", "piece_att_rms_deg")),
    # Loop at 8 m/s, r 5 m: mean error < 1 m, end within 1 m, < 2 m below the entry height.
    SuiteEntry("AS4", "loop:speed=8,radius=5", "loop 8 m/s, r 5 m", kind="aerobatic",
               options={**_PIECE, "success_threshold": 1.0},
               headline=("alt_loss_m", "end_dist_m", "upside_down_s")),
    # Funnels, 4 laps r 5 m at 5.3 m/s (as H2b, H3): mean error < 0.6 m, never upside down.
    SuiteEntry("AS5", "nose-in-funnel:radius=5,speed=5.3,laps=4", "nose-in funnel r 5 m",
               kind="aerobatic", options=_UPRIGHT, headline=("alt_loss_m", "end_dist_m")),
    SuiteEntry("AS6", "tail-in-funnel:radius=5,speed=5.3,laps=4", "tail-in funnel r 5 m",
               kind="aerobatic", options=_UPRIGHT, headline=("alt_loss_m", "end_dist_m")),
    # Hurricane, 3 laps r 5 m tail-first at 10 m/s (bank ~64 deg): mean error < 1 m, never
    # upside down, end within 1 m, < 2 m lost.
    SuiteEntry("AS7", "hurricane:radius=5,speed=10,laps=3", "hurricane r 5 m, 10 m/s",
               kind="aerobatic", options={**_UPRIGHT, "success_threshold": 1.0},
               headline=("alt_loss_m", "end_dist_m", "tilt_rms_deg")),
    # Inverted hover 15 s: H5's rule (upside down within 30 deg throughout, RMSE <= 0.5 m).
    SuiteEntry("AS8", "inverted-hover:inverted_time=15,roll_time=1.5", "inverted hover 15 s",
               options={"max_tilt_deg": 30.0, "rmse": 0.5}, position_defined=False),
    # Autorotation from 25 m (the start point 25 m up): engine cut after 1 s, 7 m/s descent,
    # flare from 5 m; success: touchdown (ground contact) at < 1 m/s vertical, within 20 deg of
    # upright, rotor above rc-heli's minimum (RC_HELI.min_rpm, 1080 rpm) from the cut on.
    SuiteEntry("AS9", "autorotation:height=25,descent=7,flare=5", "autorotation from 25 m",
               options={"min_rpm": RC_HELI.min_rpm, "max_touchdown_speed": 1.0,
                        "max_touchdown_tilt_deg": 20.0},
               headline=("touchdown_speed_mps", "rpm_min", "touchdown_tilt_deg"),
               env={"origin_agl": 25.0}),
]

# Each airshow piece's rule by its manoeuvre name (AS1-AS9): (metric kind, "" for the
# reference's own, and options). A show (AS0) scores every piece with its rule.
SHOW_THRESHOLD = 1.0  # m, the mean error under which a show (AS0, any airshow reference) may pass
PIECE_RULES: dict[str, tuple[str, dict[str, Any]]] = {
    e.spec.partition(":")[0]: (e.kind, dict(e.options)) for e in AIRSHOW_SUITE[1:]}

# Full-size helicopter (ah1s): hover mission-task elements after ADS-33E-PRF (desired performance,
# good visual environment), in SI with the feet noted. The bounds are on the error from the
# time-parameterised reference, which is stricter than the MTE's bounds on the flown path.
FT = 0.3048  # m
AH1S_SUITE: list[SuiteEntry] = [
    SuiteEntry("A0", "hover:duration=30", "hover 30 s within 3 ft horiz, 2 ft vert",
               options={"max_horizontal_m": 3 * FT, "max_vertical_m": 2 * FT},
               headline=("pos_max_h_m", "pos_max_v_m")),
    # 180 deg in place; the reference turns in 5 s; done (heading within 5 deg for good) within
    # 10 s of the start, position within 3 ft, height within 3 ft.
    SuiteEntry("A1a", f"step:dx=0,dyaw={math.pi:.6f},at=1,smooth=5,hold=10",
               "hovering turn 180 deg left",
               options={"max_horizontal_m": 3 * FT, "max_vertical_m": 3 * FT, "max_settle_s": 10.0},
               headline=("step_settle_s", "pos_max_h_m", "pos_max_v_m")),
    SuiteEntry("A1b", f"step:dx=0,dyaw={-math.pi:.6f},at=1,smooth=5,hold=10",
               "hovering turn 180 deg right",
               options={"max_horizontal_m": 3 * FT, "max_vertical_m": 3 * FT, "max_settle_s": 10.0},
               headline=("step_settle_s", "pos_max_h_m", "pos_max_v_m")),
    # A 360 deg circle of radius 100 ft around a point, nose at the centre, in 45 s (the 5 s speed
    # ramps included: 4.79 m/s cruise); within 10 ft horizontally and 3 ft vertically.
    SuiteEntry("A2", "circle:radius=30.48,speed=4.79,laps=1,yaw=centre,ramp=5,hold=1",
               "pirouette r 100 ft, 45 s", options={"max_horizontal_m": 10 * FT,
                                                   "max_vertical_m": 3 * FT},
               headline=("pos_max_h_m", "pos_max_v_m", "vel_rmse_mps")),
    # 400 ft sideways (north, the left side); the min-snap move peaks at 34.6 kt after 7.5 s and
    # stops at 15 s; done (within 3 ft of the end point for good) within 18 s of the start;
    # within 10 ft horizontally and vertically throughout.
    SuiteEntry("A3", "step:dx=0,dy=121.92,at=1,smooth=15,hold=8", "lateral reposition 400 ft",
               options={"max_horizontal_m": 10 * FT, "max_vertical_m": 10 * FT,
                        "band": 3 * FT, "max_settle_s": 18.0},
               headline=("step_settle_s", "pos_max_h_m", "pos_max_v_m")),
    # +25 ft in 4 s, 3 s there, back down in 4 s; within 3 ft horizontally and vertically. (-25 ft
    # from the 10 m start would take the skids to 2.4 m, inside the 2.5 m ground-contact bound.)
    SuiteEntry("A4", "vertical:dz=7.62,move=4,pause=3,hold=3", "vertical manoeuvre +25 ft",
               options={"max_horizontal_m": 3 * FT, "max_vertical_m": 3 * FT},
               headline=("pos_max_h_m", "pos_max_v_m", "vel_rmse_mps")),
]

# Robustness (quadrotor): three references, each nominal and under six fixed perturbations
# (domain randomisation with equal range ends, `flightrl.envs.randomize`), so the PID and the
# policies fly the same episodes: the same seeds give the same initial offsets and noise.
# Ids: R + reference (H hover, F figure-eight, X flip) + condition (0 nominal, 1 mass +20 %,
# 2 mass -20 %, 3 one motor at 85 % thrust, 4 latency, 5 sensor noise, 6 all together);
# `--only RH` flies the hover entries. The hover command stays nominal: the agent must cope.
# Sensor noise, per agent step: position 2 cm and velocity 5 cm/s (world axes), attitude
# 0.01 rad (0.57 deg) about each body axis, body rates 0.02 rad/s, plus a constant gyro bias
# drawn per episode with 0.01 rad/s standard deviation on each axis.
ROBUST_NOISE = {"pos_noise": 0.02, "vel_noise": 0.05, "att_noise": 0.01, "rate_noise": 0.02,
                "gyro_bias": 0.01}
_FR_85 = [[0.85, 0.85], [1.0, 1.0], [1.0, 1.0], [1.0, 1.0]]  # motor 0 (front-right) at 85 %
ROBUST_CONDITIONS: list[tuple[str, str, dict[str, Any]]] = [
    ("0", "nominal", {}),
    ("1", "mass +20 %", {"mass_scale": [1.2, 1.2]}),
    ("2", "mass -20 %", {"mass_scale": [0.8, 0.8]}),
    ("3", "front-right motor at 85 % thrust", {"thrust_scale": _FR_85}),
    # 1 agent step: 20 ms at the 50 Hz of the PID and of the shipped policies.
    ("4", "20 ms latency (1 step)", {"latency_steps": [1, 1]}),
    ("5", "sensor noise", dict(ROBUST_NOISE)),
    # The heavier vehicle with the weak motor (the least thrust margin), late and noisy.
    ("6", "all: mass +20 %, motor 85 %, 20 ms, noise",
     {"mass_scale": [1.2, 1.2], "thrust_scale": _FR_85, "latency_steps": [1, 1], **ROBUST_NOISE}),
]
# The references and their success rules, the same under every condition:
# - RH, hover 30 s: no crash, mean 3-D error < 0.2 m and never more than 0.5 m off the point
#   horizontally or vertically (station keeping; Q0's rule is a mean under 0.6 m).
# - RF, figure-eight A 2 m in 8 s (what policies/quad-figure-eight.pt was trained on, Q4b):
#   no crash and mean 3-D error < 0.4 m, a fifth of the amplitude.
# - RX, in-place flip (Q8a): the flip rule, back within 0.5 m of the hover point 0.5 s after
#   the turn, less than 1 m of height lost, no crash. The PID fails it even nominal (it ends
#   ~0.8 m off); its metrics show how a perturbation changes the flip.
_ROBUST_REFS = [
    ("H", "hover:duration=30", "hover 30 s",
     {"success_threshold": 0.2, "max_horizontal_m": 0.5, "max_vertical_m": 0.5}, True, ()),
    ("F", "figure-eight:amplitude=2,period=8", "figure-eight A 2 m, 8 s",
     {"success_threshold": 0.4}, True, ("vel_rmse_mps", "pos_max_h_m", "pos_max_v_m")),
    ("X", "flip:n=1", "in-place flip", {}, False, ()),
]
ROBUSTNESS_SUITE: list[SuiteEntry] = [
    SuiteEntry(f"R{ref}{cond}", spec, f"{label}, {what}", options=dict(opts),
               position_defined=pos_defined, headline=headline,
               env={"randomize": rz} if rz else {})
    for ref, spec, label, opts, pos_defined, headline in _ROBUST_REFS
    for cond, what, rz in ROBUST_CONDITIONS
]

SUITES: dict[str, list[SuiteEntry]] = {"standard": STANDARD_SUITE, "rc-heli": RC_HELI_SUITE,
                                       "airshow": AIRSHOW_SUITE, "ah1s": AH1S_SUITE,
                                       "robustness": ROBUSTNESS_SUITE}
# The aircraft `flightrl eval --suite NAME` flies when --aircraft is not given.
SUITE_AIRCRAFT: dict[str, str] = {"standard": "quadrotor", "rc-heli": "rc-heli",
                                  "airshow": "rc-heli", "ah1s": "ah1s", "robustness": "quadrotor"}

DEFAULT_HEADLINE: dict[str, tuple[str, ...]] = {
    "tracking": ("vel_rmse_mps",),
    "step": ("step_rise_s", "step_overshoot_pct", "step_settle_s", "step_sse"),
    "flip": ("flip_alt_loss_m", "flip_end_dist_m", "flip_peak_rate_radps"),
    "inverted": ("inverted_s", "inverted_tilt_max_deg", "inverted_pos_rmse_m"),
    "aerobatic": ("alt_loss_m", "end_dist_m", "upside_down_s"),
    "autorotation": ("touchdown_speed_mps", "rpm_min", "touchdown_tilt_deg"),
    "airshow": ("pieces_ok", "pos_max_m"),
}


def select_entries(suite: str | Sequence[SuiteEntry], only: Iterable[str] | None = None) -> list[SuiteEntry]:
    """The entries of a suite (a name in `SUITES` or a list), optionally only those whose id
    starts with one of `only` (e.g. ["Q0", "Q2"])."""
    if isinstance(suite, str):
        if suite not in SUITES:
            raise ValueError(f"unknown suite {suite!r}; available: {', '.join(SUITES)}")
        entries = list(SUITES[suite])
    else:
        entries = list(suite)
    if only:
        prefixes = [p.strip() for p in only if p.strip()]
        picked = [e for e in entries if any(e.id.startswith(p) for p in prefixes)]
        if not picked:
            raise ValueError(f"--only {','.join(prefixes)} matches no suite entry; ids: "
                             f"{', '.join(e.id for e in entries)}")
        entries = picked
    return entries

