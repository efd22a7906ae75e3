"""Statistics across seeds: aggregates, IQM with a stratified bootstrap CI, probability of improvement.

Methods follow Agarwal et al. 2021 ("Deep RL at the edge of the statistical precipice":
interquartile mean, stratified bootstrap confidence intervals, probability of improvement,
performance profiles) and Colas et al. 2018 ("How many random seeds?": Welch's t-test and its
power analysis).  Every bootstrap takes an explicit seed, so results repeat exactly.

Scores are per-seed values (e.g. the mean return of a run over its evaluation window).  A
*task* is a stratum of the bootstrap: runs are resampled within their task, never across.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from itertools import combinations
from typing import Any

import numpy as np
from scipy import stats

DEFAULT_BOOT = 2000
DEFAULT_SEED = 0


def iqm(scores: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Interquartile mean: the mean of the middle 50% (``scipy.stats.trim_mean(x, 0.25)``)."""
    return stats.trim_mean(np.asarray(scores, dtype=float), 0.25, axis=axis)


def _strata(scores: np.ndarray | Sequence[np.ndarray]) -> list[np.ndarray]:
    if isinstance(scores, np.ndarray) and scores.ndim == 1:
        return [scores.astype(float)]
    return [np.asarray(s, dtype=float) for s in scores]


def stratified_bootstrap(
    scores: np.ndarray | Sequence[np.ndarray],
    statistic: Callable[..., np.ndarray],
    *,
    n_boot: int = DEFAULT_BOOT,
    seed: int = DEFAULT_SEED,
) -> np.ndarray:
    """Bootstrap replicates (n_boot,) of ``statistic(pooled, axis=1)``, resampling within each task.

    Args:
        scores: one array (one task) or a list of per-task arrays of per-run scores.
        statistic: vectorised over rows, e.g. :func:`iqm` or ``np.mean``.
    """
    rng = np.random.default_rng(seed)
    parts = []
    for task in _strata(scores):
        idx = rng.integers(0, len(task), size=(n_boot, len(task)))
        parts.append(task[idx])
    return np.asarray(statistic(np.concatenate(parts, axis=1), axis=1), dtype=float)


