"""The trajectory CSV format: round trips, interpolation, every malformed case, fuzzing."""

from __future__ import annotations

import os
import tempfile
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flightrl.frames import geodesic_angle, quat_from_euler, quat_to_rotmat
from flightrl.manoeuvres import CsvReference, load_csv, make, save_csv
from flightrl.manoeuvres.csvref import COLUMNS
from flightrl.manoeuvres.flatness import G

HEADER = ",".join(COLUMNS)


def write(tmp_path, content: bytes | str, name: str = "traj.csv") -> str:
    path = tmp_path / name
    path.write_bytes(content.encode() if isinstance(content, str) else content)
    return str(path)


@pytest.mark.parametrize(
    "spec",
    [
        "circle:speed=4,yaw=tangent",
        "figure-eight:period=5",
        "power-loop",
        "matty-flip",
        "flip:n=2",
        "pirouette:rate=3",
        "step:dx=5,dz=5,at=5,smooth=5,hold=5",
    ],
)
def test_round_trip_matches_the_manoeuvre(tmp_path, spec):
    ref = make(spec)
    path = str(tmp_path / "ref.csv")
    save_csv(ref, path, rate_hz=100)
    loaded = make(path)
    assert isinstance(loaded, CsvReference) and loaded.spec == path
    assert loaded.duration == pytest.approx(ref.duration, abs=1e-9)
    assert loaded.columns == list(COLUMNS)
    t = np.random.default_rng(0).uniform(0.0, ref.duration, 1000)  # off the 100 Hz grid
    a, b = ref.sample(t), loaded.sample(t)
    np.testing.assert_allclose(b.pos, a.pos, atol=1e-6)
    np.testing.assert_allclose(b.vel, a.vel, atol=1e-4)
    np.testing.assert_allclose(b.acc, a.acc, atol=2e-2)
    assert geodesic_angle(a.quat, b.quat).max() < 5e-4
    np.testing.assert_allclose(b.rates, a.rates, atol=5e-2)
    assert np.abs(np.angle(np.exp(1j * (a.yaw - b.yaw)))).max() < 1e-6


def test_saved_file_layout_and_atomic_write(tmp_path, monkeypatch):
    ref = make("flip")
    path = tmp_path / "flip.csv"
    save_csv(ref, path, rate_hz=50)
    lines = path.read_text().splitlines()
    assert lines[0] == HEADER
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert data.shape == (int(np.ceil(ref.duration * 50)) + 1, len(COLUMNS))
    assert data[0, 0] == 0.0 and data[-1, 0] == pytest.approx(ref.duration)
    quat = data[:, 5:9]
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-9)
    assert np.all(np.sum(quat[1:] * quat[:-1], axis=1) > 0)  # signs made continuous
    # A failing write leaves the old file untouched and no temporary file behind.
    path.write_text("old")
    monkeypatch.setattr(np, "savetxt", lambda *a, **k: (_ for _ in ()).throw(OSError("disk")))
    with pytest.raises(OSError):
        save_csv(ref, path)
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["flip.csv"]
    with pytest.raises(ValueError, match="rate_hz"):
        save_csv(ref, path, rate_hz=0)


def test_minimal_irregular_file_uses_a_smooth_spline_and_flatness(tmp_path):
    t = np.array([0.0, 0.3, 0.5, 1.2, 2.0, 2.1, 3.0])
    x = np.sin(t)
    rows = "\n".join(f"{ti},{xi},0,{0.1 * ti}" for ti, xi in zip(t, x, strict=True))
    ref = load_csv(write(tmp_path, "t,x,y,z\n" + rows + "\n"))
    assert ref.columns == ["t", "x", "y", "z"]
    s = ref.sample(t)
    np.testing.assert_allclose(s.pos[:, 0], x, atol=1e-12)  # passes through the samples
    tt = np.linspace(0.01, 2.99, 500)
    h = 1e-5
    s, sp, sm = ref.sample(tt), ref.sample(tt + h), ref.sample(tt - h)
    np.testing.assert_allclose((sp.pos - sm.pos) / (2 * h), s.vel, atol=1e-6)
    np.testing.assert_allclose((sp.vel - sm.vel) / (2 * h), s.acc, atol=1e-4)
    assert np.abs(s.vel[:, 0] - np.cos(tt)).max() < 0.05
    f = s.acc + [0, 0, G]
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    np.testing.assert_allclose(np.sum(quat_to_rotmat(s.quat)[:, :, 2] * f, axis=1), 1.0)


