"""Tests for flightrl.evaluation.metrics against hand-computed values on synthetic tracks."""

from __future__ import annotations

import math

import numpy as np
import pytest

import flightrl.evaluation.metrics as metrics_mod
from flightrl.evaluation.metrics import Track, aggregate, episode_metrics, format_table
from flightrl.frames import quat_from_axis_angle, quat_from_euler

DT = 0.001


def _hover_track(n=1000, dt=0.02, offset=(0.3, 0.0, 0.0), **kw) -> Track:
    t = np.arange(n) * dt
    ref = np.tile([0.0, 0.0, 2.0], (n, 1))
    return Track(t=t, pos=ref + np.asarray(offset), ref_pos=ref, **kw)


def test_constant_offset_gives_rmse_and_max():
    m = episode_metrics(_hover_track())
    for key in ("pos_rmse_m", "pos_max_m", "pos_p95_m", "pos_mean_m", "pos_rmse_x_m"):
        assert m[key] == pytest.approx(0.3)
    assert m["pos_rmse_y_m"] == 0.0 and m["pos_rmse_z_m"] == 0.0
    assert m["success"] == 1.0 and m["crashed"] == 0.0 and m["reason"] == ""
    assert m["duration_s"] == pytest.approx(19.98)
    assert episode_metrics(_hover_track(), success_threshold=0.2)["success"] == 0.0
    d = 0.3 / math.sqrt(3.0)
    m = episode_metrics(_hover_track(offset=(d, -d, d)))
    assert m["pos_rmse_m"] == pytest.approx(0.3) and m["pos_rmse_z_m"] == pytest.approx(d)


def test_p95_and_max_of_varying_error():
    tr = _hover_track(n=100, offset=(0.0, 0.0, 0.0))
    tr.pos[:, 0] += np.arange(100) / 100.0  # errors 0.00 .. 0.99 m
    m = episode_metrics(tr)
    assert m["pos_max_m"] == pytest.approx(0.99)
    assert m["pos_p95_m"] == pytest.approx(np.percentile(np.arange(100) / 100.0, 95))
    assert m["pos_rmse_m"] == pytest.approx(math.sqrt(np.mean((np.arange(100) / 100.0) ** 2)))


@pytest.mark.parametrize("axis, tilt", [((1.0, 0.0, 0.0), 90.0), ((0.0, 0.0, 1.0), 0.0)])
def test_ninety_degree_attitude_offset(axis, tilt):
    n = 50
    q = np.tile(quat_from_axis_angle(np.array(axis), np.array(math.pi / 2)), (n, 1))
    q_ref = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    m = episode_metrics(_hover_track(n=n, quat=q, ref_quat=q_ref))
    assert m["att_rms_deg"] == pytest.approx(90.0) and m["att_max_deg"] == pytest.approx(90.0)
    assert m["tilt_rms_deg"] == pytest.approx(tilt, abs=1e-6)
    # The same offset on top of any reference attitude, and a sign-flipped quaternion.
    q_ref2 = np.tile(quat_from_euler(0.3, -0.2, 1.0), (n, 1))
    from flightrl.frames import quat_mul

    m2 = episode_metrics(_hover_track(n=n, quat=-quat_mul(q_ref2, q), ref_quat=q_ref2))
    assert m2["att_rms_deg"] == pytest.approx(90.0)


def test_velocity_rate_and_effort_metrics():
    n = 100
    vel = np.tile([0.1, 0.2, 0.2], (n, 1))
    rates = np.tile([0.0, 0.6, 0.8], (n, 1))
    hover = np.full(4, 0.45)
    action = np.tile(hover + 0.1, (n, 1))
    action[1::2] += 0.1  # alternate: |du| = 0.1 * 2 (L2 over 4 channels) every step
    action[::4, 0] = 1.0  # a quarter of the steps hit the top of [0, 1]
    tr = _hover_track(n=n, vel=vel, ref_vel=np.zeros((n, 3)), rates=rates,
                      ref_rates=np.zeros((n, 3)), action=action, hover_action=hover,
                      action_low=0.0, action_high=1.0)
    m = episode_metrics(tr)
    assert m["vel_rmse_mps"] == pytest.approx(0.3)
    assert m["rate_rmse_radps"] == pytest.approx(1.0)
    expected_effort = np.mean(np.sum((action - hover) ** 2, axis=1))
    assert m["effort"] == pytest.approx(expected_effort)
    assert m["du_mean"] == pytest.approx(np.mean(np.linalg.norm(np.diff(action, axis=0), axis=1)))
    assert m["sat_frac"] == pytest.approx(0.25)
    # Effort of a constant 0.1 offset on 4 channels: 4 * 0.01.
    tr2 = _hover_track(n=n, action=np.tile(hover + 0.1, (n, 1)), hover_action=hover)
    m2 = episode_metrics(tr2)
    assert m2["effort"] == pytest.approx(0.04) and m2["du_mean"] == pytest.approx(0.0)
    assert m2["sat_frac"] == 0.0


