"""Rerun recordings of flight logs: files (.rrd), an in-process gRPC server, or a running viewer.

One recording per episode (recording id = uuid5 of the episode name). Whole episodes go out with
``send_columns`` (one call per entity); live modes can also send chunks while the episode runs.
Nothing here ever spawns a viewer or opens a browser. ``RERUN=off`` makes every sink a no-op.

Entity tree (world ENU, z up; body FLU; SI units unless the series name says otherwise)::

    /world                       ViewCoordinates RIGHT_HAND_Z_UP (static)
    /world/vehicle               Transform3D per step (pos, quat)
    /world/vehicle/...           static geometry: quad arms/rotors or heli rotor/boom/tail rotor
    /world/reference             Transform3D per step (ref_pos, ref_quat), /marker and /axes static
    /world/path/flown            LineStrips3D, static full flown path
    /world/path/reference        LineStrips3D, static full reference path
    /world/velocity              Arrows3D per step at the vehicle (m/s drawn as m)
    /world/wind                  Arrows3D per step (if the log has wind)
    /world/lookahead             Points3D per step, K points (if the log has look-ahead)
    /world/termination           Points3D, static, labelled with the termination reason
    /plots/pos_error             |e|, e_x, e_y, e_z (m), e = pos - ref_pos
    /plots/speed                 speed, ref speed (m/s)
    /plots/attitude/{roll,pitch,yaw}   actual, reference (deg)
    /plots/rates                 p, q, r, p_ref, q_ref, r_ref (deg/s)
    /plots/action                one series per control (names from ``action_names``)
    /plots/reward                total and one series per reward term
    /plots/rotor_rpm, /plots/wind, /plots/training/<extra>   when present
    /events                      TextLog: start, gusts, manoeuvre phases, termination

Timelines: ``step`` (sequence) and ``sim_time`` (duration, s). The wall-clock ``log_time``
timeline is off so files are reproducible.

Usage::

    sink = RerunSink("save", directory="logs/rerun")      # or RerunSink.from_spec("serve:9876")
    ...                                                    # per step, for a live viewer:
    if sink.live and len(recorder) % sink.chunk_steps == 0:
        sink.log_chunk(recorder.view(aircraft=...), name)
    sink.log_episode(recorder.finish(meta), name)          # whole episode (or the rest)
    sink.close()                                           # files complete, server stopped

Cost (2-core shared box, 1500 steps, all optional arrays): ``log_episode`` blocks the caller
~12-20 ms in ``save`` mode and ~10-20 ms in ``serve`` / ``connect`` (connecting and finishing
run on a worker thread); a live 100-step chunk ~5 ms. A sink is not thread-safe.
"""

from __future__ import annotations

import json
import os
import re
import socket
import uuid
import warnings
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal
from urllib.parse import quote, urlparse

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from flightrl import atomic
from flightrl.flightlog import FlightLog
from flightrl.frames import quat_to_euler

Mode = Literal["off", "save", "serve", "connect"]
MODES: tuple[str, ...] = ("off", "save", "serve", "connect")
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
DEFAULT_BIND = "127.0.0.1"  # serve mode listens on this machine only unless told otherwise
_NAMESPACE = uuid.UUID("6f1c1f4e-57d1-4c5e-9f0e-6a3c1b2f7a10")  # flightrl recording ids

DEFAULT_QUAD = {"arm_length_m": 0.225, "arm_angle_deg": 45.0, "rotor_radius_m": 0.127,
                "n_rotors": 4}
DEFAULT_HELI = {"main_rotor_radius_m": 7.3, "mast_height_m": 1.2, "tail_boom_length_m": 8.5,
                "tail_rotor_radius_m": 1.3, "fuselage_half_size_m": [2.2, 0.5, 0.7]}

BLUE, ORANGE, GREY, RED, GREEN = (30, 144, 255), (255, 140, 0), (170, 170, 170), (230, 40, 40), (
    40, 200, 80)
_PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
            (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def rerun_disabled() -> bool:
    """True when the ``RERUN`` env var switches Rerun off (off/0/false/no)."""
    return os.environ.get("RERUN", "").strip().lower() in ("off", "0", "false", "no")


def recording_id(name: str, application_id: str = "flightrl") -> str:
    """Deterministic recording id of an episode name (uuid5)."""
    return str(uuid.uuid5(_NAMESPACE, f"{application_id}/{name}"))


@dataclass
class _Episode:
    rec: rr.RecordingStream | None
    sent: int = 0  # steps already sent
    events_sent: int = 0
    tmp: Path | None = None
    path: Path | None = None


class RerunSink:
    """Sends FlightLogs to Rerun according to `mode`.

    - ``off``: nothing (also forced by ``RERUN=off``).
    - ``save``: ``<directory>/<name>.rrd`` per episode, written atomically (`flightrl.atomic`).
    - ``serve``: hosts a gRPC server in this process on `grpc_port` (0 picks a free port),
      listening on `bind` (default 127.0.0.1; "0.0.0.0" exposes it, unauthenticated, to every
      host that can reach this one); with `web=True` also a web viewer on `web_port` whose URL
      is printed (no browser is opened).
    - ``connect``: streams to an already running viewer at `url`; if it is unreachable, warns
      once and drops episodes until it is back.

    Network failures never raise out of ``log_chunk`` / ``log_episode``; an invalid FlightLog
    raises ValueError.
    """

    def __init__(
        self,
        mode: Mode | str = "off",
        *,
        directory: str | os.PathLike | None = None,
        url: str | None = None,
        grpc_port: int = 9876,
        bind: str = DEFAULT_BIND,
        web: bool = False,
        web_port: int = 9090,
        memory_limit: str = "512MiB",
        application_id: str = "flightrl",
        chunk_steps: int = 100,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown Rerun mode {mode!r}; expected one of {MODES}")
        self.mode: str = "off" if rerun_disabled() else mode
        self.application_id = application_id
        self.chunk_steps = int(chunk_steps)
        self.directory: Path | None = None
        self.url: str | None = None
        self.web_url: str | None = None
        self._host: rr.RecordingStream | None = None
        self._episodes: dict[str, _Episode] = {}
        self._warned: set[str] = set()
        # Connecting and finishing a recording (file footer, gRPC flush) run in Rust without
        # the GIL; a worker thread takes them off the caller's critical path (~6 ms per
        # episode, and up to 5 s each when a viewer has just gone away).
        self._closer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rerun-close")
        self._pending: list[Future] = []
        self._failures: list[str] = []
        if self.mode == "save":
            if directory is None:
                raise ValueError("Rerun mode 'save' needs a directory")
            self.directory = Path(directory)
            self.directory.mkdir(parents=True, exist_ok=True)
        elif self.mode == "serve":
            self._serve(grpc_port, bind, memory_limit, web, web_port)
        elif self.mode == "connect":
            self.url = url or DEFAULT_URL
            self._addr = _parse_grpc_url(self.url)

    @classmethod
    def from_spec(cls, spec: str | None, **kwargs: Any) -> RerunSink:
        """Build from a CLI string: ``off``, ``save:DIR``, ``serve[:PORT]``, ``serve-web[:PORT]``
        or ``connect[:URL]``."""
        spec = (spec or "off").strip()
        head, _, arg = spec.partition(":")
        if head == "save":
            return cls("save", directory=arg or "logs/rerun", **kwargs)
        if head in ("serve", "serve-web"):
            port = int(arg) if arg else kwargs.pop("grpc_port", 9876)
            return cls("serve", grpc_port=port, web=head == "serve-web", **kwargs)
        if head == "connect":
            return cls("connect", url=arg or None, **kwargs)
        return cls(head, **kwargs)

    @property
    def enabled(self) -> bool:
        return self.mode != "off"

    def recording_path(self, name: str) -> Path | None:
        """Where ``save`` mode writes episode `name` (None in the other modes)."""
        if self.mode != "save" or self.directory is None:
            return None
        return self.directory / f"{_safe_filename(name)}.rrd"

    @property
    def live(self) -> bool:
        """True when a viewer may watch while episodes run (serve / connect)."""
        return self.mode in ("serve", "connect")

    # -- public logging API --

    def log_chunk(self, log: FlightLog, name: str) -> int:
        """Send the steps of `log` not yet sent for episode `name` (a growing, partial log,
        e.g. ``recorder.view(...)``); return how many steps have been sent so far."""
        if not self.enabled:
            return 0
        ep = self._episode(log, name)
        if ep.rec is not None and log.n_steps > ep.sent:
            self._guard(name, lambda: self._send_rows(ep, log, log.n_steps, final=False))
        return ep.sent

    def log_episode(self, log: FlightLog, name: str) -> Path | None:
        """Send the (rest of the) finished episode and close its recording.

        Returns the .rrd path in ``save`` mode, else None; the file is complete after
        ``flush()`` or ``close()`` (it is finished on a worker thread).
        """
        if not self.enabled:
            return None
        log.validate()
        ep = self._episode(log, name)
        try:
            if ep.rec is not None:
                self._guard(name, lambda: self._finish(ep, log))
        finally:
            self._episodes.pop(name, None)
        return ep.path

    def flush(self) -> None:
        """Wait until every finished episode is fully written / sent."""
        while self._pending:
            self._pending.pop(0).result()
        self._report_failures()

    def close(self) -> None:
        """Close open episodes (data sent so far is kept), flush, and stop the server, if any."""
        for ep in self._episodes.values():
            if ep.rec is not None:
                self._guard("close", lambda ep=ep: self._close_rec(ep))
        self._episodes.clear()
        self.flush()
        self._closer.shutdown(wait=True)
        _drop_finished_streams()
        if self._host is not None:
            self._guard("close", self._host.disconnect)
            self._host = None

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- setup --

    def _serve(self, port: int, bind: str, memory_limit: str, web: bool, web_port: int) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"Rerun gRPC port must be 0..65535 (0: any free one), got {port!r}")
        port = _free_port(bind) if port == 0 else port
        if not _port_free(port, bind):
            raise OSError(f"Rerun gRPC port {port} is already in use on {bind}")
        self._host = rr.RecordingStream(
            self.application_id, recording_id=recording_id("server", self.application_id),
            send_properties=False,
        )
        server = rr.GrpcServerSink(bind_ip=bind, port=port, server_memory_limit=memory_limit)
        self._host.set_sinks(server)
        local = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind  # noqa: S104 - compared, not bound
        self.url = server.uri.replace(f"//{bind}:", f"//{local}:") if bind != local else server.uri
        self._addr = (local, port)
        print(f"Rerun gRPC server: {self.url}  (native viewer: rerun {self.url})", flush=True)
        if web:
            rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=self.url)
            self.web_url = f"http://127.0.0.1:{web_port}/?url={quote(self.url, safe='')}"
            print(f"Rerun web viewer: open {self.web_url}", flush=True)

    def _episode(self, log: FlightLog, name: str) -> _Episode:
        ep = self._episodes.get(name)
        if ep is None:
            ep = self._episodes[name] = _Episode(rec=None)
            self._guard(name, lambda: self._open(ep, log, name))
        return ep

    def _open(self, ep: _Episode, log: FlightLog, name: str) -> None:
        if self.mode == "connect" and not _reachable(*self._addr):
            self._warn_once(
                "viewer",
                f"Rerun viewer at {self.url} is not reachable; episodes are not sent "
                "until it is back (warned once)",
            )
            return
        _drop_finished_streams()
        rec = rr.RecordingStream(
            self.application_id, recording_id=recording_id(name, self.application_id),
            send_properties=False,
        )
        rec.set_log_time_enabled(False)
        bp = blueprint(log)
        if self.mode == "save":
            ep.path = self.recording_path(name)
            ep.tmp = atomic.temp_path(ep.path)
            _attach(rec, bp, path=ep.tmp)
        else:
            # Connecting can block for seconds if the server is going away; the stream buffers
            # what we log meanwhile and hands it to the gRPC sink once connected.
            self._pending.append(self._closer.submit(self._connect, rec, bp))
        ep.rec = rec
        rec.send_recording_name(name)
        rec.send_property("episode", _any_values(_episode_properties(log, name)))
        for path, archetype in _cached_static_scene(log):
            rec.log(path, archetype, static=True)

    # -- sending --

    def _send_rows(self, ep: _Episode, log: FlightLog, hi: int, *, final: bool) -> None:
        rec = ep.rec
        assert rec is not None
        lo = ep.sent
        if hi > lo:
            send_steps(rec, log, lo, hi)
            ep.sent = hi
        ep.events_sent = send_events(rec, log, ep.events_sent, final=final)
        if self.live and hi > 0:  # show the paths so far
            send_paths(rec, log, hi)

    def _finish(self, ep: _Episode, log: FlightLog) -> None:
        self._send_rows(ep, log, log.n_steps, final=True)
        rec = ep.rec
        assert rec is not None
        if not self.live:
            send_paths(rec, log, log.n_steps)
        send_termination(rec, log)
        rec.send_property("result", _any_values(_result_properties(log)))
        self._close_rec(ep)

    def _close_rec(self, ep: _Episode) -> None:
        rec, ep.rec = ep.rec, None
        if rec is None:
            return
        if self.mode == "connect" and not _reachable(*self._addr):
            self._warn_once("viewer", f"lost the Rerun viewer at {self.url}; episodes are not "
                            "sent until it is back (warned once)")
        tmp, path, ep.tmp = ep.tmp, ep.path, None
        self._report_failures()
        self._pending = [f for f in self._pending if not f.done()]
        self._pending.append(self._closer.submit(self._finalize, rec, tmp, path))

    def _connect(self, rec: rr.RecordingStream, bp: rrb.Blueprint) -> None:
        """Worker thread: attach the gRPC sink."""
        try:
            _attach(rec, bp, url=self.url)
        except Exception as e:  # noqa: BLE001 - reported from the caller's thread
            self._failures.append(f"Rerun {self.mode} could not connect to {self.url}: {e} "
                                  "(warned once)")

    def _finalize(self, rec: rr.RecordingStream, tmp: Path | None, path: Path | None) -> None:
        """Worker thread: finish the recording, then move the file into place."""
        try:
            rec.disconnect()  # writes the file footer / flushes gRPC
            if tmp is not None and path is not None:
                atomic.commit(tmp, path)
        except Exception as e:  # noqa: BLE001 - reported from the caller's thread
            self._failures.append(f"Rerun {self.mode} could not finish {path or 'a recording'}: "
                                  f"{e} (warned once)")
            atomic.discard(tmp)

    def _report_failures(self) -> None:
        while self._failures:
            self._warn_once("finalize", self._failures.pop(0))

    def _guard(self, what: str, fn: Callable[[], Any]) -> None:
        """Run fn; report an exception once per kind instead of raising into the caller."""
        try:
            fn()
        except Exception as e:  # noqa: BLE001 - a recording problem must not stop training
            if self.mode == "save" and isinstance(e, OSError):
                key = "oserror"
            else:
                key = type(e).__name__
            self._warn_once(key, f"Rerun {self.mode} failed for {what!r}: {e} (warned once)")
            ep = self._episodes.get(what)
            if ep is not None:
                atomic.discard(ep.tmp)
                ep.rec, ep.path, ep.tmp = None, None, None

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            warnings.warn(message, RuntimeWarning, stacklevel=3)


