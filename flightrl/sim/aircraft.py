"""Aircraft specs: which JSBSim model, how a normalised action maps onto its controls, its limits.

An action is always a vector in [-1, 1]; the environment maps it onto the model's control
properties around the hover command, so action 0 is hover.
"""

from __future__ import annotations

import dataclasses
import math
import types
import weakref
from dataclasses import dataclass, field

import numpy as np

from flightrl import frames
from flightrl.sim.jsbsim import InitialState, Simulator, State, silenced


@dataclass(frozen=True)
class AircraftSpec:
    """What the environment needs to know about one aircraft.

    control_props: JSBSim properties written every control step, one per action element.
    control_low / control_high: their physical range (action -1 and +1 map onto these).
    max_rate rad/s, max_speed m/s, min_agl m: the crash bounds (extreme state, ground contact).
    prespin_s: how long the rotors spin up at hover before each episode starts.
    geometry: sizes used to draw the vehicle (metres).
    Domain-randomisation knobs of the model (`flightrl.sim.perturb`; empty: the model has none):
    perturb_pointmasses: indices of its 0 kg point masses (centre, x+, x-, y+, y-, z+, z-);
    motor_names: the motors (rotors) that have a thrust and a time-constant knob, in order;
    thrust_scale_props: each one's thrust-scale property (1 nominal); lag_c1_props: each one's
    lag-filter c1 properties (1/s).
    """

    name: str
    model: str
    description: str
    control_props: tuple[str, ...]
    control_names: tuple[str, ...]
    control_low: tuple[float, ...]
    control_high: tuple[float, ...]
    rpm_props: tuple[str, ...] = ()
    rotor_obs: bool = False  # put rotor speed / nominal_rpm - 1 in the observation (helicopters)
    nominal_rpm: float = 0.0
    # rpm: the lowest main-rotor speed the model is trusted at (autorotation bound; 0 = none)
    min_rpm: float = 0.0
    max_rate: float = 60.0
    max_speed: float = 40.0
    min_agl: float = 0.1
    prespin_s: float = 0.4
    start_agl: float = 2.0  # m, default height of the start point (EnvConfig.origin_agl=None)
    geometry: dict = field(default_factory=dict)
    perturb_pointmasses: tuple[int, ...] = ()
    motor_names: tuple[str, ...] = ()
    thrust_scale_props: tuple[str, ...] = ()
    lag_c1_props: tuple[tuple[str, ...], ...] = ()

    @property
    def n_controls(self) -> int:
        return len(self.control_props)

    def hover_command(self, sim: Simulator) -> np.ndarray:
        """Control values that hold a hover, for this model loaded in `sim`."""
        raise NotImplementedError

    def prepare(self, sim: Simulator) -> None:
        """One-off set-up, called once by the environment right after loading the model (e.g. a
        start-up sequence). Default: nothing."""

    def reset(self, sim: Simulator, ic: InitialState, controls: dict[str, float]) -> State:
        """Start an episode at `ic` with `controls` held. Default: spin up for `prespin_s`."""
        return sim.reset(ic, controls, self.prespin_s)


@dataclass(frozen=True)
class QuadrotorSpec(AircraftSpec):
    def hover_command(self, sim: Simulator) -> np.ndarray:
        # Static thrust T = rho D^4 C_T0 (s n_max)^2 per rotor must carry the weight, with JSBSim's
        # gravitation less the centrifugal term of the Earth's spin at the equator (9.780 m/s^2).
        g = sim.get("accelerations/gravity-ft_sec2") * 0.3048 - 7.292115e-5**2 * 6378137.0
        weight_n = sim.get("inertia/mass-slugs") * 14.59390 * g
        rho_d4_ct0 = sim.get("motors/rho-d4-ct0")
        n_max = sim.get("motors/max-rps")
        s = np.sqrt(weight_n / (4.0 * rho_d4_ct0 * n_max**2))
        return np.full(4, s)

    def physics(self, sim: Simulator) -> dict:
        """Model constants a model-based controller needs, SI: mass kg, inertia kg m^2 (diagonal,
        FLU), g m/s^2 (effective), max_thrust N per rotor, arm m (x and y offset of each rotor),
        yaw_ratio m (rotor drag torque per newton of thrust)."""
        slug_ft2 = 1.355818
        g = sim.get("accelerations/gravity-ft_sec2") * 0.3048 - 7.292115e-5**2 * 6378137.0
        return {
            "mass": sim.get("inertia/mass-slugs") * 14.59390,
            "inertia": np.array([sim.get(f"inertia/i{a}-slugs_ft2") for a in ("xx", "yy", "zz")]) * slug_ft2,
            "g": g,
            "max_thrust": sim.get("motors/rho-d4-ct0") * sim.get("motors/max-rps") ** 2,
            "arm": 0.1591,
            "yaw_ratio": sim.get("motors/rho-d5-cq0") / sim.get("motors/rho-d4-ct0"),
        }


