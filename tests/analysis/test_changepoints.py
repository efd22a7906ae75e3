"""Change-point detectors on a synthetic piecewise-constant series with changes at 300 and 700."""

from __future__ import annotations

import numpy as np
import pytest

from rltool.analysis.changepoints import (
    Binseg,
    Bocpd,
    Cusum,
    KernelCPD,
    PageHinkley,
    Pelt,
    PeltL2,
    bin_signal,
    robust_sigma,
)
from rltool.errors import UsageError

TRUE = (300, 700)


def piecewise(seed: int = 7, n_scale: int = 1) -> np.ndarray:
    """Levels 1.0 / 3.0 / 1.5 with N(0, 0.5) noise: changes of 4 and 3 noise SDs at 300 and 700."""
    rng = np.random.default_rng(seed)
    levels = np.r_[np.full(300, 1.0), np.full(400, 3.0), np.full(300, 1.5)]
    levels = np.repeat(levels, n_scale)
    return levels + rng.normal(0.0, 0.5, len(levels))


@pytest.mark.parametrize("cls", [Pelt, PeltL2, KernelCPD, Binseg])
def test_offline_detectors_segment_at_the_true_changes(cls: type) -> None:
    found = cls().fit(piecewise()).predict()
    assert len(found) == 2
    for got, want in zip(found, TRUE, strict=True):
        assert abs(got - want) <= 3


@pytest.mark.parametrize("cls", [Cusum, Bocpd, PageHinkley])
def test_online_detectors_signal_each_change_within_30(cls: type) -> None:
    found = cls().fit(piecewise()).predict()
    for t in TRUE:
        assert any(t <= d <= t + 30 for d in found), (t, found)
    # no alarm long after the changes: every alarm is within 30 episodes after a true change
    assert all(any(t <= d <= t + 30 for t in TRUE) for d in found), found


def test_online_detectors_keep_quiet_on_stationary_noise() -> None:
    noise = np.random.default_rng(3).normal(0.0, 1.0, 2000)
    assert Cusum().fit(noise).predict() == []
    assert PageHinkley().fit(noise).predict() == []
    assert len(Bocpd().fit(noise).predict()) <= 1


def test_pelt_with_n_changes_and_penalty_overrides() -> None:
    x = piecewise()
    one = Pelt(n_changes=1).fit(x).predict()
    assert len(one) == 1 and abs(one[0] - 300) <= 3
    assert Pelt(n_changes=0).fit(x).predict() == []
    # a tiny penalty admits many spurious changes; a huge one admits none
    assert len(Pelt(penalty=0.5).fit(x).predict()) > 2
    assert Pelt(penalty=1e6).fit(x).predict() == []


def test_default_penalty_is_bic_on_the_standardised_series() -> None:
    assert Pelt().fit(piecewise()).penalty_ == pytest.approx(3 * np.log(1000))  # location, mean, variance
    assert PeltL2().fit(piecewise()).penalty_ == pytest.approx(2 * np.log(1000))  # location, mean
    assert KernelCPD().fit(piecewise()).penalty_ == pytest.approx(np.log(1000))


def test_long_series_are_binned_and_mapped_back() -> None:
    x = piecewise(n_scale=20)  # 20,000 samples, changes at 6000 and 14000
    det = Pelt(max_points=2000).fit(x)
    assert det.resolution_ == 10
    found = det.predict()
    assert len(found) == 2
    assert abs(found[0] - 6000) <= 10 and abs(found[1] - 14000) <= 10


def test_joint_detection_on_two_columns() -> None:
    rng = np.random.default_rng(0)
    a = np.r_[np.zeros(200), np.full(200, 3.0)] + rng.normal(0, 1, 400)
    b = np.r_[np.zeros(100), np.full(300, 0.2)] * 100 + rng.normal(0, 5, 400)  # other scale, change at 100
    found = Pelt().fit(np.c_[a, b]).predict()
    assert len(found) == 2
    assert abs(found[0] - 100) <= 3 and abs(found[1] - 200) <= 3


def test_robust_sigma_ignores_level_shifts() -> None:
    x = piecewise(seed=1)
    assert robust_sigma(x)[0] == pytest.approx(0.5, rel=0.1)


def test_bin_signal_means_and_starts() -> None:
    x = np.arange(10, dtype=float)[:, None]
    binned, starts = bin_signal(x, 4)
    assert starts.tolist() == [0, 3, 6, 9]
    assert binned[:, 0].tolist() == [1.0, 4.0, 7.0, 9.0]


def test_bad_input_is_a_usage_error() -> None:
    with pytest.raises(UsageError, match="NaN"):
        Pelt().fit(np.array([1.0, np.nan, 2.0]))
    with pytest.raises(UsageError, match="penalty"):
        Pelt(penalty=-1)
    with pytest.raises(UsageError, match="one series"):
        Cusum().fit(np.zeros((100, 2)))