def test_given_columns_in_any_order_are_used(tmp_path):
    t = np.linspace(0.0, 2.0, 21)
    yaw = 0.8 * t
    q = quat_from_euler(0.3 * t, 0.0 * t, yaw)
    vel = np.stack([np.ones_like(t), 0 * t, 0 * t], axis=1)
    lines = ["qz,r,z,qy,vx,t,vz,qx,x,yaw,p,vy,y,q,qw"]
    for i, ti in enumerate(t):
        lines.append(
            f"{q[i, 3]},0.7,0,{q[i, 2]},1,{ti},0,{q[i, 1]},{ti},{yaw[i]},0.5,0,0,0.6,{q[i, 0]}"
        )
    ref = load_csv(write(tmp_path, "\n".join(lines)))
    assert ref.columns == list(COLUMNS)
    s = ref.sample(t)
    assert geodesic_angle(s.quat, q).max() < 1e-6  # attitude target at the knots (arccos: ~1e-8)
    np.testing.assert_allclose(s.vel, vel)
    np.testing.assert_allclose(s.rates, [[0.5, 0.6, 0.7]] * len(t))
    np.testing.assert_allclose(s.yaw, yaw)
    mid = ref.sample(t[:-1] + 0.05)  # between knots: on the sphere, between its neighbours
    np.testing.assert_allclose(np.linalg.norm(mid.quat, axis=1), 1.0)
    assert np.all(geodesic_angle(mid.quat, q[:-1]) < geodesic_angle(q[1:], q[:-1]))


def test_yaw_only_file_heads_the_flatness_attitude(tmp_path):
    path = write(tmp_path, "t,x,y,z,yaw\n0,0,0,0,0\n1,0,0,0,3\n2,0,0,0,6\n3,0,0,0,9\n")
    s = load_csv(path).sample(np.array([0.0, 1.0, 2.0, 3.0]))
    np.testing.assert_allclose(np.unwrap(s.yaw), [0, 3, 6, 9], atol=1e-12)
    expected = quat_from_euler(np.zeros(4), np.zeros(4), np.array([0.0, 3.0, 6.0, 9.0]))
    assert geodesic_angle(s.quat, expected).max() < 1e-6
    np.testing.assert_allclose(s.rates[1:3, 2], 3.0, atol=1e-9)  # linear yaw: spline is exact


def test_bom_crlf_blank_lines_and_extra_columns(tmp_path):
    content = b"\xef\xbb\xbf T ,x,y,z,note,ax\r\n0,0,0,0,a,1\r\n\r\n1,1,0,0,b,2\r\n2,2,0,0,c,3\r\n"
    path = write(tmp_path, content)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ref = load_csv(path)
    assert len(caught) == 1
    message = str(caught[0].message)
    assert "note" in message and "ax" in message and path in message
    np.testing.assert_allclose(ref.sample(np.array([1.0])).pos, [[1.0, 0.0, 0.0]])
    assert ref.duration == 2.0


def test_two_rows_are_enough(tmp_path):
    ref = load_csv(write(tmp_path, "t,x,y,z\n0,0,0,0\n2,2,0,0\n"))
    np.testing.assert_allclose(ref.sample(1.0).pos, [[1.0, 0.0, 0.0]])