QUADROTOR = QuadrotorSpec(
    name="quadrotor",
    model="quadrotor",
    description="flightrl X quadrotor: 1.4 kg, 450 mm wheelbase, T/W 4.0, direct motor commands",
    control_props=tuple(f"fcs/motor-cmd-norm[{i}]" for i in range(4)),
    control_names=("front-right", "rear-left", "front-left", "rear-right"),
    control_low=(0.0,) * 4,
    control_high=(1.0,) * 4,
    rpm_props=tuple(f"motors/rpm[{i}]" for i in range(4)),
    nominal_rpm=4488.0,  # every motor at hover, 1.4 kg
    max_rate=60.0,
    max_speed=40.0,
    min_agl=0.1,
    prespin_s=0.4,
    geometry={"kind": "quadrotor", "arm_length": 0.225, "rotor_radius": 0.127},
    perturb_pointmasses=tuple(range(7)),
    motor_names=("front-right", "rear-left", "front-left", "rear-right"),
    thrust_scale_props=tuple(f"motors/thrust-scale[{i}]" for i in range(4)),
    lag_c1_props=tuple((f"motors/speed-lag-c1[{i}]",) for i in range(4)),
)

# ------------------------------------------------------------------------------ helicopters
LBF = 4.448222  # N per lbf
LBFFT = 1.355818  # N m per lbf ft (and kg m^2 per slug ft^2)
_HELI_CACHE: weakref.WeakKeyDictionary[Simulator, HeliModel] = weakref.WeakKeyDictionary()


@dataclass
class HeliModel:
    """A helicopter's hover trim and control derivatives, measured on the loaded model with the
    airframe held (`forces/hold-down`) in still air. SI units, body FLU. Controls are in the order
    of the spec's control_props: collective, lateral cyclic, longitudinal cyclic, pedal/tail.

    hover: hover controls. hover_quat: attitude (FLU -> ENU, heading 0) at which the hover rotor
    force is vertical. force: rotor force at hover, N (FLU). gains: 4x4, rows (body-z force N,
    roll, pitch, yaw moment N m) per unit of each control. rate_damping: 3x3, moment N m per
    rad/s of body rate. collective/thrust/yaw_moment: table over the collective range (other
    controls at hover) of body-z force N and yaw moment N m. thrust_per_climb: change of the
    body-z force with the climb speed along body z, N per m/s. edge_speed/edge_thrust: the gain of
    body-z force (N) with the edgewise air speed (m/s, translational lift). mass kg, inertia kg m^2 (diagonal),
    g m/s^2 (effective), nominal_rpm."""

    hover: np.ndarray
    hover_quat: np.ndarray
    force: np.ndarray
    gains: np.ndarray
    rate_damping: np.ndarray
    collective: np.ndarray
    thrust: np.ndarray
    yaw_moment: np.ndarray
    thrust_per_climb: float
    edge_speed: np.ndarray
    edge_thrust: np.ndarray
    mass: float
    inertia: np.ndarray
    g: float
    nominal_rpm: float


