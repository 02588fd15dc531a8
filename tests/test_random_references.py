"""Randomised references (random curves, the "random" distribution) and the random breeze."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from flightrl.envs.flight_env import FlightEnv
from flightrl.evaluation.runner import evaluate
from flightrl.manoeuvres import RandomCurve, RandomReferences, ReferenceDistribution, make
from flightrl.sim.wind import make_wind


@pytest.mark.parametrize("seed", range(6))
def test_random_curve_keeps_within_its_limits(seed):
    ref = RandomCurve(seed=seed, speed=2.5, accel=6.0, extent=2.0, down=0.8, up=1.5, yaw_rate=0.7)
    s = ref.sample(np.linspace(0.0, ref.duration, 4001))
    tol = 1.02  # the limits are measured on a 50 Hz grid
    assert np.linalg.norm(s.vel, axis=1).max() <= 2.5 * tol
    assert np.linalg.norm(s.acc, axis=1).max() <= 6.0 * tol
    assert np.linalg.norm(s.pos[:, :2], axis=1).max() <= 2.0 * tol
    assert -0.8 * tol <= s.pos[:, 2].min() and s.pos[:, 2].max() <= 1.5 * tol
    yaw_rate = np.gradient(np.unwrap(s.yaw), s.t)
    assert np.abs(yaw_rate).max() <= 0.7 * tol
    # One limit is active: the curve is as large as its limits allow, not a tiny wiggle.
    ratios = [np.linalg.norm(s.vel, axis=1).max() / 2.5, np.linalg.norm(s.acc, axis=1).max() / 6.0,
              np.linalg.norm(s.pos[:, :2], axis=1).max() / 2.0]
    assert max(ratios) > 0.95


def test_random_curves_differ_by_seed_and_repeat_by_seed():
    t = np.linspace(0.0, 20.0, 500)
    a, b, a2 = (make(f"random-curve:seed={k}").sample(t).pos for k in (1, 2, 1))
    np.testing.assert_array_equal(a, a2)
    assert np.abs(a - b).max() > 0.5


def test_random_curve_rejects_a_duration_shorter_than_its_ramps():
    with pytest.raises(ValueError, match="twice the ramp"):
        make("random-curve:duration=3,ramp=2")


def test_draws_cover_curves_and_the_library_and_rebuild_from_their_spec():
    dist = make("random:duration=20,curves=0.3,loops=0.3")
    assert isinstance(dist, ReferenceDistribution)
    rng = np.random.default_rng(0)
    refs = [dist.draw(rng) for _ in range(200)]
    names = {r.name for r in refs}
    assert names == {"random-curve", "hover", "step", "circle", "figure-eight", "helix",
                     "power-loop", "barrel-roll"}
    t = np.linspace(0.0, 20.0, 300)
    for r in refs[:40]:
        again = make(r.spec)
        np.testing.assert_allclose(again.sample(t).pos, r.sample(t).pos, atol=1e-9)
    # The same generator state gives the same sequence.
    rng2 = np.random.default_rng(0)
    assert [dist.draw(rng2).spec for _ in range(20)] == [r.spec for r in refs[:20]]
    # Steps stay inside the env's 3 m position bound, so a step never ends an episode at once.
    steps = [r for r in refs if r.name == "step"]
    assert max(np.linalg.norm([s.dx, s.dy, s.dz]) for s in steps) < 2.7


def test_env_draws_a_new_reference_each_reset_reproducibly():
    env = FlightEnv(manoeuvre="random:duration=8")
    assert env.max_steps == 8 * 50
    specs = [env.reset(seed=s)[1]["reference"] for s in range(6)]
    assert len(set(specs)) >= 4
    obs_a, info_a = env.reset(seed=3)
    obs_b, info_b = env.reset(seed=3)
    assert info_a["reference"] == info_b["reference"] == specs[3]
    np.testing.assert_array_equal(obs_a, obs_b)
    assert env.reference.spec == specs[3] and make(specs[3]).spec == specs[3]
    env.close()


def test_random_env_passes_check_env():
    env = FlightEnv(manoeuvre="random:duration=5")
    check_env(env, skip_render_check=True)
    env.close()


def test_pid_flies_random_references_and_eval_reports_them():
    rec = evaluate("pid", "random:duration=8", episodes=4, seed=0, lead_in_s=0.5)
    per_ep = rec["episodes"]
    assert len({ep["reference"] for ep in per_ep}) >= 3  # each episode its own reference
    assert all(not ep["terminated"] for ep in per_ep)
    assert rec["aggregate"]["metrics"]["pos_rmse_m"]["mean"] < 0.3


def test_breeze_draws_a_new_steady_wind_each_reset():
    w = make_wind("breeze:max=5")
    assert not w.is_calm
    speeds = []
    for seed in range(40):
        w.reset(seed)
        mean, gust = w.step(0.0, 0.02, 2.0, 0.0)
        g2 = w.step(3.0, 0.02, 2.0, 0.0)[1]
        np.testing.assert_array_equal(gust, g2)  # steady within an episode
        assert gust[2] == 0.0
        speeds.append(np.linalg.norm(gust))
    assert 0.0 <= min(speeds) and max(speeds) <= 5.0 and np.std(speeds) > 0.5
    w.reset(7)
    a = w.step(0.0, 0.02, 2.0, 0.0)[1]
    w.reset(7)
    np.testing.assert_array_equal(a, w.step(0.0, 0.02, 2.0, 0.0)[1])
    with pytest.raises(ValueError, match="max"):
        make_wind("breeze:max=-1")
    with pytest.raises(ValueError, match="breeze"):
        make_wind("breeze")


def test_random_references_is_listed_with_its_parameters():
    assert set(RandomReferences.params()) >= {"duration", "curves", "speed", "loops"}


def test_a_spinning_curve_keeps_turning_and_starts_and_ends_at_rest():
    ref = make("random-curve:seed=3,duration=20,ramp=2,yaw_rate=0,spin=-1.2")
    t = np.linspace(0.0, 20.0, 4001)
    s = ref.sample(t)
    heading = np.unwrap(s.yaw)
    assert heading[-1] == pytest.approx(-1.2 * 16.0, rel=1e-6)  # spin x (duration - 2 ramps)
    assert np.all(np.diff(heading) <= 1e-12)  # clockwise all the way
    yaw_rate = np.gradient(heading, t)
    assert np.abs(yaw_rate[2000] + 1.2) < 0.05  # cruising mid-way
    assert np.abs(s.rates[[0, -1]]).max() < 1e-6  # at rest at both ends
    # the path is the spin-free curve's: the spin turns only the heading
    plain = make("random-curve:seed=3,duration=20,ramp=2,yaw_rate=0").sample(t)
    assert np.array_equal(plain.pos, s.pos)


def test_random_references_spin_some_curves_both_ways():
    dist = make("random:curves=1,spin=1.5,spins=0.5")
    rng = np.random.default_rng(0)
    spins = [float(ref.spin) for ref in (dist.draw(rng) for _ in range(200))]
    turning = [x for x in spins if x != 0.0]
    assert 70 < len(turning) < 130
    assert min(turning) < -0.3 and max(turning) > 0.3 and max(map(abs, turning)) <= 1.5
    # without spin the stream of draws is the one the library always drew
    a, b = make("random:curves=1"), make("random:curves=1,spin=0")
    ra, rb = np.random.default_rng(5), np.random.default_rng(5)
    assert [a.draw(ra).spec for _ in range(20)] == [b.draw(rb).spec for _ in range(20)]