# --------------------------------------------------------------------------------------------
# What a recording contains


def static_scene(log: FlightLog) -> list[tuple[str, Any]]:
    """Static entities: world coordinates, vehicle geometry, reference marker, series styles."""
    out: list[tuple[str, Any]] = [("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)]
    out += vehicle_geometry(log.aircraft, log.vehicle)
    size = _vehicle_size(log)
    out.append(("/world/reference/marker", rr.Points3D([[0.0, 0.0, 0.0]], radii=0.15 * size,
                                                      colors=[ORANGE])))
    out.append(("/world/reference/axes", rr.Arrows3D(
        vectors=np.eye(3) * 0.6 * size, colors=[RED, GREEN, BLUE], radii=0.02 * size)))
    out.append(("/world/velocity", rr.Arrows3D.from_fields(colors=[GREEN], radii=0.02 * size)))
    out.append(("/world/wind", rr.Arrows3D.from_fields(colors=[GREY], radii=0.02 * size)))
    out.append(("/world/lookahead", rr.Points3D.from_fields(colors=[ORANGE], radii=0.06 * size)))
    for path, names in series_names(log).items():
        colors = [_PALETTE[i % len(_PALETTE)] for i in range(len(names))]
        out.append((path, rr.SeriesLines(names=names, colors=colors)))
    return out


_SCENES: dict[str, list[tuple[str, Any]]] = {}


def _cached_static_scene(log: FlightLog) -> list[tuple[str, Any]]:
    """static_scene, memoised on what it depends on (building it costs ~1.5 ms)."""
    key = _json([log.aircraft, log.vehicle, series_names(log)])
    scene = _SCENES.get(key)
    if scene is None:
        if len(_SCENES) > 32:
            _SCENES.clear()
        scene = _SCENES[key] = static_scene(log)
    return scene


def is_helicopter(aircraft: str, vehicle: dict[str, Any] | None = None) -> bool:
    """Helicopter if the aircraft name or ``vehicle["kind"]`` says so ("heli", "ah1s")."""
    text = f"{aircraft or ''} {(vehicle or {}).get('kind', '')}".lower()
    return "heli" in text or "ah1s" in text


def vehicle_params(aircraft: str, vehicle: dict[str, Any] | None) -> dict[str, Any]:
    """Geometry defaults updated by `vehicle`; keys may drop the ``_m`` suffix (``arm_length``)."""
    defaults = DEFAULT_HELI if is_helicopter(aircraft, vehicle) else DEFAULT_QUAD
    g = dict(defaults)
    for key, value in (vehicle or {}).items():
        full = key if key in defaults else f"{key}_m"
        if full in defaults:
            g[full] = value
    return g


def vehicle_geometry(aircraft: str, vehicle: dict[str, Any] | None) -> list[tuple[str, Any]]:
    """Static body-frame geometry under /world/vehicle (quadrotor or helicopter).

    Quadrotor keys: arm_length_m (0.225), arm_angle_deg (45, X layout), rotor_radius_m (0.127),
    n_rotors (4). Helicopter keys: main_rotor_radius_m (7.3), mast_height_m (1.2),
    tail_boom_length_m (8.5), tail_rotor_radius_m (1.3), fuselage_half_size_m ([2.2, 0.5, 0.7]).
    """
    g = vehicle_params(aircraft, vehicle)
    if is_helicopter(aircraft, vehicle):
        r_main, mast = float(g["main_rotor_radius_m"]), float(g["mast_height_m"])
        boom, r_tail = float(g["tail_boom_length_m"]), float(g["tail_rotor_radius_m"])
        half = [float(x) for x in g["fuselage_half_size_m"]]
        return [
            ("/world/vehicle/fuselage", rr.Boxes3D(half_sizes=[half], colors=[GREY])),
            ("/world/vehicle/main_rotor", rr.LineStrips3D(
                [_circle([0, 0, mast], r_main, "z"), [[0, 0, 0.5 * mast], [0, 0, mast]]],
                colors=[BLUE, GREY], radii=0.03)),
            ("/world/vehicle/tail_boom", rr.LineStrips3D(
                [[[0, 0, 0.2 * mast], [-boom, 0, 0.4 * mast]]], colors=[GREY], radii=0.08)),
            ("/world/vehicle/tail_rotor", rr.LineStrips3D(
                [_circle([-boom, 0.3, 0.4 * mast], r_tail, "y")], colors=[ORANGE], radii=0.03)),
            ("/world/vehicle/nose", rr.Arrows3D(vectors=[[2.0 * half[0], 0, 0]], colors=[RED],
                                                radii=0.05)),
        ]
    arm, r = float(g["arm_length_m"]), float(g["rotor_radius_m"])
    n = int(g["n_rotors"])
    angles = np.radians(float(g["arm_angle_deg"])) + 2 * np.pi * np.arange(n) / n
    hubs = np.stack([arm * np.cos(angles), arm * np.sin(angles), np.zeros(n)], axis=-1)
    # Front rotors (x > 0) red, rear grey, so the heading reads at a glance.
    rotor_colors = [RED if h[0] > 1e-9 else GREY for h in hubs]
    return [
        ("/world/vehicle/arms", rr.LineStrips3D([[[0, 0, 0], h] for h in hubs], colors=[GREY],
                                                radii=0.012)),
        ("/world/vehicle/rotors", rr.LineStrips3D([_circle(h, r, "z") for h in hubs],
                                                  colors=rotor_colors, radii=0.006)),
        ("/world/vehicle/nose", rr.Arrows3D(vectors=[[1.2 * arm, 0, 0]], colors=[RED],
                                            radii=0.01)),
    ]


def series_names(log: FlightLog) -> dict[str, list[str]]:
    """Time-series entity -> series names (the columns of ``series_values``)."""
    names: dict[str, list[str]] = {
        "/plots/pos_error": ["|e| m", "e_x m", "e_y m", "e_z m"],
        "/plots/speed": ["speed m/s", "ref speed m/s"],
        "/plots/attitude/roll": ["roll deg", "roll_ref deg"],
        "/plots/attitude/pitch": ["pitch deg", "pitch_ref deg"],
        "/plots/attitude/yaw": ["yaw deg", "yaw_ref deg"],
        "/plots/rates": ["p deg/s", "q deg/s", "r deg/s", "p_ref deg/s", "q_ref deg/s", "r_ref deg/s"],
        "/plots/action": list(log.action_names) or [f"u{i}" for i in range(log.n_actions)],
        "/plots/reward": ["total", *log.reward_terms],
    }
    if log.rotor_rpm is not None:
        names["/plots/rotor_rpm"] = [f"rotor{i} rpm" for i in range(log.rotor_rpm.shape[1])]
    if log.wind is not None:
        names["/plots/wind"] = ["w_e m/s", "w_n m/s", "w_u m/s"]
    for key, arr in log.extras.items():
        k = int(np.prod(np.shape(arr)[1:], dtype=int))
        names[f"/plots/training/{key}"] = [key] if k == 1 else [f"{key}[{i}]" for i in range(k)]
    return names


def series_values(log: FlightLog, hi: int) -> dict[str, np.ndarray]:
    """Time-series entity -> (hi, K) float64 values of steps [0, hi)."""
    pos, ref = np.asarray(log.pos[:hi], float), np.asarray(log.ref_pos[:hi], float)
    err = pos - ref
    eul = np.degrees(quat_to_euler(np.asarray(log.quat[:hi], float)))
    eul_ref = np.degrees(quat_to_euler(np.asarray(log.ref_quat[:hi], float)))
    # Unwrap yaw; keep the reference within +-180 deg of the actual heading.
    eul[:, 2] = np.degrees(np.unwrap(np.radians(eul[:, 2])))
    eul_ref[:, 2] = eul[:, 2] + (eul_ref[:, 2] - eul[:, 2] + 180.0) % 360.0 - 180.0
    vals: dict[str, np.ndarray] = {
        "/plots/pos_error": np.column_stack([np.linalg.norm(err, axis=1), err]),
        "/plots/speed": np.column_stack([np.linalg.norm(log.vel[:hi], axis=1),
                                         np.linalg.norm(log.ref_vel[:hi], axis=1)]),
        "/plots/attitude/roll": np.column_stack([eul[:, 0], eul_ref[:, 0]]),
        "/plots/attitude/pitch": np.column_stack([eul[:, 1], eul_ref[:, 1]]),
        "/plots/attitude/yaw": np.column_stack([eul[:, 2], eul_ref[:, 2]]),
        "/plots/rates": np.degrees(np.column_stack([log.rates[:hi], log.ref_rates[:hi]])),
        "/plots/action": np.asarray(log.action[:hi], float),
        "/plots/reward": np.column_stack([log.reward[:hi], *(v[:hi] for v in
                                                             log.reward_terms.values())]),
    }
    if log.rotor_rpm is not None:
        vals["/plots/rotor_rpm"] = np.asarray(log.rotor_rpm[:hi], float)
    if log.wind is not None:
        vals["/plots/wind"] = np.asarray(log.wind[:hi], float)
    for key, arr in log.extras.items():
        vals[f"/plots/training/{key}"] = np.asarray(arr[:hi], float).reshape(hi, -1)
    return vals


def send_steps(rec: rr.RecordingStream, log: FlightLog, lo: int, hi: int) -> None:
    """Send steps [lo, hi) of every time-indexed entity: one send_columns call per entity."""
    n = hi - lo
    idx = [rr.TimeColumn("step", sequence=np.arange(lo, hi)),
           rr.TimeColumn("sim_time", duration=np.asarray(log.t[lo:hi], float))]
    pos = np.asarray(log.pos[lo:hi], float)
    xyzw = np.asarray(log.quat[lo:hi], float)[:, [1, 2, 3, 0]]  # Rerun wants (x, y, z, w)
    rec.send_columns("/world/vehicle", indexes=idx,
                     columns=rr.Transform3D.columns(translation=pos, quaternion=xyzw))
    ref_xyzw = np.asarray(log.ref_quat[lo:hi], float)[:, [1, 2, 3, 0]]
    rec.send_columns("/world/reference", indexes=idx, columns=rr.Transform3D.columns(
        translation=np.asarray(log.ref_pos[lo:hi], float), quaternion=ref_xyzw))
    rec.send_columns("/world/velocity", indexes=idx, columns=rr.Arrows3D.columns(
        origins=pos, vectors=np.asarray(log.vel[lo:hi], float)))
    if log.wind is not None:
        rec.send_columns("/world/wind", indexes=idx, columns=rr.Arrows3D.columns(
            origins=pos, vectors=np.asarray(log.wind[lo:hi], float)))
    if log.lookahead is not None and log.lookahead.shape[1] > 0:
        k = log.lookahead.shape[1]
        pts = np.asarray(log.lookahead[lo:hi], float).reshape(-1, 3)
        rec.send_columns("/world/lookahead", indexes=idx,
                         columns=rr.Points3D.columns(positions=pts).partition([k] * n))
    for path, values in series_values(log, hi).items():
        v = values[lo:hi]
        if v.shape[1] == 0:
            continue
        rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(
            scalars=v.reshape(-1)).partition([v.shape[1]] * n))


def send_paths(rec: rr.RecordingStream, log: FlightLog, hi: int) -> None:
    """Static flown and reference paths of steps [0, hi) (re-sending replaces them)."""
    rec.log("/world/path/flown", rr.LineStrips3D([np.asarray(log.pos[:hi], float)],
                                                 colors=[BLUE], radii=0.02), static=True)
    rec.log("/world/path/reference", rr.LineStrips3D([np.asarray(log.ref_pos[:hi], float)],
                                                     colors=[ORANGE], radii=0.01), static=True)


def episode_events(log: FlightLog, *, final: bool = False) -> list[tuple[float, str, str]]:
    """(t s, level, text) of the start, meta events, manoeuvre phases (and the end), by time."""
    t0 = float(log.t[0]) if log.n_steps else 0.0
    out = [(t0, "INFO", f"start: {log.aircraft or 'aircraft'} flying "
            f"{_short(log.manoeuvre)} (seed {log.seed}, controller {log.controller or '?'})")]
    levels = {"gust": "WARN", "phase": "INFO", "warning": "WARN", "error": "ERROR"}
    for ev in log.events:
        kind = str(ev.get("kind", "event"))
        text = str(ev.get("message") or ev.get("text") or "")
        out.append((float(ev.get("t", t0)), levels.get(kind, "INFO"), f"{kind}: {text}".strip()))
    phases = log.manoeuvre.get("phases") if isinstance(log.manoeuvre, dict) else None
    for ph in phases or []:
        if isinstance(ph, dict) and ("t" in ph or "t_start" in ph):
            t = float(ph.get("t", ph.get("t_start", t0)))
            out.append((t, "INFO", f"phase: {ph.get('name', '?')}"))
    if final and log.n_steps:
        verdict = {True: "success", False: "failure", None: "no verdict"}[log.success]
        text = (f"end: {_end_label(log)} ({verdict}, return {log.episode_return:.3f}, "
                f"{log.n_steps} steps)")
        out.append((float(log.t[-1]), "ERROR" if _bad_end(log) else "INFO", text))
    out.sort(key=lambda e: e[0])  # stable: the end event stays after events at the same time
    return out


def send_events(rec: rr.RecordingStream, log: FlightLog, done: int, *, final: bool) -> int:
    """Send events not yet sent whose time has been reached (all when `final`); return count."""
    events = episode_events(log, final=final)
    t_now = float(log.t[log.n_steps - 1]) if log.n_steps else 0.0
    todo = [e for e in events[done:] if final or e[0] <= t_now]
    if not todo:
        return done
    times = np.array([e[0] for e in todo])
    steps = np.clip(np.searchsorted(np.asarray(log.t, float), times), 0, max(log.n_steps - 1, 0))
    rec.send_columns("/events", indexes=[rr.TimeColumn("step", sequence=steps),
                                         rr.TimeColumn("sim_time", duration=times)],
                     columns=rr.TextLog.columns(text=[e[2] for e in todo],
                                                level=[e[1] for e in todo]))
    return done + len(todo)


def send_termination(rec: rr.RecordingStream, log: FlightLog) -> None:
    """Static marker at the last position, labelled with the termination reason."""
    if not log.n_steps:
        return
    color = RED if _bad_end(log) else GREEN
    rec.log("/world/termination", rr.Points3D(
        [log.pos[-1]], radii=0.3 * _vehicle_size(log), colors=[color], labels=[_end_label(log)],
        show_labels=True), static=True)


def _end_label(log: FlightLog) -> str:
    return log.reason or ("truncated" if log.truncated else "end")


def _bad_end(log: FlightLog) -> bool:
    return log.success is False or (log.terminated and log.success is not True)


def blueprint(log: FlightLog) -> rrb.Blueprint:
    """Layout: 3-D scene and events on the left, time-series panels on the right."""
    def ts(name: str, origin: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, origin=origin)

    right: list[Any] = [
        ts("position error (m)", "/plots/pos_error"),
        rrb.Horizontal(ts("roll (deg)", "/plots/attitude/roll"),
                       ts("pitch (deg)", "/plots/attitude/pitch"),
                       ts("yaw (deg)", "/plots/attitude/yaw")),
        ts("body rates (deg/s)", "/plots/rates"),
        ts("actions", "/plots/action"),
        ts("reward", "/plots/reward"),
    ]
    more = [ts("speed (m/s)", "/plots/speed")]
    if log.rotor_rpm is not None:
        more.append(ts("rotor rpm", "/plots/rotor_rpm"))
    if log.wind is not None:
        more.append(ts("wind (m/s)", "/plots/wind"))
    if log.extras:
        more.insert(0, ts("training", "/plots/training"))
    right.append(rrb.Tabs(*more))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(name="scene (ENU)", origin="/world"),
                         rrb.TextLogView(name="events", origin="/events"), row_shares=[5, 1]),
            rrb.Vertical(*right),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="sim_time"),
    )