@dataclass(frozen=True)
class HelicopterSpec(AircraftSpec):
    """A single-main-rotor helicopter on JSBSim's FGRotor.

    Controls (in this order): collective, lateral cyclic, longitudinal cyclic, tail rotor / pedals.
    Their sense is the model's own and is measured (`HeliModel.gains`): for rc-heli + rolls right,
    + pitches nose down and + yaws nose right; the AH-1S's + pedal yaws nose left. Each episode the rotor spools up
    at the hover command with the airframe held (`prespin_s`), then the helicopter is released at
    the initial state. `setup` properties (governor on, ...) are written before every spool-up.
    The hover command is trimmed numerically on the held airframe (`HeliModel`).
    """

    setup: tuple[tuple[str, float], ...] = ()
    hover_guess: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    trim_settle_s: float = 0.4  # s of held flight per trim evaluation (servo, inflow, governor)

    def reset(self, sim: Simulator, ic: InitialState, controls: dict[str, float]) -> State:
        return sim.reset(ic, {**dict(self.setup), **controls}, self.prespin_s, hold_down=True)

    def hover_command(self, sim: Simulator) -> np.ndarray:
        return self.heli_model(sim).hover.copy()

    def physics(self, sim: Simulator) -> dict:
        """The `HeliModel` as a dict (mass kg, inertia kg m^2, g m/s^2, gains, ...)."""
        return dataclasses.asdict(self.heli_model(sim))

    def heli_model(self, sim: Simulator) -> HeliModel:
        """Trim and control derivatives for this model loaded in `sim` (measured once per sim)."""
        m = _HELI_CACHE.get(sim)
        if m is None:
            m = _HELI_CACHE[sim] = self._measure(sim)
        return m

    # ---------------------------------------------------------------------------- measuring
    def _held_start(self, sim: Simulator, controls: np.ndarray,
                    rates: np.ndarray | None = None) -> None:
        """Spool up at `controls` with the airframe held, then keep it held (at body `rates`)."""
        sim.reset(InitialState(pos=np.array([0.0, 0.0, 100.0])), self._controls(controls),
                  self.prespin_s, hold_down=True)
        self._hold(sim, rates)

    @staticmethod
    def _hold(sim: Simulator, rates: np.ndarray | None = None, vel: np.ndarray | None = None) -> None:
        """Hold the airframe level, moving at `vel` (m/s ENU) and turning at `rates` (rad/s FLU)."""
        # Engaging hold-down zeroes the velocities, so engage it before placing them.
        sim.set("forces/hold-down", 1.0)
        if rates is not None or vel is not None:
            sim._set_ic(InitialState(pos=np.array([0.0, 0.0, 100.0]),
                                     rates=np.zeros(3) if rates is None else rates,
                                     vel=np.zeros(3) if vel is None else vel))
            sim.run_ic()

    def _controls(self, u: np.ndarray) -> dict[str, float]:
        return {**dict(self.setup), **dict(zip(self.control_props, (float(x) for x in u), strict=True))}

    def _held_wrench(self, sim: Simulator, u: np.ndarray, seconds: float) -> np.ndarray:
        """Hold controls `u` for `seconds` on the held airframe; (force N, moment N m), FLU."""
        for name, value in zip(self.control_props, u, strict=True):
            sim.set(name, float(value))
        sim.step(int(round(seconds * sim.sim_hz)))
        f = [sim.get(f"forces/fb{a}-total-lbs") for a in "xyz"]
        m = [sim.get(f"moments/{a}-total-lbsft") for a in "lmn"]
        return np.array([f[0] * LBF, -f[1] * LBF, -f[2] * LBF, m[0] * LBFFT, -m[1] * LBFFT, -m[2] * LBFFT])

    def _measure(self, sim: Simulator) -> HeliModel:
        low, high = np.asarray(self.control_low), np.asarray(self.control_high)
        g = sim.get("accelerations/gravity-ft_sec2") * 0.3048 - 7.292115e-5**2 * 6378137.0
        mass = sim.get("inertia/mass-slugs") * 14.59390
        weight = mass * g
        u = np.clip(np.asarray(self.hover_guess, float), low, high)
        t = self.trim_settle_s
        self._held_start(sim, u)

        def residual(w: np.ndarray) -> np.ndarray:
            return np.array([np.linalg.norm(w[:3]) - weight, *w[3:]])

        # Newton on (|F| - W, L, M, N) with a finite-difference Jacobian, refreshed each step.
        step = 0.02 * (high - low)
        w = self._held_wrench(sim, u, 2 * t)
        for _ in range(6):
            jac = np.empty((4, 4))
            for i in range(4):
                du = np.zeros(4)
                du[i] = step[i]
                jac[:, i] = (residual(self._held_wrench(sim, u + du, t)) - residual(w)) / step[i]
            u = np.clip(u - np.linalg.solve(jac, residual(w)), low, high)
            w = self._held_wrench(sim, u, 2 * t)
            r = residual(w)
            if abs(r[0]) < 1e-3 * weight and np.all(np.abs(r[1:]) < 1e-3 * weight * 0.01):
                break
        gains = jac.copy()
        gains[0] = jac[0]  # |F| derivative ~ body-z force derivative at hover
        force = w[:3]
        # Attitude that makes the hover rotor force vertical: the shortest rotation from F to up.
        fhat = force / np.linalg.norm(force)
        axis = np.cross(fhat, [0.0, 0.0, 1.0])
        angle = math.atan2(np.linalg.norm(axis), fhat[2])
        hover_quat = frames.quat_from_axis_angle(axis / max(np.linalg.norm(axis), 1e-12), angle)
        # Rate damping: moments at held body rates (FGRotor's flapping sees the rates).
        damping = np.zeros((3, 3))
        for i in range(3):
            rates = np.zeros(3)
            rates[i] = 0.3
            self._hold(sim, rates)
            damping[:, i] = (self._held_wrench(sim, u, t)[3:] - w[3:]) / 0.3
        # Thrust change with the axial (climb) speed through the rotor, at +-1 m/s.
        axial = []
        for v in (1.0, -1.0):
            self._hold(sim, vel=np.array([0.0, 0.0, v]))
            axial.append(self._held_wrench(sim, u, t)[2])
        # Thrust gain with the edgewise speed (translational lift), along body x.
        edge_speeds = np.array([0.0, 1.5, 3.0, 4.5, 6.0, 9.0, 12.0, 16.0])
        edge = []
        for v in edge_speeds:
            self._hold(sim, vel=np.array([v, 0.0, 0.0]))
            edge.append(self._held_wrench(sim, u, t)[2])
        self._hold(sim, np.zeros(3))
        # Collective table (thrust and yaw moment), other controls at hover.
        cols = np.linspace(low[0], high[0], 9)
        table = np.array([self._held_wrench(sim, np.array([c, *u[1:]]), t) for c in cols])
        slug_ft2 = LBFFT
        inertia = np.array([sim.get(f"inertia/i{a}-slugs_ft2") for a in ("xx", "yy", "zz")]) * slug_ft2
        sim.set("forces/hold-down", 0.0)
        return HeliModel(hover=u, hover_quat=hover_quat, force=force, gains=gains,
                         rate_damping=damping, collective=cols, thrust=table[:, 2],
                         yaw_moment=table[:, 5], thrust_per_climb=(axial[0] - axial[1]) / 2.0,
                         edge_speed=edge_speeds, edge_thrust=np.array(edge) - edge[0],
                         mass=mass, inertia=inertia, g=g,
                         nominal_rpm=self.nominal_rpm)


