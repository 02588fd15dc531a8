"""Rerun recordings from flight logs. No viewer is ever spawned; servers live on loopback."""

from __future__ import annotations

import os
import socket
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from flightrl.flightlog import EpisodeRecorder, FlightLog
from flightrl.frames import quat_from_euler
from flightrl.viz.rerun import (
    ARROW_S,
    CRASH,
    END,
    TRAIL_PIECE,
    RerunSink,
    read_rrd_column,
    read_rrd_info,
    read_rrd_rows,
    read_rrd_summary,
    recording_id,
    series_names,
    vehicle_geometry,
)

F32 = dict(rtol=1e-6, atol=1e-5)


def synthetic_log(n: int = 300, aircraft: str = "quadrotor", extras: bool = True) -> FlightLog:
    """A 2 m circle at 5 m height, yaw along the tangent; the reference leads a little."""
    t = np.arange(n) * 0.01
    a = 0.5 * t
    ref_pos = np.column_stack([2 * np.cos(a), 2 * np.sin(a), np.full(n, 5.0)])
    pos = ref_pos + 0.05 * np.column_stack([np.sin(3 * t), np.cos(2 * t), np.sin(t)])
    vel = np.gradient(pos, t, axis=0)
    quat = quat_from_euler(0.1 * np.sin(t), 0.05 * np.cos(t), a + np.pi / 2)
    ref_quat = quat_from_euler(np.zeros(n), np.zeros(n), a + np.pi / 2)
    rng = np.random.default_rng(1)
    return FlightLog(
        t=t, pos=pos, vel=vel, quat=quat, rates=rng.normal(0, 0.1, (n, 3)),
        action=rng.random((n, 4)), reward=rng.random(n),
        ref_pos=ref_pos, ref_vel=np.gradient(ref_pos, t, axis=0), ref_quat=ref_quat,
        ref_rates=np.zeros((n, 3)),
        reward_terms={"pos": -rng.random(n), "att": -rng.random(n)},
        lookahead=ref_pos[:, None, :] + np.arange(3)[None, :, None] * 0.1,
        rotor_rpm=rng.random((n, 4)) * 6000, wind=rng.normal(0, 1, (n, 3)),
        extras={"q_value": rng.normal(size=n), "td_error": rng.normal(size=n)} if extras else {},
        aircraft=aircraft, manoeuvre={"name": "circle", "radius_m": 2.0,
                                      "phases": [{"t": 1.0, "name": "cruise"}]},
        seed=3, wind_spec={"kind": "dryden"}, sim_rate_hz=100.0, agent_rate_hz=100.0,
        controller="pid", episode_return=12.5, terminated=True, reason="crash", success=False,
        action_names=["m1", "m2", "m3", "m4"],
        events=[{"t": 0.5, "kind": "gust", "message": "gust 4 m/s from the north"}],
    )


