"""The airshow switcher: one policy per piece, flown on the real JSBSim rc-heli."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.envs.flight_env import FlightEnv
from flightrl.envs.rollout import rollout
from flightrl.evaluation.agent import load_policy_file, resolve_agent
from flightrl.manoeuvres import make

POLICIES = Path(__file__).resolve().parents[1] / "policies"
INVERTED = "inverted-hover:inverted_time=1,roll_time=1.5"  # action_scale 0.8, attitude look-ahead
SHOW = "airshow:program=flip:flip_time=1+inverted-hover:inverted_time=1;roll_time=1.5,gap=3"


def _switcher(tmp_path: Path, **policies: str) -> Path:
    path = tmp_path / "show.toml"
    lines = "\n".join(f'{k.replace("_", "-")} = "{POLICIES / v}"' for k, v in policies.items())
    path.write_text(f"[policies]\n{lines}\n")
    return path


def _fly(agent, spec: str, seed: int = 3):
    env = FlightEnv(aircraft="rc-heli", reference=make(spec), lead_in_s=1.0,
                    **agent.env_settings())
    try:
        policy = agent.policy_for(env)
        return rollout(env, policy, seed=seed), policy, env
    finally:
        env.close()


def test_a_one_piece_show_flies_exactly_as_the_policy_in_its_own_env(tmp_path):
    """The show's env has every policy's blocks and the full action range; the switcher hands
    each policy its own blocks and scales its action, so the commands are those of the policy
    in the env it was trained for, up to the float32 rounding of the previous action it sees."""
    switcher = resolve_agent(_switcher(tmp_path, flip="heli-flip.pt",
                                       inverted_hover="heli-inverted-hover.pt"))
    assert switcher.env_settings()["action_scale"] == 1.0 and switcher.env_settings()["lookahead_att"]
    show, _, _ = _fly(switcher, f"airshow:program={INVERTED.replace(',', ';')}")
    alone, _, _ = _fly(resolve_agent(POLICIES / "heli-inverted-hover.pt"), INVERTED)
    assert len(show.t) == len(alone.t) > 100
    np.testing.assert_allclose(show.pos, alone.pos, atol=1e-4)
    np.testing.assert_allclose(show.action, alone.action * 0.8, atol=1e-3)


def test_each_piece_is_flown_by_its_own_policy_and_the_gaps_by_the_default(tmp_path):
    switcher = resolve_agent(_switcher(tmp_path, flip="heli-flip.pt",
                                       inverted_hover="heli-inverted-hover.pt",
                                       default="heli-hover.pt"))
    env = FlightEnv(aircraft="rc-heli", reference=make(SHOW), lead_in_s=1.0, **switcher.env_settings())
    try:
        policy = switcher.policy_for(env)
        flip, inverted, hover = (load_policy_file(POLICIES / f"heli-{n}.pt")
                                 for n in ("flip", "inverted-hover", "hover"))
        obs, _ = env.reset(seed=0)
        seen = set()
        layout = {n: (s, e) for n, s, e in env.obs_layout}
        for _ in range(env.max_steps):
            action = policy(obs)
            who = "gap" if policy.in_gap else policy.piece
            seen.add(who)
            mine = {"gap": hover, 0: flip, 1: inverted}[who]
            scale = {"gap": 0.5, 0: 1.0, 1: 0.8}[who]
            x = np.concatenate([obs[slice(*layout[n])] for n, _, _ in mine.extra["obs_layout"]])
            i = next(i for n, i, _ in mine.extra["obs_layout"] if n == "prev_action")
            x[i:i + 4] = np.clip(x[i:i + 4] / scale, -1, 1)
            np.testing.assert_allclose(action, scale * mine(x.astype(np.float32)), atol=1e-6)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        assert not terminated  # the two pieces and the gap between them, flown through
        assert seen == {0, 1, "gap"}
    finally:
        env.close()


def test_the_eval_command_flies_a_switcher_on_a_show(tmp_path, capsys):
    show = _switcher(tmp_path, flip="heli-flip.pt", inverted_hover="heli-inverted-hover.pt",
                     default="heli-hover.pt")
    out = tmp_path / "eval"
    assert main(["eval", "--policy", str(show), "--manoeuvre", SHOW, "--episodes", "1",
                 "--out", str(out)]) == 0
    result = json.loads((out / "eval.json").read_text())
    assert result["agent"] == {"kind": "switcher", "name": str(show)}
    show_run = result["manoeuvres"]["airshow"]["aggregate"]
    assert show_run["crash_count"] == 0 and show_run["metrics"]["pos_rmse_m"]["mean"] < 1.0
    assert show_run["metrics"]["pieces_ok"]["mean"] == 2 and show_run["success_count"] == 1
    assert len(list((out / "flights").glob("*.npz"))) == 1


@pytest.mark.parametrize("body, words", [
    ('[policies]\nflip = "heli-flip.pt"\nhover = "quad-hover.pt"\n', "other env settings"),
    ('[policies]\nroll = "heli-roll.pt"\n', "no policy for piece 1 (flip) and no default"),
    ('[policies]\nflip = "missing.pt"\n', "no such policy file"),
    ('[policies]\nflip = 3\n', "must be a policy file path"),
    ('[policies]\nflipp = "heli-flip.pt"\n', "policies.flipp: not a piece"),
    ('[policy]\nflip = "heli-flip.pt"\n', "one [policies] table"),
    ('[policies\n', "not a valid TOML file"),
])
def test_bad_switcher_files_are_one_line_errors(tmp_path, capsys, body, words):
    path = tmp_path / "show.toml"
    path.write_text(body.replace('"heli', f'"{POLICIES}/heli').replace('"quad', f'"{POLICIES}/quad')
                    .replace('"missing', f'"{tmp_path}/missing'))
    assert main(["eval", "--policy", str(path), "--manoeuvre", SHOW, "--episodes", "1",
                 "--out", str(tmp_path / "eval")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    assert not (tmp_path / "eval").exists()


def test_a_switcher_flies_only_an_airshow(tmp_path, capsys):
    show = _switcher(tmp_path, flip="heli-flip.pt")
    assert main(["eval", "--policy", str(show), "--manoeuvre", "flip:flip_time=1", "--episodes", "1",
                 "--out", str(tmp_path / "eval")]) == 2
    assert "a switcher flies an airshow" in capsys.readouterr().err


def test_the_shipped_switcher_file_names_policies_that_load():
    switcher = resolve_agent(POLICIES.parent / "shows" / "heli-switcher.toml")
    assert switcher.kind == "switcher" and switcher.aircraft() == "rc-heli"
    assert {"flip", "roll", "nose-in-funnel", "tail-in-funnel", "inverted-hover",
            "default"} <= set(switcher.source.policies)
