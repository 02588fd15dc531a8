"""Rerun recordings from flight logs. No viewer is ever spawned; servers live on loopback."""

from __future__ import annotations

import os
import socket
import time
import warnings

import numpy as np
import pytest
import rerun as rr

from flightrl.flightlog import EpisodeRecorder, FlightLog
from flightrl.frames import quat_from_euler
from flightrl.viz.rerun import (
    RerunSink,
    read_rrd_column,
    read_rrd_info,
    read_rrd_summary,
    recording_id,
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


TEMPORAL = {
    "/world/vehicle", "/world/reference", "/world/velocity", "/world/wind", "/world/lookahead",
    "/plots/pos_error", "/plots/speed", "/plots/attitude/roll", "/plots/attitude/pitch",
    "/plots/attitude/yaw", "/plots/rates", "/plots/action", "/plots/reward", "/plots/rotor_rpm",
    "/plots/wind", "/plots/training/q_value", "/plots/training/td_error",
}
STATIC = {
    "/world", "/world/vehicle/arms", "/world/vehicle/rotors", "/world/vehicle/nose",
    "/world/reference/marker", "/world/reference/axes", "/world/path/flown",
    "/world/path/reference", "/world/termination",
}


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
    assert set(summary) == TEMPORAL | STATIC | {"/events"}
    assert {k: v for k, v in summary.items() if k in TEMPORAL} == {k: 300 for k in TEMPORAL}
    assert all(summary[k] == 0 for k in STATIC)
    assert summary["/events"] == 4  # start, gust, phase, end

    info = read_rrd_info(path)
    assert info["has_blueprint"]
    assert ("3D", "/world") in info["views"] and ("TextLog", "/events") in info["views"]
    assert {("TimeSeries", p) for p in ("/plots/pos_error", "/plots/action", "/plots/training",
                                        "/plots/attitude/yaw")} <= set(info["views"])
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
