"""Offscreen video frames of a flight, drawn with matplotlib, and a small MP4/GIF writer.

`FrameRenderer` draws one RGB frame (uint8, H x W x 3, default 640 x 480) of a 3-D scene in the
world ENU frame (m): the vehicle at its position with its attitude (quadrotor arms and rotor
discs, or a helicopter's rotor disc and tail boom, plus the body x/y/z axes), the trail of the
positions flown so far, the reference path and the current reference point, a drop line to the
floor, and a line of text (time s, distance to the reference point m, tilt deg). It takes plain
arrays only: a position
(3,) in m, a quaternion (w, x, y, z) rotating body FLU into world ENU, and reference points
(M, 3) in m. It is what ``FlightEnv(render_mode="rgb_array").render()`` returns, so
``gymnasium.wrappers.RecordVideo`` works on a FlightEnv unchanged (that wrapper needs
``moviepy``, which the ``plot`` extra installs).

Speed: one matplotlib figure and its 3-D axes are made once; each frame updates the data of the
existing artists and blits them over a cached background (axes, panes, ticks and the reference
path), so a frame costs a few milliseconds (bench/render_frames.py). The background is redrawn
only when the view box changes: a new reference path, or the vehicle leaving the box (the box
grows to hold it). Text is the dearest artist: the text line is redrawn every `text_every`
frames (default 10) and pasted back from a cached strip in between.

`VideoWriter` / `write_video` write frames to ``.mp4`` (imageio with its bundled ffmpeg) or
``.gif`` (imageio with Pillow), without gymnasium or moviepy; `video_of_log` makes a video of a
saved flight log (no re-simulation).

Needs the ``plot`` extra: ``pip install 'flightrl[plot]'``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from flightrl import frames

# Geometry defaults (m, deg), the same values `flightrl.viz.rerun` draws with; a flight log's or
# aircraft's ``vehicle`` dict overrides them (keys with or without the ``_m`` suffix).
QUAD_GEOMETRY = {"arm_length_m": 0.225, "arm_angle_deg": 45.0, "rotor_radius_m": 0.127,
                 "n_rotors": 4.0}
HELI_GEOMETRY = {"main_rotor_radius_m": 7.3, "mast_height_m": 1.2, "tail_boom_length_m": 8.5,
                 "tail_rotor_radius_m": 1.3}

_TRAIL_MAX = 5000  # positions kept in the trail (the oldest are dropped)
_CIRCLE = np.linspace(0.0, 2.0 * np.pi, 25)


def is_helicopter(aircraft: str, vehicle: dict[str, Any] | None = None) -> bool:
    """Helicopter if the aircraft name or ``vehicle["kind"]`` says so ("heli", "ah1s")."""
    text = f"{aircraft or ''} {(vehicle or {}).get('kind', '')}".lower()
    return "heli" in text or "ah1s" in text


def _geometry(aircraft: str, vehicle: dict[str, Any] | None) -> dict[str, float]:
    g = dict(HELI_GEOMETRY if is_helicopter(aircraft, vehicle) else QUAD_GEOMETRY)
    for key, value in (vehicle or {}).items():
        name = key if key.endswith(("_m", "_deg")) or key in g else f"{key}_m"
        if name in g and isinstance(value, (int, float)) and not isinstance(value, bool):
            g[name] = float(value)
    return g


def body_outline(aircraft: str = "quadrotor", vehicle: dict[str, Any] | None = None,
                 ) -> list[np.ndarray]:
    """The vehicle as polylines in the body FLU frame, m: a list of (P, 3) arrays.

    Quadrotor (keys arm_length_m, arm_angle_deg, rotor_radius_m, n_rotors): the arms (X layout)
    and one circle per rotor. Helicopter (main_rotor_radius_m, mast_height_m, tail_boom_length_m,
    tail_rotor_radius_m): the mast and main-rotor disc, the tail boom and the tail-rotor disc (in
    the body x-z plane).
    """
    g = _geometry(aircraft, vehicle)
    c, s = np.cos(_CIRCLE), np.sin(_CIRCLE)
    if is_helicopter(aircraft, vehicle):
        r, mast = g["main_rotor_radius_m"], g["mast_height_m"]
        boom, rt = g["tail_boom_length_m"], g["tail_rotor_radius_m"]
        disc = np.stack([r * c, r * s, np.full_like(c, mast)], axis=1)
        shaft = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, mast]])
        tail = np.array([[0.0, 0.0, 0.2 * mast], [-boom, 0.0, 0.4 * mast]])
        trotor = np.stack([-boom + rt * c, np.zeros_like(c), 0.4 * mast + rt * s], axis=1)
        return [disc, shaft, tail, trotor]
    arm, r, n = g["arm_length_m"], g["rotor_radius_m"], max(1, int(g["n_rotors"]))
    out = []
    for k in range(n):
        ang = np.deg2rad(g["arm_angle_deg"]) + 2.0 * np.pi * k / n
        hub = np.array([arm * np.cos(ang), arm * np.sin(ang), 0.0])
        out.append(np.stack([np.zeros(3), hub]))
        out.append(hub + np.stack([r * c, r * s, np.zeros_like(c)], axis=1))
    return out


def _size(aircraft: str, vehicle: dict[str, Any] | None) -> float:
    """Characteristic size of the vehicle (m): its largest body-frame extent."""
    return float(max(np.abs(p).max() for p in body_outline(aircraft, vehicle)))


class FrameRenderer:
    """Offscreen RGB frames (uint8, ``height x width x 3``) of a vehicle flying a reference.

    Args:
        width, height: frame size in pixels (default 640 x 480).
        aircraft: the aircraft name (picks quadrotor or helicopter geometry).
        vehicle: geometry overrides, as in a flight log's ``vehicle`` metadata (m).
        min_span: smallest side of the view box, m (default: 8 vehicle sizes, at least 1 m).
        vehicle_scale: the vehicle is drawn enlarged to at least this fraction of the view box
            side, so a 0.5 m quadrotor stays visible over a 20 m path (default 0.08; 0 = to scale).
        elev, azim: camera elevation and azimuth, deg (matplotlib's 3-D view angles).
        dpi: figure resolution; only the pixel size matters.

    Call `frame` once per step; the trail is kept here and starts again when ``t`` does not
    increase (a new episode) or on `reset`.
    """

    def __init__(self, width: int = 640, height: int = 480, *, aircraft: str = "quadrotor",
                 vehicle: dict[str, Any] | None = None, min_span: float | None = None,
                 vehicle_scale: float = 0.08, elev: float = 25.0, azim: float = -60.0,
                 dpi: float = 100.0) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        if int(width) < 16 or int(height) < 16:
            raise ValueError(f"frame size must be at least 16 x 16 pixels, got {width} x {height}")
        self.width, self.height = int(width), int(height)
        self.aircraft = aircraft
        self._outline = body_outline(aircraft, vehicle)
        self._size = _size(aircraft, vehicle)
        self.min_span = float(min_span) if min_span is not None else max(1.0, 8.0 * self._size)
        self.vehicle_scale = float(vehicle_scale)
        self.fig = Figure(figsize=(self.width / dpi, self.height / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        self.fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=1.0)
        ax = self.ax = self.fig.add_subplot(projection="3d")
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("east m")
        ax.set_ylabel("north m")
        ax.set_zlabel("up m")
        ax.tick_params(labelsize=7, pad=0)
        (self._ref_line,) = ax.plot([], [], [], color="0.55", lw=1.0, ls="--", label="reference")
        # Dynamic artists (blitted each frame), in drawing order.
        (self._trail,) = ax.plot([], [], [], color="tab:purple", lw=1.4, label="flown")
        # A dotted drop line from the vehicle to the floor, a marker where it lands.
        (self._drop,) = ax.plot([], [], [], color="0.5", lw=0.8, ls=":", marker="o", ms=4,
                                markevery=[1])
        (self._ref_pt,) = ax.plot([], [], [], "x", color="tab:orange", ms=8, mew=2,
                                  label="reference now")
        # The body outline as one polyline, its pieces separated by NaN rows.
        sep = np.full((1, 3), np.nan)
        self._outline_pts = np.concatenate([q for p in self._outline for q in (p, sep)])
        (self._body,) = ax.plot([], [], [], color="0.15", lw=1.6)
        self._axes = [ax.plot([], [], [], color=c, lw=2.0, label=f"body {n}")[0]
                      for c, n in (("tab:red", "x"), ("tab:green", "y"), ("tab:blue", "z"))]
        ax.legend(loc="upper right", fontsize=7, framealpha=0.8, ncols=2)
        self._text = self.fig.text(0.01, 0.99, "", fontsize=9, va="top", family="monospace")
        for art in self._dynamic() + [self._text]:
            art.set_animated(True)
        self.text_every = 10  # the text line is redrawn every this many frames (5 Hz at 50 fps)
        self._text_strip = None  # the rendered text line (an Agg region), reused between refreshes
        self._n_frames = 0
        self.n_backgrounds = 0  # full redraws of the background so far (the slow frames)
        self._bg = None
        self._ref_key: Any = None
        self._box: np.ndarray | None = None  # (2, 3): low and high corner, m
        self._trail_buf = np.empty((_TRAIL_MAX, 3))
        self._n_trail = 0
        self._last_t: float | None = None

    def _dynamic(self) -> list:
        return [self._trail, self._drop, self._ref_pt, self._body, *self._axes]

    def reset(self) -> None:
        """Forget the trail (a new episode)."""
        self._n_trail = 0
        self._last_t = None

    def close(self) -> None:
        """Release the figure."""
        self.fig.clear()
        self._bg = None

    # ----------------------------------------------------------------------- drawing
    def frame(self, pos: np.ndarray, quat: np.ndarray, *, ref_path: np.ndarray | None = None,
              ref_pos: np.ndarray | None = None, trail: np.ndarray | None = None,
              t: float | None = None, text: str | None = None) -> np.ndarray:
        """One frame: a new (height, width, 3) uint8 array.

        Args:
            pos: vehicle position (3,), m, ENU.
            quat: attitude (w, x, y, z), body FLU -> world ENU.
            ref_path: the whole reference path (M, 3), m (drawn dashed; sets the view box).
            ref_pos: the current reference point (3,), m.
            trail: positions flown so far (N, 3), m; None: the renderer's own trail (each
                call's ``pos`` appended).
            t: time, s (shown; a t that does not increase starts a new trail).
            text: the text line; default: time and the distance to ``ref_pos``.
        """
        pos = np.asarray(pos, dtype=float).reshape(3)
        rot = frames.quat_to_rotmat(frames.quat_normalize(np.asarray(quat, dtype=float)))
        if trail is None:
            if t is not None and self._last_t is not None and t <= self._last_t:
                self.reset()
            if np.all(np.isfinite(pos)):
                if self._n_trail == _TRAIL_MAX:
                    self._trail_buf[:-1] = self._trail_buf[1:]
                    self._n_trail -= 1
                self._trail_buf[self._n_trail] = pos
                self._n_trail += 1
            trail = self._trail_buf[: self._n_trail]
        else:
            trail = np.asarray(trail, dtype=float).reshape(-1, 3)
        self._last_t = t
        self._set_reference(ref_path, trail)
        self._grow_box(pos)
        if self._bg is None:
            self._draw_background()
        self._update(pos, rot, trail, ref_pos)
        self.canvas.restore_region(self._bg)
        # The text line: drawn (a few ms) only every `text_every` frames, else pasted back.
        if self._text_strip is None or text is not None or self._n_frames % self.text_every == 0:
            self._text.set_text(text if text is not None else self._caption(pos, rot, ref_pos, t))
            self.fig.draw_artist(self._text)
            self._text_strip = self.canvas.copy_from_bbox(self._strip_bbox())
        else:
            self.canvas.restore_region(self._text_strip)
        self._n_frames += 1
        for art in self._dynamic():
            self.ax.draw_artist(art)
        rgba = Image.frombuffer("RGBA", (self.width, self.height), self.canvas.buffer_rgba(),
                                "raw", "RGBA", 0, 1)
        return np.array(rgba.convert("RGB"))  # 10x faster than slicing off alpha in numpy

    def _strip_bbox(self):
        """The band at the top of the frame that holds the text line (display pixels)."""
        from matplotlib.transforms import Bbox

        h = min(self.height, 22 * self.fig.dpi / 100.0)
        return Bbox([[0, self.height - h], [self.width, self.height]])

    def _set_reference(self, ref_path: np.ndarray | None, trail: np.ndarray) -> None:
        if ref_path is None:
            key = None
        else:
            ref_path = np.asarray(ref_path, dtype=float).reshape(-1, 3)
            n = len(ref_path)
            ends = ref_path[[0, n // 2, n - 1]].tobytes() if n else b""
            key = (ref_path.__array_interface__["data"][0], ref_path.shape, ends)
        if key == self._ref_key and self._box is not None:
            return
        self._ref_key = key
        pts = [p for p in (ref_path, trail) if p is not None and len(p)]
        pts = np.concatenate(pts) if pts else np.zeros((1, 3))
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if ref_path is not None:
            self._ref_line.set_data_3d(ref_path[:, 0], ref_path[:, 1], ref_path[:, 2])
        else:
            self._ref_line.set_data_3d([], [], [])
        self._box = self._fit(pts if len(pts) else np.zeros((1, 3)))
        self._bg = None

    def _fit(self, pts: np.ndarray) -> np.ndarray:
        """The view box around `pts` (m): a margin, the longest side at least `min_span`, and
        each side at least 0.35 of the longest (drawn to one scale on all axes)."""
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        big = max(1.15 * half.max(), 0.5 * self.min_span)
        half = np.maximum(1.15 * half + 0.05 * big, 0.35 * big)  # flat paths keep some depth
        return np.stack([mid - half, mid + half])

    def _grow_box(self, pos: np.ndarray) -> None:
        box = self._box
        if not np.all(np.isfinite(pos)):
            return
        margin = 0.05 * (box[1] - box[0])
        if np.all(pos >= box[0] + margin) and np.all(pos <= box[1] - margin):
            return
        pts = np.stack([box[0], box[1], pos])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = 0.15 * (hi - lo).max()
        self._box = np.stack([np.minimum(lo, pos - pad), np.maximum(hi, pos + pad)])
        self._bg = None

    def _draw_background(self) -> None:
        lo, hi = self._box
        ax = self.ax
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(hi - lo, zoom=0.95)
        self.canvas.draw()  # animated artists are left out of the background
        self._bg = self.canvas.copy_from_bbox(self.fig.bbox)
        self.n_backgrounds += 1
        self._text_strip = None

    def _scale(self) -> float:
        """How much the vehicle is enlarged (>= 1)."""
        lo, hi = self._box
        return max(1.0, self.vehicle_scale * float((hi - lo).max()) / max(self._size, 1e-9))

    def _update(self, pos: np.ndarray, rot: np.ndarray, trail: np.ndarray,
                ref_pos: np.ndarray | None) -> None:
        scale = self._scale()
        self._trail.set_data_3d(trail[:, 0], trail[:, 1], trail[:, 2])
        floor = self._box[0, 2]
        self._drop.set_data_3d([pos[0], pos[0]], [pos[1], pos[1]], [pos[2], floor])
        if ref_pos is not None:
            r = np.asarray(ref_pos, dtype=float).reshape(3)
            self._ref_pt.set_data_3d([r[0]], [r[1]], [r[2]])
        else:
            self._ref_pt.set_data_3d([], [], [])
        w = self._outline_pts @ (rot * scale).T + pos
        self._body.set_data_3d(w[:, 0], w[:, 1], w[:, 2])
        axis_len = 1.3 * self._size * scale
        for k, line in enumerate(self._axes):
            end = pos + axis_len * rot[:, k]
            line.set_data_3d([pos[0], end[0]], [pos[1], end[1]], [pos[2], end[2]])

    def _caption(self, pos: np.ndarray, rot: np.ndarray, ref_pos: np.ndarray | None,
                 t: float | None) -> str:
        """Time (s), distance to the reference point (m), tilt (deg), vehicle enlargement."""
        parts = [] if t is None else [f"t {t:.1f}s"]
        if ref_pos is not None:
            err = float(np.linalg.norm(pos - np.asarray(ref_pos, dtype=float).reshape(3)))
            parts.append(f"err {err:.3f}m")
        tilt = float(np.degrees(np.arccos(np.clip(rot[2, 2], -1.0, 1.0))))
        parts.append(f"tilt {tilt:.0f}\N{DEGREE SIGN}")
        scale = self._scale()
        if scale >= 1.05:
            parts.append(f"vehicle x{scale:.1f}")
        return "  ".join(parts)


# --------------------------------------------------------------------------------- writing
class VideoWriter:
    """Write RGB frames (uint8, H x W x 3, all the same size) to an ``.mp4`` or ``.gif`` file.

    MP4 goes through imageio's ffmpeg plugin (the ``imageio-ffmpeg`` package ships an ffmpeg
    binary; H.264, yuv420p), GIF through imageio's Pillow plugin. `fps` is frames per second.
    Use as a context manager, or call `close`.
    """

    def __init__(self, path: str | os.PathLike, fps: float = 50.0) -> None:
        import imageio.v2 as imageio

        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in (".mp4", ".gif"):
            raise ValueError(f"{self.path}: video must be .mp4 or .gif")
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = float(fps)
        self.n_frames = 0
        if suffix == ".mp4":
            self._w = imageio.get_writer(self.path, format="FFMPEG", mode="I", fps=self.fps,
                                         codec="libx264", pixelformat="yuv420p",
                                         macro_block_size=2, ffmpeg_log_level="error")
        else:
            self._w = imageio.get_writer(self.path, format="GIF", mode="I",
                                         duration=1000.0 / self.fps, loop=0)

    def append(self, frame: np.ndarray) -> None:
        """Add one frame (H, W, 3) uint8."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"a frame must be uint8 (H, W, 3), got {frame.dtype} {frame.shape}")
        self._w.append_data(frame)
        self.n_frames += 1

    def close(self) -> Path:
        """Finish the file; return its path."""
        if self._w is not None:
            self._w.close()
            self._w = None
        return self.path

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_video(frames_: Iterable[np.ndarray], path: str | os.PathLike, fps: float = 50.0) -> Path:
    """Write all `frames_` (uint8 H x W x 3) to `path` (.mp4 or .gif) at `fps`; return the path."""
    with VideoWriter(path, fps) as w:
        for f in frames_:
            w.append(f)
    return Path(path)


