"""The thin JSBSim wrapper: silent model loading, initial conditions, SI/ENU state, health checks.

JSBSim works in feet, NED and FRD; everything this module returns is SI, world ENU and body FLU
(see `flightrl.frames`). The world origin is the point (lat 0, lon 0) at `origin_agl` metres above
a flat sea-level terrain, so positions are relative to the episode's start point.

The model is loaded once. `reset()` re-initialises it in well under a millisecond: JSBSim's
`run_ic()` keeps FCS filter states, which is how rotors start already spinning at hover.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import jsbsim
import numpy as np

from flightrl import frames

FT = 0.3048  # m per ft
KTS_PER_FPS = 0.592484
_PACKAGE_AIRCRAFT = Path(__file__).resolve().parent.parent / "aircraft_models"
_SOURCE_AIRCRAFT = Path(__file__).resolve().parent.parent.parent / "aircraft"


def aircraft_dir() -> Path:
    """The folder of flightrl's own JSBSim models (inside the wheel, or the source checkout)."""
    return _PACKAGE_AIRCRAFT if _PACKAGE_AIRCRAFT.is_dir() else _SOURCE_AIRCRAFT


def own_models() -> list[str]:
    root = aircraft_dir()
    return sorted(p.name for p in root.iterdir() if (p / f"{p.name}.xml").is_file())


def bundled_models() -> list[str]:
    root = Path(jsbsim.get_default_root_dir()) / "aircraft"
    return sorted(p.name for p in root.iterdir() if (p / f"{p.name}.xml").is_file())


