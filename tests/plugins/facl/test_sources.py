"""What ``init_from`` and ``switch_from`` resolve to: recorded in the run's config, refused up front when the
source run played another game or its switch does not fit, and why a run has no consequents to give."""

from __future__ import annotations

import json

from rltool.plugins.algos.facl.policy import FINAL_KIND
from rltool.store import read
from rltool.store import runs as store_runs
from rltool.store.runs import sha256_of


def _final(store, run_id: int) -> str:  # noqa: ANN001
    return str(read.artifacts(store, run_id, kind=FINAL_KIND)["path"].iloc[-1])


def test_the_run_a_name_resolved_to_is_in_the_config_and_diff_and_compare_see_it(cli, store) -> None:  # noqa: ANN001
    for seed in ("1", "2"):  # two runs named 'pre': the name means the newest
        assert cli("run", "hallway", "facl", "--episodes", "3", "--seed", seed, "--name", "pre", "-q").exit_code == 0
    first = cli("run", "hallway", "facl", "--episodes", "2", "--seed", "5", "-q", "--set", "init_from=pre")
    assert first.exit_code == 0, first.output
    assert cli("run", "hallway", "facl", "--episodes", "3", "--seed", "3", "--name", "pre", "-q").exit_code == 0
    second = cli("run", "hallway", "facl", "--episodes", "2", "--seed", "5", "-q", "--set", "init_from=pre")
    assert second.exit_code == 0, second.output
    assert read.run(store, 3)["config"]["sources"] == {"init_from": {"run": 2, "sha256": sha256_of(_final(store, 2))}}
    assert read.run(store, 5)["config"]["sources"] == {"init_from": {"run": 4, "sha256": sha256_of(_final(store, 4))}}
    assert read.events(store, 5, kind="loaded")["data"].iloc[0]["path"] == _final(store, 4)

    diff = json.loads(cli("diff", "3", "5", "--json").output)["keys"]
    assert diff["sources.init_from.run"] == {"3": 2, "5": 4}
    assert set(diff["sources.init_from.sha256"].values()) == {sha256_of(_final(store, 2)), sha256_of(_final(store, 4))}
    compared = cli("compare", "3", "5")
    assert compared.exit_code == 0, compared.output
    assert "mixes configs: config.sources.init_from.run ∈ {2, 4}" in " ".join(compared.output.split())
    shown = cli("show", "5").output
    assert f"sources: init_from run 4 (sha256 {sha256_of(_final(store, 4))[:12]})" in shown
    assert "sources" not in read.run(store, 4)["config"]  # a run that loads nothing records nothing


def test_a_switch_or_policy_of_another_game_is_refused_before_the_run_row(cli, store) -> None:  # noqa: ANN001
    ball = cli("run", "ball-balance", "facl-adaptive", "--episodes", "3", "--seed", "1", "--name", "ballsw", "-q")
    assert ball.exit_code == 0, ball.output
    # own switches on hallway: the (2, 100) arrays fit, the TD ranges they learned on do not
    crossed = cli("run", "hallway", "facl-adaptive", "--episodes", "2", "-q", "--set", "switch_source=own",
                  "--set", "switch_from=ballsw")  # fmt: skip
    assert crossed.exit_code == 2
    assert "switch_from='ballsw': run 1 was trained on ball-balance, this run plays hallway" in crossed.output
    small = cli("run", "ball-balance", "facl", "--episodes", "2", "-q", "--set", "mfs=4")  # 4² = 2⁴ rules
    assert small.exit_code == 0, small.output
    policy = cli("run", "hallway", "facl", "--episodes", "2", "-q", "--set", "mfs=2", "--set", "init_from=2")
    assert policy.exit_code == 2 and "init_from='2': run 2 was trained on ball-balance" in policy.output
    final = read.artifacts(store, 2, kind="consequents-final")["path"].iloc[0]  # the same file, named by path
    by_path = cli("run", "hallway", "facl", "--episodes", "2", "-q", "--set", "mfs=2", "--set", f"init_from={final}")
    assert by_path.exit_code == 2 and "run 2 was trained on ball-balance, this run plays hallway" in by_path.output
    assert read.runs(store)["id"].tolist() == [2, 1]
    assert cli("run", "hallway", "facl", "--episodes", "2", "-q", "--set", "first_input=position").exit_code == 0
    layout = cli("run", "hallway", "facl", "--episodes", "2", "-q", "--set", "init_from=3")
    assert layout.exit_code == 2
    assert "run 3 learned with first_input='position', this run has first_input='to_end'" in layout.output