def test_numpy_pelt_matches_ruptures_exact_l2_segmentation() -> None:
    import ruptures as rpt

    from rltool.analysis.changepoints import pelt_l2

    for seed in range(12):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(60, 400))
        cuts = np.sort(rng.choice(np.arange(8, n - 8), size=int(rng.integers(0, 5)), replace=False))
        levels = np.repeat(rng.normal(0, 2, len(cuts) + 1), np.diff(np.r_[0, cuts, n]))
        z = (levels + rng.normal(0, 1, n))[:, None]
        for min_size in (2, 5):
            pen = 2 * np.log(n)
            want = rpt.KernelCPD(kernel="linear", min_size=min_size).fit(z).predict(pen=pen)
            assert pelt_l2(z, pen, min_size) == [int(b) for b in want]


def test_bocpd_on_a_binned_series_dates_alarms_at_the_bin_end() -> None:
    x = piecewise(n_scale=4)  # 4,000 samples, changes at 1200 and 2800
    det = Bocpd(max_points=1000).fit(x)
    assert det.resolution_ == 4
    found = det.predict()
    assert all((d + 1) % 4 == 0 for d in found)  # the last sample of a bin
    for t in (1200, 2800):
        assert any(t <= d <= t + 30 for d in found), found


def _adapting() -> np.ndarray:
    """A TD-std-like series: settled (level 1, SD 0.1), then 400 noisy episodes while adapting (level 1.6,
    SD 0.6) from 500, then settled again at 1.05 from 900."""
    rng = np.random.default_rng(11)
    return np.r_[rng.normal(1.0, 0.1, 500), rng.normal(1.6, 0.6, 400), rng.normal(1.05, 0.1, 600)]


def test_gaussian_pelt_takes_a_noisy_adaptation_stretch_as_one_segment() -> None:
    """The mean-only cost cuts the noisy stretch into many pieces; the Gaussian cost finds its two ends."""
    assert Pelt().fit(_adapting()).predict() == [500, 900]
    assert len(PeltL2().fit(_adapting()).predict()) > 10


def test_gaussian_pelt_finds_a_change_of_spread_alone() -> None:
    rng = np.random.default_rng(5)
    x = np.r_[rng.normal(0.0, 1.0, 400), rng.normal(0.0, 4.0, 400)]
    assert Pelt().fit(x).predict() == [400]
    assert len(PeltL2().fit(x).predict()) > 10  # the mean-only cost reads the wider noise as many shifts


def _optimal_partitioning(cost, n: int, penalty: float, min_size: int) -> list[int]:  # noqa: ANN001
    """The unpruned O(n²) dynamic program (Jackson et al. 2005) that PELT must reproduce."""
    best = np.full(n + 1, np.inf)
    best[0], last = -penalty, np.zeros(n + 1, dtype=int)
    for t in range(min_size, n + 1):
        starts = np.array([s for s in range(0, t - min_size + 1) if s == 0 or s >= min_size])
        total = best[starts] + cost(starts, t) + penalty
        best[t], last[t] = total.min(), starts[int(np.argmin(total))]
    ends = [n]
    while ends[-1] > 0:
        ends.append(int(last[ends[-1]]))
    return sorted(ends[:-1])


@pytest.mark.parametrize("kind", ["normal", "l2"])
def test_pelt_pruning_and_the_fixed_count_program_are_exact(kind: str) -> None:
    """PELT equals the unpruned program for a penalty; the fixed-count program equals brute force."""
    from itertools import combinations

    from rltool.analysis.changepoints import optimal_partition, pelt, segment_cost

    for seed in range(10):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(40, 160))
        cuts = np.sort(rng.choice(np.arange(8, n - 8), size=int(rng.integers(0, 4)), replace=False))
        sizes = np.diff(np.r_[0, cuts, n])
        z = (np.repeat(rng.normal(0, 2, len(sizes)), sizes) + rng.normal(0, 1, n) * np.repeat(
            rng.uniform(0.3, 3, len(sizes)), sizes))[:, None]  # fmt: skip
        cost = segment_cost(z, kind)
        for min_size in (2, 5):
            pen = 3 * np.log(n)
            assert pelt(cost, n, pen, min_size) == _optimal_partitioning(cost, n, pen, min_size)
        small = z[:30]
        c = segment_cost(small, kind)
        brute = min(
            (sum(float(c(np.array([a]), b)[0]) for a, b in zip((0, *k), (*k, 30), strict=True)), k)
            for k in combinations(range(3, 28), 2)
            if min(np.diff((0, *k, 30))) >= 3
        )
        assert optimal_partition(c, 30, 2, 3) == [*brute[1], 30]


