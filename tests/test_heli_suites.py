"""The helicopter evaluation suites (rc-heli H0-H5, ah1s A0-A4), the inverted-hover success metric
and the ADS-33-style bounds, on synthetic tracks and real JSBSim episodes (short ones)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.control.heli import HeliController
from flightrl.evaluation.metrics import Track, episode_metrics
from flightrl.evaluation.runner import evaluate
from flightrl.evaluation.scoring import kind_of, metric_options
from flightrl.evaluation.suites import (
    AH1S_SUITE,
    FT,
    RC_HELI_SUITE,
    SUITE_AIRCRAFT,
    SUITES,
    select_entries,
)
from flightrl.frames import quat_from_axis_angle, quat_to_rotmat
from flightrl.manoeuvres import Hover, make

QUIET = {"pos": 0.0, "att": 0.0, "vel": 0.0, "rates": 0.0}


# ------------------------------------------------------------------------------------- suites
@pytest.mark.parametrize("name, prefixes", [
    ("rc-heli", ("H0", "H1", "H2", "H3", "H4", "H5")),
    ("ah1s", ("A0", "A1", "A2", "A3", "A4")),
])
def test_heli_suites_resolve_and_every_entry_builds(name, prefixes):
    entries = select_entries(name)
    assert entries == SUITES[name] and SUITE_AIRCRAFT[name] == name
    ids = [e.id for e in entries]
    assert len(ids) == len(set(ids))
    for p in prefixes:
        assert select_entries(name, [p]), p
    for e in entries:
        ref = make(e.spec)
        assert make(ref.spec).spec == ref.spec  # the canonical spec round-trips
        kind = e.kind or kind_of(ref)
        opts = metric_options(ref, kind, 2.0, e.wind, e.options)
        assert 0 < ref.duration <= 60.0
        # flips, rolls and the inverted hover are attitude-defined; the rest track a position
        assert e.position_defined == (kind not in ("flip", "inverted")), e.id
        if kind in ("flip", "inverted"):
            assert opts["t_end"] > opts["t_start"] >= 2.0


def test_rc_heli_suite_parameters():
    by_id = {e.id: e for e in RC_HELI_SUITE}
    assert make(by_id["H1"].spec).duration == 15.0  # 5 s hover, 5 s move, 5 s hover
    np.testing.assert_allclose(make(by_id["H1"].spec).sample(15.0).pos[0], [5, 0, 5])
    h2 = make(by_id["H2a"].spec)  # 4 revolutions of r = 5 m in ~15 s at cruise
    assert 4 * 2 * np.pi * h2.radius / h2.speed == pytest.approx(15.0, abs=0.1)
    assert make(by_id["H3"].spec).speed == 5.3
    for i in ("H4a", "H4b"):
        assert by_id[i].options == {"radius": 1.0, "max_alt_loss": 2.0}
    h5 = make(by_id["H5"].spec)
    assert kind_of(h5) == "inverted" and h5.inverted_time == 15.0


def test_ah1s_suite_success_criteria_use_the_ft_bounds():
    by_id = {e.id: e for e in AH1S_SUITE}
    assert FT == 0.3048
    a0 = by_id["A0"].options
    assert a0["max_horizontal_m"] == pytest.approx(0.9144) and a0["max_vertical_m"] == pytest.approx(0.6096)
    assert by_id["A1a"].options["max_settle_s"] == 10.0
    assert make(by_id["A1a"].spec).dyaw == pytest.approx(np.pi, abs=1e-6)
    assert make(by_id["A1b"].spec).dyaw == pytest.approx(-np.pi, abs=1e-6)
    a2 = make(by_id["A2"].spec)  # the ADS-33 pirouette: 100 ft circle, nose in, ~45 s
    assert a2.radius == pytest.approx(100 * FT) and a2.yaw == "centre"
    assert a2.duration - 2 * a2.hold == pytest.approx(45.0, abs=0.1)
    a3 = make(by_id["A3"].spec)
    assert a3.dy == pytest.approx(400 * FT) and by_id["A3"].options["max_settle_s"] == 18.0
    peak_kt = np.abs(a3.sample(np.linspace(0, a3.duration, 2001)).vel[:, 1]).max() / 0.514444
    assert 30 < peak_kt < 40  # ~35 kt
    assert make(by_id["A4"].spec).dz == pytest.approx(25 * FT)

    # A 30 s hover track with one stray sample: the mean error stays tiny, so the ft bounds
    # decide (3 ft = 0.914 m horizontal, 2 ft = 0.610 m vertical).
    opts = metric_options(make("hover:duration=30"), "tracking", 0.0, "calm", a0)

    def spike(dx, dz):
        t = np.linspace(0, 30, 1501)
        pos = np.zeros((t.size, 3))
        pos[700] = [dx, 0.0, dz]
        return episode_metrics(Track(t, pos, np.zeros_like(pos)), "tracking", **opts)

    assert spike(0.90, 0.60)["success"] == 1.0
    m = spike(0.95, 0.0)
    assert m["pos_mean_m"] < 0.01 and m["pos_max_h_m"] == pytest.approx(0.95) and m["success"] == 0.0
    m = spike(0.0, 0.65)
    assert m["pos_max_v_m"] == pytest.approx(0.65) and m["success"] == 0.0
    t = np.linspace(0, 30, 1501)
    pos = np.zeros((t.size, 3))
    pos[700, 2] = 0.65
    assert episode_metrics(Track(t, pos, np.zeros_like(pos)), "tracking")["success"] == 1.0  # no bounds


def test_step_max_settle_s_gates_success():
    t = np.linspace(0, 10, 501)
    ref = np.zeros((t.size, 3))
    ref[t >= 1.0, 0] = 1.0
    pos = ref.copy()
    pos[(t >= 1.0) & (t < 4.0), 0] = 0.5  # gets there 3 s late
    base = dict(axis="x", t_step=1.0)
    ok = episode_metrics(Track(t, pos, ref), "step", **base, max_settle_s=3.5)
    late = episode_metrics(Track(t, pos, ref), "step", **base, max_settle_s=2.5)
    assert ok["step_settle_s"] == pytest.approx(3.0, abs=0.05)
    assert ok["success"] == 1.0 and late["success"] == 0.0


# ------------------------------------------------------------------------- inverted metric
def _ref_track(ref, quat=None, offset=(0.0, 0.0, 0.0), lead=2.0):
    """A track that follows `ref` exactly in position (plus offset), with the given attitude
    (default the reference's), after `lead` s of hover; 50 Hz."""
    t = np.arange(0.0, lead + ref.duration + 1e-9, 0.02)
    s = ref.sample(t - lead)
    q = s.quat if quat is None else np.broadcast_to(quat, s.quat.shape)
    return Track(t, s.pos + np.asarray(offset), s.pos, quat=q, ref_quat=s.quat)


def test_inverted_metric_on_synthetic_tracks():
    ref = make("inverted-hover:inverted_time=10,roll_time=1.5")
    opts = metric_options(ref, "inverted", 2.0, "calm")
    assert opts == {"t_start": pytest.approx(4.5), "t_end": pytest.approx(14.5)}

    flown = episode_metrics(_ref_track(ref), "inverted", **opts)
    assert flown["success"] == 1.0
    assert flown["inverted_s"] == pytest.approx(10.0, abs=0.03)
    assert flown["inverted_tilt_max_deg"] < 1e-6 and flown["inverted_pos_rmse_m"] == 0.0

    # Upright at the point the whole time: the position-only rule would call it a success.
    upright = _ref_track(ref, quat=np.array([1.0, 0.0, 0.0, 0.0]))
    assert episode_metrics(upright, "tracking")["success"] == 1.0
    m = episode_metrics(upright, "inverted", **opts)
    assert m["success"] == 0.0 and m["inverted_s"] == 0.0
    assert m["inverted_tilt_max_deg"] == pytest.approx(180.0)

    # Upside down but 0.6 m off the point: over the 0.5 m RMS bar.
    off = episode_metrics(_ref_track(ref, offset=(0.6, 0.0, 0.0)), "inverted", **opts)
    assert off["inverted_s"] == pytest.approx(10.0, abs=0.03) and off["success"] == 0.0
    assert off["inverted_pos_rmse_m"] == pytest.approx(0.6)

    # One second of the hold 40 deg off inverted: 9 s upside down, not a success; with the
    # bound raised to 45 deg it is.
    tr = _ref_track(ref)
    lean = (tr.t > 8.0) & (tr.t <= 9.0)
    tilt40 = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(140.0))  # roll 140 deg
    tr.quat[lean] = tilt40
    assert np.degrees(np.arccos(-quat_to_rotmat(tilt40)[2, 2])) == pytest.approx(40.0)
    m = episode_metrics(tr, "inverted", **opts)
    assert m["inverted_s"] == pytest.approx(9.0, abs=0.03) and m["success"] == 0.0
    assert m["inverted_tilt_max_deg"] == pytest.approx(40.0)
    assert episode_metrics(tr, "inverted", **opts, max_tilt_deg=45.0)["success"] == 1.0

    # A track that ends (crashes) inside the hold is no success, and one that ends before it
    # has no inverted time.
    short = tr.window(0.0, 10.0)
    assert episode_metrics(short, "inverted", **opts)["success"] == 0.0
    none = episode_metrics(tr.window(0.0, 4.0), "inverted", **opts)
    assert none["inverted_s"] == 0.0 and none["success"] == 0.0
    with pytest.raises(ValueError, match="t_start"):
        episode_metrics(tr, "inverted")