RC_HELI = HelicopterSpec(
    name="rc-heli",
    model="rc-heli",
    description="flightrl 700-class aerobatic RC helicopter: 5 kg, R 0.79 m at 1800 rpm, "
                "collective +-12 deg, governed (FGRotor)",
    control_props=("fcs/collective-cmd-norm", "fcs/cyclic-lateral-cmd-norm",
                   "fcs/cyclic-longitudinal-cmd-norm", "fcs/tail-pitch-cmd-norm"),
    control_names=("collective", "lateral cyclic", "longitudinal cyclic", "tail pitch"),
    control_low=(-1.0,) * 4,
    control_high=(1.0,) * 4,
    rpm_props=("propulsion/engine[0]/rotor-rpm",),
    rotor_obs=True,
    nominal_rpm=1800.0,
    min_rpm=1080.0,  # 60 % of nominal: see aircraft/rc-heli/README.md
    max_rate=40.0,
    max_speed=40.0,
    min_agl=0.25,
    prespin_s=1.2,
    start_agl=10.0,  # room for flips and inverted flight
    setup=(("fcs/governor-active-norm", 1.0), ("fcs/governor-rpm-cmd", 1800.0)),
    hover_guess=(0.27, 0.0, 0.0, 0.19),
    trim_settle_s=0.4,
    geometry={"kind": "helicopter", "main_rotor_radius": 0.79, "mast_height": 0.235,
              "tail_boom_length": 0.93, "tail_rotor_radius": 0.139,
              "fuselage_half_size": [0.35, 0.08, 0.15]},
    perturb_pointmasses=tuple(range(7)),
    motor_names=("main rotor", "tail rotor"),
    thrust_scale_props=("fcs/main-rotor-pitch-scale", "fcs/tail-rotor-pitch-scale"),
    lag_c1_props=(("fcs/collective-servo-c1", "fcs/cyclic-lateral-servo-c1",
                   "fcs/cyclic-longitudinal-servo-c1"), ("fcs/tail-servo-c1",)),
)



