"""The parametric manoeuvre library: kinematic consistency, flatness, semantics and specs."""

from __future__ import annotations

import numpy as np
import pytest

from flightrl.frames import geodesic_angle, quat_conj, quat_mul, quat_to_euler, quat_to_rotmat
from flightrl.manoeuvres import (
    MANOEUVRES,
    Circle,
    Flip,
    PathManoeuvre,
    RandomCurve,
    Reference,
    Step,
    describe,
    flat_attitude,
    make,
)
from flightrl.manoeuvres.flatness import G

NON_DEFAULT = [
    "hover:duration=30",
    "step:dx=0,dz=-1,dyaw=1.5708",
    "step:dx=5,dz=5,at=5,smooth=5,hold=5",
    "circle:speed=4,yaw=tangent",
    "circle:radius=1,speed=1,laps=0.5,yaw=centre,hold=0",
    "circle:yaw=outward,ramp=0.5",
    "figure-eight:amplitude=0.2,period=3",
    "figure-eight:period=5,laps=2",
    "helix:climb=-0.3,yaw=tangent",
    "power-loop:loops=3",
    "barrel-roll:drift=-0.5,loops=2",
    "matty-flip:loops=2,speed=6",
    "flip:n=3",
    "roll:n=2,flip_time=0.3",
    "pirouette:rate=3,turns=2.5",
    "inverted-hover:inverted_time=2,roll_time=0.8",
    "vertical:dz=-3,move=2,pause=0,hold=0.5",
]
SPECS = list(MANOEUVRES) + NON_DEFAULT
H = 1e-4  # finite-difference step, s


def grid(ref: Reference, n: int = 1500) -> np.ndarray:
    """Interior sample times, avoiding a true step's jump."""
    t = np.linspace(H, ref.duration - H, n)
    if isinstance(ref, Step) and ref.smooth == 0.0:
        t = t[np.abs(t - ref.at) > 3 * H]
    return t


def body_rates_from_quat(ref: Reference, t: np.ndarray) -> np.ndarray:
    """omega_body = 2 vec(q^* dq/dt), dq/dt by central difference with aligned signs."""
    q = ref.sample(t).quat
    qp, qm = ref.sample(t + H).quat, ref.sample(t - H).quat
    qp *= np.sign(np.sum(qp * q, axis=-1, keepdims=True))
    qm *= np.sign(np.sum(qm * q, axis=-1, keepdims=True))
    return 2.0 * quat_mul(quat_conj(q), (qp - qm) / (2 * H))[:, 1:]


def integrate(y: np.ndarray, t: np.ndarray) -> float:
    """Trapezoid rule."""
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


@pytest.fixture(scope="module", params=SPECS)
def ref(request) -> Reference:
    return make(request.param)


def test_finite_with_unit_quaternions_everywhere(ref):
    t = np.linspace(-2.0, ref.duration + 2.0, 3001)
    s = ref.sample(t)
    for name in ("pos", "vel", "acc", "quat", "rates", "yaw"):
        arr = getattr(s, name)
        assert arr.shape[0] == len(t) and np.all(np.isfinite(arr)), name
    assert np.allclose(np.linalg.norm(s.quat, axis=-1), 1.0, atol=1e-12)
    assert np.all(np.abs(s.yaw) <= np.pi + 1e-12)
    scalar = ref.sample(0.5 * ref.duration)
    assert scalar.pos.shape == (1, 3) and scalar.quat.shape == (1, 4)


def test_velocity_and_acceleration_match_finite_differences(ref):
    t = grid(ref)
    s, sp, sm = ref.sample(t), ref.sample(t + H), ref.sample(t - H)
    scale_v = 1.0 + np.abs(s.vel).max()
    scale_a = 1.0 + np.abs(s.acc).max()
    np.testing.assert_allclose((sp.pos - sm.pos) / (2 * H), s.vel, atol=1e-5 * scale_v)
    np.testing.assert_allclose((sp.vel - sm.vel) / (2 * H), s.acc, atol=1e-4 * scale_a)


def test_body_rates_match_quaternion_derivative(ref):
    t = grid(ref)
    s = ref.sample(t)
    scale = 1.0 + np.abs(s.rates).max()
    np.testing.assert_allclose(body_rates_from_quat(ref, t), s.rates, atol=1e-4 * scale)


