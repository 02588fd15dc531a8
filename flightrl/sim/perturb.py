"""Run-time changes of a loaded model's physics: mass, inertia, and each motor's (rotor's) thrust
and time constant. What domain randomisation (`flightrl.envs.randomize`) writes into JSBSim.

The models carry the knobs (aircraft/*/<model>.xml, all nominal by default, listed by the
`AircraftSpec` fields `perturb_pointmasses`, `thrust_scale_props` and `lag_c1_props`):

- mass and inertia: seven point masses of 0 kg. One at the CG changes the mass only; each pair
  at +-d on one body axis adds 2 m d^2 to the moments of inertia about the other two axes, and
  the pairs' mass is taken back at the CG, so mass and inertia scale independently and the CG
  stays put. Weights may be negative (a lighter vehicle, a smaller inertia).
- thrust: a scale property per motor (quadrotor: the thrust coefficient C_T of rotor i; rc-heli:
  the blade-pitch gain of the main and of the tail rotor, i.e. their thrust per unit command).
- time constant: the c1 = 1 / tau (1/s) of each motor's lag filters (quadrotor: the motor + ESC
  speed lag, 35 ms; rc-heli: the main rotor's collective and cyclic servos, 25 ms, and the tail
  servo, 15 ms), written as c1_nominal / tau_scale.

`Perturbation(sim, spec)` reads the nominal values when it is made (make it right after the
model is loaded); `settings(...)` gives the property values of a perturbation (every scale at 1:
exactly the nominal values) and `apply(...)` writes them. JSBSim's re-initialisation
(`reset_to_initial_conditions`) puts the thrust and c1 properties back to the model's values
but keeps the point masses, so write the settings after it, before the rotors spin up: pass
them with the controls of `Simulator.reset` (or `AircraftSpec.reset`).
"""

from __future__ import annotations

from collections.abc import Sequence

from flightrl.sim.jsbsim import Simulator

SLUG_LB = 32.174049  # lb of weight per slug of mass (JSBSim's slugtolb)
INERTIA_AXES = ("xx", "yy", "zz")


class Perturbation:
    """The physics knobs of one loaded model (see the module docstring).

    Args:
        sim: the `Simulator`, with the model still nominal.
        spec: its `flightrl.sim.aircraft.AircraftSpec`.

    `mass_inertia`: the model has the point masses; `n_motors`: how many motors (rotors) have
    thrust and time-constant knobs (0: none). `nominal`: mass kg, inertia kg m^2 (the diagonal,
    body axes) and each motor's lag c1 values (1/s), as read at construction.
    """

    def __init__(self, sim: Simulator, spec) -> None:
        self.sim = sim
        self.name = spec.name
        self._pm = tuple(spec.perturb_pointmasses)
        self._thrust = tuple(spec.thrust_scale_props)
        self._lags = tuple(tuple(p) for p in spec.lag_c1_props)
        if self._pm and len(self._pm) != 7:
            raise ValueError(f"{spec.name}: perturb_pointmasses needs 7 indices (centre, x+, x-, "
                             f"y+, y-, z+, z-), got {self._pm}")
        if len(self._lags) != len(self._thrust):
            raise ValueError(f"{spec.name}: one lag_c1_props entry per thrust_scale_props entry")
        self._weight0 = sim.get("inertia/weight-lbs")
        self._inertia0 = [sim.get(f"inertia/i{a}-slugs_ft2") for a in INERTIA_AXES]
        self._arm_ft: list[float] = []
        for axis, i in zip("XYZ", self._pm[1::2], strict=False):  # the + mass of each pair
            d = abs(sim.get(f"inertia/pointmass-location-{axis}-inches[{i}]")) / 12.0
            if not d > 0:
                raise ValueError(f"{spec.name}: point mass {i} must sit off the CG on the {axis} axis")
            self._arm_ft.append(d)
        for i in self._pm:
            if sim.get(f"inertia/pointmass-weight-lbs[{i}]") != 0.0:
                raise ValueError(f"{spec.name}: point mass {i} must weigh 0 in the model (nominal)")
        self._c1 = [[sim.get(p) for p in props] for props in self._lags]
        for p in self._thrust:
            sim.get(p)  # KeyError now, not mid-episode, if the model lacks it

    @property
    def mass_inertia(self) -> bool:
        return bool(self._pm)

    @property
    def n_motors(self) -> int:
        return len(self._thrust)

    @property
    def nominal(self) -> dict:
        return {"mass": self._weight0 / SLUG_LB * 14.5939029,
                "inertia": [j * 1.3558179 for j in self._inertia0],
                "lag_c1": [list(c) for c in self._c1]}

    def apply(self, mass_scale: float = 1.0, inertia_scale: float = 1.0,
              thrust_scale: Sequence[float] | None = None,
              tau_scale: Sequence[float] | None = None) -> None:
        """Write `settings(...)` into the model now."""
        for prop, value in self.settings(mass_scale, inertia_scale, thrust_scale, tau_scale).items():
            self.sim.set(prop, value)

    def settings(self, mass_scale: float = 1.0, inertia_scale: float = 1.0,
                 thrust_scale: Sequence[float] | None = None,
                 tau_scale: Sequence[float] | None = None) -> dict[str, float]:
        """JSBSim property values that make the model's mass mass_scale x nominal, each
        principal moment of inertia inertia_scale x nominal, motor i's thrust scale
        thrust_scale[i] and its time constants tau_scale[i] x nominal (None: nominal).
        ValueError for knobs the model lacks."""
        out: dict[str, float] = {}
        n = self.n_motors
        thrust = [1.0] * n if thrust_scale is None else [float(x) for x in thrust_scale]
        tau = [1.0] * n if tau_scale is None else [float(x) for x in tau_scale]
        if len(thrust) != n or len(tau) != n:
            raise ValueError(f"{self.name}: {n} motor scales expected, got {len(thrust)} thrust "
                             f"and {len(tau)} time-constant scales")
        if not self._pm:
            if mass_scale != 1.0 or inertia_scale != 1.0:
                raise ValueError(f"{self.name}: its model has no mass/inertia point masses")
        else:
            # Pair along axis k adds a_k = 2 m_k d_k^2 about the two other axes: solve
            # dJ_xx = a_y + a_z, dJ_yy = a_x + a_z, dJ_zz = a_x + a_y for a_k.
            dj = [(inertia_scale - 1.0) * j for j in self._inertia0]
            half = 0.5 * sum(dj)
            pair_lb = [(half - dj[k]) / (2.0 * self._arm_ft[k] ** 2) * SLUG_LB for k in range(3)]
            centre = (mass_scale - 1.0) * self._weight0 - 2.0 * sum(pair_lb)
            weights = [centre] + [w for w in pair_lb for _ in (0, 1)]
            for i, w in zip(self._pm, weights, strict=True):
                out[f"inertia/pointmass-weight-lbs[{i}]"] = w
        for prop, k in zip(self._thrust, thrust, strict=True):
            out[prop] = k
        for props, c1s, s in zip(self._lags, self._c1, tau, strict=True):
            for prop, c1 in zip(props, c1s, strict=True):
                out[prop] = c1 if s == 1.0 else c1 / s
        return out
