"""Notes a first-time user needs on baselines and sibling commands."""

from __future__ import annotations

import json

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


def test_eval_says_what_run_says_of_a_deterministic_actors_stochastic_games(cli) -> None:
    note = "note: td3's actor is deterministic and action_noise_sigma is 0"
    res = cli("run", "Pendulum-v1", "td3", "--steps", "60", "--seed", "0", "--set", "learning_starts=50",
              "--set", "eval_freq=30", "--set", "eval_modes=both", "-q")  # fmt: skip
    assert res.exit_code == 0
    res = cli("eval", "latest", "--episodes", "1", "--mode", "both")
    assert res.exit_code == 0 and note in " ".join(res.output.split())
    res = cli("eval", "1", "--episodes", "1", "--mode", "deterministic")  # its periodic modes play no part here
    assert res.exit_code == 0 and note not in " ".join(res.output.split())


def test_a_step_axis_holding_agent_steps_and_env_steps_is_noted(cli, db_path, tmp_path) -> None:
    from rltool.store import read
    from rltool.store.db import open_store

    tiny = ["--set", "n_pistons=4", "--seed", "0", "-q"]
    assert cli("run", "pistonball", "ppo", "--steps", "128", "--set", "n_steps=16", "--set", "batch_size=32",
               "--set", "n_epochs=1", *tiny).exit_code == 0  # fmt: skip
    assert cli("run", "pistonball", "random", "--episodes", "2", *tiny).exit_code == 0
    assert read.agent_step_runs(open_store(str(db_path)), [1, 2]) == {1}
    note = ("note: run 1 counts a step once per acting agent (agent-steps), run 2 once per env step: the step axis "
            "holds steps in two units (apart by the number of agents)")
    res = cli("plot", "curves", "1", "2", "--x", "step", "-o", str(tmp_path / "c.png"))
    assert res.exit_code == 0 and note in " ".join(res.output.split())
    res = cli("plot", "curves", "1", "2", "-o", str(tmp_path / "e.png"))  # on episodes: one unit
    assert res.exit_code == 0 and "agent-steps" not in res.output
    res = cli("compare", "1", "2", "--align", "step")
    assert res.exit_code == 0 and "once per env step: the curves aligned on steps hold steps in two units" in \
        " ".join(res.output.split())


def test_a_curling_game_prints_nothing_of_pybullets_own() -> None:
    import subprocess
    import sys

    code = ("from rltool.plugins.envs.curling import CurlingEnv, CurlingParams\n"
            "env = CurlingEnv(CurlingParams(), seed=0)\nenv.reset(seed=0)\nenv.step(env.action_space.sample())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert (out.stdout, out.stderr) == ("", "")  # pybullet's C module prints its build time when imported


def test_runs_of_neighbouring_seeds_train_on_independent_games(cli, db_path) -> None:
    from rltool.api import episode_seed
    from rltool.store import read
    from rltool.store.db import open_store

    assert episode_seed(0, 0) == 2968811710
    # run seed + k would share 99 of 100 reset seeds between runs 0 and 1; the mixed seeds share none
    assert not {episode_seed(0, k) for k in range(100)} & {episode_seed(1, k) for k in range(100)}
    for seed in ("0", "1", "0"):
        assert cli("run", "FrozenLake-v1", "random", "--episodes", "12", "--seed", seed, "-q").exit_code == 0
    store = open_store(str(db_path))
    a, b, again = (read.episodes(store, r)["return"].tolist() for r in (1, 2, 3))
    assert again == a and b != a  # a seed repeats its games, another seed plays others


def test_analyze_segments_td_mean_where_one_step_episodes_have_no_td_std(cli) -> None:
    res = cli("run", "curling", "td3", "--steps", "24", "--set", "learning_starts=8", "--seed", "0", "-q")
    assert res.exit_code == 0, res.output
    note = "no episode here records td_std (it needs two TD errors in an episode): td_mean segmented instead"
    res = cli("analyze", "latest", "--json")
    (sec,) = json.loads(res.stdout)["sections"]
    assert sec["changes"]["series"] == ["td_mean"] and sec["changes"]["n_used"] == 24
    assert any(n.startswith(note) for n in sec["changes"]["notes"])
    res = cli("analyze", "latest", "--series", "td_std", "--json")  # asked for: kept, and said to be empty
    (sec,) = json.loads(res.stdout)["sections"]
    assert sec["changes"]["series"] == ["td_std"] and sec["changes"]["n_used"] == 0
    res = cli("export", "changes", "latest")
    assert res.exit_code == 0 and note in " ".join(res.output.split())


def test_an_off_policy_train_freq_overrunning_a_step_budget_is_said_at_the_start_not_blamed(cli, db_path) -> None:
    from rltool.store import read
    from rltool.store.db import open_store

    res = cli("run", "curling", "td3", "--steps", "60", "--set", "train_freq=50", "--set", "learning_starts=10",
              "--seed", "0")  # fmt: skip
    text = " ".join(res.output.split())
    assert res.exit_code == 0, res.output
    assert ("note: td3 learns in whole rollouts of train_freq × n_envs = 50 steps, so --steps 60 runs to the end of "
            "a rollout") in text
    assert "does not stop when ctx.should_stop() says so" not in text
    assert read.run(open_store(str(db_path)), 1)["n_steps"] == 100  # SB3 collects train_freq steps at a time
