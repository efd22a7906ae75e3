"""Scoring detections against true changes and the per-change adaptation figures, with hand answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rltool.analysis.scoring import adaptation, match_changes, rolling_rate, score_changes


def test_hand_made_pair_gives_hand_computed_scores() -> None:
    true = [100, 300, 600]
    detected = [95, 110, 130, 320, 420, 700]
    s = score_changes(true, detected)  # tolerance 50, no early detections
    assert s["n_matched"] == 2
    assert s["precision"] == pytest.approx(2 / 6)
    assert s["recall"] == pytest.approx(2 / 3)
    assert s["f1"] == pytest.approx(4 / 9)
    assert s["mean_delay"] == 15.0 and s["median_delay"] == 15.0
    assert [(m["true"], m["detected"], m["delay"]) for m in s["matches"]] == [
        (100, 110, 10),
        (300, 320, 20),
        (600, None, None),
    ]


def test_early_window_admits_offline_detections_before_the_change() -> None:
    s = score_changes([100, 300, 600], [95, 110, 130, 320, 420, 700], early=5)
    assert [m["delay"] for m in s["matches"]] == [-5, 20, None]
    assert s["mean_delay"] == 7.5


def test_matching_is_one_to_one_and_stops_at_the_next_change() -> None:
    # 125 lies in both tolerance windows but before 120 + 50 only: it belongs to the second change
    assert [m.detected for m in match_changes([100, 120], [125])] == [None, 125]
    # one detection cannot serve two changes
    assert [m.detected for m in match_changes([100, 101], [105])] == [None, 105]
    # a detection at the tolerance edge counts, one past it does not
    assert match_changes([10], [60])[0].delay == 50
    assert match_changes([10], [61])[0].detected is None


def test_empty_sides_give_nan_not_a_crash() -> None:
    """No detection of a true change: precision undefined, recall and F1 0 (the worst, as with only false alarms)."""
    s = score_changes([100], [])
    assert math.isnan(s["precision"]) and s["recall"] == 0.0 and s["f1"] == 0.0
    assert score_changes([100], [300])["f1"] == 0.0
    s = score_changes([], [5])
    assert s["precision"] == 0.0 and math.isnan(s["recall"]) and math.isnan(s["f1"])


def test_a_left_out_change_ends_the_window_of_the_one_before() -> None:
    """True changes at 980 and 998, the latter left out (too late): a detection at 998 is not 980's (delay 18), and it
    is set aside rather than counted a false alarm; one at 990 is still 980's, one at 994 (early 4) set aside."""
    s = score_changes([980], [998], tolerance=50, left_out=[998])
    assert s["matches"] == [{"true": 980, "detected": None, "delay": None}]
    assert (s["set_aside"], s["n_detected"], s["recall"], s["f1"]) == ([998], 0, 0.0, 0.0)
    assert math.isnan(s["precision"])
    assert score_changes([980], [998], tolerance=50)["matches"][0]["detected"] == 998  # without it: matched
    s = score_changes([980], [990, 995], tolerance=50, early=4, left_out=[998])
    assert s["matches"][0]["detected"] == 990 and s["set_aside"] == [995] and s["precision"] == 1.0
    s = score_changes([980], [985, 993], tolerance=50, early=4, left_out=[998])
    assert s["set_aside"] == [] and s["precision"] == 0.5  # 993 is before 998 - 4: a false alarm


def test_rolling_rate_uses_fewer_episodes_at_the_start() -> None:
    assert rolling_rate(np.array([1, 0, 1, 1]), window=2).tolist() == [1.0, 0.5, 0.5, 1.0]


def test_adaptation_figures_on_a_hand_made_switch_trace() -> None:
    episode = np.arange(1, 21)
    learning = np.isin(episode, [3, 13, 14, 15, 19])
    success = ~np.isin(episode, [11, 12, 13])
    out = adaptation(episode, learning, success, [11], window=5)
    (row,) = out["changes"]
    assert row["first_learning_delay"] == 2
    assert row["learning_episodes"] == 4
    assert row["pre_success"] == 1.0
    assert row["min_success"] == pytest.approx(0.4)
    assert row["recovery_episodes"] == 7  # rolling rate back to 1.0 at episode 18
    assert row["late_learning"] == 1  # episode 19, after recovery
    assert out["learning_before_first_change"] == 1
    assert out["false_alarms"] == 2
    assert out["stationary_episodes"] == 13


def test_adaptation_without_success_uses_the_settle_window() -> None:
    episode = np.arange(1, 101)
    learning = np.isin(episode, [52, 53, 90])
    out = adaptation(episode, learning, None, [50], settle=20)
    (row,) = out["changes"]
    assert row["first_learning_delay"] == 2 and row["learning_episodes"] == 3
    assert "min_success" not in row
    assert out["false_alarms"] == 1  # episode 90 is after 50 + 20


def test_adaptation_never_recovering_has_no_stationary_tail() -> None:
    episode = np.arange(1, 11)
    success = episode < 6
    learning = episode < 10  # off in the last episode: a learner on throughout counts no alarms at all
    out = adaptation(episode, learning, success, [6], window=3)
    assert out["changes"][0]["recovery_episodes"] is None
    assert out["false_alarms"] == 5  # only episodes 1-5, before the change


@settings(max_examples=200, deadline=None)
@given(
    true=st.lists(st.integers(0, 2000), max_size=8, unique=True),
    detected=st.lists(st.integers(0, 2000), max_size=12, unique=True),
    tolerance=st.integers(0, 100),
)
def test_matching_is_causal_one_to_one_and_within_the_window(true, detected, tolerance) -> None:
    matches = match_changes(true, detected, tolerance=tolerance)
    hits = [m.detected for m in matches if m.detected is not None]
    assert len(hits) == len(set(hits))  # one-to-one
    assert all(0 <= m.delay <= tolerance for m in matches if m.delay is not None)
    truth = sorted(true)
    for i, m in enumerate(matches):
        if m.detected is not None and i + 1 < len(truth):
            assert m.detected < truth[i + 1]  # never beyond the next change
    s = score_changes(true, detected, tolerance=tolerance)
    assert s["n_matched"] == len(hits) <= min(len(true), len(detected))
