"""A figure's labels say what is drawn: no SD band or bootstrap band is claimed where there is one run per group."""

from __future__ import annotations

import numpy as np
import pandas as pd

from rltool.analysis.comparison import seed_table
from rltool.analysis.curves import align_curves
from rltool.analysis.figures import curve_groups, profile_title
from rltool.analysis.plots import value_label


def _episodes(n_runs: int, n: int = 300) -> tuple[pd.DataFrame, pd.DataFrame]:
    rng = np.random.default_rng(4)
    runs = pd.DataFrame({"id": range(1, n_runs + 1), "name": None, "env": "hallway", "algo": "facl",
                         "seed": range(n_runs), "status": "completed"})  # fmt: skip
    ep = np.arange(1, n + 1)
    rows = [pd.DataFrame({"run_id": r, "mode": "train", "agent": "agent", "episode": ep, "step": ep * 10,
                          "return": rng.normal(10, 1, n), "length": 10, "success": pd.NA})
            for r in runs["id"]]  # fmt: skip
    return runs, pd.concat(rows, ignore_index=True)


def test_one_run_is_labelled_as_its_smoothed_curve_not_a_mean_and_sd() -> None:
    runs, episodes = _episodes(1)
    aligned = align_curves(episodes)
    assert aligned.smooth == 3  # 1% of 300 episodes
    groups = curve_groups(aligned, {1: "facl"})
    assert value_label(groups, "return", aligned.smooth) == "return (trailing mean over 3 episodes)"
    assert value_label(groups, "eval/deterministic_return") == "eval/deterministic_return"  # a metric, unsmoothed


def test_several_runs_keep_mean_and_sd_and_a_mix_says_where_the_band_is() -> None:
    runs, episodes = _episodes(3)
    aligned = align_curves(episodes)
    assert value_label(curve_groups(aligned, {1: "a", 2: "a", 3: "a"}), "return", 3) == "return (mean ± SD over runs)"
    mixed = curve_groups(aligned, {1: "a", 2: "a", 3: "b"})
    assert [len(g.values) for g in mixed] == [2, 1]
    assert value_label(mixed, "return", 3) == "return (mean, ± SD band where n > 1)"


def test_a_profile_of_single_seeds_claims_no_bootstrap_band() -> None:
    runs, episodes = _episodes(3)
    one = seed_table(runs.iloc[[0]], episodes[episodes["run_id"] == 1])
    assert profile_title(one) == "performance profile, one seed per group, so no bootstrap band"
    assert profile_title(seed_table(runs, episodes)) == "performance profile, 95% bootstrap bands"
    runs = runs.assign(algo=["facl", "facl", "random"])
    assert profile_title(seed_table(runs, episodes)) == "performance profile, 95% bootstrap bands where n > 1"
