"""`flightrl fly`: fly one episode with a classical controller, print its tracking metrics."""

from __future__ import annotations

from pathlib import Path

from flightrl import flightlog
from flightrl.control.pid import make_controller
from flightrl.envs.flight_env import FlightEnv
from flightrl.metrics import episode_metrics
from flightrl.rollout import rollout, track


def fly(aircraft: str = "quadrotor", manoeuvre: str = "hover", controller: str = "pid",
        wind: str = "calm", seed: int = 0, duration: float | None = None, rerun: str = "off",
        out: str | Path = "logs/fly", port: int = 9876, web: bool = False,
        rerun_url: str | None = None, quiet: bool = False) -> dict:
    """Fly one episode; save its flight log under `out/flights/`; return the metrics dict."""
    env = FlightEnv(aircraft=aircraft, manoeuvre=manoeuvre, wind=wind, episode_s=duration)
    ctl = make_controller(controller, env)
    log = rollout(env, ctl, seed=seed, controller=controller)
    m = episode_metrics(track(log))
    log.success = bool(m["success"])
    out = Path(out)
    name = f"{aircraft}_{manoeuvre.split(':')[0].replace('/', '_')}_{controller}_seed{seed}"
    path = flightlog.save(log, out / "flights" / f"{name}.npz")
    if rerun != "off":
        from flightrl.viz.rerun import RerunSink

        sink = RerunSink(rerun, directory=out / "rerun", url=rerun_url, grpc_port=port, web=web)
        with sink:
            rrd = sink.log_episode(log, name)
        if rrd and not quiet:
            print(f"recording: {rrd}")
    if not quiet:
        status = "crashed: " + log.reason if log.terminated else "ok"
        print(f"{aircraft} / {manoeuvre} / {controller} / wind {wind} / seed {seed}: "
              f"{len(log.t)} steps, {status}")
        for key in ("pos_rmse_m", "pos_max_m", "pos_p95_m", "att_rms_deg", "vel_rmse_mps",
                    "rate_rmse_radps", "effort", "sat_frac"):
            if key in m:
                print(f"  {key:18s} {m[key]:.4f}")
        print(f"  success            {bool(m['success'])}")
        print(f"flight log: {path}")
    return m
