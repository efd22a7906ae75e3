"""What ``plot curves`` draws, read back from the figure's data: detections on ``--x step`` at the first step of their
episode (as the true changes), every true change with ``--detector none``, a lower panel said to be of the runs
recording its series, and a range share under 1% not printed as 0%."""

from __future__ import annotations

from typing import Any

import pytest

from rltool.analysis import plots
from rltool.analysis.figures import episode_starts
from rltool.store import read
from rltool.store.db import open_store

SCHEDULE = 'schedule={"12": {"b": 0.01}, "25": {"b": 0.3}, "38": {"m": 2.0}}'


@pytest.fixture
def drawn(monkeypatch: pytest.MonkeyPatch) -> list[dict[str, Any]]:
    """Each learning-curves figure drawn: its groups (curves, detections, lower series) and keyword arguments."""
    figures: list[dict[str, Any]] = []
    real = plots.learning_curves

    def capture(groups, path, **kw):  # noqa: ANN001, ANN202
        figures.append({"groups": list(groups), **kw})
        return real(groups, path, **kw)

    monkeypatch.setattr(plots, "learning_curves", capture)
    return figures


def _plot(cli, tmp_path, *args: str) -> list[str]:  # noqa: ANN001
    res = cli("plot", "curves", *args, "-o", str(tmp_path / "c.png"))
    assert res.exit_code == 0, res.output
    return [line for line in res.output.splitlines() if line.startswith("note: ")]


@pytest.fixture
def scheduled(cli, db_path):  # noqa: ANN001, ANN201
    """A hallway run whose b drops at episode 12, rises at 25 and whose m doubles at 38 (3 episodes from its end)."""
    res = cli("run", "hallway", "facl", "--episodes", "40", "--seed", "7", "--set", SCHEDULE, "-q")
    assert res.exit_code == 0, res.output
    return read.episodes(open_store(str(db_path)), 1, mode="train")


def test_detections_on_the_step_axis_are_at_the_first_step_of_their_episode(cli, tmp_path, drawn, scheduled) -> None:  # noqa: ANN001
    """The detection at episode 12 (delay 0) was drawn at the step episode 12 ended at (2643), 117 steps right of
    the dashed line at its first step (2526)."""
    _plot(cli, tmp_path, "1")
    (by_episode,) = drawn[0]["groups"]
    episodes = [int(e) for e in by_episode.detected]
    assert 12 in episodes and drawn[0]["true_changes"] == [12.0, 25.0]
    _plot(cli, tmp_path, "1", "--x", "step")
    (by_step,) = drawn[1]["groups"]
    starts = episode_starts(scheduled[scheduled["agent"] == "agent_0"])
    assert by_step.detected == [starts[e] for e in episodes]
    assert drawn[1]["true_changes"] == [starts[12], starts[25]]
    assert starts[12] in by_step.detected  # the delay-0 detection sits on its true change's line


def test_with_no_detector_every_true_change_is_drawn(cli, tmp_path, drawn, scheduled) -> None:  # noqa: ANN001
    notes = _plot(cli, tmp_path, "1")
    assert drawn[0]["true_changes"] == [12.0, 25.0]
    late = ("note: true change at episode 38 left out: 3 episodes played from it to the last (40), fewer than the 5 "
            "episodes of pelt's minimum segment, so no detection could place it")  # fmt: skip
    assert late in notes
    notes = _plot(cli, tmp_path, "1", "--detector", "none")
    assert drawn[1]["true_changes"] == [12.0, 25.0, 38.0]
    assert not [n for n in notes if "left out" in n]
    _plot(cli, tmp_path, "1", "--detector", "none", "--x", "step")
    starts = episode_starts(scheduled[scheduled["agent"] == "agent_0"])
    assert drawn[2]["true_changes"] == [starts[12], starts[25], starts[38]]


def test_the_lower_panel_says_it_is_of_the_runs_recording_its_series(cli, tmp_path, drawn) -> None:  # noqa: ANN001
    """Two PPO runs record TD, a random run does not: the panel is the mean of two runs, not of the three."""
    tiny = ("--steps", "128", "--set", "n_steps=64", "--set", "batch_size=32", "--set", "n_epochs=1", "-q")
    for seed in ("1", "2"):
        assert cli("run", "CartPole-v1", "ppo", *tiny, "--seed", seed).exit_code == 0
    assert cli("run", "CartPole-v1", "random", "--episodes", "5", "--seed", "3", "-q").exit_code == 0
    notes = _plot(cli, tmp_path, "1", "2", "3")
    figure = drawn[0]
    assert figure["series_label"] == "td_std (mean over the 2 runs recording it)"
    assert [(g.label, len(g.values), g.series is None) for g in figure["groups"]] == [("ppo", 2, False),
                                                                                      ("random", 1, True)]
    said = "run 3 records no td_std: the td_std panel is of the other 2 runs (1, 2)"
    assert f"note: {said}" in notes and said in figure["note"].splitlines()
    _plot(cli, tmp_path, "1", "2")  # every run drawn records it
    assert drawn[1]["series_label"] == "td_std (mean over runs)"


def test_a_common_range_under_one_percent_is_not_zero_percent(cli, tmp_path, drawn) -> None:  # noqa: ANN001
    """Episodes 1-2 of 1-400: 1/399 = 0.25% of the longest run, once printed as 0%."""
    for seed, n in (("1", "400"), ("2", "2")):
        assert cli("run", "CartPole-v1", "random", "--episodes", n, "--seed", seed, "-q").exit_code == 0
    notes = _plot(cli, tmp_path, "1", "2")
    cut = ("curves cut to the common range 1–2 of 'episode', 0.3% of the longest run (run 1: 1–400): run 2 ends at "
           "episode 2; leave it out for longer curves")  # fmt: skip
    assert f"note: {cut}" in notes and cut in drawn[0]["note"].splitlines()
