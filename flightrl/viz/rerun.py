"""Rerun recordings of flight logs: files (.rrd), an in-process gRPC server, or a running viewer.

One recording per episode (recording id = uuid5 of the episode name). Whole episodes go out with
``send_columns`` (one call per entity); live modes can also send chunks while the episode runs.
Nothing here ever spawns a viewer or opens a browser. ``RERUN=off`` makes every sink a no-op.

Entity tree (world ENU, z up; body FLU; SI units unless the series name says otherwise)::

    /world                       ViewCoordinates RIGHT_HAND_Z_UP (static)
    /world/vehicle               Transform3D per step (pos, quat)
    /world/vehicle/...           static geometry: quad arms/rotors or heli rotor/boom/tail rotor
    /world/reference             Transform3D per step (ref_pos, ref_quat), /marker and /axes static
    /world/path/flown/head       LineStrips3D per step: the flown path since the last /done row
    /world/path/flown/done       LineStrips3D every TRAIL_PIECE steps: the path flown so far;
                                 together, a trail of the path flown up to the time cursor
    /world/path/reference        LineStrips3D, static reference path
    /world/velocity              Arrows3D per step at the vehicle, v * ARROW_S (m)
    /world/wind                  Arrows3D per step, wind * ARROW_S (if the log has wind)
    /world/lookahead             Points3D per step, K points (if the log has look-ahead)
    /world/termination           Points3D, one row at the last step: "time limit" or the crash
    /plots/pos_error             |e|, e_x, e_y, e_z (m), e = pos - ref_pos
    /plots/speed                 speed, ref speed (m/s)
    /plots/attitude              geodesic attitude error, tilt, ref tilt (deg; tilt = angle of
                                 body z from the vertical)
    /plots/euler                 roll, pitch, yaw (unwrapped) and their references (deg);
                                 tracking tasks only (not flips, loops, inverted flight)
    /plots/rates                 p, q, r, p_ref, q_ref, r_ref (deg/s)
    /plots/action                one series per control (names from ``action_names``)
    /plots/reward/total          the reward of each step
    /plots/reward/terms          one series per reward term
    /plots/rotor_rpm, /plots/wind, /plots/training/<extra>   when present
    /events                      TextLog: start, gusts, manoeuvre phases, crash or end, and what
                                 `RerunSink.log_event` adds
    /legend                      TextDocument (static): what each colour means

Colours have one meaning each, in the scene and the plots alike (`LEGEND`): blue the aircraft
(flown path, measured values), orange the reference, pink tracking errors, yellow velocity,
purple wind, red a crash, green an end without one, grey/white the vehicle body/front.

Timelines: ``step`` (sequence) and ``sim_time`` (duration, s). The wall-clock ``log_time``
timeline is off so files are reproducible. The run's event log (`RerunSink.log_event` without
an episode) is a recording of its own, ``events``, on ``run_time`` (s) and ``train_step``.

Usage::

    sink = RerunSink("save", directory="logs/rerun")      # or RerunSink.from_spec("serve:9876")
    ...                                                    # per step, for a live viewer:
    if sink.live and len(recorder) % sink.chunk_steps == 0:
        sink.log_chunk(recorder.view(aircraft=...), name)
    sink.log_episode(recorder.finish(meta), name)          # whole episode (or the rest)
    sink.close()                                           # files complete, server stopped

Cost (2-core shared box at load 6, 1500 steps, all optional arrays): ``log_episode`` blocks
the caller ~30-40 ms in ``save`` mode (median 38 ms, against 23 ms before the trail, the tilt
and the larger layout) and about as long in ``serve`` / ``connect`` (connecting and finishing
run on a worker thread); a live 100-step chunk ~5 ms. A sink is not thread-safe.
"""

from __future__ import annotations

import json
import os
import re
import socket
import time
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
from flightrl.frames import geodesic_angle, quat_to_euler

Mode = Literal["off", "save", "serve", "connect"]
MODES: tuple[str, ...] = ("off", "save", "serve", "connect")
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
DEFAULT_BIND = "127.0.0.1"  # serve mode listens on this machine only unless told otherwise
_NAMESPACE = uuid.UUID("6f1c1f4e-57d1-4c5e-9f0e-6a3c1b2f7a10")  # flightrl recording ids

DEFAULT_QUAD = {"arm_length_m": 0.225, "arm_angle_deg": 45.0, "rotor_radius_m": 0.127,
                "n_rotors": 4}
DEFAULT_HELI = {"main_rotor_radius_m": 7.3, "mast_height_m": 1.2, "tail_boom_length_m": 8.5,
                "tail_rotor_radius_m": 1.3, "fuselage_half_size_m": [2.2, 0.5, 0.7]}

# Colours (RGB) by meaning: the same in the 3-D scene, the plots and the legend document.
ACTUAL = (30, 144, 255)  # blue: the aircraft, its flown path and measured values
REFERENCE = (255, 140, 0)  # orange: the reference (marker, axes, path, look-ahead, values)
ERROR = (227, 119, 194)  # pink: tracking errors (position, attitude)
VELOCITY = (240, 228, 66)  # yellow: the velocity arrow
WIND = (170, 110, 230)  # purple: the wind arrow and values
CRASH = (230, 40, 40)  # red: the crash marker
END = (40, 200, 80)  # green: the end marker of an episode without a crash
BODY = (170, 170, 170)  # grey: the vehicle's body, arms and rotors
FRONT = (245, 245, 245)  # white: the vehicle's front (nose arrow, front rotors)
# Series without one of those meanings (controls, reward, rotor speeds, training values).
NEUTRAL = [(23, 190, 207), (188, 189, 34), (140, 86, 75), (199, 199, 199), (158, 218, 229),
           (219, 219, 141), (196, 156, 148), (127, 127, 127)]