def test_motion_is_continuous(ref):
    """No jumps in velocity or attitude: steps between samples bounded by acc / rates."""
    if isinstance(ref, Step) and ref.smooth == 0.0:
        pytest.skip("a true step jumps on purpose")
    dt = 1e-3
    t = np.arange(0.0, ref.duration, dt)
    s = ref.sample(t)
    dv = np.linalg.norm(np.diff(s.vel, axis=0), axis=-1)
    assert dv.max() <= 1.01 * np.linalg.norm(s.acc, axis=-1).max() * dt + 1e-9
    dq = geodesic_angle(s.quat[1:], s.quat[:-1])
    assert dq.max() <= 1.01 * np.linalg.norm(s.rates, axis=-1).max() * dt + 1e-9


def test_starts_and_ends_at_level_hover(ref):
    ends = np.array([0.0, ref.duration])
    s = ref.sample(ends)
    np.testing.assert_allclose(s.vel, 0.0, atol=1e-9)
    np.testing.assert_allclose(s.acc, 0.0, atol=1e-9)
    np.testing.assert_allclose(s.rates, 0.0, atol=1e-9)
    body_z = quat_to_rotmat(s.quat)[:, :, 2]
    np.testing.assert_allclose(body_z, [[0, 0, 1], [0, 0, 1]], atol=1e-9)
    np.testing.assert_allclose(s.pos[0], 0.0, atol=1e-12)  # relative to the start point
    # Look-ahead outside [0, duration] holds the end points.
    out = ref.sample(np.array([-1.0, ref.duration + 1.0]))
    np.testing.assert_allclose(out.pos, s.pos)
    assert geodesic_angle(out.quat, s.quat).max() < 1e-12
    np.testing.assert_allclose(out.vel, 0.0)


def test_flatness_round_trip(ref):
    """Thrust axis of the quaternion is along acc + g e_z; heading construction honoured."""
    if not isinstance(ref, PathManoeuvre | Step | RandomCurve):
        pytest.skip("attitude given explicitly")
    t = np.linspace(0.0, ref.duration, 2000)
    s = ref.sample(t)
    rot = quat_to_rotmat(s.quat)
    f = s.acc + np.array([0.0, 0.0, G])
    f /= np.linalg.norm(f, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.sum(rot[:, :, 2] * f, axis=-1), 1.0, atol=1e-9)
    yaw = s.yaw
    if getattr(ref, "yaw_convention", "zyx") == "zyx":  # nose in the heading's vertical plane
        yc = np.stack([-np.sin(yaw), np.cos(yaw), 0 * yaw], axis=-1)
        np.testing.assert_allclose(np.sum(rot[:, :, 0] * yc, axis=-1), 0.0, atol=1e-9)
        upright = rot[:, 2, 2] > 0.1
        assert angle_diff(quat_to_euler(s.quat)[upright, 2], yaw[upright]).max() < 1e-9
    else:  # y_b perpendicular to the heading x_c
        xc = np.stack([np.cos(yaw), np.sin(yaw), 0 * yaw], axis=-1)
        np.testing.assert_allclose(np.sum(rot[:, :, 1] * xc, axis=-1), 0.0, atol=1e-9)


def test_spec_round_trip(ref):
    again = make(ref.spec)
    assert again == ref and again.spec == ref.spec and again.name == ref.name
    assert again.duration == ref.duration


# ----------------------------------------------------------------------------- semantics


def cruise(ref: PathManoeuvre, n: int = 400) -> np.ndarray:
    p = ref._profile
    return np.linspace(p.start + p.ramp, p.end - p.ramp, n)


@pytest.mark.parametrize("mode", ["fixed", "tangent", "centre", "outward"])
def test_circle_geometry_and_yaw_modes(mode):
    ref = Circle(radius=2.0, speed=3.0, laps=2.0, yaw=mode)
    s = ref.sample(cruise(ref))
    centre = {"fixed": (0, 2), "tangent": (0, 2), "centre": (2, 0), "outward": (-2, 0)}[mode]
    rel = s.pos[:, :2] - np.array(centre)
    np.testing.assert_allclose(np.linalg.norm(rel, axis=-1), 2.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(s.vel, axis=-1), 3.0, atol=1e-9)
    np.testing.assert_allclose(s.pos[:, 2], 0.0)
    assert np.all(rel[:, 0] * s.vel[:, 1] - rel[:, 1] * s.vel[:, 0] > 0)  # counter-clockwise
    heading = {
        "fixed": np.zeros(len(rel)),
        "tangent": np.arctan2(s.vel[:, 1], s.vel[:, 0]),
        "centre": np.arctan2(-rel[:, 1], -rel[:, 0]),
        "outward": np.arctan2(rel[:, 1], rel[:, 0]),
    }[mode]
    assert angle_diff(s.yaw, heading).max() < 1e-9
    assert angle_diff(quat_to_euler(s.quat)[:, 2], heading).max() < 1e-9
    assert np.abs(ref.sample(0.0).yaw).max() < 1e-12  # every mode starts facing east
    end = ref.sample(ref.duration)
    np.testing.assert_allclose(end.pos, 0.0, atol=1e-9)  # whole laps end at the start


