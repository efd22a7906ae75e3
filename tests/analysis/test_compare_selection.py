"""What compare pools: incomplete runs, several envs, several configs, duplicate seeds, short curves."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rltool.store import runs as store_runs
from rltool.store.writer import StoreWriter

LEFT_OUT = "left out 4 runs not completed (crashed: run 4; failed: run 2; interrupted: run 3; running: run 5)"


def _run(
    store,
    *,
    algo: str,
    env: str,
    seed: int,
    returns: list[float],
    status: str = "completed",
    algo_params: dict | None = None,
) -> int:
    """A run written through the store writer, with one training episode per return."""
    params = {"lr": 0.001} if algo_params is None else algo_params
    rid = store_runs.create_run(
        store, name=None, env=env, algo=algo, seed=seed, config={"algo_params": params}, env_params={},
        algo_params=params, versions={}, tags=[],
    )  # fmt: skip
    w = StoreWriter(store, run_id=rid, background=False)
    rows = [
        (rid, "train", "agent", i, 10 * i, r, 10, 10, 0.0, 0.5, -1.0, 1.0, 0.3, None, None, True, 0.01, None)
        for i, r in enumerate(returns, start=1)
    ]
    w.add_many("episodes", rows)
    w.close()
    store_runs.finish_run(store, rid, status=status, n_episodes=len(returns), n_steps=10 * len(returns))
    return rid


def _eval(store, rid: int, mode: str, returns: list[float]) -> None:
    """Evaluation episodes of run ``rid`` in ``mode``, one per return."""
    w = StoreWriter(store, run_id=rid, background=False)
    w.add_many("episodes", [
        (rid, mode, "agent", i, 0, r, 10, 10, 0.0, 0.5, -1.0, 1.0, 0.3, None, None, True, 0.01, None)
        for i, r in enumerate(returns, start=1)
    ])  # fmt: skip
    w.close()


def _compare(cli, *args: str) -> dict:
    """compare --json; a window of 2 episodes, inside every run here (a longer one adds the window note)."""
    res = cli("compare", *args, *(() if "--window" in args else ("--window", "2")), "--json")
    assert res.exit_code == 0, res.output
    return json.loads(res.output)


def _flat(text: str) -> str:
    return " ".join(text.split())


@pytest.fixture
def mixed_status(cli, store) -> object:
    """Five real CartPole runs (seeds 0-4): 1 completed, then failed, interrupted, crashed, running."""
    for seed in range(5):
        res = cli("run", "CartPole-v1", "random", "--episodes", "5", "--seed", str(seed), "-q")
        assert res.exit_code == 0, res.output
    for rid, status in ((2, "failed"), (3, "interrupted"), (4, "crashed"), (5, "running")):
        # run 5 keeps this (live) process's pid and a fresh heartbeat: it stays 'running'
        store_runs.finish_run(store, rid, status=status, n_episodes=5, n_steps=50)
    return store


def test_compare_counts_only_completed_runs_and_says_which_it_left_out(cli, mixed_status) -> None:
    data = _compare(cli)
    assert [s["run_id"] for s in data["seeds"]] == [1]
    assert data["groups"][0]["n_seeds"] == 1
    assert data["notes"][0] == LEFT_OUT + "; --include-incomplete to keep them"
    text = _flat(cli("compare").output)
    assert "note: " + LEFT_OUT + "; --include-incomplete to keep them" in text
    kept = _compare(cli, "--include-incomplete")
    assert sorted(s["run_id"] for s in kept["seeds"]) == [1, 2, 3, 4, 5]
    assert kept["groups"][0]["n_seeds"] == 5
    assert kept["notes"][0] == (
        "kept 4 runs not completed (crashed: run 4; failed: run 2; interrupted: run 3; running: run 5) "
        "as seeds (--include-incomplete)"
    )


def test_compare_of_incomplete_runs_only_is_a_usage_error(cli, mixed_status) -> None:
    res = cli("compare", "2", "3")
    assert res.exit_code == 2
    assert _flat(res.output).endswith(
        "none of the 2 selected runs completed (failed: run 2; interrupted: run 3); "
        "--include-incomplete to count them anyway"
    )
    assert _compare(cli, "2", "3", "--include-incomplete")["groups"][0]["n_seeds"] == 2


def test_export_compare_reads_completed_runs_only(cli, mixed_status) -> None:
    res = cli("export", "compare-seeds", "--format", "json")
    assert res.exit_code == 0, res.output
    assert [r["run_id"] for r in json.loads(res.stdout)] == [1]


@pytest.fixture
def envs(store) -> object:
    """ppo on CartPole (1-3) and Pendulum (4-6), a2c on CartPole (7-9), facl on ball-balance (10-12)."""
    for algo, env, base in (
        ("ppo", "CartPole-v1", 100.0),
        ("ppo", "Pendulum-v1", -500.0),
        ("a2c", "CartPole-v1", 40.0),
        ("facl", "ball-balance", 5.0),
    ):
        for seed in range(3):
            _run(store, algo=algo, env=env, seed=seed, returns=[base + seed] * 4)
    return store


def test_groups_spanning_envs_get_a_note_and_only_shared_envs_are_tested(cli, envs) -> None:
    data = _compare(cli)
    assert data["notes"] == [
        "group ppo spans 2 envs (CartPole-v1, Pendulum-v1); raw returns of different envs are pooled in its "
        "statistics and AUC (not between groups: 'mean a - b', the tests and P(a > b) are taken within each shared "
        "env and balanced over them) — select one env with --env or group by algo,env",
        "no tests between groups that share no env: a2c vs facl, facl vs ppo",
        "tests use only the seeds of the envs both groups have: a2c vs ppo (CartPole-v1)",
    ]
    (pair,) = data["pairs"]  # one tested pair: no Holm columns
    assert (pair["a"], pair["b"]) == ("a2c", "ppo")
    assert pair["diff"] == pytest.approx(41.0 - 101.0)  # ppo's CartPole seeds only, not its Pendulum ones
    assert pair["p_improve"] == 0.0 and "welch_p_holm" not in pair
    groups = {g["group"]: g for g in data["groups"]}
    assert groups["ppo"]["n_seeds"] == 6 and groups["ppo"]["mean"] == pytest.approx((101.0 - 499.0) / 2)


def test_group_by_algo_and_env_splits_them(cli, envs) -> None:
    data = _compare(cli, "--by", "algo,env")
    assert [g["group"] for g in data["groups"]] == [
        "a2c/CartPole-v1", "facl/ball-balance", "ppo/CartPole-v1", "ppo/Pendulum-v1",
    ]  # fmt: skip
    assert [(p["a"], p["b"]) for p in data["pairs"]] == [("a2c/CartPole-v1", "ppo/CartPole-v1")]
    assert data["pairs"][0]["diff"] == pytest.approx(-60.0)
    assert data["notes"] == [
        "no tests between groups that share no env: a2c/CartPole-v1 vs facl/ball-balance, "
        "a2c/CartPole-v1 vs ppo/Pendulum-v1, facl/ball-balance vs ppo/CartPole-v1, "
        "facl/ball-balance vs ppo/Pendulum-v1, ppo/CartPole-v1 vs ppo/Pendulum-v1",
    ]


def test_two_runs_of_different_envs_print_no_tests(cli, envs) -> None:
    """The review's case: ``compare 1 10`` (CartPole ppo, ball-balance facl) used to run Welch on them."""
    res = cli("compare", "1", "10")
    assert res.exit_code == 0, res.output
    assert "P(a > b)" not in res.output  # no between-groups table
    assert "note: no tests between groups that share no env: facl vs ppo" in _flat(res.output)
    assert _compare(cli, "1", "10")["pairs"] == []