def interval(replicates: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of bootstrap replicates."""
    lo, hi = np.percentile(replicates, [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def iqm_ci(
    scores: np.ndarray | Sequence[np.ndarray], *, n_boot: int = DEFAULT_BOOT, seed: int = DEFAULT_SEED
) -> tuple[float, float, float]:
    """IQM of the pooled scores and its stratified-bootstrap 95% CI: (iqm, low, high)."""
    pooled = np.concatenate(_strata(scores))
    reps = stratified_bootstrap(scores, iqm, n_boot=n_boot, seed=seed)
    return float(iqm(pooled)), *interval(reps)


def optimality_gap(scores: np.ndarray, target: float) -> float:
    """Mean shortfall below ``target``: ``mean(max(target - score, 0))``."""
    return float(np.mean(np.maximum(target - np.asarray(scores, dtype=float), 0.0)))


def aggregate(
    scores: np.ndarray,
    *,
    target: float | None = None,
    n_boot: int = DEFAULT_BOOT,
    seed: int = DEFAULT_SEED,
    tasks: Sequence[Any] | None = None,
) -> dict[str, float]:
    """Mean, SD (ddof=1), median, IQM with 95% CI and optimality gap of per-seed scores (n_seeds,)."""
    x = np.asarray(scores, dtype=float)
    strata = _by_task(x, tasks)
    point, lo, hi = iqm_ci(strata, n_boot=n_boot, seed=seed) if len(x) else (math.nan,) * 3
    out = {
        "n_seeds": int(len(x)),
        "mean": float(x.mean()) if len(x) else math.nan,
        "sd": float(x.std(ddof=1)) if len(x) > 1 else math.nan,
        "median": float(np.median(x)) if len(x) else math.nan,
        "iqm": point,
        "iqm_low": lo,
        "iqm_high": hi,
    }
    if target is not None:
        out["optimality_gap"] = optimality_gap(x, target) if len(x) else math.nan
    return out


def _by_task(x: np.ndarray, tasks: Sequence[Any] | None) -> list[np.ndarray]:
    if tasks is None:
        return [x]
    keys = np.asarray(list(tasks), dtype=object)
    return [x[keys == k] for k in dict.fromkeys(keys.tolist())]


def pooled_sd(scores: np.ndarray | Sequence[np.ndarray]) -> float:
    """SD within tasks, pooled: ``sqrt(sum of squared deviations from each task's mean / sum(n_task - 1))``.

    The spread of seeds with the differences between task means taken out; NaN when no task has 2 scores."""
    strata = [s for s in _strata(scores) if len(s) > 1]
    df = sum(len(s) - 1 for s in strata)
    if not df:
        return math.nan
    return float(math.sqrt(sum(float(((s - s.mean()) ** 2).sum()) for s in strata) / df))


# ---------------------------------------------------------------------------------------
# Two groups
# ---------------------------------------------------------------------------------------
def _poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + 0.5 P(X = Y) along the last two axes of (..., n) vs (..., m)."""
    gt = (x[..., :, None] > y[..., None, :]).mean(axis=(-2, -1))
    eq = (x[..., :, None] == y[..., None, :]).mean(axis=(-2, -1))
    return gt + 0.5 * eq


def probability_of_improvement(
    x: np.ndarray | Sequence[np.ndarray],
    y: np.ndarray | Sequence[np.ndarray],
    *,
    n_boot: int = DEFAULT_BOOT,
    seed: int = DEFAULT_SEED,
) -> tuple[float, float, float]:
    """P(a run of X scores higher than a run of Y), averaged over tasks, with a stratified bootstrap 95% CI.

    ``x`` and ``y`` are per-run scores, one array or a list of per-task arrays in the same task order.
    """
    xs, ys = _strata(x), _strata(y)
    if len(xs) != len(ys):
        raise ValueError("x and y must cover the same tasks")
    point = float(np.mean([_poi(a, b) for a, b in zip(xs, ys, strict=True)]))
    rng = np.random.default_rng(seed)
    reps = np.zeros(n_boot)
    for a, b in zip(xs, ys, strict=True):
        ab = a[rng.integers(0, len(a), size=(n_boot, len(a)))]
        bb = b[rng.integers(0, len(b), size=(n_boot, len(b)))]
        reps += _poi(ab, bb)
    reps /= len(xs)
    return point, *interval(reps)


def welch(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Welch's t-test (unequal variances, two-sided): (t, p); NaN with fewer than 2 seeds a side."""
    if len(x) < 2 or len(y) < 2:
        return math.nan, math.nan
    if np.var(x) == 0 and np.var(y) == 0:  # no spread on either side: no t distribution to test against
        return math.nan, math.nan
    with warnings.catch_warnings():  # constant groups: NaN, not a console warning
        warnings.simplefilter("ignore", RuntimeWarning)
        res = stats.ttest_ind(x, y, equal_var=False)
    return float(res.statistic), float(res.pvalue)


EXACT_MWU_MAX = 50_000  # rank splits enumerated for an exact p (9 seeds against 9: 48,620)


def _u(x: np.ndarray, y: np.ndarray) -> float:
    """Mann-Whitney U of x: pairs with x above y, ties half (its midranks' sum less its smallest possible)."""
    return float(stats.rankdata(np.concatenate([x, y]))[: len(x)].sum() - len(x) * (len(x) + 1) / 2)


def _u_null(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """U of x (pairs x > y, ties half) over every split of the pooled midranks into len(x) and len(y)."""
    ranks = stats.rankdata(np.concatenate([x, y]))
    picks = np.array(list(combinations(range(len(ranks)), len(x))), dtype=int)
    return ranks[picks].sum(axis=1) - len(x) * (len(x) + 1) / 2


def _same_tasks(x: Sequence[np.ndarray], y: Sequence[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per-task float arrays of both groups, refused unless they cover the same tasks with a score each."""
    xs = [np.asarray(a, dtype=float) for a in _strata(x)]
    ys = [np.asarray(b, dtype=float) for b in _strata(y)]
    if len(xs) != len(ys) or not xs or any(len(a) == 0 or len(b) == 0 for a, b in zip(xs, ys, strict=True)):
        raise ValueError("x and y must cover the same tasks, each with at least one score")
    return xs, ys


def _exact_mwu_p(x: np.ndarray, y: np.ndarray, u: float) -> float:
    """Two-sided p of ``u`` over every split of the pooled midranks into ``len(x)`` and ``len(y)`` (ties kept):
    twice the smaller tail, capped at 1, as ``scipy.stats.permutation_test`` takes it, for any sizes >= 1."""
    null = _u_null(x, y)
    gamma = abs(u) * np.finfo(float).eps * 100  # scipy's tolerance: sums of midranks in another order
    low, high = np.mean(null <= u + gamma), np.mean(null >= u - gamma)
    return float(min(1.0, 2 * min(low, high)))


def mann_whitney(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Mann-Whitney U test (two-sided): (U of x, p). Exact over all rank splits for the few seeds of RL groups,
    one seed a side included (scipy's normal approximation, used with ties or one seed, gives 3 seeds against 3 a
    p below the exact minimum 0.1, and 1 against 5 a p no split gives)."""
    if len(x) < 1 or len(y) < 1:
        return math.nan, math.nan
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if math.comb(len(x) + len(y), len(x)) <= EXACT_MWU_MAX:
        u = _u(x, y)
        return u, _exact_mwu_p(x, y, u)
    res = stats.mannwhitneyu(x, y, alternative="two-sided", method="auto")
    return float(res.statistic), float(res.pvalue)


def stratified_welch(x: Sequence[np.ndarray], y: Sequence[np.ndarray]) -> tuple[float, float, float]:
    """Welch's test of the task-balanced difference ``D = mean over tasks of (mean x − mean y)``: (D, t, p).

    Each group's variance is pooled within tasks (the gap between task means is no seed noise), Satterthwaite's
    degrees of freedom; so an uneven mix of tasks between the groups tests the groups, not the mix. One task: exactly
    :func:`welch`. NaN t and p when a group has no task with 2 scores, or neither group has any spread."""
    xs, ys = _same_tasks(x, y)
    diff = float(np.mean([a.mean() - b.mean() for a, b in zip(xs, ys, strict=True)]))
    if len(xs) == 1:
        return diff, *welch(xs[0], ys[0])
    sx, sy = pooled_sd(xs), pooled_sd(ys)
    if not (math.isfinite(sx) and math.isfinite(sy)) or (sx == 0 and sy == 0):
        return diff, math.nan, math.nan
    k = len(xs)
    vx = sx**2 * sum(1 / len(a) for a in xs) / k**2
    vy = sy**2 * sum(1 / len(b) for b in ys) / k**2
    dfx, dfy = sum(len(a) - 1 for a in xs), sum(len(b) - 1 for b in ys)
    df = (vx + vy) ** 2 / (vx**2 / dfx + vy**2 / dfy)
    t = diff / math.sqrt(vx + vy)
    return diff, float(t), float(2 * stats.t.sf(abs(t), df))


def stratified_mann_whitney(x: Sequence[np.ndarray], y: Sequence[np.ndarray]) -> tuple[float, float]:
    """Rank test within tasks (two-sided): (the sum of the tasks' U of x, p). The statistic is the task-averaged
    P(x > y) (ties half) that :func:`probability_of_improvement` reports, its null the rank splits within each task
    (exact when at most ``EXACT_MWU_MAX`` combinations, else normal, ties corrected). One task: :func:`mann_whitney`."""
    xs, ys = _same_tasks(x, y)
    if len(xs) == 1:
        return mann_whitney(xs[0], ys[0])
    us = [_u(a, b) for a, b in zip(xs, ys, strict=True)]
    pairs = [len(a) * len(b) for a, b in zip(xs, ys, strict=True)]
    point = float(np.mean([u / m for u, m in zip(us, pairs, strict=True)]))
    if math.prod(math.comb(len(a) + len(b), len(a)) for a, b in zip(xs, ys, strict=True)) <= EXACT_MWU_MAX:
        null = np.zeros(1)
        for a, b, m in zip(xs, ys, pairs, strict=True):
            null = (null[:, None] + _u_null(a, b)[None, :] / m).ravel()
        null /= len(xs)
        gamma = np.finfo(float).eps * 100 * len(xs)  # sums of ratios in another order
        low, high = np.mean(null <= point + gamma), np.mean(null >= point - gamma)
        return float(sum(us)), float(min(1.0, 2 * min(low, high)))
    var = 0.0
    for a, b, m in zip(xs, ys, pairs, strict=True):
        n = len(a) + len(b)
        _, ties = np.unique(np.concatenate([a, b]), return_counts=True)
        var += m / 12 * ((n + 1) - float((ties**3 - ties).sum()) / (n * (n - 1))) / m**2
    sd = math.sqrt(var) / len(xs)
    if sd == 0:
        return float(sum(us)), 1.0
    return float(sum(us)), float(min(1.0, 2 * stats.norm.sf(abs(point - 0.5) / sd)))


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (step-down, monotone, capped at 1); NaN stays NaN."""
    p = np.asarray(pvalues, dtype=float)
    out = np.full(len(p), math.nan)
    ok = np.flatnonzero(~np.isnan(p))
    m = len(ok)
    order = ok[np.argsort(p[ok], kind="stable")]
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out.tolist()


def welch_power(sd_x: float, sd_y: float, diff: float, n: int, *, alpha: float = 0.05) -> float:
    """Power of the two-sided Welch test with ``n`` seeds per group for a true mean difference ``diff``."""
    var = (sd_x**2 + sd_y**2) / n
    if var <= 0:
        return 1.0
    df = (sd_x**2 + sd_y**2) ** 2 * (n - 1) / (sd_x**4 + sd_y**4)
    nc = abs(diff) / math.sqrt(var)
    crit = stats.t.ppf(1 - alpha / 2, df)
    return float(stats.nct.sf(crit, df, nc) + stats.nct.cdf(-crit, df, nc))


def seeds_needed(
    sd_x: float, sd_y: float, diff: float, *, alpha: float = 0.05, power: float = 0.8, most: int = 10_000
) -> int | None:
    """Fewest seeds per group for Welch's test to detect ``diff`` (Colas et al. 2018); None past ``most``, and
    when neither group has any spread (no Welch test then: :func:`welch` gives NaN)."""
    if diff == 0 or not (math.isfinite(sd_x) and math.isfinite(sd_y)) or (sd_x == 0 and sd_y == 0):
        return None
    lo, hi = 2, 2
    while welch_power(sd_x, sd_y, diff, hi, alpha=alpha) < power:
        if hi >= most:
            return None
        lo, hi = hi, min(hi * 2, most)
    while lo < hi:  # power grows with n: bisect for the first n that reaches it
        mid = (lo + hi) // 2
        if welch_power(sd_x, sd_y, diff, mid, alpha=alpha) >= power:
            hi = mid
        else:
            lo = mid + 1
    return lo


# ---------------------------------------------------------------------------------------
# Score distributions
# ---------------------------------------------------------------------------------------
def performance_profile(
    scores: np.ndarray, thresholds: np.ndarray, *, n_boot: int = DEFAULT_BOOT, seed: int = DEFAULT_SEED
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fraction of runs scoring above each threshold, with a bootstrap 95% band: (fraction, low, high)."""
    x = np.asarray(scores, dtype=float)
    tau = np.asarray(thresholds, dtype=float)
    frac = (x[:, None] > tau[None, :]).mean(axis=0)
    rng = np.random.default_rng(seed)
    boot = x[rng.integers(0, len(x), size=(n_boot, len(x)))]
    reps = (boot[:, :, None] > tau[None, None, :]).mean(axis=1)
    lo, hi = np.percentile(reps, [2.5, 97.5], axis=0)
    return frac, lo, hi
