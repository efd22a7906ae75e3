"""Learning right after a change is reaction, not a false alarm, even when success never drops."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rltool.analysis.scoring import adaptation
from rltool.store import runs as store_runs
from rltool.store.writer import StoreWriter, dumps

BEFORE = [3, 9, 17]
AFTER = [33, 34, 36, 40]  # first at +2 after the change at 31


def test_learning_after_a_change_success_never_felt_is_reaction() -> None:
    """The review's contradiction: all 7 learning episodes were false alarms, 4 of them reacting at +2."""
    episode = np.arange(1, 61)
    out = adaptation(episode, np.isin(episode, BEFORE + AFTER), np.ones(60, bool), [31])
    (row,) = out["changes"]
    assert row["first_learning_delay"] == 2 and row["learning_episodes"] == 4
    assert row["pre_success"] == 1.0 and row["min_success"] == 1.0 and row["recovery_episodes"] == 0
    assert row["adapted_after"] == 99  # the rolling-100 rate holds post-change episodes only from 31 + 99
    assert row["reaction_learning"] == 4 and row["late_learning"] == 0
    assert out["learning_episodes"] == 7
    assert out["false_alarms"] == 3 and out["learning_before_first_change"] == 3  # was 7 false alarms
    assert out["stationary_episodes"] == 30  # episodes 1-30; was 60


def test_learning_once_the_rate_covers_the_new_dynamics_is_late() -> None:
    episode = np.arange(1, 201)
    out = adaptation(episode, np.isin(episode, [5, 33, 129, 130, 150]), np.ones(200, bool), [31])
    (row,) = out["changes"]
    assert row["adapted_after"] == 99 and row["reaction_learning"] == 2  # 33 and 129
    assert row["late_learning"] == 2  # 130 and 150
    assert out["false_alarms"] == 3 and out["stationary_episodes"] == 30 + 71


def test_a_recovery_later_than_the_rate_window_still_decides() -> None:
    """Success drops at the change: adapted once the rate is back (here after the window), as before."""
    episode = np.arange(1, 41)
    success = ~np.isin(episode, [21, 22, 23, 24, 25, 26])
    out = adaptation(episode, np.isin(episode, [22, 31, 35]), success, [21], window=5)
    (row,) = out["changes"]
    assert row["recovery_episodes"] == 10  # rate back to 1.0 at episode 31
    assert row["adapted_after"] == 10 and row["reaction_learning"] == 1 and row["late_learning"] == 2
    assert out["false_alarms"] == 2 and out["stationary_episodes"] == 20 + 10


def _episode(i: int, *, learning: bool, success: bool) -> tuple:
    return ("train", "agent", i, 10 * i, 1.0, 10, 10, 0.0, 0.5, -1.0, 1.0, 0.3, learning, success, True, 0.01, None)


def test_analyze_text_and_table_agree(cli, store) -> None:
    rid = store_runs.create_run(
        store, name="calm", env="hallway", algo="facl-threshold", seed=0, config={}, env_params={},
        algo_params={}, versions={}, tags=[],
    )  # fmt: skip
    w = StoreWriter(store, run_id=rid, background=False)
    w.add_many("episodes", [(rid, *_episode(i, learning=i in BEFORE + AFTER, success=True)) for i in range(1, 61)])
    w.add_many("events", [(rid, "train", 31, None, "change", dumps({"m": 1.4}))])
    w.close()
    store_runs.finish_run(store, rid, status="completed", n_episodes=60, n_steps=600)
    res = cli("analyze", "calm")
    assert res.exit_code == 0, res.output
    text = " ".join(res.output.split())
    assert (
        "7 learning episodes; 3 in stationary stretches (false alarms) of 30; 3 before the first change" in text
    )
    # change, until, first learning after, learning episodes, success before, min, recovered after, late
    assert "31 61 2 4 1.00 1.00 0 0" in text


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(5, 300),
    data=st.data(),
    window=st.integers(1, 120),
)
def test_false_alarms_are_learning_before_the_first_change_plus_late_learning(n, data, window) -> None:
    episode = np.arange(1, n + 1)
    learning = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    success = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    changes = data.draw(st.lists(st.integers(2, n), max_size=4, unique=True))
    for succ in (success, None):
        out = adaptation(episode, learning, succ, changes, window=window)
        rows = out["changes"]
        if learning.all():  # no switch: no alarms counted
            assert out["false_alarms"] is None and all(r["late_learning"] is None for r in rows)
            continue
        assert out["false_alarms"] == out["learning_before_first_change"] + sum(r["late_learning"] for r in rows)
        for r in rows:
            assert r["reaction_learning"] + r["late_learning"] == r["learning_episodes"]
            if r["adapted_after"] is not None:
                assert r["adapted_after"] >= (r.get("recovery_episodes") or 0)