TEMPORAL = {  # one row per step
    "/world/vehicle", "/world/reference", "/world/velocity", "/world/wind", "/world/lookahead",
    "/world/path/flown/head", "/plots/pos_error", "/plots/speed", "/plots/attitude",
    "/plots/euler", "/plots/rates", "/plots/action", "/plots/reward/total",
    "/plots/reward/terms", "/plots/rotor_rpm", "/plots/wind", "/plots/training/q_value",
    "/plots/training/td_error",
}
STATIC = {
    "/world", "/world/vehicle/arms", "/world/vehicle/rotors", "/world/vehicle/nose",
    "/world/reference/marker", "/world/reference/axes", "/world/path/reference", "/legend",
}
TIMED = {"/world/termination": 1, "/world/path/flown/done": 5}  # rows at given steps


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def test_save_writes_readable_recording(tmp_path):
    log = synthetic_log()
    with RerunSink("save", directory=tmp_path) as sink:
        path = sink.log_episode(log, "quad circle/ep 0")
    assert path == tmp_path / "quad_circle_ep_0.rrd"
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temp files left

    summary = read_rrd_summary(path)
    assert set(summary) == TEMPORAL | STATIC | set(TIMED) | {"/events"}
    assert {k: v for k, v in summary.items() if k in TEMPORAL} == {k: 300 for k in TEMPORAL}
    assert all(summary[k] == 0 for k in STATIC)
    assert {k: summary[k] for k in TIMED} == TIMED
    assert summary["/events"] == 4  # start, gust, phase, crash

    info = read_rrd_info(path)
    assert info["has_blueprint"]
    assert ("3D", "/world") in info["views"] and ("TextLog", "/events") in info["views"]
    assert {("TimeSeries", p) for p in ("/plots/pos_error", "/plots/action", "/plots/training",
                                        "/plots/attitude", "/plots/euler")} <= set(info["views"])
    assert info["recording_ids"] == [recording_id("quad circle/ep 0")]
    props = info["properties"]
    assert props["recording"]["name"] == "quad circle/ep 0"
    assert props["episode"]["aircraft"] == "quadrotor" and props["episode"]["seed"] == 3
    assert props["result"]["episode_return"] == 12.5 and props["result"]["success"] is False

    np.testing.assert_allclose(read_rrd_column(path, "/world/vehicle", "Transform3D:translation"),
                               log.pos, **F32)
    np.testing.assert_allclose(read_rrd_column(path, "/world/vehicle", "Transform3D:quaternion"),
                               log.quat[:, [1, 2, 3, 0]], **F32)  # stored xyzw
    np.testing.assert_allclose(read_rrd_column(path, "/plots/action", "Scalars:scalars"),
                               log.action, **F32)
    np.testing.assert_allclose(read_rrd_column(path, "/world/lookahead", "Points3D:positions"),
                               log.lookahead, **F32)
    err = read_rrd_column(path, "/plots/pos_error", "Scalars:scalars")
    np.testing.assert_allclose(err[:, 0], np.linalg.norm(log.pos - log.ref_pos, axis=1), **F32)
    np.testing.assert_allclose(read_rrd_column(path, "/world/velocity", "Arrows3D:vectors"),
                               ARROW_S * log.vel, **F32)  # the distance flown in ARROW_S


def test_helicopter_geometry_and_no_extras(tmp_path):
    log = synthetic_log(50, aircraft="ah1s", extras=False)
    log.vehicle = {"main_rotor_radius_m": 6.7}
    with RerunSink("save", directory=tmp_path) as sink:
        path = sink.log_episode(log, "heli")
    summary = read_rrd_summary(path)
    assert {"/world/vehicle/main_rotor", "/world/vehicle/tail_boom",
            "/world/vehicle/tail_rotor"} <= set(summary)
    assert "/world/vehicle/arms" not in summary
    assert not any(k.startswith("/plots/training") for k in summary)


def test_vehicle_geometry_params():
    # The aircraft registry spells sizes without the _m suffix.
    (_, arms), (_, rotors), _ = vehicle_geometry("quadrotor", {"kind": "quadrotor",
                                                                "arm_length": 0.3})
    ends = np.array([strip[1] for strip in arms.strips.as_arrow_array().to_pylist()], float)
    np.testing.assert_allclose(np.linalg.norm(ends, axis=1), 0.3, rtol=1e-6)
    np.testing.assert_allclose(np.abs(ends[:, :2]), 0.3 / np.sqrt(2), rtol=1e-6)  # X layout
    heli = dict(vehicle_geometry("custom", {"kind": "helicopter"}))
    assert {"/world/vehicle/main_rotor", "/world/vehicle/tail_rotor"} <= set(heli)