def _step_track(y: np.ndarray, t: np.ndarray, t_step: float, y0: float, yf: float, axis=0) -> Track:
    ref = np.tile([0.0, 0.0, 2.0], (t.size, 1))
    pos = ref.copy()
    ref[:, axis] = np.where(t >= t_step, yf, y0)
    pos[:, axis] = y
    return Track(t=t, pos=pos, ref_pos=ref)


def test_first_order_step_response():
    tau, t_step = 0.5, 2.0
    t = np.arange(0.0, 8.0 + DT / 2, DT)
    y = np.where(t >= t_step, 1.0 - np.exp(-(t - t_step) / tau), 0.0)
    m = episode_metrics(_step_track(y, t, t_step, 0.0, 1.0), kind="step", axis="x")
    assert m["step_rise_s"] == pytest.approx(tau * math.log(9.0), abs=2e-4)
    assert m["step_overshoot_pct"] == 0.0
    assert m["step_settle_s"] == pytest.approx(tau * math.log(10.0), abs=2e-4)  # |e| <= 0.1 m
    assert m["step_sse"] == pytest.approx(np.exp(-(np.arange(7.0, 8.0 + DT / 2, DT) - 2.0) / tau).mean(), rel=1e-3)
    assert m["step_sse"] < 1e-4
    # Same with an explicit t_step and a wider band; a downward dz = -1 m step on z.
    m = episode_metrics(_step_track(y, t, t_step, 0.0, 1.0), kind="step", t_step=t_step, band=0.2)
    assert m["step_settle_s"] == pytest.approx(tau * math.log(5.0), abs=2e-4)
    zd = 2.0 - (y)
    m = episode_metrics(_step_track(zd, t, t_step, 2.0, 1.0, axis=2), kind="step", axis="z")
    assert m["step_rise_s"] == pytest.approx(tau * math.log(9.0), abs=2e-4)
    assert m["step_overshoot_pct"] == 0.0


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_second_order_underdamped_overshoot(zeta):
    wn, t_step = 4.0, 1.0
    t = np.arange(0.0, 12.0 + DT / 2, DT)
    s = np.clip(t - t_step, 0.0, None)
    wd = wn * math.sqrt(1 - zeta**2)
    r = 1.0 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * s))
    m = episode_metrics(_step_track(r, t, t_step, 0.0, 1.0), kind="step")
    expected = 100.0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert m["step_overshoot_pct"] == pytest.approx(expected, abs=1e-3)
    assert m["step_sse"] < 1e-3
    # Settling: the last time |r - 1| leaves 0.1, found by brute force.
    outside = np.flatnonzero(np.abs(r - 1.0) > 0.1)
    assert m["step_settle_s"] == pytest.approx(t[outside[-1]] - t_step, abs=2 * DT)


def test_yaw_step_in_degrees():
    tau, t_step = 0.4, 1.0
    t = np.arange(0.0, 6.0, DT)
    yaw = np.where(t >= t_step, (1.0 - np.exp(-(t - t_step) / tau)) * math.pi / 2, 0.0)
    yaw_ref = np.where(t >= t_step, math.pi / 2, 0.0)
    zeros = np.zeros_like(t)
    tr = Track(t=t, pos=np.zeros((t.size, 3)), ref_pos=np.zeros((t.size, 3)),
               quat=quat_from_euler(zeros, zeros, yaw), ref_quat=quat_from_euler(zeros, zeros, yaw_ref))
    m = episode_metrics(tr, kind="step", axis="yaw")
    assert m["step_rise_s"] == pytest.approx(tau * math.log(9.0), abs=2e-4)
    assert m["step_settle_s"] == pytest.approx(tau * math.log(90.0 / 5.0), abs=2e-4)  # 5 deg band