ARROW_S = 0.25  # s: velocity and wind arrows are drawn as the distance covered in this time
TRAIL_PIECE = 50  # steps: the flown-path trail's finished part is re-logged this often
TRAIL_MAX_POINTS = 2000  # points at most in one row of the trail's finished part
EULER_MAX_TILT_DEG = 60.0  # above this reference tilt the Euler-angle plot is left out
AEROBATIC = ("flip", "roll", "inverted-hover", "power-loop", "barrel-roll", "matty-flip")

LEGEND = f"""**Colours** (one meaning each, in the scene and in the plots)

- **blue**: the aircraft: its flown path (a trail up to the time cursor), measured values
- **orange**: the reference: marker, axes (long: heading x, short: up z), path, look-ahead
  points, reference values
- **pink**: tracking errors (position error, geodesic attitude error)
- **yellow**: velocity, drawn as the distance flown in {ARROW_S:g} s
- **purple**: wind, at the same scale
- **red**: crash marker, from the crash on, labelled with its reason
- **green**: end marker of an episode without a crash ("time limit")
- **grey / white**: the vehicle's body / its front (nose arrow, front rotors)

In the plots, x, y, z (p, q, r) components are the dark, middle and light shades of their
colour. Attitude: the geodesic error is the rotation angle between the attitude and the
reference's; tilt is the angle of the body z axis from the vertical (90 deg: on its side,
180 deg: upside down)."""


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
    euler: bool = True  # whether the Euler-angle plot is recorded (decided at the first data)
    last_t: float = 0.0  # sim time of the last step sent, s