@pytest.mark.parametrize("name", ["nose-in-funnel", "tail-in-funnel"])
def test_funnel_pitch_and_nose_direction(name):
    ref = make(name)
    s = ref.sample(cruise(ref))
    v, r = 5.3, 5.0
    expected = np.arctan(v**2 / (r * G))
    assert np.degrees(expected) == pytest.approx(29.8, abs=0.1)
    rot = quat_to_rotmat(s.quat)
    tilt = np.arccos(rot[:, 2, 2])
    np.testing.assert_allclose(tilt, expected, atol=1e-6)
    centre = np.array([r, 0.0]) if name == "nose-in-funnel" else np.array([-r, 0.0])
    to_centre = centre - s.pos[:, :2]
    to_centre /= np.linalg.norm(to_centre, axis=-1, keepdims=True)
    nose = rot[:, :2, 0] / np.linalg.norm(rot[:, :2, 0], axis=-1, keepdims=True)
    sign = 1.0 if name == "nose-in-funnel" else -1.0
    np.testing.assert_allclose(np.sum(nose * to_centre, axis=-1), sign, atol=1e-9)
    pitch = quat_to_euler(s.quat)[:, 1]  # + is nose down: nose-in leans in nose first
    np.testing.assert_allclose(pitch, sign * expected, atol=1e-6)


def test_figure_eight_is_gerono_from_the_origin():
    ref = make("figure-eight:amplitude=2,period=8,laps=1")
    s = ref.sample(np.linspace(0, ref.duration, 800))
    x, y = s.pos[:, 0] + 2.0, s.pos[:, 1]
    np.testing.assert_allclose(y**2, x**2 * (1 - x**2 / 4.0), atol=1e-9)
    assert s.pos[:, 0].min() == pytest.approx(-4.0, abs=1e-3)
    np.testing.assert_allclose(ref.sample(ref.duration).pos, 0.0, atol=1e-9)


def test_helix_climbs_at_the_cruise_rate():
    ref = make("helix")
    s = ref.sample(cruise(ref))
    np.testing.assert_allclose(s.vel[:, 2], 0.5, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(s.pos[:, :2] - [0, 2], axis=-1), 2.0, atol=1e-9)
    assert ref.sample(ref.duration).pos[0, 2] == pytest.approx(0.5 * 8 * 3)


def test_power_loop_is_a_vertical_circle_inverted_at_the_top():
    ref = make("power-loop")
    t = np.linspace(0, ref.duration, 4000)
    s = ref.sample(t)
    np.testing.assert_allclose(s.pos[:, 1], 0.0)
    np.testing.assert_allclose(np.linalg.norm(s.pos[:, [0, 2]] - [0, 1.5], axis=-1), 1.5)
    np.testing.assert_allclose(np.linalg.norm(ref.sample(cruise(ref)).vel, axis=-1), 4.5)
    top = ref.sample(ref.duration / 2)  # the profile is symmetric: half way is the top
    np.testing.assert_allclose(top.pos, [[0.0, 0.0, 3.0]], atol=1e-12)
    assert s.pos[:, 2].max() == pytest.approx(3.0)
    assert quat_to_rotmat(top.quat)[0, 2, 2] == pytest.approx(-1.0, abs=1e-12)  # upside down
    assert ref.yaw_convention == "zyx"


def test_barrel_roll_drifts_and_matty_flip_yaws():
    barrel = make("barrel-roll")
    np.testing.assert_allclose(barrel.sample(cruise(barrel)).vel[:, 1], 0.5, atol=1e-9)
    matty = make("matty-flip")
    s = matty.sample(np.linspace(0, matty.duration, 4001))
    top = np.argmax(s.pos[:, 2])
    assert angle_diff(s.yaw[top], np.pi) < 1e-2
    total = np.sum(angle_diff(s.yaw[1:], s.yaw[:-1]))
    assert total == pytest.approx(2 * np.pi, rel=1e-6)