def _flip_track(dip=0.4, t0=2.0, dur=1.0, end=5.0, crashed=False) -> Track:
    t = np.arange(0.0, end, 0.01)
    n = t.size
    ref = np.tile([0.0, 0.0, 2.0], (n, 1))
    pos = ref.copy()
    inside = (t >= t0) & (t <= t0 + dur)
    pos[inside, 2] -= dip * np.sin(math.pi * (t[inside] - t0) / dur)
    rates = np.zeros((n, 3))
    rates[inside, 1] = 4 * math.pi * np.sin(math.pi * (t[inside] - t0) / dur) ** 2  # 2 pi in 1 s
    vel = np.zeros((n, 3))
    return Track(t=t, pos=pos, ref_pos=ref, vel=vel, ref_vel=vel.copy(), rates=rates,
                 ref_rates=np.zeros((n, 3)), crashed=crashed, reason="ground" if crashed else "")


def test_flip_altitude_loss_and_success():
    m = episode_metrics(_flip_track(), kind="flip", t_start=2.0, t_end=3.0)
    assert m["flip_alt_loss_m"] == pytest.approx(0.4)
    assert m["flip_peak_rate_radps"] == pytest.approx(4 * math.pi)
    assert m["flip_end_pos_err_m"] == pytest.approx(0.0) and m["flip_end_vel_err_mps"] == 0.0
    assert m["flip_end_dist_m"] == pytest.approx(0.0)
    assert m["success"] == 1.0
    assert episode_metrics(_flip_track(), kind="flip", t_start=2.0, t_end=3.0, max_alt_loss=0.3)["success"] == 0.0
    far = episode_metrics(_flip_track(), kind="flip", t_start=2.0, t_end=3.0, hover_point=(1.0, 0.0, 2.0))
    assert far["flip_end_dist_m"] == pytest.approx(1.0) and far["success"] == 0.0
    crashed = episode_metrics(_flip_track(crashed=True), kind="flip", t_start=2.0, t_end=3.0)
    assert crashed["success"] == 0.0 and crashed["reason"] == "ground"
    # The track ends before t_end + 0.5 s: end-state errors are NaN and it is no success.
    short = episode_metrics(_flip_track(end=3.3), kind="flip", t_start=2.0, t_end=3.0)
    assert math.isnan(short["flip_end_pos_err_m"]) and short["success"] == 0.0


def test_separate_turns_are_scored_on_the_height_each_loses():
    tr = _flip_track(dip=0.2, t0=2.0, dur=1.0, end=8.0)
    second = (tr.t >= 4.0) & (tr.t <= 5.0)  # a second, deeper turn from a lower entry
    tr.pos[second, 2] -= 0.1 + 0.35 * np.sin(math.pi * (tr.t[second] - 4.0))
    tr.pos[tr.t > 5.0, 2] -= 0.1
    turns = [(2.0, 3.0), (4.0, 5.0)]
    m = episode_metrics(tr, kind="flip", t_start=2.0, t_end=5.0, turns=turns)
    assert m["flip_turn_alt_loss_max_m"] == pytest.approx(0.35, abs=1e-3)
    assert m["flip_alt_loss_m"] == pytest.approx(0.45, abs=1e-3)  # from the series' entry
    assert m["flips_done"] == 2.0
    assert m["success"] == 1.0
    strict = episode_metrics(tr, kind="flip", t_start=2.0, t_end=5.0, turns=turns, max_turn_alt_loss=0.3)
    assert strict["success"] == 0.0


def test_a_ten_flip_series_is_scored_turn_by_turn_from_its_reference(tmp_path):
    from flightrl.evaluation.scoring import metric_options
    from flightrl.manoeuvres import make

    o = metric_options(make("flip:n=10,gap=0.5"), "flip", lead_in_s=2.0, wind="calm")
    assert len(o["turns"]) == 10
    assert o["turns"][0] == pytest.approx((3.0, 3.5)) and o["turns"][-1] == pytest.approx((12.0, 12.5))
    assert (o["t_start"], o["t_end"]) == pytest.approx((3.0, 12.5))
    assert "turns" not in metric_options(make("flip:n=10"), "flip", lead_in_s=2.0, wind="calm")


