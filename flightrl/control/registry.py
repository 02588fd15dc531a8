"""The classical controllers by name: `make_controller("pid", env)`.

"pid" is the cascaded PID for multirotors (`PIDController`) and, on an aircraft with a
helicopter model, the helicopter baseline (`HeliController`).
"""

from __future__ import annotations

from flightrl.control.heli import HeliController
from flightrl.control.pid import PIDController

CONTROLLERS = {"pid": PIDController}


def make_controller(name: str, env):
    """The controller `name` for `env` (a FlightEnv, or a wrapper of one)."""
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; available: {', '.join(CONTROLLERS)}") from None
    if name == "pid" and hasattr(env.unwrapped.spec_aircraft, "heli_model"):
        cls = HeliController
    return cls(env)