class RerunSink:
    """Sends FlightLogs to Rerun according to `mode`.

    - ``off``: nothing (also forced by ``RERUN=off``).
    - ``save``: ``<directory>/<name>.rrd`` per episode, written atomically (`flightrl.atomic`)
      with the usual permissions (0644 under umask 022). A file that exists already is never
      replaced unless `overwrite`: the episode goes to ``<name>-2.rrd`` (``-3``, ...) instead;
      `log_episode` returns the path written.
    - ``serve``: hosts a gRPC server in this process on `grpc_port` (0 picks a free port),
      listening on `bind` (default 127.0.0.1; "0.0.0.0" exposes it, unauthenticated, to every
      host that can reach this one); with `web=True` also a web viewer on `web_port` whose URL
      is printed (no browser is opened). Rerun 0.41's web-viewer file server takes no bind
      address and listens on every interface; it serves the viewer's HTML/JS/Wasm only, the
      recordings stay on the gRPC server.
    - ``connect``: streams to an already running viewer at `url`; if it is unreachable, warns
      once and drops episodes until it is back.

    Each recording carries its layout (`blueprint(log)`) as the application's default; in
    serve / connect mode the sink's first episode also makes its layout the viewer's active one.
    The server announces no recording of its own, so a viewer lists the episodes only.
    `log_event` adds a line to an episode's event log, or to the run's own (``events``).

    Network failures never raise out of ``log_chunk`` / ``log_episode`` / ``log_event``; an
    invalid FlightLog raises ValueError.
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
        overwrite: bool = False,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown Rerun mode {mode!r}; expected one of {MODES}")
        self.mode: str = "off" if rerun_disabled() else mode
        self.application_id = application_id
        self.chunk_steps = int(chunk_steps)
        self.overwrite = bool(overwrite)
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
        self._reserved: set[Path] = set()  # .rrd paths this sink writes (save mode)
        self._activated = False  # a live viewer has been sent the blueprint as its active one
        self._run_events: _Episode | None = None  # the run's event log (`log_event`)
        self._t0 = time.monotonic()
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
        """Where ``save`` mode writes episode `name` if no file of that name exists: ``<directory>/
        <name>.rrd`` with unsafe characters replaced (None in the other modes)."""
        if self.mode != "save" or self.directory is None:
            return None
        return self.directory / f"{_safe_filename(name)}.rrd"

    def _new_path(self, name: str) -> Path:
        """recording_path(name), or with -2, -3, ... if that exists or this sink writes it."""
        path = self.recording_path(name)
        assert path is not None
        stem, k = path.stem, 2
        while not self.overwrite and (path in self._reserved or path.exists()):
            path, k = path.with_name(f"{stem}-{k}.rrd"), k + 1
        self._reserved.add(path)
        return path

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

    def log_event(self, text: str, t: float | None = None, *, level: str = "INFO",
                  episode: str | None = None, step: int | None = None) -> None:
        """Add a line to a text log, e.g. an evaluation result during training.

        With `episode` naming an episode still open (one `log_chunk` has been sent and
        `log_episode` not yet), the line goes to that recording's ``/events`` at its last step
        sent, at sim time `t` s (default: that step's). Otherwise it goes to the run's event log:
        a recording named ``events`` of the application ``<application_id>-events`` (save mode:
        ``<directory>/events.rrd``, complete after `close`) on the timelines ``run_time`` (`t` s,
        default the seconds since the sink was made) and, when `step` is given, ``train_step``
        (e.g. the env steps trained so far). `level` is a Rerun text-log level: TRACE, DEBUG,
        INFO, WARN or ERROR."""
        if not self.enabled:
            return
        ep = self._episodes.get(episode) if episode is not None else None
        if ep is not None and ep.rec is not None and ep.sent > 0:
            rec = ep.rec
            idx = [rr.TimeColumn("step", sequence=[ep.sent - 1]),
                   rr.TimeColumn("sim_time", duration=[float(t) if t is not None
                                                       else float(ep.last_t)])]
        else:
            ep = self._run_log()
            if ep is None or ep.rec is None:
                return
            rec = ep.rec
            idx = [rr.TimeColumn("run_time", duration=[float(t) if t is not None
                                                       else time.monotonic() - self._t0])]
            if step is not None:
                idx.append(rr.TimeColumn("train_step", sequence=[int(step)]))
        self._guard("event", lambda: rec.send_columns(
            "/events", indexes=idx, columns=rr.TextLog.columns(text=[str(text)], level=[level])))

    def _run_log(self) -> _Episode | None:
        """The run's event log recording, opened at the first `log_event` without an episode."""
        if self._run_events is None:
            ep = self._run_events = _Episode(rec=None)
            # An application of its own: viewers keep one layout per application, and this
            # one's (a text log) must not replace the episodes'.
            self._guard("events", lambda: self._open_stream(
                ep, "events", rrb.Blueprint(rrb.TextLogView(name="run events", origin="/events"),
                                            rrb.TimePanel(state="collapsed")),
                rec_id=str(uuid.uuid4()), app_id=f"{self.application_id}-events",
                activate=False))
        return self._run_events

    def flush(self) -> None:
        """Wait until every finished episode is fully written / sent."""
        while self._pending:
            self._pending.pop(0).result()
        self._report_failures()

    def close(self) -> None:
        """Close open episodes (data sent so far is kept), flush, and stop the server, if any."""
        for ep in [*self._episodes.values(), self._run_events]:
            if ep is not None and ep.rec is not None:
                self._guard("close", lambda ep=ep: self._close_rec(ep))
        self._episodes.clear()
        self._run_events = None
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
        # The server is hosted by a stream. A recording stream would announce a recording of its
        # own that never gets data: viewers listed it as an empty "<unknown>" recording, and a
        # viewer that opened it first made up a layout for the application, so the episodes'
        # blueprint (sent as the default, not the active one) was never applied. A blueprint
        # stream without an activation command announces nothing a viewer shows.
        self._host = _host_stream(self.application_id)
        server = rr.GrpcServerSink(bind_ip=bind, port=port, server_memory_limit=memory_limit)
        self._host.set_sinks(server)
        local = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind  # noqa: S104 - compared, not bound
        self.url = server.uri.replace(f"//{bind}:", f"//{local}:") if bind != local else server.uri
        self._addr = (local, port)
        print(f"Rerun gRPC server: {self.url}  (native viewer: rerun {self.url})", flush=True)
        if web:
            # Rerun 0.41's web-viewer server takes no bind address: it listens on every
            # interface. It serves only the viewer's HTML/JS/Wasm; the recordings stay on the
            # gRPC server above, on `bind`.
            rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=self.url)
            self.web_url = f"http://{local}:{web_port}/?url={quote(self.url, safe='')}"
            print(f"Rerun web viewer: open {self.web_url}  (its files are served on every "
                  "interface; the data only on " + f"{bind})", flush=True)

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
        ep.euler = show_euler(log)
        rec = self._open_stream(ep, name, blueprint(log, euler=ep.euler))
        rec.send_property("episode", _any_values(_episode_properties(log, name)))
        for path, archetype in _cached_static_scene(log, ep.euler):
            rec.log(path, archetype, static=True)

    def _open_stream(self, ep: _Episode, name: str, bp: rrb.Blueprint, *,
                     rec_id: str | None = None, app_id: str | None = None,
                     activate: bool = True) -> rr.RecordingStream:
        """A new recording named `name` with blueprint `bp`, to a file or a server (`activate`:
        the sink's first such recording makes `bp` the viewer's layout)."""
        _drop_finished_streams()
        app_id = app_id or self.application_id
        rec = rr.RecordingStream(app_id, recording_id=rec_id or recording_id(name, app_id),
                                 send_properties=False)
        rec.set_log_time_enabled(False)
        if self.mode == "save":
            ep.path = self._new_path(name)
            ep.tmp = atomic.temp_path(ep.path)
            _attach(rec, bp, path=ep.tmp)
        else:
            # Connecting can block for seconds if the server is going away; the stream buffers
            # what we log meanwhile and hands it to the gRPC sink once connected.
            active = activate and not self._activated
            self._activated = self._activated or activate
            self._pending.append(self._closer.submit(self._connect, rec, bp, active))
        ep.rec = rec
        rec.send_recording_name(name)
        return rec

    # -- sending --

    def _send_rows(self, ep: _Episode, log: FlightLog, hi: int, *, final: bool) -> None:
        rec = ep.rec
        assert rec is not None
        lo = ep.sent
        if hi > lo:
            send_steps(rec, log, lo, hi, euler=ep.euler)
            ep.sent, ep.last_t = hi, float(log.t[hi - 1])
        ep.events_sent = send_events(rec, log, ep.events_sent, final=final)
        if self.live and hi > 0:  # the reference path so far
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

    def _connect(self, rec: rr.RecordingStream, bp: rrb.Blueprint, active: bool = False) -> None:
        """Worker thread: attach the gRPC sink (`active`: make `bp` the viewer's layout now)."""
        try:
            _attach(rec, bp, url=self.url, make_active=active)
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