@pytest.mark.parametrize(
    "spec,axis", [("flip", 1), ("flip:n=2", 1), ("flip:n=3", 1), ("roll", 0), ("roll:n=2", 0)]
)
def test_flip_and_roll_rotate_2pi_n_in_place(spec, axis):
    ref = make(spec)
    n = ref.n
    assert ref.duration == pytest.approx(2 * ref.hold + 0.5 * n)
    t = np.linspace(0, ref.duration, 20001)
    s = ref.sample(t)
    travelled = np.sum(geodesic_angle(s.quat[1:], s.quat[:-1]))
    assert travelled == pytest.approx(2 * np.pi * n, rel=1e-6)
    assert integrate(s.rates[:, axis], t) == pytest.approx(2 * np.pi * n, rel=1e-6)
    others = [i for i in range(3) if i != axis]
    np.testing.assert_allclose(s.rates[:, others], 0.0)
    np.testing.assert_allclose(s.pos, 0.0)
    np.testing.assert_allclose(s.vel, 0.0)
    mid = ref.sample(ref.duration / 2)  # half way: turned by pi n
    assert quat_to_rotmat(mid.quat[0])[2, 2] == pytest.approx((-1.0) ** n, abs=1e-9)
    # q(t) = q0 * exp(1/2 th e_axis): the rotation is about the body axis.
    np.testing.assert_allclose(s.quat[:, 1:][:, others], 0.0, atol=1e-12)
    assert s.rates[:, axis].max() == pytest.approx(2 * np.pi * n * 1.875 / (0.5 * n))


def test_flip_with_gaps_turns_one_at_a_time_and_hovers_level_between():
    ref = make("flip:n=3,gap=0.4")
    assert ref.duration == pytest.approx(2 * 1.0 + 3 * 0.5 + 2 * 0.4)
    windows = ref.turn_windows()
    np.testing.assert_allclose(windows, [(1.0, 1.5), (1.9, 2.4), (2.8, 3.3)])
    t = np.linspace(0, ref.duration, 30001)
    s = ref.sample(t)
    assert integrate(s.rates[:, 1], t) == pytest.approx(6 * np.pi, rel=1e-6)
    for (_, end), (start, _) in zip(windows[:-1], windows[1:], strict=True):
        between = (t > end + 1e-9) & (t < start - 1e-9)  # level and still between the turns
        np.testing.assert_allclose(s.rates[between], 0.0, atol=1e-12)
        np.testing.assert_allclose(np.abs(s.quat[between, 0]), 1.0, atol=1e-9)
    # Each turn is its own min-jerk move: its peak rate is that of a single 0.5 s flip.
    assert s.rates[:, 1].max() == pytest.approx(2 * np.pi * 1.875 / 0.5, rel=1e-4)
    np.testing.assert_allclose(s.pos, 0.0)
    # gap = 0 is the turns as one move, as before the parameter existed.
    assert make("flip:n=3,gap=0").turn_windows() == [(1.0, 2.5)]
    assert [label for _, label in ref.phases()].count("flip: upside down") == 3


def test_positive_flip_is_nose_down():
    s = Flip().sample(1.1)  # early in the flip
    assert quat_to_euler(s.quat)[0, 1] > 0  # pitch + is nose down (FLU, about +y)
    assert quat_to_rotmat(s.quat)[0, 2, 0] < 0  # nose points below the horizon


def test_pirouette_and_inverted_hover():
    p = make("pirouette:rate=2,turns=2")
    t = np.linspace(0, p.duration, 20001)
    s = p.sample(t)
    assert integrate(s.rates[:, 2], t) == pytest.approx(4 * np.pi, rel=1e-6)
    assert s.rates[:, 2].max() == pytest.approx(2.0)
    np.testing.assert_allclose(s.pos, 0.0)
    inv = make("inverted-hover:inverted_time=3")
    mid = inv.sample(np.linspace(inv.hold + inv.roll_time, inv.duration - inv.hold - inv.roll_time))
    np.testing.assert_allclose(quat_to_rotmat(mid.quat)[:, 2, 2], -1.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(quat_to_euler(mid.quat)[:, 0]), np.pi, atol=1e-9)
    np.testing.assert_allclose(mid.rates, 0.0)


