"""analyze's truth, switch block and rule shifts: no change at the first episode, a switch that stayed off still
gets its per-change table, and rule windows stop at the neighbouring changes."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from rltool.analysis.report import build_report, true_changes
from rltool.analysis.rules import rule_shifts, shift_windows
from rltool.store import runs as store_runs
from rltool.store.writer import StoreWriter, dumps


def _events(*episodes: int, agent: str | None = None) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "run_id": 1,
            "mode": "train",
            "episode": list(episodes),
            "agent": [agent] * len(episodes),
            "kind": "change",
            "data": [{"m": 0.5}] * len(episodes),
        }
    )


def test_the_dynamics_of_the_first_episode_are_no_change() -> None:
    events = pd.concat([_events(1, 31, 61, 95), _events(40, agent="other")], ignore_index=True)
    assert true_changes(events, mode="train", agent="agent", episodes=np.arange(1, 91)) == [31, 61]
    assert true_changes(events, mode="train", agent="agent") == [31, 61, 95]
    assert true_changes(events, mode="train") == [31, 40, 61, 95]
    assert true_changes(events, mode="deterministic", agent="agent") == []


def test_a_schedule_entry_at_episode_1_is_not_scored() -> None:
    """A detection at 28 used to match "change 1" with delay 27: precision 1.0 and mean delay 13.5."""
    n = 300
    episode = np.arange(1, n + 1)
    level = np.where(episode < 28, 1.0, np.where(episode < 151, 2.0, 4.0))
    eps = pd.DataFrame(
        {
            "run_id": 1, "mode": "train", "agent": "agent", "episode": episode, "step": episode * 10,
            "return": 1.0, "length": 10, "td_n": 10, "td_mean": 0.0,
            "td_std": level + np.random.default_rng(3).normal(0, 0.1, n), "td_min": -1.0, "td_max": 1.0,
            "td_abs_mean": 0.5, "learning": pd.array(np.zeros(n, bool), dtype="boolean"),
            "success": pd.array(episode % 7 != 0, dtype="boolean"), "terminated": True, "wall_s": 0.01,
            "extra": None,
        }
    )  # fmt: skip
    (sec,) = build_report({"id": 1}, eps, _events(1, 151), pd.DataFrame())["sections"]
    ch = sec["changes"]
    assert ch["true"] == [151] and ch["detected"] == [28, 151]
    score = ch["score"]
    assert score["matches"] == [{"true": 151, "detected": 151, "delay": 0}]
    assert (score["n_true"], score["n_matched"], score["precision"], score["recall"]) == (1, 1, 0.5, 1.0)
    assert score["f1"] == pytest.approx(2 / 3) and score["mean_delay"] == 0.0
    assert [c["change"] for c in sec["switch"]["changes"]] == [151]


def test_every_consumer_of_a_real_run_leaves_out_the_change_at_episode_1(cli) -> None:
    res = cli("run", "hallway", "facl", "--episodes", "40", "--seed", "0", "--name", "first", "--set",
              "learning=never", "--set", 'schedule={"1": {"b": 0.01}, "21": {"m": 0.5}}', "-q")  # fmt: skip
    assert res.exit_code == 0, res.output
    report = json.loads(cli("analyze", "first", "--json").output)
    assert [s["agent"] for s in report["sections"]] == ["agent_0", "agent_1"]
    for sec in report["sections"]:
        assert sec["changes"]["true"] == [21]
        assert [m["true"] for m in sec["changes"]["score"]["matches"]] == [21]
        assert [c["change"] for c in sec["switch"]["changes"]] == [21]
        assert [a["change"] for a in sec["rules"]["around_changes"]] == [21]
    table = cli("export", "changes", "first").output.splitlines()
    assert table[0].split(",")[9] == "true"
    assert sorted(line.split(",")[9] for line in table[1:]) == [""] * (len(table) - 3) + ["21", "21"]


RULES = [("a", range(1, 31), 2), ("a", range(31, 61), 6), ("b", range(61, 91), 10)]


def _rules_frame() -> pd.DataFrame:
    rows = [(ep, rule, n) for rule, eps, n in RULES for ep in eps]
    return pd.DataFrame(rows, columns=["episode", "rule", "n_fired"]).assign(strength_sum=1.0)


def test_rule_windows_stop_at_the_neighbouring_changes() -> None:
    episodes, rules = np.arange(1, 91), _rules_frame()
    assert shift_windows(episodes, 31, [31, 61]) == {
        "before": [1, 30], "n_before": 30, "after": [31, 60], "n_after": 30
    }  # fmt: skip
    assert shift_windows(episodes, 61, [31, 61], window=20) == {
        "before": [41, 60], "n_before": 20, "after": [61, 80], "n_after": 20
    }  # fmt: skip
    # Across 61 the "after" of 31 was 31-90: a 3.0, b 5.0; the "before" of 61 was 1-60: a 4.0.
    assert rule_shifts(rules, episodes, 31, changes=[31, 61]) == [
        {"rule": "a", "before": 2.0, "after": 6.0, "delta": 4.0}
    ]
    assert rule_shifts(rules, episodes, 61, changes=[31, 61]) == [
        {"rule": "b", "before": 0.0, "after": 10.0, "delta": 10.0},
        {"rule": "a", "before": 6.0, "after": 0.0, "delta": -6.0},
    ]


def _episode(i: int, *, learning: bool) -> tuple:
    success = i not in (31, 61)
    return ("train", "agent", i, 10 * i, 1.0, 10, 10, 0.0, 0.5, -1.0, 1.0, 0.3, learning, success, True, 0.01, None)


def _store_run(store, name: str, *, learning: bool) -> None:
    rid = store_runs.create_run(
        store, name=name, env="hallway", algo="facl-threshold", seed=0, config={}, env_params={},
        algo_params={}, versions={}, tags=[],
    )  # fmt: skip
    w = StoreWriter(store, run_id=rid, background=False)
    w.add_many("episodes", [(rid, *_episode(i, learning=learning)) for i in range(1, 91)])
    w.add_many("events", [(rid, "train", c, None, "change", dumps({"m": 0.5})) for c in (1, 31, 61)])
    for rule, eps, n in RULES:
        for ep in eps:
            w.add_rules((rid, "train", "agent", ep), [rule], [n], [1.0])
    w.close()
    store_runs.finish_run(store, rid, status="completed", n_episodes=90, n_steps=900)


def test_a_switch_that_stayed_off_keeps_its_per_change_table(cli, store) -> None:
    _store_run(store, "off", learning=False)
    res = cli("analyze", "off")
    assert res.exit_code == 0, res.output
    text = " ".join(res.output.split())
    assert "true: 31, 61 " in text
    assert "learning off in all 90 episodes" in text and "no switch acted" not in text
    # change, until, first learning after, learning episodes, success before, min, recovered after, late
    assert "31 61 never 0 1.00 0.97 - 0" in text
    assert "61 91 never 0 0.98 0.97 - 0" in text
    assert "rules changing most around episode 31 (firing steps per episode, episodes 1–30 vs 31–60):" in text
    assert "rule before after change a 2.00 6.00 +4.00 rules" in text
    assert "around episode 61 (firing steps per episode, episodes 31–60 vs 61–90): " in text
    assert "b 0.00 10.00 +10.00 a 6.00 0.00 -6.00" in text


def test_learning_on_throughout_is_said_so_with_the_table(cli, store) -> None:
    _store_run(store, "on", learning=True)
    text = " ".join(cli("analyze", "on").output.split())
    assert "learning on in all 90 episodes (never switched off: no alarms to count) change until" in text
    assert "false alarms" not in text and "late learning" not in text
    # change, until, first learning after, learning episodes, success before, min, recovered after (no late column)
    assert "recovered after 31 61 0 30 1.00 0.97 - 61 91 0 30 0.98 0.97 - rules" in text
