"""A true change too close to the run's end to be detected is left out everywhere the truth is used, with a note;
a learner on in every episode gets no false-alarm counts; a success rate over a short section names its window."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from rltool.analysis.report import build_report, true_changes

LATE = ("true change at episode 38 left out: 3 episodes played from it to the last (40), fewer than the 5 "
        "episodes of pelt's minimum segment, so no detection could place it")  # fmt: skip


def _late_run(cli) -> None:
    """40 hallway episodes of facl (learning on throughout) with changes at 21 and, 3 episodes before the end, 38."""
    res = cli("run", "hallway", "facl", "--episodes", "40", "--seed", "0", "--name", "late", "--set",
              'schedule={"21": {"m": 0.5}, "38": {"b": 0.01}}', "-q")  # fmt: skip
    assert res.exit_code == 0, res.output


def test_a_change_in_the_last_minimum_segment_is_not_scored_anywhere(cli, tmp_path) -> None:
    _late_run(cli)
    report = json.loads(cli("analyze", "late", "--json").output)
    assert [s["agent"] for s in report["sections"]] == ["agent_0", "agent_1"]
    for sec in report["sections"]:
        ch = sec["changes"]
        assert ch["true"] == [21] and ch["notes"][0] == LATE
        assert [m["true"] for m in ch["score"]["matches"]] == [21] and ch["score"]["recall"] == 1.0
        # the switch table and the rule windows stop where the late dynamics start
        assert [(c["change"], c["until"], c["episodes"]) for c in sec["switch"]["changes"]] == [(21, 38, 17)]
        (around,) = sec["rules"]["around_changes"]
        assert (around["change"], around["after"], around["n_after"]) == (21, [21, 37], 17)
    text = " ".join(cli("analyze", "late").output.split())
    assert "true: 21 note: " + LATE in text
    res = cli("export", "changes", "late")
    table = res.stdout.splitlines()
    assert sorted({line.split(",")[9] for line in table[1:]} - {""}) == ["21"]
    assert res.stderr.splitlines() == [f"note: {LATE}"]  # said once for the run's two agents
    res = cli("plot", "curves", "late", "-o", str(tmp_path / "c.png"))
    assert res.exit_code == 0 and f"note: {LATE}\n" in res.output
    res = cli("plot", "rules", "late", "-o", str(tmp_path / "r.png"))
    assert res.exit_code == 0, res.output
    assert ("note: true change at episode 38 left out: 3 episodes played from it to the last (40), fewer than the 5 "
            "episodes a change needs to be detectable, so no detection could place it\n") in res.output  # fmt: skip


def test_the_threshold_is_the_detectors_minimum_segment(cli) -> None:
    _late_run(cli)
    shorter = json.loads(cli("analyze", "late", "--json", "--detector-opt", "min_size=3").output)
    assert shorter["sections"][0]["changes"]["true"] == [21, 38]  # 3 episodes hold a segment of 3
    longer = json.loads(cli("analyze", "late", "--json", "--detector-opt", "min_size=20").output)
    ch = longer["sections"][0]["changes"]
    assert ch["true"] == [21] and ch["notes"][0].endswith("fewer than the 20 episodes of pelt's minimum segment, "
                                                          "so no detection could place it")  # fmt: skip
    text = " ".join(cli("analyze", "late", "--detector-opt", "min_size=30").output.split())  # both left out
    assert "true: none scored (left out: see the note)" in text and "no change events stored" not in text
    online = json.loads(cli("analyze", "late", "--json", "--detector", "cusum").output)
    assert online["sections"][0]["changes"]["true"] == [21]  # no minimum segment: the default 5


def test_true_changes_counts_the_episodes_played_from_each_change() -> None:
    events = pd.DataFrame({"run_id": 1, "mode": "train", "episode": [31, 596, 597], "agent": None,
                           "kind": "change", "data": [{}] * 3})  # fmt: skip
    notes: list[str] = []
    # 600 episodes, played by two runs (a figure's rows): 596 has 5 episodes from it on, 597 only 4
    played = np.r_[np.arange(1, 601), np.arange(1, 301)]
    assert true_changes(events, mode="train", episodes=played, notes=notes) == [31, 596]
    assert notes == ["true change at episode 597 left out: 4 episodes played from it to the last (600), fewer "
                     "than the 5 episodes a change needs to be detectable, so no detection could place it"]
    assert true_changes(events, mode="train") == [31, 596, 597]  # without the episodes played, no end to cut at


def test_learning_on_throughout_has_no_false_alarm_counts(cli) -> None:
    _late_run(cli)
    sec = json.loads(cli("analyze", "late", "--json").output)["sections"][0]
    sw = sec["switch"]
    assert (sw["learning_episodes"], sw["episodes"]) == (40, 40)
    assert sw["false_alarms"] is None and sw["learning_before_first_change"] is None
    (row,) = sw["changes"]
    assert (row["learning_episodes"], row["late_learning"], row["reaction_learning"]) == (17, None, None)
    text = " ".join(cli("analyze", "late").output.split())
    assert "learning on in all 40 episodes (never switched off: no alarms to count)" in text
    assert "late learning" not in text and "false alarms" not in text
    assert "recovered after 21 38 0 17 0.00 0.00 0 rules" in text


def _episodes(n: int) -> pd.DataFrame:
    ep = np.arange(1, n + 1)
    return pd.DataFrame(
        {
            "run_id": 1, "mode": "stochastic", "agent": "agent", "episode": ep, "step": ep * 10, "return": 1.0,
            "length": 10, "td_n": 10, "td_mean": 0.0, "td_std": np.random.default_rng(1).normal(1, 0.1, n),
            "td_min": -1.0, "td_max": 1.0, "td_abs_mean": 0.5, "learning": pd.array([None] * n, dtype="boolean"),
            "success": pd.array(ep % 4 != 0, dtype="boolean"), "terminated": True, "wall_s": 0.01, "extra": None,
        }
    )  # fmt: skip


def test_a_success_rate_over_a_short_section_names_the_episodes_it_covers(cli) -> None:
    short = build_report({"id": 1}, _episodes(40), pd.DataFrame(), pd.DataFrame())["sections"][0]
    assert short["trends"]["success"]["window"] == 40
    # the last 10% (episodes 37-40) of the rate over all episodes so far; every 4th game lost
    assert short["trends"]["success"]["last"] == pytest.approx(np.mean([28 / 37, 29 / 38, 30 / 39, 30 / 40]))
    long = build_report({"id": 1}, _episodes(150), pd.DataFrame(), pd.DataFrame())["sections"][0]
    assert long["trends"]["success"]["window"] == 100
    _late_run(cli)
    text = " ".join(cli("analyze", "late").output.split())
    assert "success (rolling over all 40) " in text and "rolling 100" not in text


def test_a_detection_of_a_left_out_change_is_not_credited_to_the_change_before() -> None:
    """Changes at 980 and 998 of 1,000 episodes, the series changing at 998 only: cusum finds 998; 998 is left out,
    so 980 is missed (recall 0, F1 0) and the detection is set aside, not 980's with a delay of 18."""
    from rltool.analysis.report import section

    n, rng = 1000, np.random.default_rng(0)
    td = rng.normal(1, 0.1, n)
    td[997:] += 5
    none = pd.array([pd.NA] * n, dtype="boolean")
    episodes = pd.DataFrame({"agent": "a", "mode": "train", "episode": np.arange(1, n + 1), "success": none,
                             "learning": none, "td_std": td, "td_mean": td, "return": np.zeros(n)})  # fmt: skip
    events = pd.DataFrame({"kind": "change", "mode": "train", "episode": [980, 998], "agent": [None, None]})
    ch = section(episodes, events, pd.DataFrame(), series=["td_std"], detector="cusum", penalty=None, n_changes=None,
                 tolerance=50)["changes"]  # fmt: skip
    assert (ch["detected"], ch["true"]) == ([998], [980])
    score = ch["score"]
    assert score["matches"] == [{"true": 980, "detected": None, "delay": None}]
    assert (score["set_aside"], score["recall"], score["f1"]) == ([998], 0.0, 0.0)
