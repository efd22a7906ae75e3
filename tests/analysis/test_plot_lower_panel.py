"""``plot curves``' lower panel: every episode counts (bin means on the common grid), and the label says so."""

from __future__ import annotations

import numpy as np
import pandas as pd

from rltool.analysis.curves import N_POINTS
from rltool.analysis.figures import lower_panel
from rltool.analysis.plots import CurveGroup


def _episodes(run_id: int, n: int, values: np.ndarray, *, step: np.ndarray | None = None) -> pd.DataFrame:
    ep = np.arange(1, n + 1)
    return pd.DataFrame({"run_id": run_id, "agent": "agent_0", "episode": ep,
                         "step": ep * 10 if step is None else step, "learning": values})  # fmt: skip


def _group(grid: np.ndarray, n_runs: int = 1) -> CurveGroup:
    return CurveGroup("facl", grid, np.zeros((n_runs, len(grid))))


def test_isolated_learning_episodes_each_show_as_their_bin_mean() -> None:
    """A 0/1 flag on in 5 lone episodes of 1000: each lands in a bin whose drawn value is that bin's mean (nonzero),
    not a point sampled between episodes."""
    on = [37, 250, 503, 777, 998]
    lead = _episodes(1, 1000, np.isin(np.arange(1, 1001), on).astype(float))
    grid = np.linspace(1, 1000, N_POINTS)
    group = _group(grid)
    label, how = lower_panel([group], lead, grid, {1: "facl"}, x="episode", column="learning")
    assert label == "learning (mean per bin)"
    assert how == "learning below: the mean of the 3-6 episodes in each of 200 bins"
    series = group.series
    assert series is not None
    edges = np.r_[grid[0], (grid[:-1] + grid[1:]) / 2, np.inf]  # each bin reaches half-way to its neighbours
    for e in on:
        k = int(np.searchsorted(edges, e, side="right")) - 1
        members = lead[(lead["episode"] >= edges[k]) & (lead["episode"] < edges[k + 1])]["learning"]
        assert series[k] > 0 and series[k] == members.mean(), e
    assert np.count_nonzero(series) == len(on)
    counts = np.histogram(lead["episode"], bins=np.r_[edges[:-1], 1001])[0]
    assert counts.sum() == 1000 and float((series * counts).sum()) == len(on)  # no episode dropped or counted twice


def test_a_td_spike_is_not_lost_between_points() -> None:
    td = np.full(1000, 0.1)
    td[411] = 5.0  # episode 412
    lead = _episodes(1, 1000, td).rename(columns={"learning": "td_std"})
    grid = np.linspace(1, 1000, N_POINTS)
    group = _group(grid)
    label, _ = lower_panel([group], lead, grid, {1: "facl"}, x="episode", column="td_std", whose="agent_0")
    assert label == "td_std (agent_0, mean per bin)"
    peak = int(np.argmax(group.series))
    assert abs(grid[peak] - 412) <= 2.6 and group.series[peak] > 0.1 + 4.9 / 6


def test_few_episodes_are_each_drawn_as_they_are() -> None:
    """More points than episodes: no bin averages two episodes; each point shows the nearest episode (by number, or
    by the step it ended at), and the label claims no averaging."""
    values = (np.arange(1, 61) % 7 == 0).astype(float)
    lead = _episodes(1, 60, values)
    grid = np.linspace(1, 60, N_POINTS)
    group = _group(grid)
    assert lower_panel([group], lead, grid, {1: "facl"}, x="episode", column="learning") == ("learning", None)
    assert np.array_equal(group.series, values[np.rint(grid).astype(int) - 1])
    ends = np.cumsum(np.r_[30, np.full(59, 10)])  # episode 1 ends at step 30, the others 10 steps later each
    lead = _episodes(1, 60, values, step=ends)
    sgrid = np.linspace(ends[0], ends[-1], N_POINTS)
    group = _group(sgrid)
    assert lower_panel([group], lead, sgrid, {1: "facl"}, x="step", column="learning") == ("learning", None)
    nearest = np.abs(sgrid[:, None] - ends[None, :]).argmin(axis=1)
    assert np.array_equal(group.series, values[nearest])


def test_several_runs_are_averaged_per_bin_then_over_runs() -> None:
    a, b = np.zeros(1000), np.zeros(1000)
    a[99], b[599] = 1.0, 1.0
    lead = pd.concat([_episodes(1, 1000, a), _episodes(2, 1000, b)], ignore_index=True)
    grid = np.linspace(1, 1000, N_POINTS)
    group = _group(grid, 2)
    label, how = lower_panel([group], lead, grid, {1: "facl", 2: "facl"}, x="episode", column="learning")
    assert label == "learning (mean per bin)"
    assert how == "learning below: the mean of the 3-6 episodes in each of 200 bins, then over each group's runs"
    assert np.count_nonzero(group.series) == 2 and group.series.max() <= 0.5 / 5 + 1e-12