def test_chunks_then_episode_send_each_step_once(tmp_path):
    full = synthetic_log(230)
    rec = EpisodeRecorder()
    with RerunSink("save", directory=tmp_path, chunk_steps=100) as sink:
        for i in range(full.n_steps):
            rec.append(t=full.t[i], pos=full.pos[i], vel=full.vel[i], quat=full.quat[i],
                       rates=full.rates[i], action=full.action[i], reward=full.reward[i],
                       ref_pos=full.ref_pos[i], ref_vel=full.ref_vel[i],
                       ref_quat=full.ref_quat[i], ref_rates=full.ref_rates[i])
            if len(rec) % sink.chunk_steps == 0:
                assert sink.log_chunk(rec.view(aircraft="quadrotor"), "live") == len(rec)
        log = rec.finish(aircraft="quadrotor", reason="time limit", truncated=True)
        path = sink.log_episode(log, "live")
    summary = read_rrd_summary(path)
    assert summary["/world/vehicle"] == 230 and summary["/plots/action"] == 230
    assert summary["/world/path/flown/head"] == 230  # the trail, sent chunk by chunk
    assert [r["step"] for r in read_rrd_rows(path, "/world/path/flown/done")] == [50, 100, 150, 200]
    np.testing.assert_allclose(read_rrd_column(path, "/world/vehicle", "Transform3D:translation"),
                               full.pos, **F32)


def test_rerun_off_env_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("RERUN", "off")
    out = tmp_path / "rrd"
    sink = RerunSink("save", directory=out)
    assert not sink.enabled
    assert sink.log_episode(synthetic_log(20), "ep") is None
    assert sink.log_chunk(synthetic_log(20), "ep") == 0
    sink.close()
    assert not out.exists()


def test_off_mode_and_bad_config(tmp_path):
    assert RerunSink().log_episode(synthetic_log(5), "x") is None
    with pytest.raises(ValueError, match="unknown Rerun mode"):
        RerunSink("spawn")
    with pytest.raises(ValueError, match="needs a directory"):
        RerunSink("save")
    with pytest.raises(ValueError, match="bad Rerun gRPC URL"):
        RerunSink("connect", url="http://localhost:9876")
    assert RerunSink.from_spec(f"save:{tmp_path}").directory == tmp_path
    assert RerunSink.from_spec("connect:rerun+http://127.0.0.1:1/proxy").mode == "connect"


def test_serve_then_connect_and_shut_down():
    log = synthetic_log(120)
    sink = RerunSink("serve", grpc_port=0, memory_limit="64MiB")
    try:
        port = int(sink.url.rsplit(":", 1)[1].split("/")[0])
        assert sink.url == f"rerun+http://127.0.0.1:{port}/proxy" and port_open(port)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # nothing may warn while the server is up
            sink.log_chunk(log, "live ep")
            sink.log_episode(log, "live ep")
            # A second client (what a viewer or another process does) and a connect-mode sink.
            other = rr.RecordingStream("flightrl", recording_id="other", send_properties=False)
            other.connect_grpc(sink.url)
            other.log("/hello", rr.TextLog("hi"))
            other.flush(timeout_sec=5)
            other.disconnect()
            with RerunSink("connect", url=sink.url) as client:
                client.log_episode(log, "via connect")
        sink.flush()
    finally:
        sink.close()
    deadline = time.monotonic() + 5
    while port_open(port) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not port_open(port)


def test_serve_refuses_busy_port():
    with socket.socket() as s:
        s.bind(("0.0.0.0", 0))
        s.listen()
        with pytest.raises(OSError, match="already in use"):
            RerunSink("serve", grpc_port=s.getsockname()[1])


def _listening_addresses(port: int) -> set[str]:
    """IPv4 addresses with a socket listening on `port` (from /proc/net/tcp)."""
    out = set()
    with open("/proc/net/tcp") as f:
        for line in f.readlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            host, p = local.split(":")
            if state == "0A" and int(p, 16) == port:
                out.add(socket.inet_ntoa(bytes.fromhex(host)[::-1]))
    return out


@pytest.mark.skipif(not os.path.exists("/proc/net/tcp"), reason="reads /proc/net/tcp")
def test_serve_listens_on_localhost_unless_bound_elsewhere():
    """The gRPC server used to listen on 0.0.0.0 (every interface, no authentication)."""
    for bind, expected in ((None, {"127.0.0.1"}), ("0.0.0.0", {"0.0.0.0"})):
        sink = RerunSink("serve", grpc_port=0, **({"bind": bind} if bind else {}))
        try:
            port = sink._addr[1]
            assert _listening_addresses(port) == expected
            assert sink.url == f"rerun+http://127.0.0.1:{port}/proxy"
        finally:
            sink.close()


