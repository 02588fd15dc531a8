"""bench/general_tracking.py: the generated reference families and a tiny end-to-end run."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from flightrl.manoeuvres import load_csv, save_csv

ROOT = Path(__file__).resolve().parent.parent


def _load():
    name = "bench_general_tracking"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / "general_tracking.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


gt = _load()
SEEDED = list(gt.FAMILY_OFFSET)


def _refs(family: str):
    for set_name in ("test", "validation"):
        for seed in gt.family_seeds(family, set_name, 10):
            yield seed, gt.generate(family, seed)


@pytest.mark.parametrize("family", SEEDED)
def test_family_starts_and_ends_at_rest_within_the_envelope(family):
    env = gt.ENVELOPE
    for seed, ref in _refs(family):
        assert 5.0 <= ref.duration <= 30.0, (family, seed, ref.duration)
        for t in (0.0, ref.duration):
            p, v, a, j, _, yaw_rate = ref.channels([t])
            assert np.abs(v).max() < 1e-6, (family, seed, t, v)
            assert np.abs(a).max() < 1e-6, (family, seed, t, a)
            assert np.abs(j).max() < 1e-6, (family, seed, t, j)
            assert abs(yaw_rate[0]) < 1e-6, (family, seed, t, yaw_rate)
        assert np.abs(ref.channels([0.0])[0]).max() < 1e-9  # starts at the origin
        s = ref.sample([0.0, ref.duration])
        assert np.abs(s.rates).max() < 1e-6  # so the attitude reference starts and ends still
        pk = gt.peaks(ref, hz=200.0)  # finer than the generator's own check
        for key in ("speed", "accel", "extent", "down", "up", "yaw_rate"):
            assert pk[key] <= getattr(env, key) * 1.01, (family, seed, key, pk[key])
        assert ref.info["desc"]


def test_minsnap_covers_the_average_speeds():
    seen = set()
    for seed in gt.family_seeds("minsnap", "test", 10):
        pk = gt.peaks(gt.generate("minsnap", seed), hz=200.0)
        v = gt.MINSNAP_SPEEDS[seed % len(gt.MINSNAP_SPEEDS)]
        assert pk["avg_speed"] == pytest.approx(v, rel=0.02)
        seen.add(v)
    assert seen == set(gt.MINSNAP_SPEEDS)


def test_min_snap_spline_passes_the_waypoints_smoothly():
    wp = np.array([[0, 0, 0], [2, 1, 0.5], [3, -1, 1.0], [0.5, -2, 0.2]], dtype=float)
    times = np.array([3.0, 2.5, 3.5])
    fn = gt._spline_fn(gt.min_snap_coeffs(wp, times), times)
    knots = np.concatenate([[0.0], np.cumsum(times)])
    np.testing.assert_allclose(fn(knots)[0], wp, atol=1e-9)
    eps = 1e-7  # C3 across the interior knots (C6 by construction)
    for k in knots[1:-1]:
        lo, hi = fn(np.array([k - eps])), fn(np.array([k + eps]))
        for d in range(1, 4):
            np.testing.assert_allclose(lo[d], hi[d], atol=1e-4)


@pytest.mark.parametrize("family", SEEDED)
def test_family_is_deterministic_for_a_seed(family):
    seed, other = gt.family_seeds(family, "test", 2)
    a, b, c = gt.generate(family, seed), gt.generate(family, seed), gt.generate(family, other)
    t = np.linspace(0.0, a.duration, 301)
    sa, sb = a.sample(t), b.sample(t)
    assert a.duration == b.duration and a.info["desc"] == b.info["desc"]
    for field in ("pos", "vel", "acc", "quat", "rates", "yaw"):
        np.testing.assert_array_equal(getattr(sa, field), getattr(sb, field))
    tc = np.linspace(0.0, min(a.duration, c.duration), 301)
    assert not (np.allclose(a.sample(tc).pos, c.sample(tc).pos)
                and np.allclose(a.sample(tc).yaw, c.sample(tc).yaw))


def test_validation_and_test_seeds_are_disjoint_and_not_training_seeds():
    test = {s for f in SEEDED for s in gt.family_seeds(f, "test", 1000)}
    val = {s for f in SEEDED for s in gt.family_seeds(f, "validation", 1000)}
    assert len(test) == len(val) == 1000 * len(SEEDED)  # no two families share a seed
    assert not test & val
    episodes = {b + i for b in gt.SET_BASE.values() for i in range(1000)}
    assert not episodes & (test | val)
    assert len(set(range(gt.SET_BASE["test"], gt.SET_BASE["test"] + 1000))
               & set(range(gt.SET_BASE["validation"], gt.SET_BASE["validation"] + 1000))) == 0
    # training: env seeds seed * 1000003 + step (+ env index), steps <= 400k, seeds 0-2, and the
    # trainer's evaluation episodes from 10000
    for s in test | val | episodes:
        assert not 0 <= s <= 450_000 and not 1_000_003 <= s <= 1_450_000
        assert not 2_000_006 <= s <= 2_450_000


def test_csv_round_trip_keeps_the_heading(tmp_path):
    seed = gt.family_seeds("spiral-climb", "test", 1)[0]
    ref = gt.generate("spiral-climb", seed)
    path = tmp_path / "spiral.csv"
    save_csv(ref, path, rate_hz=100.0)
    loaded = load_csv(path)
    assert loaded.duration == pytest.approx(ref.duration, abs=1e-9)
    t = np.linspace(0.0, ref.duration, 97)
    a, b = ref.sample(t), loaded.sample(t)
    np.testing.assert_allclose(b.pos, a.pos, atol=1e-4)
    np.testing.assert_allclose(b.vel, a.vel, atol=1e-3)
    np.testing.assert_allclose(np.angle(np.exp(1j * (b.yaw - a.yaw))), 0.0, atol=1e-3)
    header = path.read_text().splitlines()[0].split(",")
    assert header[:5] == ["t", "x", "y", "z", "yaw"]


def test_end_to_end_tiny_run_writes_the_report(tmp_path):
    out = tmp_path / "res" / "gt"
    rc = gt.main(["--families", "pirouette", "--per-family", "1", "--episodes", "1",
                  "--out", str(out), "--work", str(tmp_path / "work")])
    assert rc == 0
    md = out.with_suffix(".md").read_text()
    assert md.startswith("# General tracking")
    assert "python bench/general_tracking.py --families pirouette" in md
    assert "| pirouette | 1 |" in md and "| pirouette | pirouette-00 |" in md
    data = json.loads(out.with_suffix(".json").read_text())
    assert data["set"] == "test" and data["episodes"] == 1
    (row,) = data["references"]
    assert row["seed"] == gt.family_seeds("pirouette", "test", 1)[0]
    assert row["policy"]["n"] == row["pid"]["n"] == 1
    assert row["ratio"] == pytest.approx(row["policy"]["rmse"] / row["pid"]["rmse"], rel=1e-2)
    assert data["families"]["pirouette"]["refs"] == 1
    assert (tmp_path / "work" / "csv" / "test" / "pirouette-00.csv").is_file()
    assert out.with_suffix(".png").is_file() or "matplotlib" not in sys.modules


def test_bad_family_and_suite_in_validation_are_refused():
    with pytest.raises(SystemExit):
        gt._families("nope", "test")
    with pytest.raises(SystemExit):
        gt._families("suite", "validation")
    assert "suite" not in gt._families(None, "validation")
    assert gt._families(None, "test")[0] == "suite"
