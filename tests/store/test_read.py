"""Read API: the last episodes of each mode, run listing limits and the stored values behind hints."""

from __future__ import annotations

import pytest

from rltool.store import read
from rltool.store import runs as store_runs
from rltool.store.writer import StoreWriter


def _run(store, env: str, algo: str, rows: list[tuple[str, str, int]]) -> int:
    """A completed run whose episodes are ``(mode, agent, episode)`` rows, written by the store writer."""
    rid = store_runs.create_run(store, name=None, env=env, algo=algo, seed=0, config={}, env_params={},
                                algo_params={}, versions={}, tags=[])  # fmt: skip
    w = StoreWriter(store, run_id=rid, background=False)
    w.add_many("episodes", [(rid, m, a, e, e * 10, float(e), 10, 0, None, None, None, None, None, None, None, True,
                             None, None) for m, a, e in rows])  # fmt: skip
    w.close()
    store_runs.finish_run(store, rid, status="completed", n_episodes=len(rows), n_steps=10 * len(rows))
    return rid


def test_last_episodes_takes_the_last_episode_numbers_of_each_mode_with_every_agent(store) -> None:
    rows = [("stochastic", "b", 1), ("custom", "a", 1)]
    rows += [("train", a, e) for a in ("b", "a") for e in range(1, 6)]
    rows += [("deterministic", a, e) for a in ("a", "b") for e in range(1, 4)]
    rows += [("train", "a", 6)]  # agent a played one episode more
    rid = _run(store, "hallway", "facl", rows)
    got = read.last_episodes(store, rid, 2, columns=["mode", "agent", "episode", "return"])
    assert list(got.columns) == ["mode", "agent", "episode", "return"]
    assert list(got.itertuples(index=False, name=None)) == [
        ("train", "a", 5, 5.0), ("train", "b", 5, 5.0), ("train", "a", 6, 6.0),
        ("deterministic", "a", 2, 2.0), ("deterministic", "b", 2, 2.0),
        ("deterministic", "a", 3, 3.0), ("deterministic", "b", 3, 3.0),
        ("stochastic", "b", 1, 1.0), ("custom", "a", 1, 1.0),
    ]  # fmt: skip
    assert len(read.last_episodes(store, rid, 100)) == len(rows)
    with pytest.raises(ValueError, match="n must be >= 1, got 0"):
        read.last_episodes(store, rid, 0)


def test_last_episodes_of_a_run_without_episodes_is_empty(store) -> None:
    rid = _run(store, "CartPole-v1", "random", [])
    got = read.last_episodes(store, rid, 3, columns=["mode", "episode"])
    assert got.empty and list(got.columns) == ["mode", "episode"]


def test_runs_limit_keeps_the_newest_and_refuses_a_negative_limit(store) -> None:
    ids = [_run(store, "CartPole-v1", "random", []) for _ in range(3)]
    assert read.runs(store, limit=2)["id"].tolist() == ids[:0:-1]
    assert read.runs(store, limit=0).empty and len(read.runs(store)) == 3
    with pytest.raises(ValueError, match="limit must be >= 0 or None, got -1"):
        read.runs(store, limit=-1)


def test_stored_values_are_the_distinct_values_sorted(store) -> None:
    for env, algo in (("hallway", "facl"), ("CartPole-v1", "random"), ("CartPole-v1", "ppo")):
        _run(store, env, algo, [])
    assert read.stored_values(store, "env") == ["CartPole-v1", "hallway"]
    assert read.stored_values(store, "algo") == ["facl", "ppo", "random"]
    assert read.stored_values(store, "name") == []
    with pytest.raises(ValueError, match="unknown run column 'seed'"):
        read.stored_values(store, "seed")