@pytest.mark.parametrize("port", [99999, -1, 65536])
def test_serve_refuses_a_port_out_of_range(port):
    with pytest.raises(ValueError, match=r"port must be 0\.\.65535"):
        RerunSink("serve", grpc_port=port)


def test_connect_to_dead_viewer_warns_once_and_keeps_going():
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    sink = RerunSink("connect", url=url)
    t0 = time.monotonic()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for i in range(3):
            log = synthetic_log(30)
            sink.log_chunk(log, f"ep{i}")
            assert sink.log_episode(log, f"ep{i}") is None
        sink.close()
    assert time.monotonic() - t0 < 3.0
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(messages) == 1 and "not reachable" in messages[0] and url in messages[0]


def test_reader_rejects_non_rrd(tmp_path):
    bad = tmp_path / "log.npz"
    bad.write_bytes(b"PK\x03\x04 definitely not rerun")
    with pytest.raises(ValueError, match=rf"{bad}: not a valid Rerun .rrd"):
        read_rrd_summary(bad)
    with pytest.raises(FileNotFoundError, match="missing.rrd"):
        read_rrd_summary(tmp_path / "missing.rrd")
    with RerunSink("save", directory=tmp_path) as sink:
        good = sink.log_episode(synthetic_log(40), "ep")
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match=rf"{cut}: not a valid Rerun .rrd"):
        read_rrd_summary(cut)


# --------------------------------------------------------------------------------------------
# What a recording shows: attitude, layout, scene over time, events, files


def _rgba(rgb) -> int:
    """A Rerun colour as stored: packed 0xRRGGBBAA."""
    r, g, b = rgb
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


def flip_log(n: int = 200) -> FlightLog:
    """A 1 s forward flip (steps 50-150) of a vehicle that lags the reference by 5 steps,
    ended by the time limit."""
    t = np.arange(n) * 0.01
    s = np.clip((t - 0.5) / 1.0, 0.0, 1.0)
    theta = 2 * np.pi * (10 * s**3 - 15 * s**4 + 6 * s**5)
    lag = np.concatenate([np.zeros(5), theta[:-5]])
    ref_quat = np.column_stack([np.cos(theta / 2), 0 * t, np.sin(theta / 2), 0 * t])
    quat = np.column_stack([np.cos(lag / 2), 0 * t, np.sin(lag / 2), 0 * t])
    pos = np.column_stack([0 * t, 0 * t, -0.5 * s])
    z3 = np.zeros((n, 3))
    return FlightLog(
        t=t, pos=pos, vel=np.gradient(pos, t, axis=0), quat=quat, rates=z3, action=np.zeros((n, 4)),
        reward=np.ones(n), ref_pos=z3, ref_vel=z3, ref_quat=ref_quat, ref_rates=z3,
        aircraft="quadrotor", manoeuvre="flip:n=1,flip_time=1,hold=0.5", truncated=True,
        reason="", action_names=["m1", "m2", "m3", "m4"])


def _save(tmp_path, log: FlightLog, name: str = "ep"):
    with RerunSink("save", directory=tmp_path) as sink:
        return sink.log_episode(log, name)


