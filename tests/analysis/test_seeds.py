"""Seed statistics: golden numbers from Table 4.2 of the Pistonball thesis and hand-checked values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rltool.analysis import seeds

STOCHASTIC = np.array([43.61, 9.14, 4.01, 45.66])
DETERMINISTIC = np.array([-0.98, -3.89, -6.42, 0.14])


def test_golden_table_4_2_stochastic_means() -> None:
    agg = seeds.aggregate(STOCHASTIC)
    assert agg["mean"] == pytest.approx(25.605)
    assert agg["sd"] == pytest.approx(22.089, abs=5e-4)
    assert agg["median"] == pytest.approx(26.375)
    assert agg["iqm"] == pytest.approx(26.375)  # middle two of four seeds
    assert agg["iqm_low"] <= agg["iqm"] <= agg["iqm_high"]


def test_golden_table_4_2_deterministic_means() -> None:
    agg = seeds.aggregate(DETERMINISTIC)
    assert agg["mean"] == pytest.approx(-2.7875)
    assert agg["sd"] == pytest.approx(2.958, abs=5e-4)


def test_bootstrap_is_reproducible_and_seed_dependent() -> None:
    x = np.random.default_rng(5).normal(0.0, 1.0, 20)
    a = seeds.iqm_ci(x, seed=0)
    assert a == seeds.iqm_ci(x, seed=0)
    assert a[1:] != seeds.iqm_ci(x, seed=1)[1:]
    assert a[1] < a[0] < a[2]


def test_stratified_bootstrap_resamples_within_tasks() -> None:
    reps = seeds.stratified_bootstrap([np.zeros(3), np.full(3, 100.0)], np.mean, n_boot=200)
    assert np.all(reps == 50.0)  # each replicate keeps three runs of each task


def test_probability_of_improvement_counts_ties_as_half() -> None:
    p, lo, hi = seeds.probability_of_improvement(np.array([1.0, 2, 3]), np.array([0.0, 2, 5]))
    assert p == pytest.approx(4.5 / 9)
    assert 0.0 <= lo <= p <= hi <= 1.0
    p, lo, hi = seeds.probability_of_improvement(np.array([10.0, 11]), np.array([0.0, 1]))
    assert (p, lo, hi) == (1.0, 1.0, 1.0)


def test_welch_and_mann_whitney() -> None:
    t, p = seeds.welch(np.array([1.0, 2, 3, 4]), np.array([2.0, 4, 6, 8]))
    assert t == pytest.approx(-math.sqrt(3))
    assert 0.1 < p < 0.2
    u, p_u = seeds.mann_whitney(np.array([1.0, 2, 3]), np.array([4.0, 5, 6]))
    assert u == 0.0 and p_u == pytest.approx(0.1)
    assert all(math.isnan(v) for v in seeds.welch(np.array([1.0]), np.array([2.0, 3.0])))


def test_holm_step_down() -> None:
    assert seeds.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    out = seeds.holm([0.5, math.nan])
    assert out[0] == 0.5 and math.isnan(out[1])


def test_seeds_needed_matches_the_classic_two_sample_table() -> None:
    # effect size d = 1 at alpha 0.05 (two-sided), power 0.8: 17 per group
    assert seeds.seeds_needed(1.0, 1.0, 1.0) == 17
    assert seeds.welch_power(1.0, 1.0, 1.0, 17) >= 0.8 > seeds.welch_power(1.0, 1.0, 1.0, 16)
    # half the effect needs about four times the seeds
    assert seeds.seeds_needed(1.0, 1.0, 0.5) == 64
    assert seeds.seeds_needed(1.0, 1.0, 0.0) is None


def test_optimality_gap_and_performance_profile() -> None:
    assert seeds.optimality_gap(np.array([0.5, 1.2, 0.9]), 1.0) == pytest.approx((0.5 + 0.1) / 3)
    frac, lo, hi = seeds.performance_profile(np.array([1.0, 2, 3, 4]), np.array([0.0, 2.5, 5.0]))
    assert frac.tolist() == [1.0, 0.5, 0.0]
    assert np.all(lo <= frac) and np.all(frac <= hi)


def test_mann_whitney_is_exact_for_small_groups_with_ties() -> None:
    """3 seeds against 3, all tied within a side: the exact two-sided p is 2/20, not the normal approximation's."""
    from rltool.analysis.seeds import mann_whitney

    u, p = mann_whitney(np.array([1.0, 1.0, 1.0]), np.array([2.0, 2.0, 2.0]))
    assert u == 0.0 and p == pytest.approx(0.1)


