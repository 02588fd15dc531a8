"""flightrl: flight-control reinforcement learning for quadrotors and helicopters on JSBSim."""

__version__ = "0.1.0"

from flightrl.envs import register_envs  # noqa: E402

register_envs()