# --------------------------------------------------------------------------------------------
# Reading .rrd files back


def _reader(path: str | os.PathLike):
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such .rrd file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "no footer" legacy warning; we scan anyway
            reader = RrdReader(path)
            chunks = reader.stream().to_chunks()
    except Exception as e:  # noqa: BLE001 - RuntimeError/ValueError from the Rust reader
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(f"{path}: not a valid Rerun .rrd recording ({first})") from None
    return reader, chunks


def read_rrd_summary(path: str | os.PathLike) -> dict[str, int]:
    """Entity path -> number of time-indexed rows in the first recording of a .rrd file.

    Static-only entities map to 0; the ``/__properties`` tree is left out. ValueError naming the
    file if it is not a readable .rrd.
    """
    _, chunks = _reader(path)
    out: dict[str, int] = {}
    for c in chunks:
        if c.entity_path.startswith("/__properties"):
            continue
        out[c.entity_path] = out.get(c.entity_path, 0) + (0 if c.is_static else c.num_rows)
    return dict(sorted(out.items()))


def read_rrd_info(path: str | os.PathLike) -> dict[str, Any]:
    """Recording/application ids, the stored blueprint's views and the recording properties.

    Returns ``{"recording_ids", "application_ids", "has_blueprint", "views": [(class, origin)],
    "properties": {group: {name: value}}}``.
    """
    reader, chunks = _reader(path)
    props: dict[str, Any] = {}
    for c in chunks:
        if c.entity_path.startswith("/__properties"):
            key = c.entity_path.removeprefix("/__properties").strip("/") or "recording"
            for col, values in _data_columns(c):
                v = values[-1]
                props.setdefault(key, {})[col.split(":")[-1]] = (
                    v[0] if isinstance(v, list) and len(v) == 1 else v)
    views: list[tuple[str, str]] = []
    for bp in reader.blueprints():
        for c in reader.stream(store=bp).to_chunks():
            cols = dict(_data_columns(c))
            for cls, origin in zip(cols.get("ViewBlueprint:class_identifier", []),
                                   cols.get("ViewBlueprint:space_origin", []), strict=False):
                views.append((_first(cls), _first(origin)))
    return {
        "recording_ids": [s.recording_id for s in reader.recordings()],
        "application_ids": [s.application_id for s in reader.recordings()],
        "has_blueprint": bool(reader.blueprints()),
        "views": sorted(views),
        "properties": props,
    }