def video_of_log(log: Any, path: str | os.PathLike, *, every: int = 1, fps: float | None = None,
                 width: int = 640, height: int = 480) -> Path:
    """Write a flight log (`flightrl.flightlog.FlightLog` or a ``.npz`` path) as a video.

    One frame per `every` logged steps (or, with `fps`, the step stride nearest that frame
    rate), played in real time (frame rate = the log's agent rate / the stride); the scene is
    `FrameRenderer`'s. Returns the path (.mp4 or .gif).
    """
    from flightrl import flightlog

    if not isinstance(log, flightlog.FlightLog):
        log = flightlog.load(log)
    n = log.n_steps
    if n == 0:
        raise ValueError("the flight log has no steps")
    rate = float(log.agent_rate_hz) if log.agent_rate_hz else (
        1.0 / float(np.median(np.diff(log.t))) if n > 1 else 50.0)
    if fps is not None:
        every = round(rate / fps) if fps > 0 else 1
    every = max(1, int(every))
    r = FrameRenderer(width, height, aircraft=log.aircraft or "quadrotor", vehicle=log.vehicle)
    try:
        with VideoWriter(path, fps=rate / every) as w:
            for i in range(0, n, every):
                w.append(r.frame(log.pos[i], log.quat[i], ref_path=log.ref_pos,
                                 ref_pos=log.ref_pos[i], trail=log.pos[: i + 1],
                                 t=float(log.t[i])))
    finally:
        r.close()
    return Path(path)


def read_video(path: str | os.PathLike) -> np.ndarray:
    """All frames of a video file as one (N, H, W, 3) uint8 array (for checks and tests)."""
    import imageio.v2 as imageio

    reader = imageio.get_reader(path)
    try:
        return np.stack([np.asarray(f)[..., :3] for f in reader])
    finally:
        reader.close()