def test_mixed_configs_and_repeated_seeds_are_noted(cli, store) -> None:
    for seed, n_steps in ((0, 64), (1, 64), (2, 2048), (0, 64)):
        _run(store, algo="ppo", env="CartPole-v1", seed=seed, returns=[1.0, 2.0],
             algo_params={"n_steps": n_steps, "gamma": 0.99, "policy_kwargs": None})  # fmt: skip
    assert _compare(cli)["notes"] == [
        "group ppo mixes configs: algo_params.n_steps ∈ {64, 2048}; --by algo,algo_params.n_steps to split",
        "group ppo repeats a seed with an identical config: runs 1, 4 (seed 0); they count as separate seeds "
        "but are not independent",
    ]
    split = _compare(cli, "--by", "algo,algo_params.n_steps")
    assert [(g["group"], g["n_seeds"]) for g in split["groups"]] == [("ppo/n_steps=64", 3), ("ppo/n_steps=2048", 1)]
    assert split["notes"] == [
        "group ppo/n_steps=64 repeats a seed with an identical config: runs 1, 4 (seed 0); they count as "
        "separate seeds but are not independent",
        "fewer than 3 seeds in ppo/n_steps=2048 (train): 1; their CIs collapse and the tests have little or no "
        "power: run more seeds ('--power DIFF' says how many)",
    ]


