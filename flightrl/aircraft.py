"""Aircraft specs: which JSBSim model, how a normalised action maps onto its controls, its limits.

An action is always a vector in [-1, 1]; the environment maps it onto the model's control
properties around the hover command, so action 0 is hover.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flightrl.sim import Simulator


@dataclass(frozen=True)
class AircraftSpec:
    """What the environment needs to know about one aircraft.

    control_props: JSBSim properties written every control step, one per action element.
    control_low / control_high: their physical range (action -1 and +1 map onto these).
    max_rate rad/s, max_speed m/s, min_agl m: the crash bounds (extreme state, ground contact).
    prespin_s: how long the rotors spin up at hover before each episode starts.
    geometry: sizes used to draw the vehicle (metres).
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
    max_rate: float = 60.0
    max_speed: float = 40.0
    min_agl: float = 0.1
    prespin_s: float = 0.4
    geometry: dict = field(default_factory=dict)

    @property
    def n_controls(self) -> int:
        return len(self.control_props)

    def hover_command(self, sim: Simulator) -> np.ndarray:
        """Control values that hold a hover, for this model loaded in `sim`."""
        raise NotImplementedError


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
    max_rate=60.0,
    max_speed=40.0,
    min_agl=0.1,
    prespin_s=0.4,
    geometry={"kind": "quadrotor", "arm_length": 0.225, "rotor_radius": 0.127},
)

AIRCRAFT: dict[str, AircraftSpec] = {QUADROTOR.name: QUADROTOR}


def get_aircraft(name: str) -> AircraftSpec:
    """The spec named `name`; ValueError listing the valid names otherwise."""
    try:
        return AIRCRAFT[name]
    except KeyError:
        raise ValueError(
            f"unknown aircraft {name!r}; available: {', '.join(sorted(AIRCRAFT))}"
        ) from None