class _Climb:
    """Reference for the start-up: min-jerk climb from (0, 0, z0) to the origin in `climb_s` s
    after `wait_s` s, heading 0, then hold. `sample(t)` gives arrays of shape (1, .)."""

    def __init__(self, z0: float, wait_s: float, climb_s: float):
        self.z0, self.wait_s, self.climb_s = z0, wait_s, climb_s

    def sample(self, t: float) -> types.SimpleNamespace:
        tau = min(max((float(np.atleast_1d(t)[0]) - self.wait_s) / self.climb_s, 0.0), 1.0)
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / self.climb_s
        dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / self.climb_s**2
        z = -self.z0
        return types.SimpleNamespace(
            pos=np.array([[0.0, 0.0, self.z0 + z * s]]), vel=np.array([[0.0, 0.0, z * ds]]),
            acc=np.array([[0.0, 0.0, z * dds]]), quat=np.array([[1.0, 0.0, 0.0, 0.0]]),
            rates=np.zeros((1, 3)))


@dataclass(frozen=True)
class AH1SSpec(HelicopterSpec):
    """JSBSim's bundled AH-1S Cobra, flown through its pilot inputs with its own RPM governor
    (its AFCS stays off: the controller or the policy is the stabiliser).

    JSBSim can trim it only on the ground (JSBSim issue #1139), so `prepare()` flies the start-up
    once: the helicopter stands on its skids (JSBSim ground trim), spools up with the governor,
    lifts off and climbs to the hover point under the helicopter baseline, hovers, and the hover
    state is snapshotted: its controls become the hover command and its attitude the episode's
    initial attitude (on top of the reference's). Episodes then spool up on the held airframe at
    those controls for `prespin_s` and start from the snapshot. The hover point is at least
    `min_hover_agl` above the ground (the skids are 2 m below the CG): a lower `origin_agl` is
    raised to it. Ground effect is on for the start-up and off in episodes (it is nil at 10 m+).
    """

    min_hover_agl: float = 10.0  # m
    ground_cg_agl: float = 2.05  # m, CG height standing on the skids
    startup: dict = field(default_factory=dict)  # filled by prepare(): the start-up's numbers

    def prepare(self, sim: Simulator) -> None:
        if sim in _HELI_CACHE:
            return
        sim.origin_agl = max(sim.origin_agl, self.min_hover_agl)
        held = self._measure(sim)  # control derivatives on the held airframe, at altitude
        _HELI_CACHE[sim] = held
        _HELI_CACHE[sim] = self._fly_startup(sim, held)

    def reset(self, sim: Simulator, ic: InitialState, controls: dict[str, float]) -> State:
        quat = frames.quat_mul(np.asarray(ic.quat, float), self.heli_model(sim).hover_quat)
        ic = dataclasses.replace(ic, quat=quat)
        return super().reset(sim, ic, controls)

    def heli_model(self, sim: Simulator) -> HeliModel:
        if sim not in _HELI_CACHE:
            self.prepare(sim)
        return _HELI_CACHE[sim]

    def _fly_startup(self, sim: Simulator, held: HeliModel) -> HeliModel:
        from flightrl.control.heli import HeliController

        fdm, dt = sim.fdm, 1.0 / 50.0
        substeps = max(1, int(round(sim.sim_hz * dt)))
        z_ground = self.ground_cg_agl - sim.origin_agl
        # 1. On the ground: skids on the ground, rotor at rest, JSBSim's ground trim.
        fdm.reset_to_initial_conditions(0)
        sim.set_wind(np.zeros(3), np.zeros(3))
        sim._set_ic(InitialState(pos=np.array([0.0, 0.0, z_ground])))
        sim.run_ic()
        for name, value in (*self.setup, ("propulsion/engine/groundeffect-scale-norm", 1.0)):
            sim.set(name, value)
        u = np.array([0.0, *held.hover[1:]])  # collective down, cyclic and pedals at trim
        for name, value in zip(self.control_props, u, strict=True):
            sim.set(name, float(value))
        with silenced():
            try:
                fdm["simulation/do_simple_trim"] = 2  # ground trim
                trimmed = True
            except Exception:  # noqa: BLE001 (JSBSim raises its own trim failure types)
                trimmed = False
        # 2. Spool up on the ground with the governor.
        sim.step(int(round(10.0 * sim.sim_hz)))
        rpm_ground = sim.get(self.rpm_props[0])
        # 3. Lift off and climb to the hover point with the controller, then hover.
        wait_s, climb_s, hover_s, average_s = 1.0, 15.0, 30.0, 5.0
        flight = types.SimpleNamespace(
            spec_aircraft=self, sim=sim, state=sim.state(), step_index=0, dt=dt,
            config=types.SimpleNamespace(lead_in_s=0.0), reference=_Climb(z_ground, wait_s, climb_s))
        flight.unwrapped = flight
        ctl = HeliController(flight)
        n = int(round((wait_s + climb_s + hover_s) / dt))
        log_u, log_pos = [], []
        for i in range(n):
            u = ctl.controls(flight)
            for name, value in zip(self.control_props, u, strict=True):
                sim.set(name, float(value))
            sim.step(substeps)
            flight.step_index = i + 1
            flight.state = sim.state()
            log_u.append(u)
            log_pos.append(flight.state.pos)
        k = int(round(average_s / dt))
        pos = np.array(log_pos[-int(round(hover_s / dt)):])
        st = flight.state
        roll, pitch, _ = frames.quat_to_euler(st.quat)
        hover = np.mean(log_u[-k:], axis=0)
        self.startup.update({
            "ground_trim": trimmed, "rotor_rpm_on_ground": rpm_ground,
            "rotor_rpm_hover": sim.get(self.rpm_props[0]),
            "hover_max_horizontal_error_m": float(np.max(np.linalg.norm(pos[:, :2], axis=1))),
            "hover_max_vertical_error_m": float(np.max(np.abs(pos[:, 2]))),
            "hover_controls": hover.tolist(), "hover_roll_pitch_deg": [math.degrees(roll), math.degrees(pitch)],
        })
        return dataclasses.replace(held, hover=hover,
                                   hover_quat=frames.quat_from_euler(roll, pitch, 0.0))