def _data_columns(chunk: Any) -> list[tuple[str, list]]:
    """(component, per-row python values) of a chunk's data columns (index columns skipped)."""
    batch = chunk.to_record_batch()
    out = []
    for f, col in zip(batch.schema, batch.columns, strict=True):
        if (f.metadata or {}).get(b"rerun:kind") == b"data":
            out.append((f.name, col.to_pylist()))
    return out


def _first(v: Any) -> Any:
    return v[0] if isinstance(v, list) and v else v


def read_rrd_column(path: str | os.PathLike, entity: str, component: str) -> np.ndarray:
    """Values of one component of a time-indexed entity, ordered by ``step``.

    Returns (rows, ...) float64: e.g. ``Transform3D:translation`` -> (N, 3), ``Scalars:scalars``
    with K series -> (N, K), ``Points3D:positions`` with K points -> (N, K, 3).
    """
    import pyarrow as pa

    _, chunks = _reader(path)
    steps, parts = [], []
    for c in chunks:
        if c.entity_path != entity or c.is_static:
            continue
        batch = c.to_record_batch()
        if component not in batch.schema.names:
            continue
        col = batch.column(component)
        per_row = np.asarray(col.value_lengths())
        flat = col.flatten()
        width = 1
        if pa.types.is_fixed_size_list(flat.type):
            width = flat.type.list_size
            flat = flat.flatten()
        vals = np.asarray(flat.to_numpy(zero_copy_only=False), float)
        k = int(per_row[0]) if len(per_row) else 0
        if len(per_row) and not (per_row == k).all():
            raise ValueError(f"{path}: {entity} {component} has ragged rows")
        shape = (len(per_row),) + ((k,) if k != 1 else ()) + ((width,) if width != 1 else ())
        parts.append(vals.reshape(shape))
        steps.append(np.asarray(batch.column("step").to_numpy()))
    if not parts:
        raise ValueError(f"{path}: no temporal {component!r} data at {entity!r}")
    order = np.argsort(np.concatenate(steps), kind="stable")
    return np.concatenate(parts)[order]


