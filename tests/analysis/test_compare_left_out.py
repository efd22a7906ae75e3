"""Runs a selection names but compare cannot score (no such agent, no episodes in the mode) are named in a note,
and ``--power`` of a group spanning envs reads the spread of its seeds within each env."""

from __future__ import annotations

import json
import math

import pytest

from rltool.analysis import seeds
from rltool.store import runs as store_runs
from rltool.store.writer import StoreWriter


def _run(
    store,
    *,
    seed: int,
    episodes: dict[tuple[str, str], list[float]],
    env: str = "CartPole-v1",
    algo: str = "ppo",
    evaluation_of: int | None = None,
    tags: tuple[str, ...] = (),
) -> int:
    """A completed run with the given (mode, agent) -> returns episodes; with ``evaluation_of``, an ``rltool eval``
    run of that run (its parent, ``config.evaluation``)."""
    config = {"evaluation": {"of_run": evaluation_of, "checkpoint": "final"}} if evaluation_of else {}
    rid = store_runs.create_run(
        store, name=None, env=env, algo=algo, seed=seed, config=config, env_params={}, algo_params={"lr": 0.001},
        versions={}, tags=list(tags), parent_id=evaluation_of,
    )  # fmt: skip
    w = StoreWriter(store, run_id=rid, background=False)
    w.add_many("episodes", [
        (rid, mode, agent, i, 10 * i, r, 10, 10, 0.0, 0.5, -1.0, 1.0, 0.3, None, None, True, 0.01, None)
        for (mode, agent), returns in episodes.items() for i, r in enumerate(returns, start=1)
    ])  # fmt: skip
    w.close()
    n = len(episodes.get(("train", "agent"), ())) or len(episodes.get(("train", "agent_0"), ()))
    store_runs.finish_run(store, rid, status="completed", n_episodes=n, n_steps=10 * n)
    return rid


def _json(cli, *args: str) -> dict:
    res = cli("compare", *args, "--window", "2", "--json")
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def _flat(text: str) -> str:
    return " ".join(text.split())


def test_runs_without_the_agent_are_named_not_dropped_silently(cli, store) -> None:
    """Runs 3 and 4 (single-agent 'agent') vanished from `--agent agent_0` with no word."""
    for seed in (0, 1):
        _run(store, seed=seed, episodes={("train", "agent_0"): [1.0 + seed] * 2, ("train", "agent_1"): [9.0] * 2})
    for seed in (2, 3):
        _run(store, seed=seed, episodes={("train", "agent"): [5.0] * 2})
    data = _json(cli, "1", "2", "3", "4", "--agent", "agent_0")
    assert [(s["run_id"], s["mean"]) for s in data["seeds"]] == [(1, 1.0), (2, 2.0)]
    assert data["notes"][0] == "left out runs 3, 4: no agent 'agent_0' (their agents: agent)"
    assert _json(cli, "1", "3", "--agent", "agent_0")["notes"][0] == \
        "left out run 3: no agent 'agent_0' (its agents: agent)"  # fmt: skip
    assert not any("no agent" in n for n in _json(cli, "1", "2", "--agent", "agent_0")["notes"])
    for table in ("compare", "compare-seeds"):  # export shares compare's selection
        res = cli("export", table, "1", "2", "3", "4", "--agent", "agent_0", "--window", "2", "-f", "json")
        assert res.exit_code == 0, res.output
        assert "note: left out runs 3, 4: no agent 'agent_0' (their agents: agent)" in res.output
    seeds_rows = json.loads(cli("export", "compare-seeds", "1", "2", "3", "4", "--agent", "agent_0", "--window",
                                "2", "-f", "json").stdout)  # fmt: skip
    assert [r["run_id"] for r in seeds_rows] == [1, 2]


@pytest.fixture
def evaluated(store) -> object:
    """Runs 1-3 trained only (tag t), 4 and 5 `rltool eval` runs of 1 and 2 (deterministic games, tag t), run 6
    trained with deterministic games of its own."""
    for seed in range(3):
        _run(store, seed=seed, episodes={("train", "agent"): [1.0 + seed] * 2}, tags=("t",))
    for parent in (1, 2):
        _run(store, seed=parent - 1, episodes={("deterministic", "agent"): [10.0 * parent] * 3}, evaluation_of=parent,
             tags=("t",))  # fmt: skip
    _run(store, seed=3, episodes={("train", "agent"): [4.0] * 2, ("deterministic", "agent"): [7.0] * 3})
    return store


