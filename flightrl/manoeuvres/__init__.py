"""Manoeuvre references: the parametric library and CSV trajectories."""

from flightrl.manoeuvres.base import Reference, RefSample

__all__ = ["Reference", "RefSample"]
