"""Tests for flightrl.sim.wind: spec parsing, steady/gust geometry, Dryden statistics, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightrl.sim.wind import FT, dryden_scales, enu_to_ned_fps, make_wind


def _run(wind, n, dt=0.02, alt=2.0, airspeed=0.0, t0=0.0):
    mean = np.empty((n, 3))
    gust = np.empty((n, 3))
    for k in range(n):
        mean[k], gust[k] = wind.step(t0 + k * dt, dt, alt, airspeed)
    return mean, gust


def _acf(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))


def test_calm_is_zero():
    w = make_wind("calm")
    w.reset(np.random.default_rng(0))
    mean, gust = _run(w, 50)
    assert not mean.any() and not gust.any()
    assert w.events == [] and w.spec == "calm" and w.is_calm
    assert not make_wind("calm+gust:speed=1,at=3").is_calm
    assert not make_wind("steady:speed=1").is_calm


@pytest.mark.parametrize(
    "d, expected",
    [(90, (-3.0, 0.0, 0.0)), (0, (0.0, -3.0, 0.0)), (180, (0.0, 3.0, 0.0)), (270, (3.0, 0.0, 0.0))],
)
def test_steady_direction_is_where_wind_comes_from(d, expected):
    w = make_wind(f"steady:speed=3,dir={d}")
    w.reset(np.random.default_rng(0))
    mean, gust = w.step(0.0, 0.02, 2.0, 0.0)
    np.testing.assert_allclose(mean, expected, atol=1e-12)
    np.testing.assert_allclose(w.mean_enu, expected, atol=1e-12)
    assert not gust.any()


def test_enu_to_ned_fps():
    n, e, d = enu_to_ned_fps(np.array([-3.0, 1.0, 0.5]))
    assert (n, e, d) == pytest.approx((1.0 / FT, -3.0 / FT, -0.5 / FT))


def test_one_minus_cos_gust_profile_and_events():
    w = make_wind("gust:speed=4,at=10,dir=90,rise=1,hold=2")  # from the east: blows toward -x
    w.reset(np.random.default_rng(0))

    def g(t):
        return w.step(t, 0.02, 2.0, 0.0)[1]

    np.testing.assert_allclose(g(9.99), 0.0)
    np.testing.assert_allclose(g(10.0), 0.0)
    np.testing.assert_allclose(g(10.5), (-2.0, 0.0, 0.0), atol=1e-12)  # half-way up: V/2
    np.testing.assert_allclose(g(11.0), (-4.0, 0.0, 0.0), atol=1e-12)  # peak after `rise`
    np.testing.assert_allclose(g(12.5), (-4.0, 0.0, 0.0), atol=1e-12)  # held for `hold`
    np.testing.assert_allclose(g(13.5), (-2.0, 0.0, 0.0), atol=1e-12)  # fall defaults to rise
    np.testing.assert_allclose(g(14.0), 0.0, atol=1e-12)
    np.testing.assert_allclose(g(20.0), 0.0)
    ts = np.arange(0.0, 20.0, 0.01)
    speeds = np.array([np.linalg.norm(g(t)) for t in ts])
    assert speeds.max() == pytest.approx(4.0)
    assert ts[speeds > 1e-9].min() == pytest.approx(10.01)
    (ev,) = w.events
    assert (ev.kind, ev.t_start, ev.t_peak, ev.t_end, ev.peak_mps) == ("gust", 10.0, 11.0, 14.0, 4.0)
    # A plain 1-cos pulse: 2 s long, peak at at + rise.
    w = make_wind("gust:speed=4,at=10")
    assert w.events[0].t_end == 12.0
    assert np.linalg.norm(w.step(11.0, 0.02, 2.0, 0.0)[1]) == pytest.approx(4.0)


def test_dryden_scales_low_altitude():
    sig_uv, sig_w, l_uv, l_w = dryden_scales(25.0, 3, 2.0)  # clipped to 10 ft
    k = 0.177 + 0.000823 * 10.0
    assert sig_w == pytest.approx(2.5 * FT)
    assert sig_uv == pytest.approx(2.5 / k**0.4 * FT)
    assert l_w == pytest.approx(10.0 * FT)
    assert l_uv == pytest.approx(10.0 / k**1.2 * FT)
    # Continuous at 1000 ft, severity table above 2000 ft.
    lo = dryden_scales(50.0, 4, 999.9 * FT)
    hi = dryden_scales(50.0, 4, 1000.1 * FT)
    np.testing.assert_allclose(lo, hi, rtol=1e-3)
    assert dryden_scales(50.0, 4, 3750 * FT)[0] == pytest.approx(10.6 * FT)


@pytest.mark.parametrize("dt", [0.02, 0.1])
def test_dryden_statistics(dt):
    """Std and autocorrelation of each axis match Dryden; exact discretisation, any dt."""
    airspeed, alt = 20.0, 2.0
    w = make_wind("dryden:w20=25,severity=3")
    w.reset(np.random.default_rng(1))
    n = int(4000.0 / dt)
    _, gust = _run(w, n, dt=dt, alt=alt, airspeed=airspeed)
    sig_uv, sig_w, l_uv, l_w = dryden_scales(25.0, 3, alt)
    t_uv, t_w = l_uv / airspeed, l_w / airspeed
    # Calm air, dir=0: u axis points south (-y), v lateral along x, w vertical.
    u, v, wz = -gust[:, 1], gust[:, 0], gust[:, 2]
    for x, sig in ((u, sig_uv), (v, sig_uv), (wz, sig_w)):
        assert abs(x.mean()) < 0.1 * sig
        assert x.std() == pytest.approx(sig, rel=0.10)
    for frac in (0.5, 1.0):
        lag_uv = max(1, round(frac * t_uv / dt))
        tau = lag_uv * dt
        assert _acf(u, lag_uv) == pytest.approx(math.exp(-tau / t_uv), abs=0.08)
        assert _acf(v, lag_uv) == pytest.approx(math.exp(-tau / t_uv) * (1 - tau / (2 * t_uv)), abs=0.08)
    lag_w = max(1, round(t_w / dt))
    tau = lag_w * dt
    assert _acf(wz, lag_w) == pytest.approx(math.exp(-tau / t_w) * (1 - tau / (2 * t_w)), abs=0.08)


def test_dryden_does_not_vanish_at_hover():
    """At zero airspeed the vmin floor sets the time scale: T_w = L_w / vmin."""
    w = make_wind("dryden:w20=25,severity=3,vmin=2")
    w.reset(np.random.default_rng(2))
    dt = 0.02
    _, gust = _run(w, 100_000, dt=dt, alt=2.0, airspeed=0.0)
    _, sig_w, _, l_w = dryden_scales(25.0, 3, 2.0)
    wz = gust[:, 2]
    assert wz.std() == pytest.approx(sig_w, rel=0.10)
    t_w = l_w / 2.0
    lag = round(t_w / dt)
    assert _acf(wz, lag) == pytest.approx(math.exp(-lag * dt / t_w) * (1 - lag * dt / (2 * t_w)), abs=0.08)
    assert np.linalg.norm(gust[:, :2], axis=1).max() > 0.5


def test_dryden_follows_mean_wind_direction():
    """With a steady wind the u axis (larger low-frequency content) is aligned downwind."""
    spec = "steady:speed=6,dir=90+dryden:w20=25,severity=3,dir=90"
    a = make_wind(spec)
    b = make_wind("dryden:w20=25,severity=3,dir=90")
    a.reset(np.random.default_rng(3))
    b.reset(np.random.default_rng(3))
    ma, ga = _run(a, 300, airspeed=6.0)
    mb, gb = _run(b, 300, airspeed=6.0)
    np.testing.assert_allclose(ma, np.tile([-6.0, 0.0, 0.0], (300, 1)), atol=1e-12)
    np.testing.assert_allclose(ga, gb, atol=1e-12)
    assert not mb.any()


def test_determinism_and_seed_sensitivity():
    spec = "steady:speed=3,dir=90+dryden:w20=25,severity=3+gust:speed=4,at=10"

    def sample(seed):
        w = make_wind(spec)
        w.reset(np.random.default_rng(seed))
        return _run(w, 3000, airspeed=3.0)[1]

    a, b, c = sample(7), sample(7), sample(8)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.1
    # reset() restarts the stream; an int seed is accepted too.
    w = make_wind(spec)
    w.reset(7)
    np.testing.assert_array_equal(_run(w, 3000, airspeed=3.0)[1], a)


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        make_wind("dryden:w20=25").step(0.0, 0.02, 2.0, 0.0)


def test_combination_sums_parts():
    spec = "steady:speed=3,dir=90+dryden:w20=25,severity=3+gust:speed=4,at=10"
    w = make_wind(spec)
    assert w.spec == spec
    assert [e.t_start for e in w.events] == [10.0]
    w.reset(np.random.default_rng(5))
    d = make_wind("dryden:w20=25,severity=3,dir=90")
    d.reset(np.random.default_rng(5))
    dt = 0.02
    for k in range(700):
        t = k * dt
        mean, gust = w.step(t, dt, 2.0, 3.0)
        _, dgust = d.step(t, dt, 2.0, 3.0)
        np.testing.assert_allclose(mean, (-3.0, 0.0, 0.0), atol=1e-12)
        g1c = 0.0 if not 10.0 < t < 12.0 else 2.0 * (1 - math.cos(math.pi * (t - 10.0)))
        np.testing.assert_allclose(gust - dgust, (0.0, -g1c, 0.0), atol=1e-9)


@pytest.mark.parametrize(
    "spec",
    ["calm", "steady:speed=3,dir=90", "dryden:w20=25,severity=3", "dryden:severity=moderate",
     "gust:speed=4,at=10", "gust:speed=4,at=10,dir=45,rise=0.5,hold=1,fall=2,up=1",
     "steady:speed=2.5,dir=300+gust:speed=1.25,at=3", "calm+gust:speed=4,at=10"],
)
def test_spec_round_trip(spec):
    w = make_wind(spec)
    assert w.spec == spec
    assert make_wind(w.spec).spec == spec
    assert spec in repr(w)


def test_spec_normalises_numbers_and_spaces():
    assert make_wind(" steady: speed=3.0, dir=90 ").spec == "steady:speed=3,dir=90"
    assert make_wind("dryden:w20=25,severity=MODERATE").spec == "dryden:w20=25,severity=moderate"


@pytest.mark.parametrize(
    "spec, match",
    [
        ("tornado:speed=3", r"unknown wind model 'tornado'.*calm.*dryden.*gust.*steady"),
        ("steady:sped=3", r"unknown parameter 'sped'; valid: speed"),
        ("steady:dir=90", r"missing required parameter\(s\) \['speed'\]"),
        ("steady:speed=fast", r"speed='fast' is not a number"),
        ("steady:speed=3,speed=4", r"given twice"),
        ("steady:speed", r"needs a value"),
        ("steady:speed=-1", r"speed=-1.0 must be >= 0"),
        ("steady:speed=nan", r"must be finite"),
        ("calm:speed=3", r"unknown parameter 'speed'; valid: none"),
        ("dryden:w20=25,severity=9", r"severity=9.*valid: 1-7 or \['light', 'moderate', 'severe'\]"),
        ("dryden:severity=bad", r"severity='bad' is not a number"),
        ("dryden:severity=2.5", r"severity=2.5"),
        ("dryden:severity=5", r"no default w20"),
        ("dryden:w20=25,vmin=0", r"vmin=0.0 must be > 0"),
        ("gust:speed=4,rise=0", r"rise=0.0 must be > 0"),
        ("gust:at=10", r"missing required parameter"),
        ("", r"empty; valid models"),
        ("steady:speed=3+", r"unknown wind model ''"),
    ],
)
def test_bad_specs(spec, match):
    with pytest.raises(ValueError, match=match):
        make_wind(spec)


def test_a_term_with_p_blows_in_that_share_of_episodes_and_is_still_otherwise():
    wind = make_wind("breeze:max=6,p=0.3+dryden:w20=25,severity=3,p=0.6")
    blows = []
    for seed in range(400):
        wind.reset(seed)
        gusts = [wind.step(0.02 * k, 0.02, 2.0, 0.0)[1] for k in range(5)]
        breeze, dryden = (c.active for c in wind.components)
        blows.append((breeze, dryden))
        if not (breeze or dryden):
            assert all(np.array_equal(g, np.zeros(3)) for g in gusts)  # a calm episode
    share = np.mean(blows, axis=0)
    assert abs(share[0] - 0.3) < 0.08 and abs(share[1] - 0.6) < 0.08
    with pytest.raises(ValueError, match="p=1.5"):
        make_wind("dryden:p=1.5")
    with pytest.raises(ValueError):
        make_wind("steady:speed=3,p=0.5")  # a steady wind has no chance: it is given