def test_climbing_flip_has_no_altitude_loss():
    m = episode_metrics(_flip_track(dip=-0.3), kind="flip", t_start=2.0, t_end=3.0)
    assert m["flip_alt_loss_m"] == 0.0


def test_recovery_after_gust():
    t = np.arange(0.0, 20.0, 0.001)
    err = np.where(t >= 10.0, 0.5 * np.exp(-(t - 10.0)), 0.05)
    tr = _hover_track(n=t.size, dt=0.001, offset=(0.0, 0.0, 0.0))
    tr.pos[:, 1] += err
    m = episode_metrics(tr, event_t=10.0)
    assert m["recovery_s"] == pytest.approx(math.log(2.5), abs=1e-4)
    assert m["post_event_max_m"] == pytest.approx(0.5)
    assert episode_metrics(tr, event_t=15.0)["recovery_s"] == 0.0  # never left the 0.2 m ball
    tr.pos[-1, 1] = 1.0
    assert math.isnan(episode_metrics(tr, event_t=10.0)["recovery_s"])


def test_nan_positions_mark_a_crash_and_are_cut():
    tr = _hover_track(n=100)
    tr.pos[60:] = np.nan
    m = episode_metrics(tr)
    assert m["crashed"] == 1.0 and m["reason"] == "nan" and m["success"] == 0.0
    assert m["pos_rmse_m"] == pytest.approx(0.3) and m["duration_s"] == pytest.approx(59 * 0.02)


def test_window_restricts_samples():
    tr = _hover_track(n=200, dt=0.1, offset=(0.0, 0.0, 0.0))
    tr.pos[100:, 0] += 0.5
    assert episode_metrics(tr, window=(10.0, 19.9))["pos_rmse_m"] == pytest.approx(0.5)
    assert episode_metrics(tr, window=(0.0, 9.95))["pos_rmse_m"] == 0.0


def test_aggregate_ci_and_outcomes():
    eps = [{"pos_rmse_m": v, "success": 1.0, "crashed": 0.0, "reason": ""} for v in (1.0, 2.0, 3.0, 4.0)]
    eps.append({"pos_rmse_m": 5.0, "success": 0.0, "crashed": 1.0, "reason": "ground"})
    eps.append({"pos_rmse_m": float("nan"), "success": 0.0, "crashed": 1.0, "reason": "nan"})
    eps.append({"pos_rmse_m": float("nan"), "success": 0.0, "crashed": 1.0, "reason": "ground"})
    agg = aggregate(eps)
    s = agg["metrics"]["pos_rmse_m"]
    # Values 1..5: mean 3, sample std sqrt(2.5), t(0.975, 4) = 2.776445 -> 2.776445 * 1.581139 / sqrt(5).
    assert s["mean"] == pytest.approx(3.0) and s["n"] == 5 and s["worst"] == 5.0
    assert s["ci95"] == pytest.approx(1.963243, abs=1e-5)
    assert agg["n_episodes"] == 7 and agg["success_count"] == 4
    assert agg["success_rate"] == pytest.approx(4 / 7) and agg["crash_rate"] == pytest.approx(3 / 7)
    assert agg["reasons"] == {"ground": 2, "nan": 1}
    assert list(agg["reasons"]) == ["ground", "nan"]
    assert "success" not in agg["metrics"] and "reason" not in agg["metrics"]


def test_aggregate_single_episode_and_all_nan():
    agg = aggregate([{"x_m": 2.0, "y_s": float("nan"), "success": 1.0, "crashed": 0.0}])
    assert agg["metrics"]["x_m"]["mean"] == 2.0 and math.isnan(agg["metrics"]["x_m"]["ci95"])
    assert agg["metrics"]["y_s"]["n"] == 0
    with pytest.raises(ValueError, match="at least one"):
        aggregate([])