def test_welch_has_no_answer_without_spread_and_power_searches_up_to_its_cap() -> None:
    from rltool.analysis.seeds import seeds_needed, welch

    assert all(math.isnan(v) for v in welch(np.array([1.0, 1.0, 1.0]), np.array([2.0, 2.0, 2.0])))
    assert seeds_needed(5.0, 5.0, 0.2) == 9813  # between 8,192 and the 10,000 cap
    assert seeds_needed(5.0, 5.0, 0.1) is None


def test_export_summary_pools_td_over_all_transitions(cli, store) -> None:
    """td_mean and td_std of ``export summary`` are those of every transition of the run, pooled from each
    episode's (td_n, td_mean, td_std); the unweighted mean of the episodes' SDs is td_std_episode_mean."""
    import json

    from rltool.stats import TDStats
    from rltool.store import runs as store_runs
    from rltool.store.writer import StoreWriter

    deltas = [np.array([1.0, 2.0, 3.0]), np.array([10.0, 14.0]), np.array([5.0]), np.array([])]
    rid = store_runs.create_run(store, name="td", env="e", algo="a", seed=0, config={}, env_params={},
                                algo_params={}, versions={}, tags=[])  # fmt: skip
    w = StoreWriter(store, run_id=rid, background=False)
    rows = []
    for i, d in enumerate(deltas, start=1):
        st = TDStats.of(d)
        rows.append((rid, "train", "agent", i, 10 * i, 1.0, 10, st.n, st.mean, st.std, st.min, st.max, st.abs_mean,
                     None, None, True, 0.01, None))  # fmt: skip
    w.add_many("episodes", rows)
    w.close()
    store_runs.finish_run(store, rid, status="completed", n_episodes=4, n_steps=40)
    res = cli("export", "summary", "td", "-f", "json")
    assert res.exit_code == 0, res.output
    (row,) = json.loads(res.stdout)
    everything = np.concatenate(deltas)  # 1, 2, 3, 10, 14, 5
    assert row["td_n"] == 6
    assert row["td_mean"] == pytest.approx(35 / 6) and row["td_mean"] == pytest.approx(everything.mean())
    assert row["td_std"] == pytest.approx(math.sqrt(785 / 6 / 5)) and row["td_std"] == pytest.approx(
        everything.std(ddof=1))
    assert row["td_std_episode_mean"] == pytest.approx((1.0 + math.sqrt(8.0)) / 2)  # episodes with an SD only


def _enumerated_p(x: list[float], y: list[float]) -> tuple[float, float]:
    """U of one seed against several and its two-sided p by listing which pooled value the lone seed could be."""
    pooled = sorted(x + y)
    midrank = {v: 1 + sum(w < v for w in pooled) + (sum(w == v for w in pooled) - 1) / 2 for v in pooled}
    null = [midrank[v] - 1 for v in pooled]  # U of a lone seed = its rank - 1
    u = midrank[x[0]] - 1
    low, high = sum(n <= u for n in null) / len(null), sum(n >= u for n in null) / len(null)
    return u, min(1.0, 2 * min(low, high))


@pytest.mark.parametrize(("x", "y"), [([1.0], [0.0, 2, 3, 4, 5]), ([1.0], [1.0, 1, 2, 3, 4]), ([3.0], [3.0, 3])])
def test_mann_whitney_is_exact_with_one_seed_a_side(x: list[float], y: list[float]) -> None:
    """1 seed against 5: U = 1 has p = 2 x 2/6 over the 6 places the lone seed could rank (asymptotic: 0.558)."""
    u, p = seeds.mann_whitney(np.array(x), np.array(y))
    assert (u, p) == pytest.approx(_enumerated_p(x, y))
    assert seeds.mann_whitney(np.array(y), np.array(x))[1] == pytest.approx(p)  # the lone seed on either side


def test_mann_whitney_one_seed_against_five_gives_four_sixths() -> None:
    u, p = seeds.mann_whitney(np.array([1.0]), np.array([0.0, 2, 3, 4, 5]))
    assert (u, p) == (1.0, pytest.approx(4 / 6))
