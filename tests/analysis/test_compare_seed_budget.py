"""``compare``'s two seed budgets agree (both read the SD within envs), ``--target`` must be finite, group labels say
what a parameter is (JSON text, ``None (default)``) and ``--help`` lists every ``--by`` key."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rltool.analysis import seeds
from rltool.analysis.comparison import BY_COLUMNS
from rltool.store import runs as store_runs
from rltool.store.writer import StoreWriter


def _run(store, *, seed: int, mean: float, env: str = "CartPole-v1", algo: str = "ppo",  # noqa: ANN001
         algo_params: dict | None = None, env_params: dict | None = None) -> int:
    """A completed run of two training episodes of return ``mean`` each."""
    rid = store_runs.create_run(
        store, name=None, env=env, algo=algo, seed=seed, config={}, env_params=env_params or {},
        algo_params=algo_params if algo_params is not None else {"lr": 0.001}, versions={}, tags=[],
    )  # fmt: skip
    w = StoreWriter(store, run_id=rid, background=False)
    w.add_many("episodes", [(rid, "train", "agent", i, 10 * i, mean, 10, 10, 0.0, 0.5, -1.0, 1.0, 0.3, None, None,
                             True, 0.01, None) for i in (1, 2)])  # fmt: skip
    w.close()
    store_runs.finish_run(store, rid, status="completed", n_episodes=2, n_steps=20)
    return rid


def _json(cli, *args: str) -> dict:  # noqa: ANN001
    res = cli("compare", *args, "--window", "2", "--json")
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_seeds_needed_between_groups_reads_the_sd_within_envs_as_the_group_column(cli, store) -> None:  # noqa: ANN001
    """Both groups: seed means 1 apart on CartPole, 2 apart on Pendulum, the envs 90 apart. Within envs the SD is
    sqrt((2 * 1 + 2 * 4) / 4) = 1.581 on both sides: 11 seeds to detect a difference of 2, in both tables (the
    pairs once read the SD across envs, 49.9: thousands of seeds)."""
    for algo, shift in (("random", 0.0), ("ppo", 10.0)):
        for seed, (env, mean) in enumerate([("CartPole-v1", m) for m in (10.0, 11.0, 12.0)]
                                           + [("Pendulum-v1", m) for m in (100.0, 102.0, 104.0)]):  # fmt: skip
            _run(store, seed=seed, env=env, algo=algo, mean=mean + shift)
    data = _json(cli, "--power", "2")
    within = math.sqrt(2.5)
    assert seeds.seeds_needed(within, within, 2.0) == 11
    assert [(g["group"], g["seeds_needed"]) for g in data["groups"]] == [("ppo", 11), ("random", 11)]
    ((pair),) = data["pairs"]
    assert (pair["a"], pair["b"], pair["seeds_needed"]) == ("ppo", "random", 11)
    spans = [n for n in data["notes"] if " spans " in n]
    tail = ("its 'seeds (same SD)' uses the SD of its seeds within each env, pooled over the envs (1.581), not its SD "
            "across envs, and so does 'seeds needed' between groups (over the envs both groups have)")  # fmt: skip
    assert len(spans) == 2 and all(n.endswith(tail) for n in spans)
    assert data["method"].endswith("power 0.8 (Colas et al. 2018) from the SD of each group's seeds within each env, "
                                   "pooled over its envs")  # fmt: skip


def test_the_target_must_be_finite_and_a_huge_one_prints_short(cli, store) -> None:  # noqa: ANN001
    for seed, mean in enumerate((10.0, 11.0, 12.0)):
        _run(store, seed=seed, mean=mean)
    for command in (("compare",), ("export", "compare")):
        for value in ("nan", "inf", "-inf"):
            res = cli(*command, f"--target={value}")
            assert res.exit_code == 2, res.output
            assert res.output == (f"error: --target {value} must be a finite number: the score the optimality gap "
                                  "falls short of\n")  # fmt: skip
    res = cli("compare", "--target", "1e300", "--window", "2")
    assert res.exit_code == 0, res.output
    assert " 1e+300 │" in res.output and "0" * 30 not in res.output  # not 301 digits
    data = _json(cli, "--target", "1e308")  # three shortfalls of 1e308 summed overflow; their mean does not
    assert data["groups"][0]["optimality_gap"] == 1e308
    assert "warning" not in cli("compare", "--target", "1e308", "--window", "2").output


def test_labels_write_a_dict_as_json_and_an_unset_parameter_as_the_default(cli, store) -> None:  # noqa: ANN001
    schedules = ({"20": {"b": 0.01}}, {"12": {"b": 0.01}, "25": {"b": 0.3}})
    for seed, schedule in enumerate(schedules):
        _run(store, seed=seed, mean=10.0 + seed, env="hallway", algo="facl", algo_params={"sigma": None},
             env_params={"schedule": schedule})
    _run(store, seed=2, mean=12.0, env="hallway", algo="facl", algo_params={"sigma": 0.5},
         env_params={"schedule": schedules[0]})
    data = _json(cli, "--by", "algo,algo_params.sigma")
    assert [g["group"] for g in data["groups"]] == ["facl/sigma=0.5", "facl/sigma=None (default)"]
    mixes = [n for n in data["notes"] if "mixes configs" in n]
    assert mixes[0].startswith("group facl/sigma=None (default) mixes configs: env_params.schedule ∈ "
                               '{{"12": {"b": 0.01}, "25": {"b": 0.3}}, {"20": {"b": 0.01}}}')  # fmt: skip
    data = _json(cli, "--by", "env_params.schedule")
    labels = [g["group"] for g in data["groups"]]
    assert labels == ['schedule={"12": {"b": 0.01}, "25": {"b": 0.3}}', 'schedule={"20": {"b": 0.01}}']
    note = next(n for n in _json(cli)["notes"] if "mixes configs" in n)
    assert all(label.removeprefix("schedule=") in note for label in labels)  # the note's words, the labels' words
    assert "algo_params.sigma ∈ {0.5, None (default)}" in note


@pytest.mark.parametrize("command", ["compare", "plot"])
def test_the_help_lists_every_key_by_groups_on(cli, command: str) -> None:  # noqa: ANN001
    res = cli(command, "--help")
    assert res.exit_code == 0
    text = " ".join(res.output.replace("│", " ").split())
    keys = ", ".join(BY_COLUMNS)
    assert f"{keys}, grid" in text and "config.KEY / algo_params.KEY / env_params.KEY" in text


def test_an_uneven_mix_of_envs_does_not_decide_the_pair(cli, store) -> None:  # noqa: ANN001
    """Two groups with the same seed means in each env, but ppo has 5 CartPole seeds and 1 Pendulum one, random the
    reverse: pooled across envs Welch's p would be 0.018 (the mix, 90 apart), within envs the difference is 0, t 0,
    p 1, U (2.5 + 2.5 of 5 + 5 pairs) has p 1, and P(a > b) is 0.5."""
    for algo, cart, pend in (("ppo", (9.0, 10.0, 11.0, 10.5, 9.5), (100.0,)),
                             ("random", (10.0,), (99.0, 100.0, 101.0, 100.5, 99.5))):  # fmt: skip
        for seed, (env, mean) in enumerate([("CartPole-v1", m) for m in cart] + [("Pendulum-v1", m) for m in pend]):
            _run(store, seed=seed, env=env, algo=algo, mean=mean)
    ((pair),) = _json(cli)["pairs"]
    assert (pair["a"], pair["b"]) == ("ppo", "random")
    assert pair["diff"] == 0.0 and pair["welch_t"] == 0.0 and pair["welch_p"] == 1.0
    assert pair["mwu_u"] == 5.0 and pair["mwu_p"] == 1.0 and pair["p_improve"] == 0.5
    pooled = seeds.welch(np.array([9.0, 10.0, 11.0, 10.5, 9.5, 100.0]),
                         np.array([10.0, 99.0, 100.0, 101.0, 100.5, 99.5]))
    assert pooled[1] == pytest.approx(0.0179162, abs=1e-6)