class _UprightController(HeliController):
    """The heli baseline flying a plain hover at the point whatever the env's reference asks:
    it stays upright, which is what the trained inverted-hover policies did."""

    def __init__(self, env):
        super().__init__(env)
        self.hover_ref = Hover(duration=env.unwrapped.reference.duration)

    def controls(self, env=None):
        env = (env or self.env).unwrapped
        real = env.reference
        env.reference = self.hover_ref
        try:
            return super().controls(env)
        finally:
            env.reference = real


def test_inverted_hover_success_needs_flying_upside_down_real_jsbsim():
    spec = "inverted-hover:inverted_time=6,roll_time=1.5"
    pid = evaluate("pid", spec, episodes=1, aircraft="rc-heli", init=QUIET)
    assert pid["kind"] == "inverted" and pid["position_defined"] is False
    m = pid["episodes"][0]["metrics"]
    # The baseline rolls over and holds the point upside down.
    assert m["success"] == 1.0 and m["inverted_s"] == pytest.approx(6.0, abs=0.05)
    assert m["inverted_pos_rmse_m"] < 0.5 and m["inverted_tilt_max_deg"] < 30.0

    up = evaluate(_UprightController, spec, episodes=1, aircraft="rc-heli", init=QUIET)
    m = up["episodes"][0]["metrics"]
    assert not up["episodes"][0]["terminated"]
    assert m["pos_mean_m"] < 0.6  # the old position-only rule would have passed it
    assert m["success"] == 0.0 and m["inverted_s"] == 0.0
    assert m["inverted_tilt_max_deg"] > 150.0