# --------------------------------------------------------------------------------------------
# Helpers


def _episode_properties(log: FlightLog, name: str) -> dict[str, Any]:
    props = {"name": name, "aircraft": log.aircraft, "manoeuvre": _json(log.manoeuvre),
             "wind": _json(log.wind_spec), "controller": log.controller,
             "sim_rate_hz": float(log.sim_rate_hz), "agent_rate_hz": float(log.agent_rate_hz),
             "flightrl_version": log.flightrl_version, "jsbsim_version": log.jsbsim_version}
    if log.seed is not None:
        props["seed"] = int(log.seed)
    return props


def _result_properties(log: FlightLog) -> dict[str, Any]:
    props = {"episode_return": float(log.episode_return), "steps": log.n_steps,
             "duration_s": float(log.t[-1] - log.t[0]) if log.n_steps else 0.0,
             "terminated": bool(log.terminated), "truncated": bool(log.truncated),
             "reason": log.reason}
    if log.success is not None:
        props["success"] = bool(log.success)
    return props


def _any_values(props: dict[str, Any]) -> rr.AnyValues:
    # One-element lists take pyarrow's fast path (bare scalars cost ~0.2 ms each).
    return rr.AnyValues(**{k: [v] for k, v in props.items()})


def _json(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value, sort_keys=True, default=str)