def test_blueprint_names_its_views_and_starts_with_the_time_panel_collapsed(tmp_path):
    """Fewer, taller plots in four rows (tabs for the less used), the reward total apart from
    its terms, a colour legend, every series named, the panels collapsed."""
    log = synthetic_log()
    info = read_rrd_info(_save(tmp_path, log))
    names = info["view_names"]
    assert names["scene (ENU)"] == ("3D", "/world")
    assert names["attitude error and tilt (deg)"] == ("TimeSeries", "/plots/attitude")
    assert names["roll, pitch, yaw (deg)"] == ("TimeSeries", "/plots/euler")  # a tracking task
    assert names["body rates (deg/s)"] == ("TimeSeries", "/plots/rates")
    assert names["reward"] == ("TimeSeries", "/plots/reward/total")
    assert names["reward terms"] == ("TimeSeries", "/plots/reward/terms")
    assert names["colours"] == ("TextDocument", "/legend")
    assert names["events"] == ("TextLog", "/events")
    assert info["panels"] == {"blueprint_panel": "collapsed", "selection_panel": "collapsed",
                              "time_panel": "collapsed"}
    path = tmp_path / "ep.rrd"
    for entity, series in series_names(log).items():  # one name per stored series
        (style,) = read_rrd_rows(path, entity, static=True)
        stored = style["SeriesLines:names"]
        assert (stored if isinstance(stored, list) else [stored]) == series
        assert len(set(series)) == len(series) and all(series)
        width = read_rrd_column(path, entity, "Scalars:scalars").reshape(log.n_steps, -1).shape[1]
        assert width == len(series), entity
    assert series_names(log)["/plots/pos_error"] == ["|e| m", "e_x m", "e_y m", "e_z m"]
    assert len(series_names(log)["/plots/rates"]) == 6
    (legend,) = read_rrd_rows(path, "/legend", static=True)
    assert "blue" in legend["TextDocument:text"] and "orange" in legend["TextDocument:text"]


def test_a_flip_plots_attitude_error_and_tilt_and_no_euler_angles(tmp_path):
    """In a flip the Euler angles jump by 180-360 deg (it looked like a yaw turn); the main
    attitude view is the geodesic error and the tilt of body z from the vertical."""
    from flightrl.frames import geodesic_angle

    log = flip_log()
    path = _save(tmp_path, log)
    assert "/plots/euler" not in read_rrd_summary(path)
    assert "roll, pitch, yaw (deg)" not in read_rrd_info(path)["view_names"]
    att = read_rrd_column(path, "/plots/attitude", "Scalars:scalars")  # error, tilt, ref tilt
    np.testing.assert_allclose(att[:, 0], np.degrees(geodesic_angle(log.quat, log.ref_quat)),
                               atol=2e-3)
    assert att[:, 2].max() == pytest.approx(180.0, abs=0.5)  # upside down mid-flip
    assert att[0, 1] == pytest.approx(0.0, abs=1e-3) and att[-1, 2] == pytest.approx(0.0, abs=1e-2)
    assert att[:, 0].max() < 60.0  # 5 steps behind: a small error, never a 360 deg jump


def test_the_trail_grows_with_time_and_the_end_marker_shows_from_the_end(tmp_path):
    log = synthetic_log(230)
    log.terminated, log.truncated, log.reason, log.success = False, True, "", True
    path = _save(tmp_path, log)
    head = read_rrd_rows(path, "/world/path/flown/head")
    done = read_rrd_rows(path, "/world/path/flown/done")
    assert [r["step"] for r in head] == list(range(230))
    assert [r["step"] for r in done] == list(range(TRAIL_PIECE, 230, TRAIL_PIECE))
    for i in (0, 1, TRAIL_PIECE - 1, TRAIL_PIECE, TRAIL_PIECE + 1, 137, 229):
        before = [r for r in done if r["step"] <= i]  # latest-at step i
        trail = np.asarray(head[i]["LineStrips3D:strips"])
        if before:
            trail = np.concatenate([np.asarray(before[-1]["LineStrips3D:strips"]), trail[1:]])
        np.testing.assert_allclose(trail, log.pos[: i + 1], **F32)  # the path flown until i
        assert head[i]["sim_time"] == pytest.approx(log.t[i])
    (end,) = read_rrd_rows(path, "/world/termination")  # temporal: nothing before the end
    assert end["step"] == 229 and end["sim_time"] == pytest.approx(log.t[-1])
    assert end["Points3D:labels"] == "time limit" and end["Points3D:colors"] == _rgba(END)
    np.testing.assert_allclose(end["Points3D:positions"], log.pos[-1], **F32)
    texts = [r["TextLog:text"] for r in read_rrd_rows(path, "/events")]
    assert texts[-1].startswith("end: time limit (success")