# ---------------------------------------------------------------------------------------- CLI
def test_cli_rc_heli_suite_h0_end_to_end(tmp_path, capsys):
    rc = main(["eval", "--controller", "pid", "--suite", "rc-heli", "--only", "H0",
               "--episodes", "1", "--out", str(tmp_path)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "H0" in printed and "1/1" in printed
    doc = json.loads((tmp_path / "eval.json").read_text())
    assert doc["suite"] == "rc-heli" and doc["settings"]["aircraft"] == "rc-heli"  # the suite's
    assert "--aircraft rc-heli" in doc["command"]
    (rec,) = doc["manoeuvres"].values()
    assert rec["id"] == "H0" and rec["aggregate"]["success_count"] == 1
    assert rec["aggregate"]["metrics"]["pos_rmse_m"]["mean"] < 0.2
    assert (tmp_path / "summary.md").is_file() and (tmp_path / "flights" / "H0_seed0.npz").is_file()


def test_ah1s_hover_entry_scored_by_its_ft_bounds_real_jsbsim():
    (a0,) = select_entries("ah1s", ["A0"])
    rec = evaluate("pid", a0.spec, episodes=1, aircraft="ah1s", options=a0.options)
    assert rec["metric_options"]["max_horizontal_m"] == pytest.approx(3 * FT)
    m = rec["episodes"][0]["metrics"]
    assert m["success"] == 1.0
    assert m["pos_max_h_m"] <= 3 * FT and m["pos_max_v_m"] <= 2 * FT
    # The same flight against a 1 cm bar fails: the bounds decide, not the mean error.
    strict = evaluate("pid", a0.spec, episodes=1, aircraft="ah1s",
                      options={"max_horizontal_m": 0.01})
    assert strict["episodes"][0]["metrics"]["success"] == 0.0


# -------------------------------------------------------------------------------- manoeuvre
def test_vertical_manoeuvre_climbs_holds_and_returns():
    ref = make("vertical:dz=7.62,move=4,pause=3,hold=1")
    assert ref.duration == 13.0 and ref.spec == "vertical:dz=7.62,move=4,pause=3,hold=1"
    t = np.linspace(0, ref.duration, 13001)
    s = ref.sample(t)
    np.testing.assert_allclose(s.pos[:, :2], 0.0)
    top = (t >= 5.0) & (t <= 8.0)
    np.testing.assert_allclose(s.pos[top, 2], 7.62, atol=1e-12)
    np.testing.assert_allclose(s.pos[[0, -1], 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(s.vel[[0, -1]], 0.0, atol=1e-12)
    assert np.all(np.diff(s.pos[t <= 5.0, 2]) >= -1e-12)  # up, then
    assert np.all(np.diff(s.pos[t >= 8.0, 2]) <= 1e-12)  # down
    assert np.max(np.abs(np.diff(s.pos[:, 2]))) < 1e-2 and np.max(np.abs(np.diff(s.vel[:, 2]))) < 1e-2
    np.testing.assert_allclose(quat_to_rotmat(s.quat)[:, 2, 2], 1.0)  # level: vertical thrust only
    np.testing.assert_allclose(s.rates, 0.0, atol=1e-12)
    down_first = make("vertical:dz=-2")
    assert down_first.sample(down_first.hold + down_first.move).pos[0, 2] == pytest.approx(-2.0)
    with pytest.raises(ValueError, match="move"):
        make("vertical:move=0")
