"""The trainer's periodic evaluation, flown while training goes on.

`evaluate_actor(actor, ...)` is one round for one actor: deterministic episodes from fixed seeds
(`EVAL_SEED` on, a validation set apart from `flightrl eval`'s default seeds) by the `flightrl
eval` protocol, flown side by side with one batched forward pass per step; it returns the
summary an "eval" row of metrics.jsonl holds.

`AsyncEvaluator` runs those rounds in a process of its own, forked from the trainer: `submit`
sends copies of the actors' weights as they are at a step and returns at once, `poll` hands back
finished rounds without blocking, `wait` blocks for the one in flight. On 2 cores the learner
keeps its core and the evaluation shares the other with the collector, which is mostly idle
when there are fewer updates than env steps; an evaluation round then costs the learner almost
no wall-clock. The results are those of the same round flown in the trainer (same weights, same
seeds), only later.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
from collections.abc import Mapping

import torch

from flightrl.agents.networks import make_actor
from flightrl.training.vector import Worker, serve

EVAL_SEED = 10_000  # the first seed of the training-time evaluation


def evaluate_actor(actor: torch.nn.Module, manoeuvre: str, episodes: int, aircraft: str,
                   wind: str, env_overrides: dict, init: dict) -> dict:
    """`episodes` deterministic episodes of `actor` from seeds EVAL_SEED on, with a 2 s hover
    lead-in left out of the metrics; the summary an "eval" row holds (RMSE in m, attitude in
    deg, rates as fractions of the episodes)."""
    from flightrl.evaluation.runner import evaluate_lockstep

    def policy(obs):
        with torch.inference_mode():
            return actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()

    agg = evaluate_lockstep(policy, manoeuvre, episodes=episodes, seed=EVAL_SEED,
                            aircraft=aircraft, wind=wind, env_overrides=env_overrides,
                            init=init)["aggregate"]
    m = agg["metrics"]
    return {
        "success_rate": agg["success_rate"], "crash_rate": agg["crash_rate"],
        "pos_rmse_m": m["pos_rmse_m"]["mean"], "pos_rmse_worst_m": m["pos_rmse_m"]["worst"],
        "pos_max_m": m["pos_max_m"]["worst"], "att_rms_deg": m["att_rms_deg"]["mean"],
        "episodes": episodes,
    }


class EvaluatorError(RuntimeError):
    pass


def fly_round(spec: Mapping, args: tuple, weights: Mapping[str, dict]) -> dict[str, dict]:
    """One round: each named actor's weights (an actor of `spec`, `DDPG.actor_spec()`) flown by
    `evaluate_actor(actor, *args)`; its summaries by name."""
    out = {}
    for name, state in weights.items():
        actor = make_actor(spec["obs_dim"], spec["act_dim"], tuple(spec["hidden"]),
                           spec["activation"], spec.get("anchor"))
        actor.load_state_dict(state)
        out[name] = evaluate_actor(actor.requires_grad_(False), *args)
    return out


class _Rounds:
    """The evaluation process's state: the actor spec and the round's arguments."""

    def __init__(self, spec: Mapping, args: tuple) -> None:
        self.spec, self.args = dict(spec), args

    def fly(self, weights: Mapping[str, dict]) -> dict[str, dict]:
        return fly_round(self.spec, self.args, weights)

    def close(self) -> None:
        pass


def _serve(conn, spec: Mapping, args: tuple, parent_ends: list) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C and SIGTERM are the trainer's
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    torch.set_num_threads(1)
    serve(conn, lambda: _Rounds(spec, args), lambda rounds, cmd, data: (data[0], rounds.fly(data[1])),
          parent_ends)


class AsyncEvaluator:
    """Evaluation rounds of `evaluate_actor(actor, *args)` in a forked process (module doc).
    `spec`: the actor's `obs_dim`, `act_dim`, `hidden` and `activation`; `inherited`: this
    process's other pipe ends, which the child closes (so that a dead trainer gives it EOF)."""

    def __init__(self, spec: Mapping, args: tuple, inherited: list = ()) -> None:
        self._worker: Worker | None = Worker(mp.get_context("fork"), _serve, (dict(spec), args),
                                             inherited=list(inherited))
        self._receive()  # built
        self.in_flight: int | None = None  # the step of the round being flown

    def _receive(self):
        try:
            return self._worker.receive(EvaluatorError, "the evaluation")
        except EvaluatorError:
            self.close()
            raise

    def submit(self, step: int, weights: Mapping[str, dict]) -> None:
        """Start a round for the actors with these weights ({name: state dict}, a snapshot that
        nothing changes meanwhile); one round at a time."""
        if self.in_flight is not None:
            raise RuntimeError(f"an evaluation round (step {self.in_flight}) is still in flight")
        try:
            self._worker.conn.send(("eval", (step, weights)))
        except (BrokenPipeError, OSError):
            self.close()
            raise EvaluatorError("the evaluation process died") from None
        self.in_flight = step

    def poll(self) -> tuple[int, dict[str, dict]] | None:
        """The finished round, (step, {name: summary}), or None if none has finished."""
        if self.in_flight is None or not self._worker.conn.poll(0):
            return None
        return self.wait()

    def wait(self) -> tuple[int, dict[str, dict]] | None:
        """Block for the round in flight; None if there is none."""
        if self.in_flight is None:
            return None
        out = self._receive()
        self.in_flight = None
        return out

    def close(self) -> None:
        if self._worker is not None:
            self._worker.stop()
            self._worker = None
            self.in_flight = None