@contextlib.contextmanager
def silenced():
    """Send stdout/stderr to /dev/null, at the file-descriptor level (C++ output) and at the
    Python level (jsbsim's Python module writes its banner through sys.stdout, which pytest,
    Jupyter and loggers replace)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


@dataclass
class InitialState:
    """Where an episode starts, relative to the origin. ENU/FLU, SI units."""

    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    rates: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s, body FLU

    def as_dict(self) -> dict:
        return {k: np.asarray(getattr(self, k), float).tolist() for k in ("pos", "vel", "quat", "rates")}


class State:
    """Vehicle state. pos m (ENU, relative to origin), vel m/s ENU, quat body FLU -> ENU,
    rates rad/s FLU, specific_force m/s^2 FLU (what an accelerometer reads), agl m (CG height),
    rot the 3x3 rotation matrix of quat, fault '' when healthy, else why not (nan, ground
    contact, extreme body rate/speed).

    `values` holds the same numbers as Python floats for hot paths: pos 0:3, vel 3:6, quat
    6:10, rates 10:13, specific_force 13:16, rot 16:25 (row-major). The numpy views are made
    on first use, so a training step that only needs `values` never builds them.
    """

    __slots__ = ("values", "agl", "fault", "_flat")

    def __init__(self, values: list[float], agl: float, fault: str = "") -> None:
        self.values, self.agl, self.fault, self._flat = values, agl, fault, None

    def _array(self) -> np.ndarray:
        if self._flat is None:
            self._flat = np.array(self.values)
        return self._flat

    pos = property(lambda self: self._array()[0:3])
    vel = property(lambda self: self._array()[3:6])
    quat = property(lambda self: self._array()[6:10])
    rates = property(lambda self: self._array()[10:13])
    specific_force = property(lambda self: self._array()[13:16])
    rot = property(lambda self: self._array()[16:25].reshape(3, 3))

    def __repr__(self) -> str:
        return (f"State(pos={self.pos}, vel={self.vel}, quat={self.quat}, rates={self.rates}, "
                f"agl={self.agl:.3f}, fault={self.fault!r})")


class Simulator:
    """One JSBSim FDM with a loaded model.

    Args:
        model: a model in flightrl's `aircraft/` folder or one bundled with jsbsim (e.g. "ah1s").
        sim_hz: physics rate in Hz.
        origin_agl: height of the world origin above the ground, m.
        max_rate, max_speed, min_agl: health bounds of `State.fault` (rad/s, m/s, CG height m).
    """

    def __init__(self, model: str, sim_hz: float = 500.0, origin_agl: float = 2.0,
                 max_rate: float = 60.0, max_speed: float = 40.0, min_agl: float = 0.1):
        ours, bundled = own_models(), bundled_models()
        if model not in ours and model not in bundled:
            raise ValueError(
                f"unknown JSBSim model {model!r}; flightrl models: {', '.join(ours)}; "
                f"bundled with jsbsim: {', '.join(bundled)}"
            )
        if not (sim_hz > 0 and math.isfinite(sim_hz)):
            raise ValueError(f"sim_hz must be a positive number, got {sim_hz!r}")
        self.model = model
        self.sim_hz = float(sim_hz)
        self.dt = 1.0 / self.sim_hz
        self.origin_agl = float(origin_agl)
        self.max_rate, self.max_speed, self.min_agl = float(max_rate), float(max_speed), float(min_agl)
        with silenced():
            fdm = jsbsim.FGFDMExec(None)
            fdm.set_debug_level(0)
            if model in ours:
                fdm.set_aircraft_path(str(aircraft_dir()))
            # dt must be set before loading: FCS filters compute their coefficients at load time.
            fdm.set_dt(self.dt)
            if not fdm.load_model(model):
                raise RuntimeError(f"JSBSim failed to load model {model!r}")
            fdm["ic/terrain-elevation-ft"] = 0.0
            fdm["ic/lat-geod-deg"] = 0.0
            fdm["ic/long-gc-deg"] = 0.0
            fdm["ic/h-agl-ft"] = self.origin_agl / FT
            fdm.run_ic()
        self.fdm = fdm
        self._pm = fdm.get_property_manager()
        self._nodes: dict[str, object] = {}
        names = [
            "position/ecef-y-ft", "position/ecef-z-ft", "position/h-agl-ft",
            "velocities/v-east-fps", "velocities/v-north-fps", "velocities/v-down-fps",
            "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
            "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
            "forces/fbx-total-lbs", "forces/fby-total-lbs", "forces/fbz-total-lbs",
            "inertia/mass-slugs",
        ]
        self._state_getters = [self.node(n).get_double_value for n in names]
        self._wind_nodes = [self.node(f"atmosphere/wind-{a}-fps") for a in ("north", "east", "down")]
        self._gust_nodes = [self.node(f"atmosphere/gust-{a}-fps") for a in ("north", "east", "down")]
        self.time = 0.0

    # ----------------------------------------------------------------------------- properties
    def node(self, name: str):
        """A cached JSBSim property node (about 0.03 us a read through get_double_value)."""
        n = self._nodes.get(name)
        if n is None:
            n = self._pm.get_node(name, False)
            if n is None:
                raise KeyError(f"JSBSim model {self.model!r} has no property {name!r}")
            self._nodes[name] = n
        return n

    def get(self, name: str) -> float:
        return self.node(name).get_double_value()

    def set(self, name: str, value: float) -> None:
        self.node(name).set_double_value(float(value))

    # ------------------------------------------------------------------------------- stepping
    def reset(self, ic: InitialState, controls: dict[str, float] | None = None,
              prespin_s: float = 0.0, hold_down: bool = False) -> State:
        """Re-initialise to `ic`. With `controls` and `prespin_s`, those controls are first held for
        `prespin_s` seconds from a fixed state (rotors spin up), then the vehicle is placed at `ic`
        with its rotors spinning. Deterministic: the same ic gives the same state bit for bit.
        `hold_down`: keep the airframe fixed during the prespin (JSBSim `forces/hold-down`), so
        the rotors spool up in still air (helicopters)."""
        fdm = self.fdm
        # --- hold-down prespin (helicopters): the re-initialisation runs the rotor model
        # once at the current initial condition, and FGRotor keeps that inflow, so start it from
        # the same state every time ---
        if hold_down:
            self._set_ic(InitialState(pos=np.array([0.0, 0.0, 100.0])))
        # --- end ---
        fdm.reset_to_initial_conditions(0)
        self.set_wind(np.zeros(3), np.zeros(3))
        if controls and prespin_s > 0:
            self._set_ic(InitialState(pos=np.array([0.0, 0.0, 100.0])))
            self.run_ic()
            for name, value in controls.items():
                self.set(name, value)
            # --- hold-down prespin (helicopters) ---
            if hold_down:
                fdm["forces/hold-down"] = 1.0
            for _ in range(int(round(prespin_s * self.sim_hz))):
                fdm.run()
            if hold_down:
                fdm["forces/hold-down"] = 0.0
            # --- end hold-down prespin ---
        elif controls:
            for name, value in controls.items():
                self.set(name, value)
        self._set_ic(ic)
        self.run_ic()
        self.time = 0.0
        return self.state()

    def run_ic(self) -> None:
        """JSBSim's run_ic() with the initial condition's wind cancelled.

        JSBSim's initial condition stores airspeed and derives its wind as (air - ground)
        velocity, so it carries a history-dependent round-off wind (~1e-16 ft/s) that run_ic()
        applies while it computes the first forces and fills the integrators' derivative
        history. A gust of exactly minus that wind makes the total exactly zero (x + -x == 0),
        so episodes are bitwise reproducible whatever the env flew before."""
        ic_wind = [self.get(f"ic/vw-{a}-fps") for a in ("north", "east", "down")]
        for node, w in zip(self._gust_nodes, ic_wind, strict=True):
            node.set_double_value(-w)
        self.fdm.run_ic()
        self.set_wind(np.zeros(3), np.zeros(3))

    def _set_ic(self, ic: InitialState) -> None:
        fdm = self.fdm
        pos = np.asarray(ic.pos, float)
        # At (lat 0, lon 0), ENU east/north map to longitude/latitude; WGS84 radii there.
        fdm["ic/lat-geod-rad"] = pos[1] / 6335439.327
        fdm["ic/long-gc-rad"] = pos[0] / 6378137.0
        fdm["ic/h-agl-ft"] = (self.origin_agl + pos[2]) / FT
        phi, theta, psi = frames.ned_euler_from_enu_quat(frames.quat_normalize(ic.quat))
        fdm["ic/phi-rad"], fdm["ic/theta-rad"], fdm["ic/psi-true-rad"] = phi, theta, psi
        v = np.asarray(ic.vel, float) / FT
        fdm["ic/vn-fps"], fdm["ic/ve-fps"], fdm["ic/vd-fps"] = v[1], v[0], -v[2]
        w = np.asarray(ic.rates, float)
        fdm["ic/p-rad_sec"], fdm["ic/q-rad_sec"], fdm["ic/r-rad_sec"] = w[0], -w[1], -w[2]

    def step(self, n: int = 1) -> None:
        """Advance the physics by n steps of dt."""
        run = self.fdm.run
        for _ in range(n):
            run()
        self.time += n * self.dt

    def set_wind(self, mean_enu: np.ndarray, gust_enu: np.ndarray) -> None:
        """Steady wind and gust velocity, m/s ENU, written to JSBSim's NED ft/s properties."""
        for nodes, v in ((self._wind_nodes, mean_enu), (self._gust_nodes, gust_enu)):
            nodes[0].set_double_value(float(v[1]) / FT)
            nodes[1].set_double_value(float(v[0]) / FT)
            nodes[2].set_double_value(-float(v[2]) / FT)

    # --------------------------------------------------------------------------------- state
    def state(self) -> State:
        """The current state, plus `fault`: '' when healthy, else the reason it is not."""
        (ey, ez, agl, ve, vn, vd, phi, theta, psi, p, q, r, fx, fy, fz, mass) = [
            get() for get in self._state_getters
        ]
        w, x, y, z = frames.enu_flu_quat_from_ned_euler(phi, theta, psi)
        k = 4.448222 / (mass * 14.59390)  # specific force: lbf -> N over slug -> kg
        values = [
            ey * FT, ez * FT, agl * FT - self.origin_agl, ve * FT, vn * FT, -vd * FT,
            w, x, y, z, p, -q, -r, fx * k, -fy * k, -fz * k,
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ]
        fault = ""
        if not math.isfinite(ey + ez + agl + ve + vn + vd + phi + theta + psi + p + q + r):
            fault = "nan"
        elif agl * FT < self.min_agl:
            fault = "ground contact"
        elif max(abs(p), abs(q), abs(r)) > self.max_rate:
            fault = "extreme body rate"
        elif (ve * ve + vn * vn + vd * vd) * (FT * FT) > self.max_speed * self.max_speed:
            fault = "extreme speed"
        return State(values, agl * FT, fault)
