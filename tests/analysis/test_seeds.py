"""Seed statistics: golden numbers from Table 4.2 of the Pistonball thesis and hand-checked values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from rltool.analysis import seeds

STOCHASTIC = np.array([43.61, 9.14, 4.01, 45.66])
DETERMINISTIC = np.array([-0.98, -3.89, -6.42, 0.14])
#: 20 scores, N(0, 1) with numpy seed 5: bootstrap intervals strictly inside their range.
NORMAL = np.random.default_rng(5).normal(0.0, 1.0, 20)


def _percentile(values: np.ndarray, q: float) -> float:
    """The q-th percentile by linear interpolation between order statistics, written out (numpy's default)."""
    v = np.sort(values)
    pos = (len(v) - 1) * q / 100
    lo = int(math.floor(pos))
    hi = min(lo + 1, len(v) - 1)
    return float(v[lo] + (pos - lo) * (v[hi] - v[lo]))


def _hand_iqm_ci(tasks: list[np.ndarray], n_boot: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """IQM and 95% CI by a stratified bootstrap written out: per task, in order, ``n_boot`` draws of its runs
    (numpy's generator with ``seed``); the IQM of each replicate is the mean of its middle half after cutting
    ``floor(n / 4)`` scores at each end."""
    rng = np.random.default_rng(seed)
    draws = [t[rng.integers(0, len(t), size=(n_boot, len(t)))] for t in tasks]
    reps = np.sort(np.concatenate(draws, axis=1), axis=1)
    n = reps.shape[1]
    cut = n // 4
    iqms = reps[:, cut:n - cut].mean(axis=1)
    pooled = np.sort(np.concatenate(tasks))
    return float(pooled[cut:n - cut].mean()), _percentile(iqms, 2.5), _percentile(iqms, 97.5)


def test_golden_table_4_2_stochastic_means() -> None:
    agg = seeds.aggregate(STOCHASTIC)
    assert agg["mean"] == pytest.approx(25.605)
    assert agg["sd"] == pytest.approx(22.089, abs=5e-4)
    assert agg["median"] == pytest.approx(26.375)
    assert agg["iqm"] == pytest.approx(26.375)  # middle two of four seeds
    # 3 of 4 draws of the lowest seed (p = 0.051 > 0.025) put both middle values there: the CI reaches the extremes
    assert (agg["iqm_low"], agg["iqm_high"]) == pytest.approx((4.01, 45.66), abs=1e-9)
    assert (agg["iqm"], agg["iqm_low"], agg["iqm_high"]) == pytest.approx(_hand_iqm_ci([STOCHASTIC]), abs=1e-9)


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


def test_iqm_ci_numbers_match_a_bootstrap_written_out() -> None:
    """The fixed-seed CI of 20 scores, pinned and recomputed by hand; two tasks are resampled each within itself."""
    point, lo, hi = seeds.iqm_ci(NORMAL, seed=0)
    assert (point, lo, hi) == pytest.approx((-0.30033532177, -0.73585794903, 0.21297111139), abs=1e-9)
    assert (point, lo, hi) == pytest.approx(_hand_iqm_ci([NORMAL]), abs=1e-12)
    tasks = [NORMAL[:8], NORMAL[8:] + 10.0]
    strat = seeds.iqm_ci(tasks, seed=0)
    assert strat == pytest.approx((6.53782533744, 6.12956816200, 7.02027592089), abs=1e-9)
    assert strat == pytest.approx(_hand_iqm_ci(tasks), abs=1e-12)
    agg = seeds.aggregate(np.concatenate(tasks), tasks=["a"] * 8 + ["b"] * 12)  # strata from the task labels
    assert (agg["iqm"], agg["iqm_low"], agg["iqm_high"]) == pytest.approx(strat, abs=1e-12)


def test_iqm_ci_narrows_as_seeds_are_added() -> None:
    """The same 20 scores four times over: the IQM is unchanged and the CI about half as wide (1 / sqrt(4))."""
    point, lo, hi = seeds.iqm_ci(NORMAL)
    point4, lo4, hi4 = seeds.iqm_ci(np.tile(NORMAL, 4))
    assert point4 == pytest.approx(point)
    assert hi - lo == pytest.approx(0.94882906042, abs=1e-9)
    assert hi4 - lo4 == pytest.approx(0.45351177595, abs=1e-9)
    assert 0.4 < (hi4 - lo4) / (hi - lo) < 0.6


def test_stratified_bootstrap_resamples_within_tasks() -> None:
    reps = seeds.stratified_bootstrap([np.zeros(3), np.full(3, 100.0)], np.mean, n_boot=200)
    assert np.all(reps == 50.0)  # each replicate keeps three runs of each task


def test_probability_of_improvement_counts_ties_as_half() -> None:
    p, lo, hi = seeds.probability_of_improvement(np.array([1.0, 2, 3]), np.array([0.0, 2, 5]))
    assert p == pytest.approx(4.5 / 9)
    assert (lo, hi) == (0.0, 1.0)  # 3 seeds a side: a replicate can draw any seed three times
    p, lo, hi = seeds.probability_of_improvement(np.array([10.0, 11]), np.array([0.0, 1]))
    assert (p, lo, hi) == (1.0, 1.0, 1.0)


def test_probability_of_improvement_ci_matches_a_bootstrap_written_out() -> None:
    """P(X > Y) of 10 scores against 10, its CI pinned and recomputed: per task, X's draws then Y's."""
    x, y = NORMAL[:10] + 0.5, NORMAL[10:]
    p, lo, hi = seeds.probability_of_improvement(x, y)
    assert (p, lo, hi) == pytest.approx((0.78, 0.54, 0.96), abs=1e-12)
    rng = np.random.default_rng(0)
    xb, yb = x[rng.integers(0, 10, size=(2000, 10))], y[rng.integers(0, 10, size=(2000, 10))]
    reps = np.array([np.mean([[a > b for b in ys] for a in xs]) for xs, ys in zip(xb, yb, strict=True)])
    assert p == pytest.approx(np.mean([[a > b for b in y] for a in x]))  # no ties here
    assert (lo, hi) == pytest.approx((_percentile(reps, 2.5), _percentile(reps, 97.5)), abs=1e-12)


def test_welch_and_mann_whitney() -> None:
    """Unequal sizes and spreads, where Welch (p 0.3013) and Student's pooled t (p 0.0974) part clearly."""
    x, y = np.array([1.0, 2, 3, 4, 5, 6]), np.array([2.0, 9, 15])
    t, p = seeds.welch(x, y)
    vx, vy = 3.5 / 6, 127 / 9  # sample variances (ddof=1: 3.5 and 127/3) over n
    df = (vx + vy) ** 2 / (vx**2 / 5 + vy**2 / 2)  # Welch-Satterthwaite
    assert df == pytest.approx(2.167290633, abs=1e-9)
    assert t == pytest.approx((3.5 - 26 / 3) / math.sqrt(vx + vy), abs=1e-12)
    assert t == pytest.approx(-1.347826087, abs=1e-9)
    assert p == pytest.approx(2 * stats.t.sf(abs(t), df), abs=1e-12)
    assert p == pytest.approx(0.301290044, abs=1e-6)
    assert stats.ttest_ind(x, y).pvalue == pytest.approx(0.097387081, abs=1e-6)  # Student's: what Welch is not
    t1, p1 = seeds.welch(np.array([1.0, 2, 3, 4]), np.array([2.0, 4, 6, 8]))
    assert t1 == pytest.approx(-math.sqrt(3)) and p1 == pytest.approx(0.1515805, abs=1e-6)  # Student's: 0.1340
    u, p_u = seeds.mann_whitney(np.array([1.0, 2, 3]), np.array([4.0, 5, 6]))
    assert u == 0.0 and p_u == pytest.approx(0.1)
    a, b = np.array([1.5, 3, 4, 8, 9]), np.array([2.0, 5, 6, 7, 10, 11, 12])  # no ties: scipy's exact p
    u, p_u = seeds.mann_whitney(a, b)
    assert u == 10.0 and p_u == pytest.approx(106 / 396, abs=1e-12)  # twice the 106 of the 792 splits with U <= 10
    assert p_u == pytest.approx(stats.mannwhitneyu(a, b, method="exact").pvalue, abs=1e-12)
    assert abs(p_u - stats.mannwhitneyu(a, b, method="asymptotic").pvalue) > 0.01  # 0.2556: not the approximation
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
    assert lo.tolist() == [1.0, 0.0, 0.0] and hi.tolist() == [1.0, 1.0, 0.0]  # 4 runs: any share can be drawn
    tau = np.array([-1.0, 0.0, 0.5])
    frac, lo, hi = seeds.performance_profile(NORMAL, tau)
    assert frac.tolist() == pytest.approx([0.8, 0.4, 0.2])
    assert lo.tolist() == pytest.approx([0.6, 0.2, 0.05]) and hi.tolist() == pytest.approx([0.95, 0.6, 0.4])
    boot = NORMAL[np.random.default_rng(0).integers(0, 20, size=(2000, 20))]  # written out: one draw of runs
    for j, t in enumerate(tau):  # ... shared by every threshold
        shares = (boot > t).mean(axis=1)
        assert (lo[j], hi[j]) == pytest.approx((_percentile(shares, 2.5), _percentile(shares, 97.5)), abs=1e-12)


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


def test_pooled_sd_takes_the_spread_within_tasks() -> None:
    """1, 2, 3 and 10, 14: squared deviations 2 and 8 over 2 + 1 degrees of freedom; the gap between the tasks'
    means (2 and 12) adds nothing, while the plain SD of the five is 5.70."""
    assert seeds.pooled_sd([np.array([1.0, 2, 3]), np.array([10.0, 14])]) == pytest.approx(math.sqrt(10 / 3))
    assert np.std([1.0, 2, 3, 10, 14], ddof=1) == pytest.approx(5.700877, abs=1e-6)
    assert seeds.pooled_sd(np.array([1.0, 2, 3, 10])) == pytest.approx(np.std([1.0, 2, 3, 10], ddof=1))  # one task
    assert seeds.pooled_sd([np.array([1.0]), np.array([2.0, 4.0])]) == pytest.approx(math.sqrt(2))  # one-seed task
    assert math.isnan(seeds.pooled_sd([np.array([1.0]), np.array([5.0])]))


def test_stratified_tests_reduce_to_welch_and_mann_whitney_on_one_task() -> None:
    """One task: the stratified Welch is scipy's Welch (t -0.9116, p 0.4119 on these numbers), the rank test is U."""
    a, b = np.array([0.13, -0.13, 0.64, 0.1, -0.54]), np.array([0.36, 1.3, 0.95, -0.7])
    diff, t, p = seeds.stratified_welch([a], [b])
    ref = stats.ttest_ind(a, b, equal_var=False)
    assert diff == pytest.approx(a.mean() - b.mean()) and (t, p) == pytest.approx((ref.statistic, ref.pvalue))
    assert seeds.stratified_mann_whitney([a], [b]) == seeds.mann_whitney(a, b)


def test_stratified_rank_test_is_exact_over_the_splits_within_tasks() -> None:
    """Two tasks, 3 v 2 and 3 v 3: 10 x 20 equally likely splits of the ranks within the tasks; p = 0.16, as the brute
    force over the 200 splits below counts it."""
    from itertools import combinations, product

    a = [np.array([1.0, 2.0, 3.0]), np.array([10.0, 11.0, 12.5])]
    b = [np.array([0.5, 1.5]), np.array([9.0, 10.0, 11.0])]
    u, p = seeds.stratified_mann_whitney(a, b)
    assert (u, p) == (12.0, pytest.approx(0.16))

    def split(x: np.ndarray, y: np.ndarray) -> list[float]:
        pool = np.concatenate([x, y])
        out = []
        for pick in combinations(range(len(pool)), len(x)):
            m = np.zeros(len(pool), dtype=bool)
            m[list(pick)] = True
            out.append(float(seeds._poi(pool[m], pool[~m])))
        return out

    observed = np.mean([seeds._poi(x, y) for x, y in zip(a, b, strict=True)])
    null = np.array([np.mean(c) for c in product(*(split(x, y) for x, y in zip(a, b, strict=True)))])
    assert len(null) == 200
    brute = 2 * min(np.mean(null <= observed + 1e-12), np.mean(null >= observed - 1e-12))
    assert brute == pytest.approx(p)


def test_stratified_rank_test_past_the_exact_limit_is_normal_with_ties() -> None:
    """Two tasks of 8 v 8 and 8 v 7 (12,870 x 6,435 splits): the normal approximation's p 0.8631 is within 0.01 of a
    20,000-split Monte Carlo of the exact null (0.8696, seeded)."""
    rng = np.random.default_rng(3)
    a = [rng.normal(0.5, 1, 8).round(1), rng.normal(10.5, 1, 8).round(1)]
    b = [rng.normal(0, 1, 8).round(1), rng.normal(10, 1, 7).round(1)]
    u, p = seeds.stratified_mann_whitney(a, b)
    assert p == pytest.approx(0.86307, abs=1e-4)
    observed = np.mean([seeds._poi(x, y) for x, y in zip(a, b, strict=True)])
    null = np.zeros(20_000)
    for x, y in zip(a, b, strict=True):
        pool = np.concatenate([x, y])
        perm = rng.permuted(np.tile(pool, (20_000, 1)), axis=1)
        null += seeds._poi(perm[:, : len(x)], perm[:, len(x):])
    null /= 2
    mc = 2 * min(np.mean(null <= observed + 1e-12), np.mean(null >= observed - 1e-12))
    assert abs(mc - p) < 0.01


def test_stratified_welch_pools_each_groups_variance_within_tasks() -> None:
    """Uneven mixes (5 + 1 seeds against 1 + 5) of two tasks 90 apart with the same means: D = 0, p = 1, where the
    pooled Welch gives p = 0.018; a group with one seed per task has no variance: NaN."""
    a = [np.array([9.0, 10.0, 11.0, 10.5, 9.5]), np.array([100.0])]
    b = [np.array([10.0]), np.array([99.0, 100.0, 101.0, 100.5, 99.5])]
    assert seeds.stratified_welch(a, b) == (0.0, 0.0, 1.0)
    # b one lower in both tasks: D = 1; each group's variance within tasks 2.5 / 4 = 0.625, so
    # var(D) = (0.625 (1/5 + 1) + 0.625 (1 + 1/5)) / 2^2 = 0.375, df = 0.375^2 / (2 * 0.1875^2 / 4) = 8
    diff, t, p = seeds.stratified_welch(a, [b[0] - 1.0, b[1] - 1.0])
    assert diff == 1.0 and t == pytest.approx(1 / math.sqrt(0.375))
    assert p == pytest.approx(2 * stats.t.sf(1 / math.sqrt(0.375), 8.0))
    d, t1, p1 = seeds.stratified_welch([np.array([1.0]), np.array([2.0])], [np.array([0.0, 1.0]), np.array([3.0])])
    assert d == -0.25 and math.isnan(t1) and math.isnan(p1)
    assert seeds.seeds_needed(0.0, 0.0, 1.0) is None  # no spread: no Welch test to power