BASE = "t,x,y,z\n0,0,0,0\n"
MALFORMED = [
    ("empty", b"", 1, "empty file"),
    ("only-blank-lines", b"\n \r\n\n", 1, "empty file"),
    ("missing-column", "t,x,y\n0,0,0\n1,0,0\n", 1, "missing required column(s) z"),
    ("duplicate-column", "t,x,y,z,X\n0,0,0,0,0\n1,0,0,0,0\n", 1, "duplicate column name 'x'"),
    ("empty-column-name", "t,x,,y,z\n0,0,0,0,0\n", 1, "column 3 of the header has an empty name"),
    ("partial-quaternion", "t,x,y,z,qw,qx\n", 1, "quaternion columns are only partly given"),
    ("partial-velocity", "t,x,y,z,vx\n", 1, "velocity columns are only partly given"),
    ("partial-rates", "t,x,y,z,p,r\n", 1, "body-rate columns are only partly given"),
    ("non-numeric", BASE + "1,0,abc,0\n", 3, "column 'y': 'abc' is not a number"),
    ("empty-value", BASE + "1,0,,0\n", 3, "column 'y': '' is not a number"),
    ("nan", BASE + "1,0,0,nan\n", 3, "column 'z': 'nan' is not finite"),
    ("inf", BASE + "1,-inf,0,0\n", 3, "column 'x': '-inf' is not finite"),
    ("t-not-zero", "t,x,y,z\n0.1,0,0,0\n1,0,0,0\n", 2, "t must start at 0"),
    ("t-repeated", BASE + "1,0,0,0\n1,0,0,0\n", 4, "t must be strictly increasing"),
    ("t-decreasing", BASE + "1,0,0,0\n0.5,0,0,0\n", 4, "t must be strictly increasing"),
    ("one-row", BASE, 2, "need at least 2 data rows, found 1"),
    ("header-only", "t,x,y,z\n", 1, "need at least 2 data rows, found 0"),
    ("too-few-fields", BASE + "1,0,0\n", 3, "expected 4 fields as in the header, got 3"),
    ("too-many-fields", BASE + "1,0,0,0,0\n", 3, "expected 4 fields as in the header, got 5"),
    (
        "quat-not-unit",
        "t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n1,0,0,0,0.9,0,0,0\n",
        3,
        "has norm 0.9; it must be unit within 0.001",
    ),
    ("quat-zero", "t,x,y,z,qw,qx,qy,qz\n0,0,0,0,0,0,0,0\n", 2, "has norm 0"),
    ("not-utf8", b"t,x,y,z\n0,0,0,0\n1,0,\xff,0\n", 3, "not UTF-8 text"),
    ("nul-byte", b"t,x,y,z\n0,0,0,0\n1,0,\x000,0\n", 3, "is not a number"),
]