AH1S = AH1SSpec(
    name="ah1s",
    model="ah1s",
    description="JSBSim's bundled AH-1S Cobra: 8500 lb, 44 ft rotor at 324 rpm, own governor, "
                "AFCS off; ground trim, lift-off and hover snapshot at start-up",
    control_props=("fcs/collective-cmd-norm", "fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm",
                   "fcs/rudder-cmd-norm"),
    control_names=("collective", "lateral cyclic", "longitudinal cyclic", "pedals"),
    control_low=(0.0, -1.0, -1.0, -1.0),
    control_high=(1.0, 1.0, 1.0, 1.0),
    rpm_props=("propulsion/engine[0]/rotor-rpm",),
    rotor_obs=True,
    nominal_rpm=324.0,
    max_rate=5.0,
    max_speed=60.0,
    min_agl=2.5,
    prespin_s=8.0,
    start_agl=10.0,
    setup=(("fcs/rpm-governor-active-norm", 1.0), ("fcs/adj/collective-profile", 0.0),
           ("fcs/adj/center-sensitivity", 1.0), ("propulsion/engine/groundeffect-scale-norm", 0.0),
           ("ap/afcs/pitch-channel-active-norm", 0.0), ("ap/afcs/roll-channel-active-norm", 0.0),
           ("ap/afcs/yaw-channel-active-norm", 0.0), ("ap/afcs/altitude-channel-active-norm", 0.0)),
    hover_guess=(0.615, 0.19, -0.156, 0.39),
    trim_settle_s=1.0,
    geometry={"kind": "helicopter", "main_rotor_radius": 6.71, "mast_height": 2.0,
              "tail_boom_length": 8.1, "tail_rotor_radius": 1.3,
              "fuselage_half_size": [3.0, 0.5, 0.8]},
)

AIRCRAFT: dict[str, AircraftSpec] = {QUADROTOR.name: QUADROTOR, RC_HELI.name: RC_HELI,
                                     AH1S.name: AH1S}


def get_aircraft(name: str) -> AircraftSpec:
    """The spec named `name`; ValueError listing the valid names otherwise."""
    try:
        return AIRCRAFT[name]
    except KeyError:
        raise ValueError(
            f"unknown aircraft {name!r}; available: {', '.join(AIRCRAFT)}"
        ) from None
