"""`flightrl manoeuvres` and `flightrl aircraft`: what can be flown."""

from __future__ import annotations

import argparse


def _cmd_manoeuvres(args: argparse.Namespace) -> int:
    from flightrl.manoeuvres import describe

    print(describe())
    return 0


def _cmd_aircraft(args: argparse.Namespace) -> int:
    from flightrl.sim.aircraft import AIRCRAFT
    from flightrl.sim.jsbsim import bundled_models

    print("Aircraft flightrl can fly (--aircraft):")
    for spec in AIRCRAFT.values():
        print(f"  {spec.name:12s} {spec.description}")
        print(f"  {'':12s} controls: {', '.join(spec.control_names)} ({', '.join(spec.control_props)})")
    print(f"\nJSBSim models bundled with jsbsim (loadable with flightrl.sim.jsbsim.Simulator): "
          f"{', '.join(bundled_models())}")
    return 0


def register_cli(sub: argparse._SubParsersAction) -> None:
    """Add the `manoeuvres` and `aircraft` subcommands."""
    p = sub.add_parser("manoeuvres", help="list the manoeuvres with their parameters",
                       description="List the built-in manoeuvres, their parameters and defaults.")
    p.set_defaults(func=_cmd_manoeuvres)
    p = sub.add_parser("aircraft", help="list the aircraft", description="List the aircraft.")
    p.set_defaults(func=_cmd_aircraft)