def test_a_clean_comparison_has_no_notes(cli, envs) -> None:
    assert _compare(cli, "--env", "CartPole-v1")["notes"] == []


def test_compare_names_the_run_that_cuts_the_curves_short(cli, store) -> None:
    for seed, n in enumerate((94, 90, 3)):
        _run(store, algo="ppo", env="CartPole-v1", seed=seed, returns=[float(i) for i in range(n)])
    data = _compare(cli)
    assert data["notes"] == [
        "curves cut to the common range 1–3 of 'episode', 2% of the longest run (run 1: 1–94): "
        "run 3 ends at episode 3; leave it out for longer curves"
    ]
    assert "from 1 to 3" in data["alignment"]
    assert not any(n.startswith("curves cut") for n in _compare(cli, "1", "2")["notes"])  # 90 of 94: no note
    by_step = _compare(cli, "--align", "step")["notes"]
    assert by_step == [
        "curves cut to the common range 10–30 of 'step', 2% of the longest run (run 1: 10–940): "
        "run 3 ends at step 30; leave it out for longer curves"
    ]


def test_plot_curves_names_the_run_that_cuts_the_curves_short(cli, tmp_path: Path) -> None:
    for seed, n in ((0, 40), (1, 3)):
        res = cli("run", "CartPole-v1", "random", "--episodes", str(n), "--seed", str(seed), "-q")
        assert res.exit_code == 0, res.output
    out = tmp_path / "curves.png"
    res = cli("plot", "curves", "1", "2", "-o", str(out))
    assert res.exit_code == 0, res.output
    assert res.output.splitlines() == [
        "note: curves cut to the common range 1–3 of 'episode', 5% of the longest run (run 1: 1–40): "
        "run 2 ends at episode 3; leave it out for longer curves",
        f"wrote {out}",
    ]
    res = cli("plot", "curves", "1", "-o", str(out))
    assert res.output.splitlines() == [f"wrote {out}"]


def test_a_window_longer_than_some_runs_is_noted(cli, store) -> None:
    for seed, n in enumerate((120, 80, 150)):
        _run(store, algo="ppo", env="CartPole-v1", seed=seed, returns=[1.0] * n)
    assert _compare(cli, "--window", "100")["notes"] == [
        "1 of 3 runs have fewer than 100 training episodes (shortest: run 2, 80); their rows cover the whole "
        "run, early training included"
    ]
    assert _compare(cli, "--window", "80")["notes"] == []


def test_with_both_modes_the_curves_come_from_the_compared_runs_only(cli, store) -> None:
    """A run without evaluation episodes is in no table, so it must not cut the curves of the others."""
    for seed, n in enumerate((50, 60, 70)):
        rid = _run(store, algo="ppo", env="CartPole-v1", seed=seed, returns=[1.0] * n)
        _eval(store, rid, "deterministic", [2.0, 3.0])
    _run(store, algo="ppo", env="CartPole-v1", seed=9, returns=[1.0] * 5)  # trained, never evaluated
    data = _compare(cli, "--mode", "deterministic")
    assert sorted(s["run_id"] for s in data["seeds"]) == [1, 2, 3]
    assert "from 1 to 50" in data["alignment"]


def test_grouping_by_name_puts_unnamed_runs_in_one_group(cli, store) -> None:
    for seed in range(3):
        _run(store, algo="ppo", env="CartPole-v1", seed=seed, returns=[1.0 + seed] * 4)
    data = _compare(cli, "--by", "name")
    assert [(g["group"], g["n_seeds"]) for g in data["groups"]] == [("-", 3)]


