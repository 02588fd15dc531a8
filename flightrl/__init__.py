"""flightrl: flight-control reinforcement learning for quadrotors and helicopters on JSBSim."""

__version__ = "0.1.0"