def test_pelt_prunes_a_beaten_start_only_once_its_rival_may_end_a_segment() -> None:
    """A start beaten at t stays a candidate until t + min_size: ruptures' Pelt, pruning at once, misses the optimum."""
    import ruptures as rpt

    from rltool.analysis.changepoints import pelt, segment_cost

    z = np.array([-0.6, 1.1, 2.3, -1.6, -3.5, 2.4, 0.0, 1.4, -2.7, 3.5, 1.5])[:, None]
    cost = segment_cost(z, "l2")
    assert rpt.Pelt(model="l2", min_size=3, jump=1).fit(z).predict(pen=1.67) == [3, 7, 11]
    assert pelt(cost, 11, 1.67, 3) == _optimal_partitioning(cost, 11, 1.67, 3) == [5, 11]
    rng = np.random.default_rng(0)
    for trial in range(300):  # short noisy series, low penalties: where early pruning went wrong (1 in 20)
        n, min_size, kind = int(rng.integers(12, 50)), int(rng.integers(2, 6)), ("l2", "normal")[trial % 2]
        z = (rng.normal(size=n) * rng.choice([1, 3], size=n) + np.repeat(rng.normal(size=4) * 3, -(-n // 4))[:n])
        cost, pen = segment_cost(z[:, None], kind), float(rng.uniform(0.5, 10))
        assert pelt(cost, n, pen, min_size) == _optimal_partitioning(cost, n, pen, min_size), (trial, n, min_size)


def test_a_two_valued_series_is_segmented_by_its_mean() -> None:
    """Success flags: runs of one value have no spread, so pelt falls back to the l2 cost for them."""
    from rltool.analysis.changepoints import pelt, segment_cost

    rng = np.random.default_rng(2)
    x = np.r_[rng.random(400) < 0.95, rng.random(400) < 0.5].astype(float)
    det = Pelt().fit(x)
    assert det.cost_ == "l2" and det.penalty_ == pytest.approx(2 * np.log(800))
    assert det.predict() == PeltL2().fit(x).predict()
    assert len(det.predict()) == 1 and abs(det.predict()[0] - 400) <= 10
    z = ((x - np.median(x)) / x.std(ddof=1))[:, None]  # what a Gaussian cost would make of the flags
    assert len(pelt(segment_cost(z, "normal"), len(z), 3 * np.log(800), 5)) > 10
    assert Pelt().fit(_adapting()).cost_ == "normal"


@pytest.mark.parametrize(("seed", "expected"), [(1, [2008]), (2, [2001])])
def test_bocpd_still_sees_a_change_long_after_its_run_length_cap(seed: int, expected: list[int]) -> None:
    """The noise doubles at 2000, far past max_run = 300: the capped run must not inflate its variance."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.normal(0, 1, 2000), rng.normal(0, 2, 500)])
    assert Bocpd().fit(x).predict() == expected


def test_page_hinkley_ignores_a_trend_inside_its_warm_up() -> None:
    """An early decay (TD spread settling) within the 50 warm-up episodes is no change; a later shift is."""
    from rltool.analysis.changepoints import PageHinkley

    rng = np.random.default_rng(0)
    settling = np.concatenate([np.linspace(2, 0, 50) + rng.normal(0, 0.3, 50), rng.normal(0, 0.3, 450)])
    assert PageHinkley().fit(settling).predict() == []
    shifted = np.concatenate([rng.normal(0, 0.3, 300), rng.normal(1.5, 0.3, 200)])
    assert PageHinkley().fit(shifted).predict() == [302]


def test_detector_options_are_typed_and_out_of_range_values_name_their_option() -> None:
    from rltool.analysis.changepoints import DetectorParamError, make_detector

    det = make_detector("bocpd", options={"lag": "20", "expected_run": "500", "max_points": "none"})
    assert (det.lag, det.expected_run, det.max_points) == (20, 500.0, None)
    assert make_detector("pelt", options={"min_size": "12"}).min_size == 12
    with pytest.raises(DetectorParamError) as exc:  # the Python API names the keyword
        Bocpd(threshold=5)
    assert (exc.value.key, exc.value.value, str(exc.value)) == ("threshold", 5, "bocpd: threshold=5 must be in (0, 1)")
    with pytest.raises(UsageError, match=r"^--penalty 5 \(bocpd's threshold\) must be in \(0, 1\)$"):
        make_detector("bocpd", penalty=5)
    with pytest.raises(UsageError, match="min_size must be a whole number"):
        make_detector("pelt", options={"min_size": "1.5"})
    with pytest.raises(UsageError, match=r"--n-changes 30 must be <= 19"):
        from rltool.analysis.changepoints import option_error

        try:
            Pelt(n_changes=30).fit(piecewise()[:100])
        except DetectorParamError as err:
            raise option_error(err) from None
