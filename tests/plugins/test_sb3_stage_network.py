"""A ``--from`` stage of an SB3 run loads the parent's weights: one that changes the network is refused before its
run row (it failed inside the run, leaving a failed row and a cut-off state_dict error)."""

from __future__ import annotations

import json

import pytest

TINY = ("--steps", "64", "--set", "n_steps=32", "--set", "batch_size=32")


@pytest.mark.parametrize(("algo", "extra"), [("ppo", TINY), ("dqn", ("--steps", "64", "--set", "learning_starts=16"))])
def test_a_stage_changing_the_network_is_refused_before_its_run_row(cli, algo: str, extra: tuple[str, ...]) -> None:
    assert cli("run", "CartPole-v1", algo, *extra, "--seed", "3", "--name", "a", "-q").exit_code == 0
    res = cli("run", "--from", "a", "--steps", "64", "--set", 'policy_kwargs={"net_arch": [8]}')
    assert res.exit_code == 2
    assert res.output.strip() == (
        'error: --from run 1: policy_kwargs unset → {"net_arch": [8]} changes the network, and a stage goes on from '
        "its parent's weights; train a new run with these settings instead ('rltool run ENV ALGO --set "
        "policy_kwargs=...', or a config file)"
    )
    assert [r["id"] for r in json.loads(cli("runs", "--json").stdout)] == [1]  # no failed row
    res = cli("run", "--from", "a", "--steps", "64", "--set", "learning_rate=0.001", "-q")  # the same network
    assert res.exit_code == 0, res.output
