"""TD statistics and the join of env-side and algorithm-side episode halves."""

from __future__ import annotations

import numpy as np
import pytest

from rltool.recorder import AlgoSide, EnvSide, EpisodeRecorder
from rltool.stats import RuleCounter, TDAccumulator, TDStats
from rltool.store import read
from rltool.store.runs import create_run
from rltool.store.writer import StoreWriter


def test_td_stats_use_ddof_1() -> None:
    s = TDStats.of(np.array([1.0, 2.0, 4.0, -1.0]))
    assert (s.n, s.mean, s.min, s.max, s.abs_mean) == (4, 1.5, -1.0, 4.0, 2.0)
    assert s.std == pytest.approx(np.std([1, 2, 4, -1], ddof=1))
    assert TDStats.of(np.array([3.0])).std is None
    assert TDStats.of(np.array([])).n == 0


def test_accumulator_mixes_scalars_and_chunks() -> None:
    acc = TDAccumulator()
    acc.add(np.array([1.0, 2.0]))
    acc.add(3.0)
    assert acc.stats().n == 3 and acc.stats().mean == 2.0


def test_rule_counter_counts_steps_with_positive_strength() -> None:
    rc = RuleCounter()
    rc.add_step([112, 113, 127], [0.25, 0.0, 0.75])
    rc.add_step([112], [0.5])
    rc.add_totals(["wall_hit"], [3], [3.0])
    assert rc.rows() == [("112", 2, 0.75), ("127", 1, 0.75), ("wall_hit", 3, 3.0)]


def _run(store) -> int:
    return create_run(store, name="t", env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                      versions={}, tags=[])  # fmt: skip


@pytest.mark.parametrize("env_first", [True, False])
def test_episode_row_waits_for_both_halves(store, env_first: bool) -> None:
    run_id = _run(store)
    writer = StoreWriter(store, run_id=run_id, background=False)
    rec = EpisodeRecorder(writer, run_id, wait_for_algo=True)
    env_side = EnvSide(ret=5.0, length=3, success=True, terminated=True)
    if env_first:
        rec.env_end("agent", 0, env_side)
        assert rec.episodes_done() == 0
    rec.algo_open("agent", 0).td.add(np.array([0.5, -0.5, 1.0]))
    rec.algo_end("agent", 0, learning=True, extra={"switch_output": 0.3})
    if not env_first:
        assert rec.episodes_done() == 0
        rec.env_end("agent", 0, env_side)
    assert rec.episodes_done() == 1
    writer.close()
    eps = read.episodes(store, run_id)
    row = eps.iloc[0]
    assert (row["episode"], row["return"], row["length"], row["td_n"]) == (1, 5.0, 3, 3)
    assert row["td_mean"] == pytest.approx(1 / 3) and bool(row["learning"]) and bool(row["success"])
    assert row["extra"] == {"switch_output": 0.3}


def test_drain_keeps_episodes_the_algorithm_never_closed(store) -> None:
    run_id = _run(store)
    writer = StoreWriter(store, run_id=run_id, background=False)
    rec = EpisodeRecorder(writer, run_id, wait_for_algo=True)
    rec.env_end("agent", 0, EnvSide(ret=1.0, length=1))
    rec.env_end("agent", 0, EnvSide(ret=2.0, length=2))
    rec.drain()
    writer.close()
    assert read.episodes(store, run_id)["return"].tolist() == [1.0, 2.0]


def test_direct_episodes_are_numbered_per_mode_and_agent(store) -> None:
    run_id = _run(store)
    writer = StoreWriter(store, run_id=run_id, background=False)
    rec = EpisodeRecorder(writer, run_id, wait_for_algo=True)
    for agent in ("a", "b", "a"):
        rec.direct(agent, EnvSide(ret=1.0, length=1), AlgoSide())
    rec.mode = "deterministic"
    rec.direct("a", EnvSide(ret=1.0, length=1), AlgoSide())
    writer.close()
    eps = read.episodes(store, run_id)
    assert list(zip(eps["mode"], eps["agent"], eps["episode"], strict=True)) == [
        ("deterministic", "a", 1), ("train", "a", 1), ("train", "a", 2), ("train", "b", 1),
    ]  # fmt: skip
