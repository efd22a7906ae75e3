"""Curve alignment and the compare tables on hand-made runs (no database needed)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rltool.analysis.comparison import compare, group_key, seed_table
from rltool.analysis.curves import align_curves
from rltool.errors import UsageError

STOCHASTIC = np.array([43.61, 9.14, 4.01, 45.66])  # Table 4.2 of the Pistonball thesis
DETERMINISTIC = np.array([-0.98, -3.89, -6.42, 0.14])


def make_runs(algos: dict[str, int]) -> pd.DataFrame:
    rows, rid = [], 0
    for algo, n in algos.items():
        for seed in range(n):
            rid += 1
            rows.append(
                {
                    "id": rid,
                    "name": f"{algo}-{seed}",
                    "env": "Pistonball",
                    "algo": algo,
                    "seed": seed,
                    "config": {"algo": {"lr": 0.001 * (1 + seed % 2)}},
                    "tags": [],
                }
            )
    return pd.DataFrame(rows)


def episode_rows(run_id: int, mode: str, returns: list[float], **extra: object) -> list[dict]:
    return [
        {
            "run_id": run_id,
            "mode": mode,
            "agent": "agent",
            "episode": i + 1,
            "step": 10 * (i + 1),
            "return": r,
            "length": 10,
            "success": None,
            **extra,
        }
        for i, r in enumerate(returns)
    ]


def table_4_2() -> tuple[pd.DataFrame, pd.DataFrame]:
    """Four PPO seeds whose evaluation means are those of Table 4.2, plus four weaker seeds."""
    runs = make_runs({"ppo": 4, "a2c": 4})
    rows = []
    for i in range(4):
        s, d = STOCHASTIC[i], DETERMINISTIC[i]
        rows += episode_rows(i + 1, "stochastic", [s - 1, s + 1])
        rows += episode_rows(i + 1, "deterministic", [d - 2, d + 2])
        rows += episode_rows(i + 1, "train", list(np.linspace(0, 40, 50 + 10 * i)))
        rows += episode_rows(i + 5, "stochastic", [s - 20, s - 18])
        rows += episode_rows(i + 5, "deterministic", [d - 5, d - 3])
        rows += episode_rows(i + 5, "train", list(np.linspace(0, 20, 60)))
    return runs, pd.DataFrame(rows)


def test_compare_reproduces_table_4_2_side_by_side() -> None:
    runs, episodes = table_4_2()
    out = compare(runs, episodes, modes=("deterministic", "stochastic"))
    g = out["groups"].set_index(["mode", "group"])
    assert g.loc[("stochastic", "ppo"), "mean"] == pytest.approx(25.605)
    assert g.loc[("stochastic", "ppo"), "sd"] == pytest.approx(22.089, abs=5e-4)
    assert g.loc[("stochastic", "ppo"), "median"] == pytest.approx(26.375)
    assert g.loc[("deterministic", "ppo"), "mean"] == pytest.approx(-2.7875)
    assert g.loc[("deterministic", "ppo"), "sd"] == pytest.approx(2.958, abs=5e-4)
    assert g.loc[("stochastic", "a2c"), "mean"] == pytest.approx(25.605 - 19)
    seeds_tbl = out["seeds"]
    ppo0 = seeds_tbl[(seeds_tbl["run_id"] == 1) & (seeds_tbl["mode"] == "stochastic")].iloc[0]
    assert ppo0["mean"] == pytest.approx(43.61) and ppo0["std"] == pytest.approx(np.sqrt(2))
    assert ppo0["median"] == pytest.approx(43.61) and ppo0["p25"] == pytest.approx(43.11)
    pair = out["pairs"].set_index("mode").loc["stochastic"]
    assert (pair["a"], pair["b"]) == ("a2c", "ppo")
    assert pair["diff"] == pytest.approx(-19.0)
    # AUC of the training curves: ppo seeds run 50..80 episodes, aligned on the common 1..50
    assert "episode" in out["alignment"] and "from 1 to 50" in out["alignment"]


def test_compare_is_identical_on_repeat() -> None:
    runs, episodes = table_4_2()
    a = compare(runs, episodes, modes=("stochastic",), power_diff=10.0)
    b = compare(runs, episodes, modes=("stochastic",), power_diff=10.0)
    pd.testing.assert_frame_equal(a["groups"], b["groups"])
    pd.testing.assert_frame_equal(a["pairs"], b["pairs"])
    assert a["pairs"]["seeds_needed"].iloc[0] >= 2


def test_holm_columns_appear_with_three_groups() -> None:
    runs = make_runs({"a": 3, "b": 3, "c": 3})
    rows = []
    for rid in runs["id"]:
        rows += episode_rows(int(rid), "train", [float(rid), float(rid) + 1.0])
    out = compare(runs, pd.DataFrame(rows))
    assert len(out["pairs"]) == 3
    assert (out["pairs"]["welch_p_holm"] >= out["pairs"]["welch_p"]).all()


def test_train_window_takes_the_last_k_episodes() -> None:
    runs = make_runs({"ppo": 1})
    eps = pd.DataFrame(episode_rows(1, "train", [0.0] * 90 + [1.0] * 10))
    tbl = seed_table(runs, eps, window=10)
    assert tbl["mean"].iloc[0] == 1.0 and tbl["n"].iloc[0] == 10
    assert seed_table(runs, eps, window=None)["mean"].iloc[0] == pytest.approx(0.1)


def test_an_episode_range_scores_the_episodes_so_numbered() -> None:
    runs = make_runs({"ppo": 2})
    # run 1: 0 for 50 episodes, then 1, 2, ... (episode 51 scores 1); run 2 ends at episode 60
    eps = pd.DataFrame(episode_rows(1, "train", [0.0] * 50 + [float(k) for k in range(1, 51)])
                       + episode_rows(2, "train", [3.0] * 60))  # fmt: skip
    tbl = seed_table(runs, eps, episode_range=(51, 70))
    assert tbl["n"].tolist() == [20, 10]
    assert tbl["mean"].tolist() == [pytest.approx(10.5), 3.0]  # mean of 1..20; run 2's 51..60
    out = compare(runs, eps, episode_range=(51, 70), n_boot=200)
    assert out["episodes"] == [51, 70] and out["window"] is None
    assert "1 of 2 runs have fewer than 20 training episodes in 51-70 (fewest: run 2, 10)" in out["notes"]
    assert "left out run 2: no training episodes in 61-70" in compare(runs, eps, episode_range=(61, 70))["notes"]
    with pytest.raises(UsageError) as err:  # the range is what is missing, not a mode
        compare(runs, eps, episode_range=(200, 300))
    assert str(err.value) == ("no selected run reaches training episode 200 (the longest, run 1, has 100); give "
                              "--episodes within it")  # fmt: skip


@pytest.mark.parametrize("text", ["5", "10-5", "0-3", "a-b", "5-"])
def test_a_bad_episode_range_is_refused(text: str) -> None:
    from rltool.analysis.comparison import parse_episode_range

    with pytest.raises(UsageError, match=f"--episodes '{text}' must be FIRST-LAST with 1 <= FIRST <= LAST"):
        parse_episode_range(text)
    assert parse_episode_range("501-1000") == (501, 1000)


def test_group_by_config_key_and_its_errors() -> None:
    runs = make_runs({"ppo": 2})
    assert group_key(runs, "config.algo.lr").tolist() == ["algo.lr=0.001", "algo.lr=0.002"]
    with pytest.raises(UsageError, match="did you mean 'config.algo.lr'"):
        group_key(runs, "config.algo.lrr")
    with pytest.raises(UsageError, match="no config key 'lr'; did you mean 'config.algo.lr'"):
        group_key(runs, "config.lr")  # the key one level down


def test_align_curves_on_the_common_range() -> None:
    eps = pd.DataFrame(
        episode_rows(1, "train", list(np.arange(1.0, 101)))
        + episode_rows(2, "train", list(2 * np.arange(1.0, 51)))
    )
    curves = align_curves(eps, n_points=50, smooth=1)
    assert curves.grid[0] == 1 and curves.grid[-1] == 50
    assert curves.values[0] == pytest.approx(curves.grid)
    assert curves.auc() == pytest.approx([25.5, 51.0])
    by_step = align_curves(eps, x="step", n_points=5, smooth=1)
    assert by_step.grid.tolist() == [10.0, 132.5, 255.0, 377.5, 500.0]


def test_no_auc_over_curves_that_share_one_point() -> None:
    runs = make_runs({"ppo": 2, "random": 1})
    eps = pd.DataFrame(episode_rows(1, "train", [1.0, 2.0, 3.0]) + episode_rows(2, "train", [2.0, 4.0, 6.0])
                       + episode_rows(3, "train", [5.0]))  # fmt: skip
    out = compare(runs, eps, n_boot=200)
    assert "auc" not in out["groups"] and any(n.startswith("no AUC: the runs' training curves share a single point")
                                              for n in out["notes"])  # fmt: skip
    two = compare(runs[runs["id"] != 3], eps[eps["run_id"] != 3], n_boot=200)
    assert two["groups"]["auc"].tolist() == pytest.approx([3.0])  # mean of the areas 2.0 and 4.0 (normalised)