def test_runs_without_episodes_in_the_mode_are_named_with_their_evaluation_runs(cli, evaluated) -> None:
    data = _json(cli, "1", "2", "3", "6", "--mode", "deterministic")
    assert [s["run_id"] for s in data["seeds"]] == [6]
    assert data["notes"][0] == (
        "left out runs 1, 2, 3: no deterministic episodes (they have train); their evaluation games are in "
        "evaluation runs 4 (of run 1), 5 (of run 2): name those to include them"
    )
    named = _json(cli, "1", "2", "3", "4", "6", "--mode", "deterministic")  # run 4 named: only 5 is to name
    assert sorted(s["run_id"] for s in named["seeds"]) == [4, 6]
    assert named["notes"][0] == ("left out runs 1, 2, 3: no deterministic episodes (they have train); run 2's "
                                 "evaluation games are in its evaluation run 5: name it to include them")  # fmt: skip
    both = _json(cli, "3", "6", "--mode", "both")
    assert both["notes"][0] == "left out run 3: no deterministic or stochastic episodes (it has train)"
    train = _json(cli, "1", "4", "6")  # an evaluation run named for training episodes
    assert train["notes"][0] == "left out run 4: no train episodes (it has deterministic)"
    res = cli("export", "compare-seeds", "1", "2", "3", "6", "--mode", "deterministic", "-f", "json")
    assert res.exit_code == 0, res.output
    assert ("note: left out runs 1, 2, 3: no deterministic episodes (they have train); their evaluation games are "
            "in evaluation runs 4 (of run 1), 5 (of run 2): name those to include them") in _flat(res.stderr)
    assert [r["run_id"] for r in json.loads(res.stdout)] == [6]


def test_no_episodes_in_the_mode_names_the_evaluation_runs_a_filter_left_out(cli, evaluated) -> None:
    res = cli("compare", "--tag", "t", "--mode", "deterministic")
    assert res.exit_code == 2
    assert _flat(res.output) == (
        "error: the selected runs have no episodes in mode deterministic (they have train: --mode train); the "
        "filter left out 2 evaluation runs (4, 5), replays of stored runs' checkpoints: name them to compare their "
        "evaluation games"
    )
    res = cli("compare", "1", "2", "3", "--mode", "deterministic")
    assert res.exit_code == 2
    assert _flat(res.output) == (
        "error: the selected runs have no episodes in mode deterministic (they have train: --mode train); their "
        "evaluation games are in evaluation runs 4 (of run 1), 5 (of run 2): name those to include them"
    )
    assert _json(cli, "4", "5", "--mode", "deterministic")["groups"][0]["n_seeds"] == 2


def test_power_of_a_group_spanning_envs_uses_the_sd_within_its_envs(cli, store) -> None:
    """Seed means 10, 11, 12 on CartPole and 100, 102, 104 on Pendulum: SD 49.86 across envs, 1 and 2 within
    them, sqrt((2 * 1 + 2 * 4) / 4) = 1.581 pooled: 11 seeds for a difference of 2, not 9,759."""
    for seed, (env, mean) in enumerate([("CartPole-v1", m) for m in (10.0, 11.0, 12.0)]
                                       + [("Pendulum-v1", m) for m in (100.0, 102.0, 104.0)]):  # fmt: skip
        _run(store, seed=seed, env=env, algo="random", episodes={("train", "agent"): [mean] * 2})
    for seed, mean in enumerate((20.0, 21.0, 22.0)):
        _run(store, seed=seed, algo="ppo", episodes={("train", "agent"): [mean] * 2})
    data = _json(cli, "--power", "2")
    groups = {g["group"]: g for g in data["groups"]}
    assert groups["random"]["sd"] == pytest.approx(49.86281179, abs=1e-6)  # the SD column still spans envs
    within = math.sqrt(2.5)
    assert groups["random"]["seeds_needed"] == seeds.seeds_needed(within, within, 2.0) == 11
    assert groups["ppo"]["seeds_needed"] == seeds.seeds_needed(1.0, 1.0, 2.0) == 6  # one env: its SD
    assert data["notes"][0] == (
        "group random spans 2 envs (CartPole-v1, Pendulum-v1); raw returns of different envs are pooled in its "
        "statistics and AUC (not between groups: 'mean a - b', the tests and P(a > b) are taken within each shared "
        "env and balanced over them) — select one env with --env or group by algo,env; its 'seeds (same SD)' uses "
        "the SD of its seeds within each env, pooled over the envs (1.581), not its SD across envs, and so does 'seeds "
        "needed' between groups (over the envs both groups have)"
    )
    plain = _json(cli)["notes"][0]  # without --power the note says nothing of it
    assert plain.endswith("select one env with --env or group by algo,env")
