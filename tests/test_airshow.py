"""The helicopter airshow: tic-toc, loop, hurricane, autorotation and the airshow sequence (their
geometry, smoothness and specs), the env's reference events (the engine cut) on the real JSBSim
rc-heli, the aerobatic and autorotation metrics, and the airshow suite."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flightrl.control.heli import HeliController
from flightrl.envs.flight_env import FlightEnv
from flightrl.evaluation.metrics import Track, episode_metrics
from flightrl.evaluation.scoring import kind_of, metric_options
from flightrl.evaluation.suites import SUITE_AIRCRAFT, select_entries
from flightrl.frames import geodesic_angle, quat_to_rotmat
from flightrl.manoeuvres import Airshow, Autorotation, describe, make
from flightrl.manoeuvres.flatness import G
from flightrl.sim.aircraft import RC_HELI

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
NEW = ["tic-toc", "loop", "hurricane", "autorotation", "airshow",
       "tic-toc:amplitude=45,period=0.8,count=2,pitch=80", "loop:speed=6,radius=3,loops=2",
       "hurricane:speed=8,laps=1.5", "autorotation:speed=3,descent=8,height=30,engine=on",
       "airshow:program=flip:flip_time=1+loop:speed=8;radius=5+autorotation,gap=0.5"]
QUIET = {"pos": 0.0, "att": 0.0, "vel": 0.0, "rates": 0.0}


@pytest.fixture(scope="module", params=NEW)
def ref(request):
    return make(request.param)


# ----------------------------------------------------------------------- every new manoeuvre
def test_builds_round_trips_and_samples_smoothly(ref):
    assert make(ref.spec) == ref and make(ref.spec).spec == ref.spec
    dt = 2e-3
    s = ref.sample(np.arange(0.0, ref.duration, dt))
    assert all(np.all(np.isfinite(a)) for a in (s.pos, s.vel, s.acc, s.quat, s.rates))
    # No jumps: each step is bounded by the largest velocity / body rate the reference states.
    dp = np.linalg.norm(np.diff(s.pos, axis=0), axis=1)
    assert dp.max() <= 1.01 * np.linalg.norm(s.vel, axis=1).max() * dt + 1e-9
    dq = geodesic_angle(s.quat[1:], s.quat[:-1])
    assert dq.max() <= 1.01 * np.linalg.norm(s.rates, axis=1).max() * dt + 1e-9
    assert dq.max() < 0.1  # and those bounds are themselves small: < 50 rad/s


def test_starts_and_ends_in_level_hover_where_it_says(ref):
    s = ref.sample(np.array([0.0, ref.duration]))
    np.testing.assert_allclose(s.pos[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(s.vel, 0.0, atol=1e-9)
    np.testing.assert_allclose(quat_to_rotmat(s.quat)[:, :, 2], [[0, 0, 1]] * 2, atol=1e-9)
    end = s.pos[1]
    if isinstance(ref, Autorotation):  # at rest `contact` m above the ground
        np.testing.assert_allclose(end[2], -(ref.height - ref.contact), atol=1e-9)
    elif ref.name == "tic-toc" or (ref.name == "hurricane" and ref.laps % 1 == 0):  # back home
        np.testing.assert_allclose(end, 0.0, atol=1e-9)
    elif ref.name == "loop":  # downstream, at the entry height
        assert end[0] > 4 * ref.speed and abs(end[1]) < 1e-12 and abs(end[2]) < 1e-6


@pytest.mark.parametrize("spec", ["tic-toc", "loop", "hurricane", "autorotation",
                                  "airshow:program=flip:flip_time=1+tic-toc+loop,gap=0.5"])
def test_flown_a_few_steps_on_rc_heli(spec):
    ref = make(spec)
    agl = ref.height if isinstance(ref, Autorotation) else None
    env = FlightEnv(aircraft="rc-heli", reference=ref, origin_agl=agl, init=QUIET)
    pid = HeliController(env)
    obs, info = env.reset(seed=1)
    assert info["reference"] == ref.spec
    for _ in range(40):
        obs, reward, terminated, truncated, _ = env.step(pid(obs))
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        assert not (terminated or truncated)
    np.testing.assert_allclose(env.reference_at(env.step_index)[0], ref.sample(0.8).pos[0])
    env.close()


# ------------------------------------------------------------------------------- semantics
def test_tic_toc_rocks_about_nose_up_with_the_position_held():
    r = make("tic-toc:amplitude=30,period=1,count=4,pitch=90")
    t0, t1 = r._rock.start, r._rock.end
    s = r.sample(np.linspace(0.0, r.duration, 4001))
    np.testing.assert_allclose(s.pos, 0.0)
    rot = quat_to_rotmat(s.quat)
    nose_up = np.degrees(np.arctan2(rot[:, 2, 0], rot[:, 2, 2]))  # pitch of the nose above level
    rocking = (s.t > t0 + 0.5) & (s.t < t1 - 0.5)
    assert nose_up[rocking].max() == pytest.approx(120.0, abs=0.5)
    assert nose_up[rocking].min() == pytest.approx(60.0, abs=0.5)
    assert abs(nose_up[0]) < 1e-9 and abs(nose_up[-1]) < 1e-9
    np.testing.assert_allclose(rot[:, 1, 1], 1.0, atol=1e-12)  # only about the lateral axis
    assert r.window() == (1.0, r.duration - 1.0)


def test_loop_enters_and_leaves_at_the_entry_speed_and_is_inverted_at_the_top():
    r = make("loop:speed=8,radius=5")
    t0, t1 = r.window()
    s = r.sample(np.linspace(t0 - 1.0, t1 + 1.0, 3001))
    speed = np.linalg.norm(s.vel, axis=1)
    np.testing.assert_allclose(speed, 8.0, rtol=1e-9)  # from 1 s before to 1 s after the loop
    np.testing.assert_allclose(s.vel[[0, -1]], [[8, 0, 0]] * 2, atol=1e-9)  # heading east
    assert abs(s.pos[-1, 2]) < 1e-6  # leaves at the entry height
    top = int(np.argmax(s.pos[:, 2]))
    assert 8.0 < s.pos[top, 2] < 11.0  # about a diameter up (the curvature ramps add a little)
    assert quat_to_rotmat(s.quat[top])[2, 2] < -0.99  # inverted at the top
    np.testing.assert_allclose(np.linalg.norm(s.acc[top]), 8.0**2 / 5.0, rtol=1e-6)


def test_hurricane_is_flown_tail_first_at_high_bank():
    r = make("hurricane:radius=5,speed=10,laps=3")
    p = r._profile
    t = np.linspace(p.start + p.ramp, p.end - p.ramp, 500)
    s = r.sample(t)
    rot = quat_to_rotmat(s.quat)
    np.testing.assert_allclose(np.einsum("ij,ij->i", rot[:, :, 0], s.vel) / 10.0, -1.0, atol=1e-6)
    tilt = np.degrees(np.arccos(rot[:, 2, 2]))
    np.testing.assert_allclose(tilt, np.degrees(np.arctan2(10.0**2 / 5.0, G)), atol=1e-6)
    centre = np.array([0.0, -5.0, 0.0])
    right = -np.einsum("ij,ij->i", rot[:, :, 1], centre - s.pos)  # body y points left
    bank = np.arctan2(10.0**2 / 5.0, G)  # the centre is on the body's right, below its y axis
    np.testing.assert_allclose(right, 5.0 * np.cos(bank), atol=1e-6)


def test_autorotation_descends_steadily_and_cuts_the_engine_after_the_hover():
    r = make("autorotation:height=25,descent=7,flare=5")
    assert r.events() == [(1.0, "fcs/governor-active-norm", 0.0),
                          (1.0, "fcs/throttle-cmd-norm", 0.0)]
    assert make("autorotation:engine=on").events() == []
    t = np.linspace(r.hold + r.entry, r._t_flare, 50)
    np.testing.assert_allclose(r.sample(t).vel[:, 2], -7.0, atol=1e-9)
    z = r.sample(np.array([r._t_flare])).pos[0, 2]
    assert z == pytest.approx(-(25.0 - 5.0), abs=1e-9)  # the flare starts 5 m up
    acc = r.sample(np.linspace(0.0, r.duration, 2001)).acc[:, 2]
    assert acc.min() > -0.9 * G  # never asks to be pulled down


@pytest.mark.parametrize("spec, words", [
    ("tic-toc:amplitude=100", "amplitude"),
    ("tic-toc:count=0", "count"),
    ("loop:radius=0", "radius"),
    ("hurricane:speed=-1", "speed"),
    ("autorotation:height=3", "height"),
    ("autorotation:entry=0.5", "entry"),
    ("autorotation:engine=maybe", "engine"),
    ("airshow:program=flip+nope", "piece 2"),
    ("airshow:program=autorotation+flip", "last piece"),
    ("airshow:program=airshow", "not a single manoeuvre"),
    ("airshow:program=flip:spin=2", "spin"),
])
def test_bad_parameters_give_one_line_errors_naming_them(spec, words):
    with pytest.raises(ValueError, match=words) as e:
        make(spec)
    assert "\n" not in str(e.value)


def test_airshow_chains_pieces_from_where_each_ended():
    show = make("airshow:program=loop:speed=8;radius=5+flip:flip_time=1+autorotation,gap=2")
    assert isinstance(show, Airshow) and [p.name for p in show.pieces] == [
        "loop", "flip", "autorotation"]
    loop, flip, auto = show.pieces
    np.testing.assert_allclose(show.starts, [0.0, loop.duration + 2.0,
                                             loop.duration + flip.duration + 4.0])
    assert show.duration == pytest.approx(show.starts[-1] + auto.duration)
    exit_x = loop.sample(loop.duration).pos[0, 0]
    gap = show.sample(np.linspace(loop.duration, show.starts[1], 20))
    np.testing.assert_allclose(gap.pos, [[exit_x, 0.0, 0.0]] * 20, atol=1e-9)  # hover there
    np.testing.assert_allclose(gap.vel, 0.0)
    mid = show.starts[1] + flip.duration / 2  # the flip is flown at the loop's exit point
    flipped = show.sample(mid)
    np.testing.assert_allclose(flipped.pos[0], [exit_x, 0.0, 0.0], atol=1e-9)
    assert quat_to_rotmat(flipped.quat)[0, 2, 2] < -0.99
    assert [e[0] for e in show.events()] == [show.starts[2] + auto.hold] * 2
    assert show.piece_at(mid) == 1 and show.piece_at(show.duration) == 2
    assert "piece 3 of 3: autorotation" in [text for _, text in show.phases()]


def test_airshow_from_a_toml_file_equals_its_spec(tmp_path):
    shipped = make(str(ROOT / "docs" / "airshow.toml"))
    assert [p.name for p in shipped.pieces] == ["flip", "roll", "tic-toc", "loop",
                                                "tail-in-funnel", "hurricane", "inverted-hover"]
    assert make(shipped.spec) == shipped
    f = tmp_path / "show.toml"
    f.write_text('gap = 0.5\n[[piece]]\nname = "tic-toc"\ncount = 2\n[[piece]]\nname = "roll"\n')
    assert make(str(f)) == make("airshow:program=tic-toc:count=2+roll,gap=0.5")
    f.write_text('[[piece]]\nname = "tic-toc"\nrocks = 2\n')
    with pytest.raises(ValueError, match="rocks"):
        make(str(f))
    f.write_text('gaps = 1\n')
    with pytest.raises(ValueError, match="gaps"):
        make(str(f))
    with pytest.raises(FileNotFoundError):
        make(str(tmp_path / "missing.toml"))


def test_manoeuvres_listing_has_the_new_pieces_with_units():
    text = describe()
    for line in ("tic-toc", "amplitude      = 30 deg", "period         = 1 s", "loop ",
                 "speed          = 8 m/s", "hurricane", "autorotation",
                 "descent        = 7 m/s", "airshow", "gap            = 1 s"):
        assert line in text, line


# ------------------------------------------------------------------- engine cut on JSBSim
def _descend(spec: str, seconds: float, collective: float = -0.15):
    """Fly `spec` on rc-heli with the PID's cyclic and tail and a fixed lowered collective after
    the first 1.2 s; returns the env and the rotor rpm at each step."""
    ref = make(spec)
    env = FlightEnv(aircraft="rc-heli", reference=ref, origin_agl=ref.height, init=QUIET,
                    max_pos_error=1e3)
    pid = HeliController(env)
    obs, _ = env.reset(seed=0)
    hover, _, down = env.action_span
    rpm = []
    for k in range(int(seconds / env.dt)):
        a = pid(obs)
        if k * env.dt > 1.2:
            a[0] = (collective - hover[0]) / down[0]
        obs, _, terminated, _, info = env.step(a)
        assert not terminated, info["termination"]
        rpm.append(env.rotor_rpm()[0])
    return env, np.array(rpm)


def test_engine_off_autorotation_keeps_the_rotor_turning():
    env, rpm = _descend("autorotation:height=60,descent=7", 5.0)
    sim = env.sim
    assert sim.get("fcs/governor-active-norm") == 0.0 and sim.get("fcs/throttle-norm") == 0.0
    after = rpm[int(1.5 / env.dt):]  # from 0.5 s after the cut: 3.5 s of descent
    assert after.min() > RC_HELI.min_rpm and after.max() < 1750.0  # unpowered, yet turning
    assert env.state.vel[2] < -5.0  # sinking in autorotation
    # The next episode starts with the engine back on (the governor holds 1800 rpm).
    env.reset(seed=0)
    assert sim.get("fcs/governor-active-norm") == 1.0
    assert env.rotor_rpm()[0] == pytest.approx(1800.0, abs=20.0)
    env.close()
    env_on, rpm_on = _descend("autorotation:height=60,descent=7,engine=on", 5.0)
    assert rpm_on.min() > 1700.0  # powered: the governor holds the rotor
    env_on.close()


def test_events_need_the_property_on_the_aircraft():
    with pytest.raises(ValueError, match="governor-active-norm.*quadrotor"):
        FlightEnv(aircraft="quadrotor", manoeuvre="autorotation:height=3,flare=1,descent=2",
                  origin_agl=3.0)


# -------------------------------------------------------------------------------- metrics
def _track(z, vz, rpm, reason="ground contact", tilt_deg=0.0):
    n = len(z)
    a = np.radians(tilt_deg)
    quat = np.tile([np.cos(a / 2), np.sin(a / 2), 0.0, 0.0], (n, 1))
    pos = np.column_stack([np.zeros(n), np.zeros(n), z])
    vel = np.column_stack([np.zeros(n), np.zeros(n), vz])
    return Track(t=np.arange(n) * 0.02, pos=pos, ref_pos=pos, vel=vel, ref_vel=vel, quat=quat,
                 ref_quat=quat, rotor_rpm=rpm, crashed=bool(reason), reason=reason)


def test_autorotation_metric_scores_the_touchdown():
    n = 100
    z = np.linspace(0.0, -20.0, n)
    opts = {"t_cut": 0.0, "min_rpm": 1080.0}
    soft = episode_metrics(_track(z, np.full(n, -0.6), np.full(n, 1300.0)), "autorotation", **opts)
    assert soft["success"] == 1.0 and soft["crashed"] == 0.0
    assert soft["touchdown_speed_mps"] == pytest.approx(0.6) and soft["rpm_min"] == 1300.0
    hard = episode_metrics(_track(z, np.full(n, -3.0), np.full(n, 1300.0)), "autorotation", **opts)
    assert hard["success"] == 0.0 and hard["crashed"] == 1.0
    low = np.full(n, 1300.0)
    low[50] = 1000.0
    slow = episode_metrics(_track(z, np.full(n, -0.6), low), "autorotation", **opts)
    assert slow["success"] == 0.0 and slow["rpm_min"] == 1000.0
    tipped = episode_metrics(_track(z, np.full(n, -0.6), np.full(n, 1300.0), tilt_deg=40.0),
                             "autorotation", **opts)
    assert tipped["success"] == 0.0 and tipped["touchdown_tilt_deg"] == pytest.approx(40.0)
    airborne = episode_metrics(_track(z, np.full(n, -0.6), np.full(n, 1300.0), reason=""),
                               "autorotation", **opts)
    assert airborne["success"] == 0.0 and np.isnan(airborne["touchdown_speed_mps"])


def test_an_autorotation_outside_the_suite_is_scored_with_the_aircrafts_minimum_rpm():
    """A training-time evaluation flies `autorotation` without the suite's options: the minimum
    rotor speed comes from the aircraft, so an episode that ends in the air is scored (it used to
    stop the run with "needs opts t_cut and min_rpm")."""
    ref = make("autorotation:height=25,descent=7,flare=5")
    opts = metric_options(ref, "autorotation", 2.0, "calm", aircraft="rc-heli")
    assert opts["min_rpm"] == RC_HELI.min_rpm and opts["t_cut"] == pytest.approx(2.0 + ref.hold)
    n = 100
    airborne = _track(np.linspace(0.0, -20.0, n), np.full(n, -0.6), np.full(n, 1300.0), reason="")
    assert episode_metrics(airborne, "autorotation", **opts)["success"] == 0.0
    with pytest.raises(ValueError, match="min_rpm"):
        episode_metrics(airborne, "autorotation", **metric_options(ref, "autorotation", 2.0, "calm"))


def test_aerobatic_metric_counts_height_lost_and_time_upside_down():
    n = 200
    z = np.where(np.arange(n) < 100, -np.arange(n) * 0.03, -3.0 + (np.arange(n) - 100) * 0.03)
    tr = _track(z, np.zeros(n), np.full(n, 1800.0), reason="")
    m = episode_metrics(tr, "aerobatic", t_start=0.0, t_end=3.0, max_alt_loss=2.0)
    assert m["alt_loss_m"] == pytest.approx(3.0, abs=0.05) and m["success"] == 0.0
    assert m["end_dist_m"] == 0.0 and m["upside_down_s"] == 0.0
    flipped = _track(np.zeros(n), np.zeros(n), np.full(n, 1800.0), reason="", tilt_deg=180.0)
    m = episode_metrics(flipped, "aerobatic", t_start=0.0, t_end=1.0, max_upside_down_s=0.0)
    assert m["upside_down_s"] == pytest.approx(1.02) and m["success"] == 0.0


# --------------------------------------------------------------------------------- suite
def test_airshow_suite_has_one_entry_per_piece_with_its_rule():
    entries = select_entries("airshow")
    assert SUITE_AIRCRAFT["airshow"] == "rc-heli"
    pieces = {make(e.spec).name: e for e in entries}
    assert set(pieces) == {"airshow", "flip", "roll", "tic-toc", "loop", "nose-in-funnel",
                           "tail-in-funnel", "hurricane", "inverted-hover", "autorotation"}
    for e in entries:
        ref = make(e.spec)
        kind = e.kind or kind_of(ref)
        opts = metric_options(ref, kind, 2.0, e.wind, e.options)
        if kind == "aerobatic":
            assert 2.0 <= opts["t_start"] < opts["t_end"] <= 2.0 + ref.duration
    auto = pieces["autorotation"]
    assert auto.env["origin_agl"] == make(auto.spec).height
    assert auto.options["min_rpm"] == RC_HELI.min_rpm and auto.options["max_touchdown_speed"] == 1.0
    assert pieces["hurricane"].options["max_upside_down_s"] == 0.0


def test_an_attitude_piece_is_not_flown_by_holding_the_point_upright():
    n = 200
    still = _track(np.zeros(n), np.zeros(n), np.full(n, 1800.0), reason="")
    a = np.radians(80.0)  # the reference pitched far over, the track level
    tilted = np.tile([np.cos(a / 2), 0.0, np.sin(a / 2), 0.0], (n, 1))
    tr = dataclasses.replace(still, ref_quat=tilted)
    loose = episode_metrics(tr, "aerobatic", t_start=0.0, t_end=3.0)
    strict = episode_metrics(tr, "aerobatic", t_start=0.0, t_end=3.0, max_att_rms_deg=30.0)
    assert loose["success"] == 1.0 and strict["success"] == 0.0
    assert strict["piece_att_rms_deg"] == pytest.approx(80.0)
    flown = episode_metrics(still, "aerobatic", t_start=0.0, t_end=3.0, max_att_rms_deg=30.0)
    assert flown["success"] == 1.0 and flown["piece_att_rms_deg"] == pytest.approx(0.0, abs=1e-6)


def _flown_exactly(spec: str, lead_in_s: float = 1.0) -> tuple[Track, object]:
    """A track that flies the reference perfectly (after a hover lead-in), at 50 Hz."""
    ref = make(spec)
    t = np.arange(0.0, lead_in_s + ref.duration, 0.02)
    s = ref.sample(np.maximum(t - lead_in_s, 0.0))
    return Track(t=t, pos=s.pos.copy(), ref_pos=s.pos, vel=s.vel.copy(), ref_vel=s.vel,
                 quat=s.quat.copy(), ref_quat=s.quat, rates=s.rates, ref_rates=s.rates), ref


def test_a_show_is_a_success_only_when_every_piece_is_by_its_own_rule():
    spec = "airshow:program=flip:flip_time=1+tail-in-funnel:radius=5;speed=5.3;laps=1,gap=1"
    tr, ref = _flown_exactly(spec)
    assert kind_of(ref) == "airshow"
    opts = metric_options(ref, "airshow", 1.0, "calm", {"success_threshold": 1.0})
    assert [p["name"] for p in opts["pieces"]] == ["flip", "tail-in-funnel"]
    assert opts["pieces"][1]["kind"] == "aerobatic"  # AS6's rule: the suite entry's kind
    m = episode_metrics(tr, "airshow", **opts)
    assert m["pieces_ok"] == 2 and m["success"] == 1.0
    # Fall 2.5 m during the funnel (its rule: < 2 m lost) and climb back: the mean error stays
    # under the show's 1 m, the flip is still fine, the show is not.
    p = opts["pieces"][1]
    span = (tr.t > p["t0"] + 3) & (tr.t < p["t1"] - 3)
    dip = np.zeros(len(tr.t))
    dip[span] = 2.5 * np.sin(np.pi * np.linspace(0, 1, span.sum()))
    fallen = dataclasses.replace(tr, pos=tr.pos - np.outer(dip, [0, 0, 1]))
    m = episode_metrics(fallen, "airshow", **opts)
    assert m["pos_mean_m"] < 1.0
    assert (m["piece1_success"], m["piece2_success"], m["pieces_ok"], m["success"]) == (1, 0, 1, 0)