def test_a_crash_is_marked_and_logged_with_its_reason(tmp_path):
    log = synthetic_log(120)
    log.reason = "ground contact"
    path = _save(tmp_path, log)
    (end,) = read_rrd_rows(path, "/world/termination")
    assert end["step"] == 119 and end["Points3D:labels"] == "ground contact"
    assert end["Points3D:colors"] == _rgba(CRASH)
    last = read_rrd_rows(path, "/events")[-1]
    assert last["TextLog:level"] == "ERROR" and last["step"] == 119
    assert last["TextLog:text"].startswith("crash: ground contact at t = 1.19 s")


def test_events_hold_the_manoeuvre_phases_and_what_log_event_adds(tmp_path):
    """A flip's start, upside-down moment and end come from its parameters; `log_event` adds
    lines to an open episode or to the run's own event log (events.rrd)."""
    from flightrl.envs import FlightEnv
    from flightrl.envs.recording import env_meta

    env = FlightEnv(manoeuvre="flip", lead_in_s=0.5)
    meta = env_meta(env)
    env.close()
    phases = [(e["t"], e["message"]) for e in meta["events"] if e["kind"] == "phase"]
    assert phases[0] == (0.5, "the reference starts after a 0.5 s hover")
    assert phases[1] == (1.5, "flip starts (1 turn in 0.5 s)")  # lead-in + hold
    assert phases[-1] == (2.0, "flip ends (hover 1 s)")
    assert [m for _, m in phases[2:-1]] == ["flip: upside down", "flip: upright again"]
    assert 1.5 < phases[2][0] < 1.75 < phases[3][0] < 2.0

    log = synthetic_log(300)
    log.events = meta["events"]
    rec = EpisodeRecorder()
    with RerunSink("save", directory=tmp_path) as sink:
        for i in range(120):
            rec.append(t=log.t[i], pos=log.pos[i], vel=log.vel[i], quat=log.quat[i],
                       rates=log.rates[i], action=log.action[i], reward=log.reward[i],
                       ref_pos=log.ref_pos[i], ref_vel=log.ref_vel[i], ref_quat=log.ref_quat[i],
                       ref_rates=log.ref_rates[i])
        sink.log_chunk(rec.view(aircraft="quadrotor", events=meta["events"]), "ep")
        sink.log_event("eval return 12.5 (success 3/5)", episode="ep")
        sink.log_episode(log, "ep")
        sink.log_event("eval at step 1000: return 12.5", step=1000, level="WARN")
    rows = read_rrd_rows(tmp_path / "ep.rrd", "/events")
    texts = [r["TextLog:text"] for r in rows]
    for text in ("phase: flip starts (1 turn in 0.5 s)", "phase: flip: upside down",
                 "phase: flip ends (hover 1 s)"):
        assert text in texts
    (note,) = [r for r in rows if r["TextLog:text"].startswith("eval return")]
    assert note["step"] == 119 and note["sim_time"] == pytest.approx(log.t[119])
    # The run's log is an application of its own: its text-log layout leaves the episodes' be.
    assert read_rrd_info(tmp_path / "events.rrd")["application_ids"] == ["flightrl-events"]
    (run,) = read_rrd_rows(tmp_path / "events.rrd", "/events")
    assert run["train_step"] == 1000 and run["TextLog:level"] == "WARN"
    assert run["TextLog:text"] == "eval at step 1000: return 12.5"


