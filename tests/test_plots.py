"""flightrl plot (flight logs, flights/eval/run directories) and rgb_array video frames, on real
JSBSim flights, a real `flightrl eval` output and a short real training run."""

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")
pytest.importorskip("imageio")

from PIL import Image  # noqa: E402  (matplotlib depends on Pillow)

from flightrl.cli import main  # noqa: E402
from flightrl.control.registry import make_controller  # noqa: E402
from flightrl.envs.flight_env import FlightEnv  # noqa: E402
from flightrl.viz import plots  # noqa: E402
from flightrl.viz.video import FrameRenderer, VideoWriter, read_video  # noqa: E402

TRAIN = """
[train]
steps = 1000
envs = 1
eval_every = 500
eval_episodes = 1
checkpoint_every = 500
log_every = 250
logdir = "{logdir}"

[env]
manoeuvre = "hover:duration=1"

[agent]
hidden = [16, 16]
learning_starts = 400
batch_size = 32
"""


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A flown PID flight log, a PID eval, a short training run and an eval of its policy."""
    d = tmp_path_factory.mktemp("plots")
    assert main(["fly", "--manoeuvre", "step:dx=1,at=0.5,hold=1", "--out", str(d / "fly")]) == 0
    assert main(["eval", "--controller", "pid", "--manoeuvre", "hover:duration=1",
                 "--episodes", "2", "--out", str(d / "ev_pid")]) == 0
    cfg = d / "train.toml"
    cfg.write_text(TRAIN.format(logdir=d / "logs"))
    assert main(["train", "--config", str(cfg), "--run", "t", "--no-progress"]) == 0
    run = d / "logs" / "t"
    assert main(["eval", "--policy", str(run / "policy.pt"), "--manoeuvre", "hover:duration=1",
                 "--episodes", "2", "--out", str(d / "ev_pol")]) == 0
    (flight,) = sorted((d / "fly" / "flights").glob("*.npz"))
    return {"dir": d, "flight": flight, "ev_pid": d / "ev_pid", "ev_pol": d / "ev_pol",
            "run": run}


def _png(path: Path, size: tuple[int, int]) -> None:
    assert path.is_file() and path.stat().st_size > 10_000, path
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size == size
        px = np.asarray(im.convert("RGB"))
    assert px.std() > 5  # not a blank image


def _printed(capsys) -> list[Path]:
    return [Path(line) for line in capsys.readouterr().out.splitlines() if line.endswith((".png", ".md"))]


def test_flight_log_gives_one_png(made, tmp_path, capsys):
    assert main(["plot", str(made["flight"]), "--out", str(tmp_path)]) == 0
    (png,) = _printed(capsys)
    assert png == tmp_path / (made["flight"].stem + ".png")
    _png(png, (1100, 1900))


def test_flights_directory_gives_one_png_per_log_up_to_the_limit(made, tmp_path, capsys):
    flights = made["ev_pid"] / "flights"
    assert len(list(flights.glob("*.npz"))) == 2
    assert main(["plot", str(flights), "--out", str(tmp_path), "--limit", "1"]) == 0
    out = capsys.readouterr().out
    assert "first 1 of 2 flight logs" in out
    pngs = sorted(tmp_path.glob("*.png"))
    assert [p.name for p in pngs] == ["hover_seed0.png"]
    _png(pngs[0], (1100, 1900))


def test_eval_directory_gives_a_report_and_compares_two_agents(made, tmp_path, capsys):
    assert main(["plot", str(made["ev_pid"]), "--compare", str(made["ev_pol"]),
                 "--out", str(tmp_path)]) == 0
    printed = _printed(capsys)
    assert printed == [tmp_path / "hover.png", tmp_path / "report.md"]
    _png(tmp_path / "hover.png", (1100, 700))
    report = (tmp_path / "report.md").read_text()
    assert "| id | agent |" in report and "![hover](hover.png)" in report
    rows = [r for r in report.splitlines() if r.startswith("| hover |")]
    assert len(rows) == 2 and "pid" in rows[0] and "policy.pt" in rows[1]


def test_eval_directory_default_out_is_its_plots_folder(made, capsys):
    assert main(["plot", str(made["ev_pid"])]) == 0
    assert (made["ev_pid"] / "plots" / "report.md").is_file()
    _png(made["ev_pid"] / "plots" / "hover.png", (1100, 700))


def test_run_directory_gives_learning_curves(made, tmp_path, capsys):
    assert main(["plot", str(made["run"]), "--out", str(tmp_path)]) == 0
    (png,) = _printed(capsys)
    assert png.name == "learning_curves.png"
    rows = plots.read_metrics(made["run"] / "metrics.jsonl")
    assert all(r["wall_s"] >= 0 for r in rows if "time" in r)
    with Image.open(png) as im:
        assert im.size[0] == 1500 and im.size[1] > 1000


@pytest.mark.parametrize("case", ["not-a-plot-path", "compare-non-eval", "no-matplotlib"])
def test_bad_input_exits_2_with_one_line(made, tmp_path, capsys, monkeypatch, case):
    args = ["plot", str(tmp_path)]
    if case == "compare-non-eval":
        args = ["plot", str(made["ev_pid"]), "--compare", str(made["run"])]
    if case == "no-matplotlib":
        monkeypatch.setitem(sys.modules, "matplotlib", None)  # import raises ImportError
        args = ["plot", str(made["flight"]), "--out", str(tmp_path)]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("flightrl: error: ")
    if case == "no-matplotlib":
        assert "flightrl[plot]" in err[0]


def test_euler_angles_are_hidden_when_tilted_and_yaw_unwraps():
    from flightrl import frames

    yaw = np.linspace(0.0, 4 * np.pi, 50)
    q = frames.quat_from_euler(np.zeros(50), np.zeros(50), yaw)
    e = plots.euler_deg(q)
    assert np.allclose(e[:, 2], np.degrees(yaw), atol=1e-6)  # no jumps at +-180
    q[10:20] = frames.quat_from_euler(np.full(10, 2.0), np.zeros(10), yaw[10:20])  # 115 deg roll
    e = plots.euler_deg(q)
    assert np.isnan(e[10:20]).all() and np.isfinite(e[:10]).all() and np.isfinite(e[20:]).all()


def test_rgb_array_frames_follow_the_vehicle():
    env = FlightEnv(manoeuvre="step:dx=1,at=0.1,hold=1", render_mode="rgb_array", episode_s=1.5,
                    render_kwargs={"width": 320, "height": 240})
    assert "rgb_array" in env.metadata["render_modes"] and env._frames is None
    ctl = make_controller("pid", env)
    obs, _ = env.reset(seed=0)
    assert env._frames is None  # nothing made until the first render()
    frames_, xs = [], []
    for _ in range(40):
        obs, _, term, trunc, _ = env.step(ctl(obs))
        frames_.append(env.render())
        xs.append(env.state.pos[0])
    env.close()
    assert xs[-1] - xs[0] > 0.2  # the vehicle moved east
    f0, f1 = frames_[0], frames_[-1]
    assert f0.shape == (240, 320, 3) and f0.dtype == np.uint8
    assert np.abs(f1.astype(int) - f0).sum() > 1000
    off = FlightEnv(manoeuvre="hover:duration=1")
    assert off.render() is None


def test_frame_renderer_default_size_and_trail_restarts():
    r = FrameRenderer()
    ref = np.stack([np.linspace(0, 2, 50), np.zeros(50), np.zeros(50)], axis=1)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    a = r.frame(ref[0], q, ref_path=ref, ref_pos=ref[0], t=0.0)
    b = r.frame(ref[25], q, ref_path=ref, ref_pos=ref[25], t=0.5)
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8 and not np.array_equal(a, b)
    assert r._n_trail == 2
    r.frame(ref[0], q, ref_path=ref, t=0.0)  # time went back: a new episode
    assert r._n_trail == 1


def test_record_video_and_own_writer_write_readable_videos(tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = FlightEnv(manoeuvre="hover:duration=1", render_mode="rgb_array", episode_s=0.4,
                    render_kwargs={"width": 160, "height": 120})
    ctl = make_controller("pid", env)
    env = RecordVideo(env, str(tmp_path / "rv"), episode_trigger=lambda i: True,
                      name_prefix="hover")
    obs, _ = env.reset(seed=0)
    done, frames_ = False, []
    while not done:
        obs, _, term, trunc, _ = env.step(ctl(obs))
        frames_.append(env.unwrapped.render())
        done = term or trunc
    env.close()
    (mp4,) = (tmp_path / "rv").glob("*.mp4")
    assert read_video(mp4).shape[0] > 1
    for suffix in (".mp4", ".gif"):
        with VideoWriter(tmp_path / f"own{suffix}", fps=25) as w:
            for f in frames_:
                w.append(f)
        video = read_video(tmp_path / f"own{suffix}")
        assert video.shape[0] > 1 and video.shape[1:] == (120, 160, 3)


def test_video_of_a_flight_log(made, tmp_path):
    from flightrl.viz.video import video_of_log

    path = video_of_log(made["flight"], tmp_path / "fly.gif", every=25, width=160, height=120)
    video = read_video(path)
    assert video.shape[0] > 1 and video.shape[1:] == (120, 160, 3)
    assert not np.array_equal(video[0], video[-1])


def test_fly_video_and_eval_plot_hint(tmp_path, capsys):
    video = tmp_path / "hover.gif"
    assert main(["fly", "--manoeuvre", "hover:duration=0.5", "--out", str(tmp_path / "fly"),
                 "--video", str(video)]) == 0
    assert f"video: {video}" in capsys.readouterr().out
    assert read_video(video).shape[0] > 1
    assert main(["fly", "--out", str(tmp_path / "fly"), "--video", str(tmp_path / "x.avi")]) == 2
    assert "must be .mp4 or .gif" in capsys.readouterr().err
    out = tmp_path / "ev"
    assert main(["eval", "--controller", "pid", "--manoeuvre", "hover:duration=0.5",
                 "--episodes", "1", "--out", str(out)]) == 0
    assert f"flightrl plot {out}" in capsys.readouterr().out