def static_scene(log: FlightLog, euler: bool = True) -> list[tuple[str, Any]]:
    """Static entities: world coordinates, vehicle geometry, reference marker, arrow and trail
    styles, series styles and the colour legend."""
    out: list[tuple[str, Any]] = [("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)]
    out += vehicle_geometry(log.aircraft, log.vehicle)
    size = _vehicle_size(log)
    out.append(("/world/reference/marker", rr.Points3D([[0.0, 0.0, 0.0]], radii=0.08 * size,
                                                      colors=[REFERENCE])))
    # Heading (x, long) and up (z, short), both in the reference's colour.
    out.append(("/world/reference/axes", rr.Arrows3D(
        vectors=[[0.8 * size, 0.0, 0.0], [0.0, 0.0, 0.4 * size]], colors=[REFERENCE, REFERENCE],
        radii=0.02 * size)))
    for part in ("head", "done"):
        out.append((f"/world/path/flown/{part}", rr.LineStrips3D.from_fields(
            colors=[ACTUAL], radii=0.02 * size)))
    out.append(("/world/velocity", rr.Arrows3D.from_fields(colors=[VELOCITY], radii=0.03 * size)))
    out.append(("/world/wind", rr.Arrows3D.from_fields(colors=[WIND], radii=0.03 * size)))
    out.append(("/world/lookahead", rr.Points3D.from_fields(colors=[REFERENCE],
                                                            radii=0.06 * size)))
    for path, style in series_styles(log, euler).items():
        names, colors, widths = zip(*style, strict=True)
        out.append((path, rr.SeriesLines(names=list(names), colors=list(colors),
                                          widths=list(widths))))
    out.append(("/legend", rr.TextDocument(LEGEND, media_type=rr.MediaType.MARKDOWN)))
    return out


_SCENES: dict[str, list[tuple[str, Any]]] = {}


def _cached_static_scene(log: FlightLog, euler: bool = True) -> list[tuple[str, Any]]:
    """static_scene, memoised on what it depends on (building it costs ~1.5 ms)."""
    key = _json([log.aircraft, log.vehicle, series_names(log, euler)])
    scene = _SCENES.get(key)
    if scene is None:
        if len(_SCENES) > 32:
            _SCENES.clear()
        scene = _SCENES[key] = static_scene(log, euler)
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
    """Static body-frame geometry under /world/vehicle (quadrotor or helicopter), grey with a
    white front (nose arrow, front rotors).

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
            ("/world/vehicle/fuselage", rr.Boxes3D(half_sizes=[half], colors=[BODY])),
            ("/world/vehicle/main_rotor", rr.LineStrips3D(
                [_circle([0, 0, mast], r_main, "z"), [[0, 0, 0.5 * mast], [0, 0, mast]]],
                colors=[BODY, BODY], radii=0.03)),
            ("/world/vehicle/tail_boom", rr.LineStrips3D(
                [[[0, 0, 0.2 * mast], [-boom, 0, 0.4 * mast]]], colors=[BODY], radii=0.08)),
            ("/world/vehicle/tail_rotor", rr.LineStrips3D(
                [_circle([-boom, 0.3, 0.4 * mast], r_tail, "y")], colors=[BODY], radii=0.03)),
            ("/world/vehicle/nose", rr.Arrows3D(vectors=[[2.0 * half[0], 0, 0]], colors=[FRONT],
                                                radii=0.05)),
        ]
    arm, r = float(g["arm_length_m"]), float(g["rotor_radius_m"])
    n = int(g["n_rotors"])
    angles = np.radians(float(g["arm_angle_deg"])) + 2 * np.pi * np.arange(n) / n
    hubs = np.stack([arm * np.cos(angles), arm * np.sin(angles), np.zeros(n)], axis=-1)
    # Front rotors (x > 0) white, rear grey, so the heading reads at a glance.
    rotor_colors = [FRONT if h[0] > 1e-9 else BODY for h in hubs]
    return [
        ("/world/vehicle/arms", rr.LineStrips3D([[[0, 0, 0], h] for h in hubs], colors=[BODY],
                                                radii=0.012)),
        ("/world/vehicle/rotors", rr.LineStrips3D([_circle(h, r, "z") for h in hubs],
                                                  colors=rotor_colors, radii=0.006)),
        ("/world/vehicle/nose", rr.Arrows3D(vectors=[[1.2 * arm, 0, 0]], colors=[FRONT],
                                            radii=0.01)),
    ]


def _manoeuvre_name(log: FlightLog) -> str:
    m = log.manoeuvre
    if isinstance(m, dict):
        return str(m.get("name", ""))
    return str(m or "").split(":")[0].strip().lower()


def tilt_deg(quat: np.ndarray) -> np.ndarray:
    """Angle of the body z axis from the world vertical, deg (0 level, 180 upside down), of
    (N, 4) quaternions (w, x, y, z)."""
    q = np.asarray(quat, float)
    up = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)  # world z component of body z
    return np.degrees(np.arccos(np.clip(up, -1.0, 1.0)))


def show_euler(log: FlightLog) -> bool:
    """Whether the Euler-angle plot means something: a tracking task, not an aerobatic one.

    False for the flips, loops and inverted flight (`AEROBATIC`) and for any reference that
    tilts beyond `EULER_MAX_TILT_DEG` in the steps logged so far: there roll, pitch and yaw jump
    by 180-360 deg (through pitch +-90 deg), which reads like a full turn that never happened."""
    if _manoeuvre_name(log) in AEROBATIC:
        return False
    n = log.n_steps
    return not (n and float(tilt_deg(log.ref_quat[:n]).max()) > EULER_MAX_TILT_DEG)


def _shade(c: tuple[int, int, int], f: float) -> tuple[int, int, int]:
    """c darkened (f < 0, towards black) or lightened (f > 0, towards white) by |f|."""
    target = 255 if f > 0 else 0
    return tuple(int(round(v + (target - v) * abs(f))) for v in c)  # type: ignore[return-value]


def _xyz(c: tuple[int, int, int]) -> list[tuple[int, int, int]]:
    """Dark, middle and light shades of c, for x, y, z (p, q, r) components."""
    return [_shade(c, -0.35), c, _shade(c, 0.45)]


def _neutral(k: int) -> list[tuple[int, int, int]]:
    return [NEUTRAL[i % len(NEUTRAL)] for i in range(k)]


def series_styles(log: FlightLog, euler: bool = True) -> dict[str, list[tuple[str, Any, float]]]:
    """Time-series entity -> (name, RGB colour, line width px) of each series, the columns of
    ``series_values``. Colours follow the scene's (`LEGEND`)."""
    def lines(names: list[str], colors: list, width: float = 1.5) -> list[tuple[str, Any, float]]:
        return [(n, c, width) for n, c in zip(names, colors, strict=True)]

    acts = list(log.action_names) or [f"u{i}" for i in range(log.n_actions)]
    styles: dict[str, list[tuple[str, Any, float]]] = {
        "/plots/pos_error": [("|e| m", ERROR, 2.5)] + lines(
            ["e_x m", "e_y m", "e_z m"], [_shade(ERROR, -0.45), _shade(ERROR, 0.35),
                                          _shade(ERROR, 0.7)]),
        "/plots/speed": lines(["speed m/s", "ref speed m/s"], [ACTUAL, REFERENCE]),
        "/plots/attitude": [("attitude error deg", ERROR, 2.5)] + lines(
            ["tilt deg", "ref tilt deg"], [ACTUAL, REFERENCE]),
        "/plots/rates": lines(["p deg/s", "q deg/s", "r deg/s", "p_ref deg/s", "q_ref deg/s",
                               "r_ref deg/s"], _xyz(ACTUAL) + _xyz(REFERENCE)),
        "/plots/action": lines(acts, _neutral(len(acts))),
        "/plots/reward/total": [("reward", NEUTRAL[0], 1.5)],
    }
    if euler:
        styles["/plots/euler"] = lines(["roll deg", "pitch deg", "yaw deg", "roll_ref deg",
                                        "pitch_ref deg", "yaw_ref deg"],
                                       _xyz(ACTUAL) + _xyz(REFERENCE))
    if log.reward_terms:
        terms = list(log.reward_terms)
        styles["/plots/reward/terms"] = lines(terms, _neutral(len(terms) + 1)[1:])
    if log.rotor_rpm is not None:
        k = log.rotor_rpm.shape[1]
        styles["/plots/rotor_rpm"] = lines([f"rotor{i} rpm" for i in range(k)], _neutral(k))
    if log.wind is not None:
        styles["/plots/wind"] = lines(["w_e m/s", "w_n m/s", "w_u m/s"], _xyz(WIND))
    for key, arr in log.extras.items():
        k = int(np.prod(np.shape(arr)[1:], dtype=int))
        names = [key] if k == 1 else [f"{key}[{i}]" for i in range(k)]
        styles[f"/plots/training/{key}"] = lines(names, _neutral(k))
    return styles


def series_names(log: FlightLog, euler: bool = True) -> dict[str, list[str]]:
    """Time-series entity -> series names (the columns of ``series_values``)."""
    return {path: [n for n, _, _ in style] for path, style in series_styles(log, euler).items()}


def series_values(log: FlightLog, hi: int, euler: bool = True) -> dict[str, np.ndarray]:
    """Time-series entity -> (hi, K) float64 values of steps [0, hi)."""
    pos, ref = np.asarray(log.pos[:hi], float), np.asarray(log.ref_pos[:hi], float)
    quat, ref_quat = np.asarray(log.quat[:hi], float), np.asarray(log.ref_quat[:hi], float)
    err = pos - ref
    vals: dict[str, np.ndarray] = {
        "/plots/pos_error": np.column_stack([np.linalg.norm(err, axis=1), err]),
        "/plots/speed": np.column_stack([np.linalg.norm(log.vel[:hi], axis=1),
                                         np.linalg.norm(log.ref_vel[:hi], axis=1)]),
        "/plots/attitude": np.column_stack([np.degrees(geodesic_angle(quat, ref_quat)),
                                            tilt_deg(quat), tilt_deg(ref_quat)]),
        "/plots/rates": np.degrees(np.column_stack([log.rates[:hi], log.ref_rates[:hi]])),
        "/plots/action": np.asarray(log.action[:hi], float),
        "/plots/reward/total": np.asarray(log.reward[:hi], float).reshape(hi, 1),
    }
    if euler:
        eul, eul_ref = np.degrees(quat_to_euler(quat)), np.degrees(quat_to_euler(ref_quat))
        # Unwrap yaw; keep the reference within +-180 deg of the actual heading.
        eul[:, 2] = np.degrees(np.unwrap(np.radians(eul[:, 2])))
        eul_ref[:, 2] = eul[:, 2] + (eul_ref[:, 2] - eul[:, 2] + 180.0) % 360.0 - 180.0
        vals["/plots/euler"] = np.column_stack([eul, eul_ref])
    if log.reward_terms:
        vals["/plots/reward/terms"] = np.column_stack([v[:hi] for v in log.reward_terms.values()])
    if log.rotor_rpm is not None:
        vals["/plots/rotor_rpm"] = np.asarray(log.rotor_rpm[:hi], float)
    if log.wind is not None:
        vals["/plots/wind"] = np.asarray(log.wind[:hi], float)
    for key, arr in log.extras.items():
        vals[f"/plots/training/{key}"] = np.asarray(arr[:hi], float).reshape(hi, -1)
    return vals


def send_steps(rec: rr.RecordingStream, log: FlightLog, lo: int, hi: int, *,
               euler: bool | None = None) -> None:
    """Send steps [lo, hi) of every time-indexed entity: one send_columns call per entity
    (`euler`: record the Euler-angle plot; None: `show_euler(log)`)."""
    euler = show_euler(log) if euler is None else euler
    n = hi - lo
    t = np.asarray(log.t[lo:hi], float)
    idx = [rr.TimeColumn("step", sequence=np.arange(lo, hi)), rr.TimeColumn("sim_time", duration=t)]
    pos = np.asarray(log.pos[lo:hi], float)
    xyzw = np.asarray(log.quat[lo:hi], float)[:, [1, 2, 3, 0]]  # Rerun wants (x, y, z, w)
    rec.send_columns("/world/vehicle", indexes=idx,
                     columns=rr.Transform3D.columns(translation=pos, quaternion=xyzw))
    ref_xyzw = np.asarray(log.ref_quat[lo:hi], float)[:, [1, 2, 3, 0]]
    rec.send_columns("/world/reference", indexes=idx, columns=rr.Transform3D.columns(
        translation=np.asarray(log.ref_pos[lo:hi], float), quaternion=ref_xyzw))
    rec.send_columns("/world/velocity", indexes=idx, columns=rr.Arrows3D.columns(
        origins=pos, vectors=ARROW_S * np.asarray(log.vel[lo:hi], float)))
    if log.wind is not None:
        rec.send_columns("/world/wind", indexes=idx, columns=rr.Arrows3D.columns(
            origins=pos, vectors=ARROW_S * np.asarray(log.wind[lo:hi], float)))
    if log.lookahead is not None and log.lookahead.shape[1] > 0:
        k = log.lookahead.shape[1]
        pts = np.asarray(log.lookahead[lo:hi], float).reshape(-1, 3)
        rec.send_columns("/world/lookahead", indexes=idx,
                         columns=rr.Points3D.columns(positions=pts).partition([k] * n))
    send_trail(rec, log, lo, hi)
    for path, values in series_values(log, hi, euler).items():
        v = values[lo:hi]
        if v.shape[1] == 0:
            continue
        rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(
            scalars=v.reshape(-1)).partition([v.shape[1]] * n))


def send_trail(rec: rr.RecordingStream, log: FlightLog, lo: int, hi: int) -> None:
    """The flown path up to each step of [lo, hi), as a trail that grows with time.

    At step i, ``/world/path/flown/head`` holds pos[P * (i // P) .. i] (P = TRAIL_PIECE), and
    ``/world/path/flown/done`` has a row at each step j = P, 2P, ... holding pos[0 .. j] (every
    k-th point past TRAIL_MAX_POINTS): latest-at the time cursor, the two draw the path flown
    until then. Logging the whole path at every step would be O(steps^2) points."""
    if hi <= lo:
        return
    pos = np.asarray(log.pos[:hi], float)
    t = np.asarray(log.t[:hi], float)
    p = TRAIL_PIECE
    steps = np.arange(lo, hi)
    rec.send_columns("/world/path/flown/head", indexes=[
        rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=t[lo:hi])],
        columns=rr.LineStrips3D.columns(strips=_strips(pos, *_ranges(p * (steps // p), steps))
                                        ).partition([1] * len(steps)))
    done = np.arange(max(p, p * -(-lo // p)), hi, p)  # rows at steps j in [lo, hi)
    if len(done):
        rec.send_columns("/world/path/flown/done", indexes=[
            rr.TimeColumn("step", sequence=done), rr.TimeColumn("sim_time", duration=t[done])],
            columns=rr.LineStrips3D.columns(strips=_strips(pos, *_joined([
                _thinned(j) for j in done]))).partition([1] * len(done)))


def _thinned(j: int) -> np.ndarray:
    """0 .. j, every k-th index for at most TRAIL_MAX_POINTS, always with j."""
    k = -(-(j + 1) // TRAIL_MAX_POINTS)
    idx = np.arange(0, j + 1, k)
    return idx if idx[-1] == j else np.append(idx, j)


def _ranges(starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(indices, offsets) of the index ranges starts[i] .. ends[i] (inclusive), concatenated."""
    lens = np.asarray(ends) - np.asarray(starts) + 1
    offsets = np.zeros(len(lens) + 1, np.int64)
    np.cumsum(lens, out=offsets[1:])
    return np.repeat(starts, lens) + (np.arange(offsets[-1]) - np.repeat(offsets[:-1], lens)), offsets


def _joined(indices: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(indices, offsets) of index arrays, concatenated."""
    offsets = np.zeros(len(indices) + 1, np.int64)
    np.cumsum([len(ix) for ix in indices], out=offsets[1:])
    return np.concatenate(indices), offsets


def _strips(pos: np.ndarray, idx: np.ndarray, offsets: np.ndarray) -> Any:
    """Line strips pos[idx[offsets[i]:offsets[i + 1]]] as one Arrow array, built with numpy
    (rerun's own conversion takes ~0.1 ms a strip); a list of arrays if this rerun's LineStrip3D
    type is not the list of float32 triples it is in 0.41."""
    import pyarrow as pa

    typ = getattr(rr.components.LineStrip3DBatch, "_ARROW_DATATYPE", None)
    try:
        flat = pa.array(pos[idx].astype(np.float32).ravel(), type=pa.float32())
        inner = pa.FixedSizeListArray.from_arrays(flat, type=typ.value_type)
        return pa.ListArray.from_arrays(pa.array(offsets.astype(np.int32), pa.int32()), inner,
                                        type=typ)
    except (AttributeError, TypeError, ValueError, pa.ArrowException):
        return [pos[idx[a:b]] for a, b in zip(offsets[:-1], offsets[1:], strict=True)]


def send_paths(rec: rr.RecordingStream, log: FlightLog, hi: int) -> None:
    """Static reference path of steps [0, hi) (re-sending replaces it)."""
    rec.log("/world/path/reference", rr.LineStrips3D([np.asarray(log.ref_pos[:hi], float)],
                                                     colors=[REFERENCE], radii=0.01), static=True)


def episode_events(log: FlightLog, *, final: bool = False) -> list[tuple[float, str, str]]:
    """(t s, level, text) of the start, meta events (gusts, manoeuvre phases), and with `final`
    the crash with its reason or the end, by time."""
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
        t_end = float(log.t[-1])
        tail = f"({verdict}, return {log.episode_return:.3f}, {log.n_steps} steps)"
        if log.terminated:
            out.append((t_end, "ERROR", f"crash: {_end_label(log)} at t = {t_end:.2f} s {tail}"))
        else:
            out.append((t_end, "WARN" if log.success is False else "INFO",
                        f"end: {_end_label(log)} {tail}"))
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
    """End marker at the last position, logged at the last step (so it shows from then on):
    red with the crash reason, or green with "time limit" (or how else the episode ended)."""
    if not log.n_steps:
        return
    i = log.n_steps - 1
    color = CRASH if log.terminated else END
    rec.send_columns("/world/termination", indexes=[
        rr.TimeColumn("step", sequence=[i]), rr.TimeColumn("sim_time", duration=[float(log.t[i])])],
        columns=rr.Points3D.columns(positions=[log.pos[i]], radii=[0.15 * _vehicle_size(log)],
                                    colors=[color], labels=[_end_label(log)],
                                    show_labels=[True]).partition([1]))


def _end_label(log: FlightLog) -> str:
    return log.reason or ("time limit" if log.truncated else "end")


def _legend_corner(values: list[np.ndarray], n_series: int) -> rrb.components.Corner2D:
    """The plot corner where a legend of `n_series` rows covers the fewest samples of
    `values` ((N, K) arrays over the same time axis), for a plot ~200 px tall."""
    C = rrb.components.Corner2D
    data = [v for v in values if v.size]
    if not data:
        return C.LeftTop
    y = np.concatenate([v for v in data], axis=1)
    n = y.shape[0]
    x = np.repeat(np.linspace(0.0, 1.0, n)[:, None], y.shape[1], axis=1).ravel()
    y = y.ravel()
    ok = np.isfinite(y)
    x, y = x[ok], y[ok]
    if not y.size:
        return C.LeftTop
    lo, hi = float(y.min()), float(y.max())
    y = (y - lo) / (hi - lo) if hi > lo else np.full_like(y, 0.5)
    h = min(0.9, 0.05 + 0.11 * n_series)  # legend height as a fraction of the plot
    w = 0.3
    boxes = {C.LeftTop: (x < w) & (y > 1 - h), C.RightTop: (x > 1 - w) & (y > 1 - h),
             C.LeftBottom: (x < w) & (y < h), C.RightBottom: (x > 1 - w) & (y < h)}
    order = list(boxes)
    return min(order, key=lambda c: (int(boxes[c].sum()), order.index(c)))


def blueprint(log: FlightLog, euler: bool | None = None) -> rrb.Blueprint:
    """Layout: the 3-D scene over the events (and the colour legend) on the left; on the right
    four rows of time series, each of full width, with tabs for the less used ones. Each
    legend sits in the corner its plot's data leaves freest; the time panel starts collapsed
    to its play bar, on the ``sim_time`` timeline."""
    euler = show_euler(log) if euler is None else euler
    names = series_names(log, euler)
    values = series_values(log, log.n_steps, euler)

    def ts(name: str, origin: str) -> rrb.TimeSeriesView:
        paths = [p for p in names if p == origin or p.startswith(origin + "/")]
        corner = _legend_corner([values[p] for p in paths], sum(len(names[p]) for p in paths))
        return rrb.TimeSeriesView(name=name, origin=origin,
                                  plot_legend=rrb.PlotLegend(corner=corner, visible=True))

    def row(*views: rrb.TimeSeriesView) -> Any:
        return views[0] if len(views) == 1 else rrb.Tabs(*views)

    attitude = [ts("attitude error and tilt (deg)", "/plots/attitude")]
    if euler:
        attitude.append(ts("roll, pitch, yaw (deg)", "/plots/euler"))
    more = [ts("actions", "/plots/action"), ts("reward", "/plots/reward/total")]
    if log.reward_terms:
        more.append(ts("reward terms", "/plots/reward/terms"))
    if log.extras:
        more.append(ts("training", "/plots/training"))
    if log.rotor_rpm is not None:
        more.append(ts("rotor rpm", "/plots/rotor_rpm"))
    if log.wind is not None:
        more.append(ts("wind (m/s)", "/plots/wind"))
    right = rrb.Vertical(
        row(ts("position error (m)", "/plots/pos_error"), ts("speed (m/s)", "/plots/speed")),
        row(*attitude),
        ts("body rates (deg/s)", "/plots/rates"),
        row(*more),
        row_shares=[1.0, 1.0, 1.3, 1.0],  # the rates' legend has six rows
    )
    left = rrb.Vertical(
        rrb.Spatial3DView(name="scene (ENU)", origin="/world"),
        rrb.Tabs(rrb.TextLogView(name="events", origin="/events"),
                 rrb.TextDocumentView(name="colours", origin="/legend")),
        row_shares=[3, 1],
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[1, 1]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="sim_time"),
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
            # A blueprint file (.rbl, e.g. a viewer's saved layout) holds no recording.
            chunks = reader.stream().to_chunks() if reader.recordings() or not \
                reader.blueprints() else []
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
    """Recording/application ids, the stored blueprint's views and panels, and the recording
    properties, of a .rrd file (or of a blueprint file, .rbl: no recording, no properties).

    Returns ``{"recording_ids", "application_ids", "has_blueprint", "views": [(class, origin)],
    "view_names": {name: (class, origin)}, "panels": {"blueprint_panel" | "selection_panel" |
    "time_panel": "hidden" | "collapsed" | "expanded"}, "properties": {group: {name: value}}}``.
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
    view_names: dict[str, tuple[str, str]] = {}
    panels: dict[str, str] = {}
    states = {1: "hidden", 2: "collapsed", 3: "expanded"}
    for bp in reader.blueprints():
        for c in reader.stream(store=bp).to_chunks():
            cols = dict(_data_columns(c))
            for cls, origin, name in zip(cols.get("ViewBlueprint:class_identifier", []),
                                         cols.get("ViewBlueprint:space_origin", []),
                                         cols.get("ViewBlueprint:display_name",
                                                  [None] * c.num_rows), strict=False):
                views.append((_first(cls), _first(origin)))
                if name is not None:
                    view_names[_first(name)] = (_first(cls), _first(origin))
            for key, column in cols.items():
                if key.endswith("Blueprint:state") and column:
                    state = _first(column[-1])
                    panels[c.entity_path.strip("/")] = states.get(state, str(state))
    return {
        "recording_ids": [s.recording_id for s in reader.recordings()],
        "application_ids": [s.application_id for s in reader.recordings()],
        "has_blueprint": bool(reader.blueprints()),
        "views": sorted(views),
        "view_names": dict(sorted(view_names.items())),
        "panels": panels,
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


def read_rrd_rows(path: str | os.PathLike, entity: str, *, static: bool = False
                  ) -> list[dict[str, Any]]:
    """The time-indexed rows of one entity (`static`: its static rows instead), ordered by
    ``step`` (then ``run_time``): one dict per row mapping each timeline (``step`` int,
    ``sim_time`` / ``run_time`` s, ...) and each data component (e.g. ``TextLog:text``) to its
    value; one-element lists are unwrapped."""
    import pyarrow as pa

    _, chunks = _reader(path)
    rows: list[dict[str, Any]] = []
    for c in chunks:
        if c.entity_path != entity or c.is_static != static:
            continue
        batch = c.to_record_batch()
        cols = {}
        for f, col in zip(batch.schema, batch.columns, strict=True):
            kind = (f.metadata or {}).get(b"rerun:kind")
            if kind == b"data":
                cols[f.name] = [_first(v) if isinstance(v, list) and len(v) == 1 else v
                                for v in col.to_pylist()]
            elif kind == b"index":
                if pa.types.is_duration(col.type):
                    values = (np.asarray(col.cast(pa.int64()).to_numpy(zero_copy_only=False))
                              * 1e-9).tolist()
                else:
                    values = col.to_pylist()
                cols[f.name] = values
        rows += [{k: v[i] for k, v in cols.items()} for i in range(batch.num_rows)]
    return sorted(rows, key=lambda r: (r.get("step", 0) or 0, r.get("run_time", 0.0) or 0.0))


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


def _host_stream(application_id: str) -> rr.RecordingStream:
    """A stream to host the gRPC server that announces no recording: a blueprint stream that
    is never activated (rerun 0.41); another rerun version: a recording stream."""
    try:
        return rr.RecordingStream._from_native(rr.bindings.new_blueprint(
            application_id=application_id, make_default=False, make_thread_default=False,
            default_enabled=True))
    except AttributeError:
        return rr.RecordingStream(application_id, recording_id=recording_id("server", application_id),
                                  send_properties=False)


def _attach(rec: rr.RecordingStream, bp: rrb.Blueprint, *, path: Path | None = None,
            url: str | None = None, make_active: bool = False) -> None:
    """`rec.save(path, default_blueprint=bp)` or `rec.connect_grpc(url, default_blueprint=bp)`;
    with `make_active` (gRPC), `bp` also replaces the layout the viewer shows now.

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
            if make_active:
                rec.send_blueprint(bp, make_active=True, make_default=True)
        return
    try:
        if path is not None:
            b.save(path=str(path), default_blueprint=storage, recording=rec.to_native(),
                   write_footer=True)
        else:
            b.connect_grpc(url=url, default_blueprint=None if make_active else storage,
                           recording=rec.to_native())
            if make_active:  # the storage can be handed over once
                b.send_blueprint(storage, True, True, recording=rec.to_native())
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