def _short(value: Any, n: int = 60) -> str:
    if isinstance(value, dict) and "name" in value:
        return str(value["name"])
    text = _json(value)
    return text if len(text) <= n else text[: n - 3] + "..."


def _vehicle_size(log: FlightLog) -> float:
    """Rough vehicle radius in m, to scale markers."""
    g = vehicle_params(log.aircraft, log.vehicle)
    if is_helicopter(log.aircraft, log.vehicle):
        return float(g["main_rotor_radius_m"]) / 3.0
    return float(g["arm_length_m"]) + float(g["rotor_radius_m"])


def _circle(center: Any, radius: float, normal: str, n: int = 24) -> np.ndarray:
    """Closed line-strip circle around `center` in the plane normal to body axis `normal`."""
    a = np.linspace(0.0, 2 * np.pi, n + 1)
    c, s = radius * np.cos(a), radius * np.sin(a)
    z = np.zeros_like(a)
    ring = {"z": (c, s, z), "y": (c, z, s), "x": (z, c, s)}[normal]
    return np.asarray(center, float) + np.stack(ring, axis=-1)


def _safe_filename(name: str) -> str:
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._")
    return safe or "episode"


def _drop_finished_streams() -> None:
    """Free the RecordingStreams nothing references any more.

    A stream made from Python is only disconnected when dropped, never freed (rerun-io/rerun
    #2116): each kept two threads and ~1.5 MB, for the life of the process -- one per episode
    (a 20k-step soak of recorded episodes grew 6 -> 674 threads). Rerun's own sweep frees them."""
    cleanup = getattr(rr.bindings, "flush_and_cleanup_orphaned_recordings", None)
    if cleanup is not None:
        cleanup()


