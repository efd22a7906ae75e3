"""Notes a first-time user needs on baselines and sibling commands."""

from __future__ import annotations

NOTE = "note: random has no deterministic policy: its deterministic evaluation plays uniform random actions"


def test_a_deterministic_evaluation_of_the_random_policy_is_announced(cli) -> None:
    res = cli("run", "CartPole-v1", "random", "--episodes", "1", "--eval-episodes", "1", "--seed", "0")
    assert res.exit_code == 0 and NOTE in " ".join(res.output.split())
    res = cli("run", "CartPole-v1", "random", "--episodes", "1", "--eval-episodes", "1", "--eval-mode", "stochastic")
    assert res.exit_code == 0 and "no deterministic policy" not in res.output


def test_too_few_pistons_for_a_game_are_announced(cli) -> None:
    res = cli("run", "pistonball", "random", "--episodes", "2", "--set", "n_pistons=2", "--seed", "0")
    assert res.exit_code == 0
    assert "note: n_pistons=2: the ball starts at the left wall, so every game ends on its first step" in \
        " ".join(res.output.split())
    res = cli("run", "pistonball", "random", "--episodes", "1", "--set", "n_pistons=4", "--seed", "0")
    assert res.exit_code == 0 and "n_pistons=" not in res.output


def test_a_range_error_names_the_plugin_as_a_type_error_does(cli) -> None:
    res = cli("run", "pistonball", "random", "--set", "n_pistons=1")
    assert res.exit_code == 2 and res.output == "error: n_pistons=1 for pistonball is out of range; it must be ≥ 2\n"
    res = cli("run", "pistonball", "random", "--set", "n_pistons=four")
    assert res.exit_code == 2 and "n_pistons='four' for pistonball: expected an integer" in res.output


def test_a_batch_size_that_does_not_divide_a_shared_policy_rollout_is_said_in_rltools_terms(cli) -> None:
    res = cli("run", "pistonball", "ppo", "--set", "n_pistons=5", "--set", "n_steps=16", "--steps", "64", "-q")
    text = " ".join(res.output.split())
    assert res.exit_code == 0
    assert ("note: batch_size=64 does not divide a rollout of n_steps × agents × copies = 16 × 5 × 1 = 80 "
            "agent-steps, so every epoch ends on a mini-batch of 16") in text
    assert "mini-batch size of 64" not in text  # SB3's own warning, whose n_envs (5) is not the user's