def test_a_switch_of_other_td_ranges_or_shape_is_refused_before_the_run_row(cli, store) -> None:  # noqa: ANN001
    trained = cli("run", "ball-balance", "facl-adaptive", "--episodes", "3", "--seed", "1", "--name", "sw", "-q")
    assert trained.exit_code == 0, trained.output
    ranges = cli("run", "ball-balance", "facl-adaptive", "--episodes", "2", "-q", "--set", "switch_from=sw",
                 "--set", "switch_mean_range=[-1, 1]")  # fmt: skip
    assert ranges.exit_code == 2
    assert ("run 1's switch reads the TD mean over [-0.2, 0.2], this run's over [-1.0, 1.0]; "
            "set switch_mean_range=[-0.2, 0.2]") in ranges.output  # fmt: skip
    shape = cli("run", "ball-balance", "facl-adaptive", "--episodes", "2", "-q", "--set", "switch_from=sw",
                "--set", "switch_source=first")  # fmt: skip
    assert shape.exit_code == 2
    assert "switch_from='sw': switch shape (2, 100), this configuration needs (1, 100)" in shape.output
    assert read.runs(store)["id"].tolist() == [1]  # no failed run left behind
    fits = cli("run", "ball-balance", "facl-adaptive", "--episodes", "2", "-q", "--set", "switch_from=sw")
    assert fits.exit_code == 0, fits.output
    assert read.run(store, 2)["config"]["sources"]["switch_from"] == {"run": 1, "sha256": sha256_of(_final(store, 1))}


def test_a_crashed_source_run_is_named_as_crashed(cli, store) -> None:  # noqa: ANN001
    run_id = store_runs.create_run(store, name="k9", env="hallway", algo="facl", seed=1, config={}, env_params={},
                                   algo_params={}, versions={}, tags=[])  # fmt: skip
    store_runs.finish_run(store, run_id, status="crashed", n_episodes=3, n_steps=30)
    refused = cli("run", "hallway", "facl", "--episodes", "2", "-q", "--set", "init_from=k9")
    assert refused.exit_code == 2
    assert f"init_from='k9': run {run_id} crashed before saving its final consequents" in refused.output
    assert cli("run", "CartPole-v1", "ppo", "--steps", "64", "--name", "ppo", "-q",
               "--set", "n_steps=64").exit_code == 0  # fmt: skip
    other = cli("run", "hallway", "facl", "--episodes", "2", "-q", "--set", "init_from=ppo")
    assert other.exit_code == 2 and "is a ppo run, not a FACL one: it has no FACL consequents" in other.output


def test_learning_modes_and_envs_of_other_plugins_point_to_them(cli) -> None:  # noqa: ANN001
    switch = cli("run", "hallway", "facl", "--set", "learning=switch")
    assert switch.exit_code == 2
    assert "learning='switch' is the mode of facl-adaptive (rltool run ENV facl-adaptive)" in switch.output
    threshold = cli("run", "hallway", "facl-adaptive", "--set", "learning=threshold")
    assert threshold.exit_code == 2 and "the mode of facl-threshold" in threshold.output
    gym = cli("run", "CartPole-v1", "facl")
    assert gym.exit_code == 2
    assert "drives only the two-agent games hallway, ball-balance and territory" in " ".join(gym.output.split())
    assert "Params" not in gym.output


def test_plot_rules_of_a_run_without_rule_logging_says_so(cli, tmp_path) -> None:  # noqa: ANN001
    assert cli("run", "hallway", "facl", "--episodes", "2", "-q", "--set", "log_rules=false").exit_code == 0
    res = cli("plot", "rules", "1", "-o", str(tmp_path / "r.png"))
    assert res.exit_code == 2 and "no rule firings stored for run 1: it was run with log_rules=false" in res.output