@pytest.mark.parametrize("name,content,line,words", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_files_name_file_line_and_problem(tmp_path, name, content, line, words):
    path = write(tmp_path, content, f"{name}.csv")
    with pytest.raises(ValueError) as err:
        load_csv(path)
    message = str(err.value)
    assert message.startswith(f"{path}:{line}: "), message
    assert words in message, message


def test_row_limit_is_enforced_while_streaming(tmp_path):
    rows = "".join(f"{i},0,0,0\n" for i in range(10))
    # Garbage after the limit proves the file is not read (or decoded) in full first.
    path = write(tmp_path, ("t,x,y,z\n" + rows).encode() + b"\xff\xfe garbage \x00\n" * 1000)
    with pytest.raises(ValueError) as err:
        load_csv(path, max_rows=5)
    assert str(err.value).startswith(f"{path}:7: more than 5 data rows")
    assert len(load_csv(write(tmp_path, "t,x,y,z\n" + rows, "ok.csv"), max_rows=10).columns) == 4


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.csv"):
        load_csv(tmp_path / "missing.csv")
    folder = tmp_path / "dir.csv"
    folder.mkdir()
    with pytest.raises(ValueError, match="is a directory"):
        load_csv(folder)


def test_values_too_extreme_to_interpolate_raise_value_error(tmp_path):
    with pytest.raises(ValueError, match="cannot interpolate"):
        load_csv(write(tmp_path, "t,x,y,z\n0,0,0,0\n1e-320,1e300,0,0\n"))


# ----------------------------------------------------------------------------- fuzzing

TOKENS = st.sampled_from(
    [
        "0",
        "1",
        "-1",
        "0.5",
        "2",
        "1e-3",
        "1e308",
        "-0",
        "nan",
        "inf",
        "abc",
        "",
        " ",
        '"',
        "1,2",
        "0x10",
        "1_0",
        "\x00",
        "\ufeff",
        "t",
        "é",
    ]
)
NAMES = st.sampled_from(list(COLUMNS) + ["foo", "", "T", " x ", "q w"])
NUMBERS = st.floats(-1e3, 1e3, allow_nan=False).map(repr)


def try_load(data: bytes) -> None:
    """Load and, if that works, sample: anything but ValueError is a bug."""
    fd, path = tempfile.mkstemp(suffix=".csv")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                ref = load_csv(path)
            except ValueError:
                return
            s = ref.sample(np.linspace(-1.0, ref.duration + 1.0, 50))
            assert s.pos.shape == (50, 3) and s.quat.shape == (50, 4)
    finally:
        os.remove(path)


FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(st.binary(max_size=300))
def test_fuzz_random_bytes_only_raise_value_error(data):
    try_load(data)


@FUZZ
@given(
    st.lists(NAMES, min_size=1, max_size=9),
    st.lists(st.lists(st.one_of(TOKENS, NUMBERS), max_size=9), max_size=6),
    st.sampled_from(["\n", "\r\n", "\r"]),
)
def test_fuzz_csv_like_text_only_raises_value_error(header, rows, newline):
    text = newline.join([",".join(header)] + [",".join(r) for r in rows])
    try_load(text.encode("utf-8", "surrogatepass"))


@FUZZ
@given(st.lists(st.tuples(st.floats(1e-3, 10), NUMBERS, NUMBERS, NUMBERS), min_size=2, max_size=8))
def test_fuzz_valid_files_load_and_sample_finite(rows):
    t = np.concatenate([[0.0], np.cumsum([r[0] for r in rows[1:]])])
    text = "t,x,y,z\n" + "".join(
        f"{float(ti)!r},{r[1]},{r[2]},{r[3]}\n" for ti, r in zip(t, rows, strict=True)
    )
    fd, path = tempfile.mkstemp(suffix=".csv")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        s = load_csv(path).sample(np.linspace(0.0, t[-1], 40))
        for arr in (s.pos, s.vel, s.acc, s.quat, s.rates, s.yaw):
            assert np.all(np.isfinite(arr))
    finally:
        os.remove(path)


# --------------------------------------------------------------------------------------------
# A reference below the ground


def _descent_csv(tmp_path, depth: float = 6.75) -> str:
    """A trajectory that descends `depth` m from its start (min-jerk over 4 s, then holds)."""
    t = np.arange(0.0, 6.01, 0.1)
    s = np.clip(t / 4.0, 0.0, 1.0)
    z = -depth * (10 * s**3 - 15 * s**4 + 6 * s**5)
    rows = "\n".join(f"{ti:.2f},0,0,{zi:.6f}" for ti, zi in zip(t, z, strict=True))
    return write(tmp_path, "t,x,y,z\n" + rows + "\n", "descent.csv")


def test_a_reference_below_the_ground_is_refused_with_the_start_height_it_needs(tmp_path):
    """It used to be flown into the ground without a word: 6.75 m down from a 2 m start."""
    import re

    from flightrl.envs import FlightEnv

    path = _descent_csv(tmp_path)
    with pytest.raises(ValueError) as e:
        FlightEnv(manoeuvre=path)  # the quadrotor starts 2 m up; it crashes below 0.1 m
    msg = str(e.value)
    # 6.75 m, and a spline overshoot of a few mm
    assert re.search(r"goes 6\.7[5-9] m below its start: its lowest point \(t = 4\.\d\d s\) is "
                     r"4\.7[5-9] m below the ground when starting 2 m up", msg), msg
    assert "crash height 0.1 m, so it would fly into the ground" in msg
    need = float(re.search(r"--origin-agl (\d+\.\d+)\)$", msg).group(1))
    assert 6.85 <= need <= 6.9
    with pytest.raises(ValueError, match="below its start"):
        FlightEnv(manoeuvre=path, origin_agl=need - 0.01)
    env = FlightEnv(manoeuvre=path, origin_agl=need)  # the lowest point at the crash height
    assert env.config.origin_agl == need
    env.close()


def test_a_drawn_reference_below_the_ground_is_refused_at_reset(tmp_path):
    from flightrl.envs import FlightEnv
    from flightrl.manoeuvres import ReferenceDistribution

    class Source(ReferenceDistribution):
        """Draws the descent; flies as a hover until the first draw."""

        spec, first, then = "test-source", make("hover:duration=6"), load_csv(_descent_csv(tmp_path))
        duration = first.duration

        def sample(self, t):
            return self.first.sample(t)

        def draw(self, rng):
            return self.then

    env = FlightEnv(reference=Source())
    with pytest.raises(ValueError, match=r"descent\.csv goes 6\.75 m below its start"):
        env.reset(seed=0)
    env.close()


def test_fly_and_eval_refuse_it_in_one_line_and_fly_it_from_higher_up(tmp_path, cli,
                                                                        one_error_line):
    path = _descent_csv(tmp_path)
    for argv in (["fly", "--manoeuvre", path, "--out", str(tmp_path / "fly")],
                 ["eval", "--controller", "pid", "--trajectory", path, "--episodes", "1",
                  "--out", str(tmp_path / "eval")]):
        rc, _, err = cli(argv)
        line = one_error_line(err)
        assert rc == 2 and " m below its start" in line and "start at least 6.8" in line
    assert not (tmp_path / "fly").exists() and not (tmp_path / "eval").exists()
    rc, out, err = cli(["fly", "--manoeuvre", path, "--origin-agl", "8", "--out",
                        str(tmp_path / "fly")])
    assert rc == 0, err
    assert "ok" in out  # flown down to 1.25 m above the ground, no crash