def test_aggregate_of_real_episodes_and_table():
    eps = [episode_metrics(_hover_track(offset=(o, 0.0, 0.0))) for o in (0.1, 0.2, 0.3)]
    agg = aggregate(eps)
    assert agg["metrics"]["pos_rmse_m"]["mean"] == pytest.approx(0.2)
    crashed_flip = episode_metrics(_flip_track(crashed=True), kind="flip", t_start=2.0, t_end=3.0)
    table = format_table({"Q0": agg, "Q8": aggregate([crashed_flip])},
                         metrics=["pos_rmse_m", "pos_max_m", "flip_alt_loss_m"], title="eval")
    lines = table.splitlines()
    assert lines[0] == "eval" and "manoeuvre" in lines[1] and "95% CI" in lines[1]
    assert "success 3/3 (100%), crashed 0" in table
    assert "success 0/1 (0%), crashed 1 (ground: 1)" in table
    assert "pos_rmse_m" in table and "0.2" in table and "0.4" in table
    q8_rows = table[table.index("Q8"):]
    assert "flip_alt_loss_m" in q8_rows
    assert format_table(agg).count("pos_rmse_m") == 1  # a single aggregate, all metrics


def test_every_metric_is_documented():
    tr = _flip_track()
    n = len(tr)
    tr.quat = tr.ref_quat = np.tile([1.0, 0, 0, 0], (n, 1))
    tr.action, tr.hover_action = np.zeros((n, 4)), np.zeros(4)
    keys = set(episode_metrics(tr, kind="flip", t_start=2.0, t_end=3.0, event_t=2.0))
    tr.pos[:, 0] += np.where(tr.t > 1.0, 1.0, 0.0)
    tr.ref_pos[:, 0] += np.where(tr.t > 1.0, 1.0, 0.0)
    keys |= set(episode_metrics(tr, kind="step"))
    doc = metrics_mod.__doc__
    missing = [k for k in keys if f"``{k}``" not in doc]
    assert not missing


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"kind": "loop"}, r"kind='loop'; valid: \['tracking', 'step', 'flip', 'inverted', 'aerobatic', "
                          r"'autorotation', 'airshow'\]"),
        ({"kind": "tracking", "axis": "x"}, r"unknown option\(s\) \['axis'\].*valid: \["),
        ({"kind": "step", "axis": "roll"}, r"axis='roll'; valid: \['x', 'y', 'z', 'yaw'\]"),
        ({"kind": "step"}, r"no step found"),
        ({"kind": "step", "axis": "yaw"}, r"needs Track.quat"),
        ({"kind": "flip"}, r"needs opts t_start < t_end"),
        ({"kind": "flip", "t_start": 50.0, "t_end": 51.0}, r"t_start=50.0 s is outside"),
        ({"window": (100.0, 200.0)}, r"holds no samples"),
        ({"event_t": 100.0}, r"event_t=100.0 s is after"),
    ],
)
def test_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        episode_metrics(_hover_track(n=50), **kwargs)


def test_bad_track_shapes():
    t = np.arange(5.0)
    with pytest.raises(ValueError, match=r"Track.pos has shape \(5, 2\), expected \(5, 3\)"):
        Track(t=t, pos=np.zeros((5, 2)), ref_pos=np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"Track.quat"):
        Track(t=t, pos=np.zeros((5, 3)), ref_pos=np.zeros((5, 3)), quat=np.zeros((4, 4)))
    with pytest.raises(ValueError, match=r"action_high"):
        Track(t=t, pos=np.zeros((5, 3)), ref_pos=np.zeros((5, 3)), action_low=1.0, action_high=0.0)
    with pytest.raises(ValueError, match=r"first sample"):
        episode_metrics(Track(t=t, pos=np.full((5, 3), np.nan), ref_pos=np.zeros((5, 3))))


def test_t975_matches_scipy_and_refuses_no_dof():
    from scipy.stats import t as student_t

    from flightrl.evaluation.metrics import t975

    for dof in (*range(1, 40), 50, 99, 100, 1000, 100_000):
        exact = float(student_t.ppf(0.975, dof))
        assert abs(t975(dof) - exact) <= 1e-6 * exact, dof
    with pytest.raises(ValueError, match="dof >= 1"):
        t975(0)
