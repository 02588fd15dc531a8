"""`flightrl fly`: fly one episode with a classical controller, print its tracking metrics."""

from __future__ import annotations

from pathlib import Path

from flightrl import flightlog
from flightrl.control.registry import make_controller
from flightrl.envs.flight_env import FlightEnv
from flightrl.envs.rollout import rollout
from flightrl.evaluation.metrics import episode_metrics, track


def fly(aircraft: str = "quadrotor", manoeuvre: str = "hover", controller: str = "pid",
        wind: str = "calm", seed: int = 0, duration: float | None = None, rerun: str = "off",
        out: str | Path = "logs/fly", port: int = 9876, bind: str | None = None, web: bool = False,
        rerun_url: str | None = None, quiet: bool = False, wait: bool = True,
        origin_agl: float | None = None) -> dict:
    """Fly one episode; save its flight log under `out/flights/`; return the metrics dict.
    `origin_agl`: the start's height above the ground, m (None: the aircraft's default).

    With ``rerun="serve"`` the recording is served (on `bind`, default 127.0.0.1) until Ctrl-C
    after the URL is printed (``wait=False``: stop serving at once, for tests)."""
    env = FlightEnv(aircraft=aircraft, manoeuvre=manoeuvre, wind=wind, episode_s=duration,
                    origin_agl=origin_agl)
    ctl = make_controller(controller, env)
    log = rollout(env, ctl, seed=seed, controller=controller)
    m = episode_metrics(track(log))
    log.success = bool(m["success"])
    out = Path(out)
    name = f"{aircraft}_{manoeuvre.split(':')[0].replace('/', '_')}_{controller}_seed{seed}"
    path = flightlog.save(log, out / "flights" / f"{name}.npz")
    sink = None
    if rerun != "off":
        from flightrl.viz.rerun import DEFAULT_BIND, RerunSink

        sink = RerunSink(rerun, directory=out / "rerun", url=rerun_url, grpc_port=port,
                         bind=bind or DEFAULT_BIND, web=web)
    try:
        rrd = sink.log_episode(log, name) if sink is not None else None
        if sink is not None:
            sink.flush()  # the .rrd is complete from here on
        if not quiet:
            if rrd:
                print(f"recording: {rrd}")
            status = "crashed: " + log.reason if log.terminated else "ok"
            print(f"{aircraft} / {manoeuvre} / {controller} / wind {wind} / seed {seed}: "
                  f"{len(log.t)} steps, {status}")
            for key in ("pos_rmse_m", "pos_max_m", "pos_p95_m", "att_rms_deg", "vel_rmse_mps",
                        "rate_rmse_radps", "effort", "sat_frac"):
                if key in m:
                    print(f"  {key:18s} {m[key]:.4f}")
            print(f"  success            {bool(m['success'])}")
            print(f"flight log: {path}")
        if sink is not None:
            from flightrl.logs.replay import serve_until_interrupt

            serve_until_interrupt(sink, wait=wait)  # serve mode: until Ctrl-C
    finally:
        if sink is not None:
            sink.close()
    return m