def test_step_jumps_and_smooth_step_moves():
    step = make("step:dx=1,dz=-1,dyaw=1.5708,at=2,hold=3")
    assert step.duration == 5.0
    before, after = step.sample(np.array([2.0 - 1e-9])), step.sample(np.array([2.0, 4.0]))
    np.testing.assert_allclose(before.pos, 0.0)
    np.testing.assert_allclose(after.pos, [[1, 0, -1], [1, 0, -1]])
    np.testing.assert_allclose(after.yaw, 1.5708)
    np.testing.assert_allclose(after.vel, 0.0)
    smooth = make("step:dx=5,dz=5,at=5,smooth=5,hold=5")  # hover-translate-hover
    s = smooth.sample(np.linspace(0, 15, 1501))
    assert np.all(np.diff(s.pos[:, 0]) >= 0) and s.pos[-1, 0] == pytest.approx(5.0)
    np.testing.assert_allclose(smooth.sample(np.array([5.0, 10.0])).rates, 0.0, atol=1e-12)


def test_hover_is_identity_at_origin():
    s = make("hover:duration=3").sample(np.linspace(0, 3, 10))
    np.testing.assert_allclose(s.pos, 0.0)
    np.testing.assert_allclose(s.quat, [[1, 0, 0, 0]] * 10)


# ----------------------------------------------------------------------------- specs


def test_make_parses_good_specs():
    ref = make("figure-eight:amplitude=2,period=8")
    assert ref.name == "figure-eight" and ref.amplitude == 2.0 and ref.period == 8.0
    assert make(" Figure_Eight : amplitude = 0.2 , period=3 ").amplitude == 0.2
    assert make("circle:yaw=Tangent").yaw == "tangent"
    assert make("flip:n=2.0").n == 2 and isinstance(make("flip:n=2").n, int)
    assert make("hover") == make("hover:duration=10")
    assert make(ref) is ref
    assert make("circle:radius=3").spec == "circle:radius=3,speed=2,laps=3,yaw=fixed,ramp=2,hold=1"


def test_unknown_name_lists_all_names():
    with pytest.raises(ValueError) as err:
        make("figure-nine:amplitude=2")
    message = str(err.value)
    assert "figure-nine" in message and "did you mean 'figure-eight'" in message
    for name in MANOEUVRES:
        assert name in message


def test_unknown_parameter_lists_parameters_with_defaults():
    with pytest.raises(ValueError) as err:
        make("circle:radiuss=2")
    message = str(err.value)
    assert "radiuss" in message
    for part in ("radius=2 m", "speed=2 m/s", "laps=3", "yaw=fixed", "ramp=2 s", "hold=1 s"):
        assert part in message


@pytest.mark.parametrize(
    "spec,words",
    [
        ("circle:radius=-1", ["radius", "-1", "> 0"]),
        ("circle:radius=0", ["radius", "> 0"]),
        ("circle:radius=abc", ["radius", "abc", "not a number"]),
        ("circle:speed=nan", ["speed", "not finite"]),
        ("circle:laps=inf", ["laps", "not finite"]),
        ("flip:n=1.5", ["n", "not an integer"]),
        ("flip:n=0", ["n", ">= 1"]),
        ("circle:yaw=sideways", ["sideways", "fixed, tangent, centre, outward"]),
        ("circle:radius", ["radius", "key=value"]),
        ("circle:radius=", ["key=value"]),
        ("circle:radius=1,radius=2", ["radius", "twice"]),
        ("step:hold=0", ["hold", "> 0"]),
    ],
)
def test_bad_values_give_clear_errors(spec, words):
    with pytest.raises(ValueError) as err:
        make(spec)
    for word in words:
        assert word in str(err.value), (spec, str(err.value))


def test_direct_construction_validates_and_csv_spec_needs_a_file(tmp_path):
    with pytest.raises(ValueError, match="radius"):
        Circle(radius=-2.0)
    with pytest.raises(FileNotFoundError, match="nope.csv"):
        make(str(tmp_path / "nope.csv"))
    with pytest.raises(ValueError, match="zyx, zxy"):
        flat_attitude(np.zeros((1, 3)), np.zeros((1, 3)), [0.0], [0.0], convention="xyz")


def test_describe_lists_every_manoeuvre_and_parameter():
    text = describe()
    for name, cls in MANOEUVRES.items():
        assert f"\n{name} " in text
        assert cls.summary() in text
        for key in cls.params():
            assert f"    {key} " in text
    assert "m/s" in text and "rad" in text and ".csv" in text