def test_recordings_never_replace_a_file_and_are_world_readable(tmp_path):
    from flightrl import flightlog

    old = os.umask(0o022)
    try:
        log = synthetic_log(30)
        first = _save(tmp_path, log, "pid_quadrotor_circle_seed0")
        again = _save(tmp_path, log, "pid_quadrotor_circle_seed0")
        with RerunSink("save", directory=tmp_path) as sink:
            third = sink.log_episode(log, "pid_quadrotor_circle_seed0")
            fourth = sink.log_episode(log, "pid_quadrotor_circle_seed0")
        assert [p.name for p in (first, again, third, fourth)] == [
            "pid_quadrotor_circle_seed0.rrd", "pid_quadrotor_circle_seed0-2.rrd",
            "pid_quadrotor_circle_seed0-3.rrd", "pid_quadrotor_circle_seed0-4.rrd"]
        before = first.stat().st_ino
        with RerunSink("save", directory=tmp_path, overwrite=True) as sink:
            assert sink.log_episode(log, "pid_quadrotor_circle_seed0") == first
        assert first.stat().st_ino != before  # replaced, as asked
        npz = flightlog.save(log, tmp_path / "flight.npz")
        for p in (first, again, third, fourth, npz):
            assert p.stat().st_mode & 0o777 == 0o644, p
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
    finally:
        os.umask(old)


def _store_ids(path) -> dict[str, set[str]]:
    """Store kind ("Recording" / "Blueprint") -> ids announced in a .rrd, from `rerun rrd print`
    (rerun's own reader lists only stores with data: an empty recording would not show)."""
    import re
    import subprocess

    out = subprocess.run(["rerun", "rrd", "print", str(path)], capture_output=True, text=True,
                         timeout=60).stdout
    ids: dict[str, set[str]] = {}
    for kind, _app, rid in re.findall(r'StoreId\(\s*(\w+),\s*"([^"]*)",\s*"([^"]*)",?\s*\)', out):
        ids.setdefault(kind, set()).add(rid)
    ids["activations"] = set(re.findall(r"BlueprintActivationCommand\(.*?make_active: (\w+)", out))
    return ids


@pytest.mark.skipif(__import__("shutil").which("rerun") is None, reason="needs the rerun CLI")
def test_serve_announces_only_the_episodes_and_makes_the_blueprint_active(tmp_path):
    """The server's own stream used to announce an empty recording ("<unknown>" in the web
    viewer), which a viewer then opened with a layout of its own: the blueprint never showed."""
    import subprocess

    sink = RerunSink("serve", grpc_port=0, memory_limit="64MiB")
    out = tmp_path / "viewer.rrd"
    try:
        sink.log_episode(synthetic_log(60), "ep one")
        sink.log_episode(synthetic_log(60), "ep two")
        sink.flush()
        # What a viewer that connects now receives, saved by the rerun CLI.
        viewer = subprocess.Popen(["rerun", sink.url, "--save", str(out), "--bind", "127.0.0.1",
                                   "--port", str(free_port())],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline, size = time.monotonic() + 30, -1
        while time.monotonic() < deadline:
            time.sleep(0.5)
            now = out.stat().st_size if out.exists() else -1
            if now > 0 and now == size:
                break
            size = now
        viewer.terminate()
        viewer.wait(10)
    finally:
        sink.close()
    ids = _store_ids(out)
    assert ids["Recording"] == {recording_id("ep one"), recording_id("ep two")}
    assert "true" in ids["activations"]  # the first episode's blueprint replaces any layout


def test_training_sends_its_evaluations_to_the_runs_event_log(tmp_path, monkeypatch, capsys):
    """`flightrl train --rerun save`: every evaluation's result is a line of events.rrd, at its
    training step (a real 600-step run, one evaluation at the end); the run ends by naming the
    command that plots its learning curves."""
    from flightrl.cli import main as cli_main

    monkeypatch.chdir(tmp_path)
    assert cli_main(["train", "--steps", "600", "--run", "ev", "--rerun", "save",
                     "--no-progress"]) == 0
    rows = read_rrd_rows(tmp_path / "logs" / "ev" / "rerun" / "events.rrd", "/events")
    texts = [r["TextLog:text"] for r in rows]
    assert any(t.startswith("eval at step 600 (target actor): success") for t in texts), texts
    assert not any("(online actor)" in t for t in texts), texts  # the default flies the target alone
    assert all(r["train_step"] == 600 for r in rows)
    assert f"learning curves: flightrl plot {Path('logs') / 'ev'}" in capsys.readouterr().err