def _attach(rec: rr.RecordingStream, bp: rrb.Blueprint, *, path: Path | None = None,
            url: str | None = None) -> None:
    """`rec.save(path, default_blueprint=bp)` or `rec.connect_grpc(url, default_blueprint=bp)`.

    Rerun's own calls put the blueprint in a helper stream with a memory sink that is never
    freed (see _drop_finished_streams). This makes that stream the same way (rerun 0.41) and
    disconnects it once the blueprint is handed over, so the sweep can free it."""
    b = rr.bindings
    try:
        bs = rr.RecordingStream._from_native(b.new_blueprint(
            application_id=rec.get_application_id(), make_default=False,
            make_thread_default=False, default_enabled=True))
        bs.set_time("blueprint", sequence=0)
        bp.to_blueprint()._log_to_stream(bs)
        storage = bs.memory_recording().storage
    except AttributeError:  # another rerun version: its public calls (which leak)
        if path is not None:
            rec.save(path, default_blueprint=bp)
        else:
            rec.connect_grpc(url, default_blueprint=bp)
        return
    try:
        if path is not None:
            b.save(path=str(path), default_blueprint=storage, recording=rec.to_native(),
                   write_footer=True)
        else:
            b.connect_grpc(url=url, default_blueprint=storage, recording=rec.to_native())
    finally:
        bs.disconnect()


def _parse_grpc_url(url: str) -> tuple[str, int]:
    u = urlparse(url)
    if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname:
        raise ValueError(f"bad Rerun gRPC URL {url!r}; expected rerun+http://HOST:PORT/proxy")
    default = 443 if u.scheme in ("rerun", "rerun+https") else 9876
    return u.hostname, u.port or default


def _reachable(host: str, port: int, timeout: float = 0.25) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ":" in host else socket.AF_INET


def _port_free(port: int, host: str = DEFAULT_BIND) -> bool:
    with socket.socket(_family(host), socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))  # where the server will listen
            return True
        except OSError:
            return False


def _free_port(host: str = DEFAULT_BIND) -> int:
    with socket.socket(_family(host), socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
