"""Gymnasium environments. Importing `flightrl` registers the ids below."""

from flightrl.envs.flight_env import EnvConfig, FlightEnv, InitRanges, RewardWeights

# id -> FlightEnv keyword defaults. One class; the ids differ only in their defaults.
ENV_IDS: dict[str, dict] = {
    "flightrl/QuadHover-v0": {
        "aircraft": "quadrotor",
        "manoeuvre": "hover:duration=10",
        "init": {"pos": 1.0, "att": 15.0, "vel": 0.3, "rates": 0.3},
    },
    "flightrl/QuadTrack-v0": {
        "aircraft": "quadrotor",
        "manoeuvre": "figure-eight",
        "lead_in_s": 1.0,
        "init": {"pos": 0.3, "att": 5.0, "vel": 0.1, "rates": 0.1},
    },
    # Helicopters: our RC helicopter, starting 10 m up (its spec's start_agl) so flips and
    # inverted flight clear the ground.
    "flightrl/HeliHover-v0": {
        "aircraft": "rc-heli",
        "manoeuvre": "hover:duration=15",
        "init": {"pos": 1.0, "att": 15.0, "vel": 0.3, "rates": 0.3},
    },
    "flightrl/HeliTrack-v0": {
        "aircraft": "rc-heli",
        "manoeuvre": "step:dx=5,dz=5,at=5,smooth=5,hold=5",
        "lead_in_s": 1.0,
        "init": {"pos": 0.3, "att": 5.0, "vel": 0.1, "rates": 0.1},
    },
}


# Discrete-control tasks (flightrl.envs.discrete): id -> entry point. Their options are the
# fields of AltitudeConfig / WaypointsConfig, as keywords of gym.make.
DISCRETE_ENV_IDS: dict[str, str] = {
    "flightrl/QuadAltitudeDiscrete-v0": "flightrl.envs.discrete:QuadAltitudeDiscreteEnv",
    "flightrl/QuadWaypointsDiscrete-v0": "flightrl.envs.discrete:QuadWaypointsDiscreteEnv",
}


def register_envs() -> None:
    import gymnasium as gym

    for env_id, kwargs in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="flightrl.envs.flight_env:FlightEnv", kwargs=kwargs)
    for env_id, entry_point in DISCRETE_ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point)


__all__ = ["DISCRETE_ENV_IDS", "ENV_IDS", "EnvConfig", "FlightEnv", "InitRanges", "RewardWeights", "register_envs"]
