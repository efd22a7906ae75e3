"""The run report on hand-made read-API frames: changes found, scored, switch figures and rule shifts."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rltool.analysis.changepoints import make_detector
from rltool.analysis.report import build_report, parse_series
from rltool.analysis.rules import rule_shifts, top_rules
from rltool.errors import UsageError


def fuzzy_run(n: int = 1000) -> tuple[dict, pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """One agent; dynamics change at episodes 301 and 701; TD spread and failures follow each change."""
    rng = np.random.default_rng(11)
    episode = np.arange(1, n + 1)
    level = np.where(episode < 301, 1.0, np.where(episode < 701, 3.0, 1.5))
    learning = np.isin(episode, [50, 305, 306, 307, 308, 703, 704])
    success = ~np.isin(episode, [301, 302, 303, 701])
    eps = pd.DataFrame(
        {
            "run_id": 1,
            "mode": "train",
            "agent": "agent",
            "episode": episode,
            "step": episode * 100,
            "return": success * 10.0,
            "length": 100,
            "td_n": 100,
            "td_mean": rng.normal(0, 0.1, n),
            "td_std": level + rng.normal(0, 0.5, n),
            "td_min": -1.0,
            "td_max": 1.0,
            "td_abs_mean": 0.5,
            "learning": pd.array(learning, dtype="boolean"),
            "success": pd.array(success, dtype="boolean"),
            "terminated": True,
            "wall_s": 0.01,
            "extra": None,
        }
    )
    events = pd.DataFrame(
        {
            "run_id": 1,
            "mode": "train",
            "episode": [301, 701],
            "agent": [None, None],
            "kind": "change",
            "data": [{"m": 1.4}, {"m": 0.5}],
        }
    )
    rules = pd.DataFrame(
        {
            "run_id": 1,
            "mode": "train",
            "agent": "agent",
            "episode": np.r_[np.arange(201, 301), np.arange(301, 401), np.arange(1, 1001)],
            "rule": ["1830"] * 100 + ["1838"] * 100 + ["7"] * 1000,
            "n_fired": np.r_[np.full(100, 20), np.full(100, 50), np.full(1000, 3)],
            "strength_sum": 1.0,
        }
    )
    run = {
        "id": 1,
        "name": "hallway-facl",
        "env": "hallway",
        "algo": "facl",
        "seed": 0,
        "status": "completed",
    }
    return run, eps, events, rules


def test_report_finds_scores_and_explains_the_changes() -> None:
    report = build_report(*fuzzy_run())
    (sec,) = report["sections"]
    assert (sec["agent"], sec["mode"], sec["n_episodes"]) == ("agent", "train", 1000)
    ch = sec["changes"]
    assert ch["true"] == [301, 701]
    assert len(ch["detected"]) == 2
    assert abs(ch["detected"][0] - 301) <= 3 and abs(ch["detected"][1] - 701) <= 3
    assert ch["score"]["recall"] == 1.0 and ch["score"]["precision"] == 1.0
    sw = sec["switch"]
    assert [c["first_learning_delay"] for c in sw["changes"]] == [4, 2]
    assert [c["learning_episodes"] for c in sw["changes"]] == [4, 2]
    assert sw["false_alarms"] == 1 and sw["learning_before_first_change"] == 1
    assert sw["changes"][0]["min_success"] == pytest.approx(0.97)
    shift = sec["rules"]["around_changes"][0]["shifts"]
    assert [s["rule"] for s in shift[:2]] == ["1838", "1830"]
    assert shift[0]["after"] == 50.0 and shift[1]["delta"] == -20.0
    assert sec["rules"]["top"][0]["rule"] == "1838"
    assert len(sec["trends"]["td_std"]["spark"]) == 40


def test_online_detector_report_uses_signalling_delays() -> None:
    report = build_report(*fuzzy_run(), detector="cusum")
    score = report["sections"][0]["changes"]["score"]
    assert score["early"] == 0 and score["recall"] == 1.0
    assert 0 <= score["mean_delay"] <= 30


def test_rules_helpers_count_silent_episodes_as_zero() -> None:
    rules = pd.DataFrame(
        {
            "episode": [9, 10, 11],
            "rule": ["a", "a", "b"],
            "n_fired": [4, 6, 9],
            "strength_sum": [1.0, 1.0, 1.0],
        }
    )
    shifts = rule_shifts(rules, np.arange(1, 21), 11, window=10)
    assert shifts == [
        {"rule": "a", "before": 1.0, "after": 0.0, "delta": -1.0},
        {"rule": "b", "before": 0.0, "after": 0.9, "delta": 0.9},
    ]
    assert top_rules(rules, n=1) == [{"rule": "a", "n_fired": 10, "strength_sum": 2.0, "episodes": 2}]


def test_bad_series_and_detector_names_suggest_the_right_one() -> None:
    with pytest.raises(UsageError, match="did you mean 'td_std'"):
        parse_series("td_sd")
    assert parse_series("td_mean, td_std") == ["td_mean", "td_std"]
    with pytest.raises(UsageError, match=r"^--series names td_std twice; give each column once$"):
        parse_series("td_std,td_mean,td_std")
    with pytest.raises(UsageError, match="did you mean 'pelt'"):
        make_detector("pelx")
    with pytest.raises(UsageError, match="online"):
        make_detector("cusum", n_changes=2)
    assert make_detector("cusum", penalty=4.0).threshold == 4.0


def test_a_run_without_episodes_has_no_sections() -> None:
    run, eps, events, rules = fuzzy_run()
    report = build_report(run, eps.iloc[0:0], events, rules.iloc[0:0])
    assert report["sections"] == [] and report["run"]["name"] == "hallway-facl"


def test_joint_series_and_boolean_series() -> None:
    run, eps, events, rules = fuzzy_run()
    joint = build_report(run, eps, events, rules, series="td_mean,td_std")["sections"][0]["changes"]
    assert joint["series"] == ["td_mean", "td_std"] and joint["score"]["recall"] == 1.0
    flags = build_report(run, eps, events, rules, series="learning")["sections"][0]["changes"]
    assert flags["n_used"] == 1000


class FitOnly:
    """A detector plugin that forgot ``predict``."""

    def fit(self, signal: np.ndarray) -> FitOnly:
        return self


def test_a_detector_plugin_without_predict_is_rejected_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    from importlib.metadata import EntryPoint

    from rltool import registry
    from rltool.errors import PluginBroken

    fake = EntryPoint(name="half", value=f"{__name__}:FitOnly", group="rltool.detectors")
    info = registry.PluginInfo(
        name="half", kind="detector", value=fake.value, package="x", version="0", entry_point=fake
    )
    monkeypatch.setattr(registry, "discover", lambda kind: {"half": info})
    with pytest.raises(PluginBroken, match="detector plugin 'half'"):
        make_detector("half")