def test_players_of_a_game_are_averaged_with_a_note_or_compared_one_at_a_time(cli) -> None:
    for seed in (1, 2):
        assert cli("run", "territory", "facl", "--episodes", "3", "--seed", str(seed), "-q").exit_code == 0
    both = _compare(cli)
    assert ("returns are averaged over the agents defender, invader of each game; --agent NAME takes one "
            "(for a competitive game, the only meaningful choice)") in both["notes"]  # fmt: skip
    per = {a: _compare(cli, "--agent", a)["seeds"] for a in ("defender", "invader")}
    means = [[s["mean"] for s in per[a]] for a in ("defender", "invader")]
    assert [s["mean"] for s in both["seeds"]] == pytest.approx([(d + i) / 2 for d, i in zip(*means, strict=True)])
    res = cli("compare", "--agent", "def")
    assert res.exit_code == 2 and "the selected runs have agents defender, invader" in res.output


def test_runs_of_one_seed_with_different_budgets_are_not_called_identical(cli) -> None:
    import json

    for n in ("3", "5"):
        assert cli("run", "CartPole-v1", "random", "--episodes", n, "--seed", "1", "-q").exit_code == 0
    notes = json.loads(cli("compare", "--json").stdout)["notes"]
    assert any("mixes configs: config.budget.episodes ∈ {3, 5}" in n for n in notes), notes
    assert not any("identical config" in n for n in notes)


def test_grouping_by_grid_runs_of_no_grid_sweep_is_a_usage_error(cli, store, tmp_path: Path) -> None:
    """Every run in one group "-" was no grouping at all, and nothing said why."""
    for seed in range(2):
        _run(store, algo="ppo", env="CartPole-v1", seed=seed, returns=[1.0 + seed] * 4)
    valid = "algo, env, name, seed, sweep_id, status or config.KEY / algo_params.KEY / env_params.KEY (several: " \
            "algo,env)"  # fmt: skip
    for args in (("compare", "--by", "grid"), ("compare", "--by", "algo,grid"),
                 ("plot", "curves", "1", "2", "--by", "grid", "-o", str(tmp_path / "c.png"))):  # fmt: skip
        res = cli(*args)
        assert res.exit_code == 2
        assert _flat(res.output) == ("error: --by grid: the selected runs have no grid values (none comes from a "
                                     f"'run --grid' sweep); use {valid}")  # fmt: skip
    res = cli("compare", "--by", "alog")
    assert res.exit_code == 2 and _flat(res.output).startswith("error: --by 'alog': did you mean 'algo'? use algo,")


def test_a_group_pooling_algorithms_says_so_and_not_their_params(cli, store) -> None:
    """The params of different algorithms are not comparable: only a budget they differ in is a config to name."""
    for seed in range(2):
        _run(store, algo="ppo", env="CartPole-v1", seed=seed, returns=[10.0 + seed] * 4,
             algo_params={"lr": 0.001, "batch_size": 64, "n_steps": 32})  # fmt: skip
        _run(store, algo="random", env="CartPole-v1", seed=seed, returns=[20.0 + seed] * 4, algo_params={})
    notes = _compare(cli, "--by", "env")["notes"]
    assert notes[0] == "group CartPole-v1 pools algorithms ppo, random; --by env,algo to split"
    assert not any("mixes configs" in n or "identical config" in n for n in notes), notes
    mixed = _compare(cli, "--by", "env", "--window", "2")
    assert [g["n_seeds"] for g in mixed["groups"]] == [4]
    split = _compare(cli, "--by", "env,algo")["notes"]
    assert not any("pools algorithms" in n for n in split)


def test_the_agents_note_names_only_the_multi_agent_runs_agents(cli, store) -> None:
    single = _run(store, algo="random", env="CartPole-v1", seed=0, returns=[1.0] * 4)
    multi = _run(store, algo="random", env="CartPole-v1", seed=1, returns=[2.0] * 4)
    w = StoreWriter(store, run_id=multi, background=False)  # a second player in run 2's games
    w.add_many("episodes", [
        (multi, "train", "agent_1", i, 10 * i, 4.0, 10, 10, 0.0, 0.5, -1.0, 1.0, 0.3, None, None, True, 0.01, None)
        for i in range(1, 5)
    ])  # fmt: skip
    w.close()
    assert single == 1
    notes = _compare(cli)["notes"]
    assert ("returns are averaged over the agents agent, agent_1 of each game of the multi-agent run 2; --agent "
            "NAME takes one (for a competitive game, the only meaningful choice)") in notes  # fmt: skip
    assert [s["mean"] for s in _compare(cli)["seeds"]] == [1.0, 3.0]
