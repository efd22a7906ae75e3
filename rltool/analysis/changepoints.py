"""Change-point detectors behind one ruptures-like interface: ``fit(signal) -> self``, ``predict()``.

``predict()`` returns 0-based indices into the signal.  An offline detector (PELT, Binseg,
KernelCPD) returns the first index of each new segment; an online detector (CUSUM,
Page-Hinkley, BOCPD) reads the signal one sample at a time and returns the index at which it
*signals* each change, so ``signalled - true`` is the detection delay.

Default penalty of the offline detectors: each column is first divided by a robust noise
estimate (MAD of first differences, :func:`robust_sigma`), then the penalty per change is
BIC-style, ``(d + 1) * log(n)`` for the l2 cost (``d`` means and one location per change),
``(2d + 1) * log(n)`` for the Gaussian cost of ``pelt`` (a mean and a variance per column) and
``log(n)`` for the rbf kernel cost (bounded by 1 per sample).  ``pelt`` models a change of mean
*or* spread: an episode series such as TD std is far noisier while an agent adapts than while it
is settled, and a mean-only (l2) cost cuts such a noisy stretch into dozens of segments
(``pelt-l2`` keeps that cost).  Long series are averaged into at
most ``max_points`` equal bins before segmentation; indices are mapped back to the first
sample of the bin, so their resolution is ``resolution_`` samples.
"""

from __future__ import annotations

import difflib
import inspect
import math
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Protocol, Self, runtime_checkable

import numpy as np

from rltool.errors import PluginBroken, UsageError

#: Scale of the MAD of first differences of N(0, s^2) noise: 0.6745 * sqrt(2) * s.
_MAD_DIFF_SCALE = 0.6744897501960817 * math.sqrt(2.0)


@runtime_checkable
class Detector(Protocol):
    """What a change-point detector plugin provides (entry-point group ``rltool.detectors``)."""

    online: ClassVar[bool]

    def fit(self, signal: np.ndarray) -> Self:
        """Read a signal of shape ``(n,)`` or ``(n, d)``; returns ``self``."""
        ...

    def predict(self) -> list[int]:
        """0-based change indices (segment starts offline, signalling indices online), sorted."""
        ...


# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------
class DetectorParamError(UsageError):
    """A detector parameter out of range, with its name, value and the rule it breaks, so that a caller can
    name the option that set it (``--penalty`` sets bocpd's ``threshold``)."""

    def __init__(self, detector: str, key: str, value: Any, rule: str) -> None:
        self.detector, self.key, self.value, self.rule = detector, key, value, rule
        super().__init__(f"{detector}: {key}={value!r} must be {rule}")


def _require(detector: str, key: str, value: Any, ok: bool, rule: str) -> None:
    """Raise :class:`DetectorParamError` unless ``ok``."""
    if not ok:
        raise DetectorParamError(detector, key, value, rule)


def as_signal(signal: np.ndarray) -> np.ndarray:
    """The signal as a finite float array of shape ``(n, d)``; NaN is a usage error."""
    x = np.asarray(signal, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise UsageError(f"a signal must have shape (n,) or (n, d), got {x.shape}")
    if not np.isfinite(x).all():
        raise UsageError("the signal contains NaN or inf; drop or fill missing episodes first")
    return x


#: Smallest noise unit of a detector, as a fraction of the series' largest absolute value (per column offline):
#: a spread below it is float dust, whatever the series' units.
_NOISE_FLOOR = 1e-6


def robust_sigma(x: np.ndarray) -> np.ndarray:
    """Per-column noise level of ``x`` (n, d): MAD of first differences, falling back to the SD, at least
    ``_NOISE_FLOOR`` of the column's largest ``|x|`` (so the result scales with the series), else 1 (all zeros)."""
    x = as_signal(x)
    if len(x) < 3:
        return np.ones(x.shape[1])
    floor = _NOISE_FLOOR * np.abs(x).max(axis=0)
    diffs = np.diff(x, axis=0)
    mad = np.median(np.abs(diffs - np.median(diffs, axis=0)), axis=0) / _MAD_DIFF_SCALE
    sd = x.std(axis=0, ddof=1)
    sigma = np.maximum(np.where(mad > floor, mad, sd), floor)
    return np.where(sigma > 0, sigma, 1.0)


def bin_signal(x: np.ndarray, max_points: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Average ``x`` (n, d) into at most ``max_points`` equal bins; returns (binned, bin start indices)."""
    n = len(x)
    if max_points is None or n <= max_points:
        return x, np.arange(n)
    width = math.ceil(n / max_points)
    starts = np.arange(0, n, width)
    counts = np.diff(np.append(starts, n))
    binned = np.add.reduceat(x, starts, axis=0) / counts[:, None]
    return binned, starts


def largest_min_size(n: int, max_points: int | None, segments: int = 2) -> int:
    """The largest ``min_size`` with which an offline detector can cut a series of ``n`` samples into ``segments``
    (binned first to at most ``max_points``, each segment at least 2 bins); 0 when no ``min_size`` can."""
    width = 1 if max_points is None or n <= max_points else math.ceil(n / max_points)
    per = math.ceil(n / width) // segments  # bins a segment can have
    return width * per if per >= 2 else 0


# ---------------------------------------------------------------------------------------
# Offline detectors (ruptures)
# ---------------------------------------------------------------------------------------
class _Offline:
    """Shared machinery: standardise, bin, segment with ruptures, map indices back."""

    online: ClassVar[bool] = False
    #: The detector's name in messages (its entry-point name).
    label: ClassVar[str] = "offline detector"
    #: Penalty per change in units of log(n), times (d + 1) when ``_scale_with_dim``.
    _scale_with_dim: ClassVar[bool] = True

    def __init__(
        self,
        *,
        penalty: float | None = None,
        n_changes: int | None = None,
        min_size: int = 5,
        max_points: int | None = 2000,
    ) -> None:
        _require(self.label, "penalty", penalty, penalty is None or penalty > 0, "> 0")
        _require(self.label, "n_changes", n_changes, n_changes is None or n_changes >= 0, ">= 0")
        _require(self.label, "min_size", min_size, min_size >= 1, ">= 1")
        _require(self.label, "max_points", max_points, max_points is None or max_points >= 2, ">= 2")
        self.penalty = penalty
        self.n_changes = n_changes
        self.min_size = min_size
        self.max_points = max_points
        self.resolution_ = 1
        self.penalty_: float | None = None
        #: The largest ``min_size`` that lets the last fitted series split at all (0: none does, it is binned into
        #: fewer than 4 points); a larger one leaves nothing to detect.
        self.largest_min_size_: int | None = None
        self._changes: list[int] = []

    def default_penalty(self, n: int, d: int) -> float:
        """BIC-style penalty per change on the standardised series."""
        return (d + 1 if self._scale_with_dim else 1) * math.log(max(n, 2))

    def fit(self, signal: np.ndarray) -> Self:
        """Segment ``signal`` (n,) or (n, d); the changes are then available from :meth:`predict`."""
        x = as_signal(signal)
        binned, starts = bin_signal(x, self.max_points)
        self.resolution_ = int(starts[1] - starts[0]) if len(starts) > 1 else 1
        z = (binned - np.median(binned, axis=0)) / robust_sigma(binned)
        n, d = z.shape
        min_size = max(2, math.ceil(self.min_size / self.resolution_))
        self._choose_cost(x)
        self.largest_min_size_ = largest_min_size(len(x), self.max_points)
        if self.n_changes is not None:  # an exact count: no penalty is used, and it must fit the series
            most = max(0, n // min_size - 1)
            fits = largest_min_size(len(x), self.max_points, self.n_changes + 1)
            hint = f"; with min_size <= {fits} it holds {self.n_changes + 1}" if most == 0 and fits else ""
            _require(self.label, "n_changes", self.n_changes, self.n_changes <= most,
                     f"<= {most} (a series of {len(x)} holds at most {most + 1} segment{'s' if most else ''} of at "
                     f"least {min_size * self.resolution_}{hint})")  # fmt: skip
            self.penalty_ = None
        else:  # the penalty in effect, also where min_size leaves no split to weigh it against (said by a note)
            self.penalty_ = self.penalty if self.penalty is not None else self.default_penalty(n, d)
        if n < 2 * min_size or (self.n_changes == 0):
            self._changes = []
            return self
        bkps = self._segment(z, min_size)
        self._changes = [int(starts[b]) for b in bkps[:-1]]
        return self

    def _choose_cost(self, x: np.ndarray) -> None:
        """Hook: pick the segment cost for the (unbinned) series ``x`` before the penalty is set."""

    def _segment(self, z: np.ndarray, min_size: int) -> list[int]:
        raise NotImplementedError

    def predict(self) -> list[int]:
        """Index of the first sample of each new segment."""
        return list(self._changes)


class Pelt(_Offline):
    """PELT (Killick et al. 2012) with a Gaussian cost (mean and variance per segment): the exact
    optimal segmentation for a penalty.

    Vectorised numpy over the pruned set of candidate starts (no ruptures import); with
    ``n_changes`` it solves the exact dynamic program for that many changes.
    """

    label: ClassVar[str] = "pelt"
    #: Segment cost: ``normal`` (−2 log-likelihood of a Gaussian with the segment's own mean and
    #: variance) or ``l2`` (squared deviations from the segment mean).
    cost: ClassVar[str] = "normal"
    #: The cost used on the last fitted series: ``l2`` for a two-valued one (success, learning flags),
    #: whose runs of one value have no spread for a Gaussian to fit, else :attr:`cost`.
    cost_: str = "normal"

    def _choose_cost(self, x: np.ndarray) -> None:
        two_valued = all(len(np.unique(x[:, j])) <= 2 for j in range(x.shape[1]))
        self.cost_ = "l2" if self.cost == "normal" and two_valued else self.cost

    def default_penalty(self, n: int, d: int) -> float:
        """BIC: one location and, per column, a mean (and a variance for the Gaussian cost)."""
        per_change = (2 * d + 1) if self.cost_ == "normal" else (d + 1)
        return per_change * math.log(max(n, 2))

    def _segment(self, z: np.ndarray, min_size: int) -> list[int]:
        cost = segment_cost(z, self.cost_)
        if self.n_changes is not None:
            most = max(0, len(z) // min_size - 1)
            return optimal_partition(cost, len(z), min(self.n_changes, most), min_size)
        assert self.penalty_ is not None
        return pelt(cost, len(z), self.penalty_, min_size)


class PeltL2(Pelt):
    """PELT with the l2 cost: changes of the mean only, the noise taken as constant."""

    label: ClassVar[str] = "pelt-l2"
    cost: ClassVar[str] = "l2"
    cost_: str = "l2"


#: Cost of the segments z[s:t] for an array of starts s and one end t.
SegmentCost = Callable[[np.ndarray, int], np.ndarray]

#: Smallest variance of a segment under the Gaussian cost, on the standardised series (noise ≈ 1):
#: keeps a run of identical values from having a cost of −∞.
_VAR_FLOOR = 1e-6


def segment_cost(z: np.ndarray, kind: str) -> SegmentCost:
    """``cost(starts, t)``: the cost of the segments ``z[s:t]`` for an array of starts ``s``."""
    s1 = np.vstack([np.zeros((1, z.shape[1])), np.cumsum(z, axis=0)])
    s2 = np.vstack([np.zeros((1, z.shape[1])), np.cumsum(z**2, axis=0)])

    def l2(starts: np.ndarray, t: int) -> np.ndarray:
        m = (t - starts)[:, None]
        return (s2[t] - s2[starts] - (s1[t] - s1[starts]) ** 2 / m).sum(axis=1)

    def normal(starts: np.ndarray, t: int) -> np.ndarray:
        m = (t - starts)[:, None]
        mean = (s1[t] - s1[starts]) / m
        var = np.maximum((s2[t] - s2[starts]) / m - mean**2, _VAR_FLOOR)
        return (m * np.log(var)).sum(axis=1)

    if kind not in ("l2", "normal"):
        raise UsageError(f"cost={kind!r} is not allowed; choose one of l2, normal")
    return l2 if kind == "l2" else normal


def pelt_l2(z: np.ndarray, penalty: float, min_size: int) -> list[int]:
    """Segment ends (exclusive, the last is ``n``) minimising l2 cost + ``penalty`` per change."""
    return pelt(segment_cost(z, "l2"), len(z), penalty, min_size)


def pelt(cost: SegmentCost, n: int, penalty: float, min_size: int) -> list[int]:
    """Segment ends (exclusive, the last is ``n``) minimising ``cost`` + ``penalty`` per change.

    Every segment holds at least ``min_size`` samples; ``cost(starts, t)`` as from :func:`segment_cost`.
    A start beaten at ``t`` is pruned only from ``t + min_size`` on: before that ``t`` cannot end a segment, so
    the start may still be the best one (pruning it at once, as ruptures' Pelt does, loses the exact optimum).
    """
    best = np.full(n + 1, np.inf)
    best[0] = -penalty
    last = np.zeros(n + 1, dtype=int)
    starts = np.array([0])
    doomed: dict[int, np.ndarray] = {}
    marked = np.zeros(n + 1, dtype=bool)  # starts already doomed
    for t in range(min_size, n + 1):
        if t in doomed:
            starts = np.setdiff1d(starts, doomed.pop(t), assume_unique=True)
        ok = starts[t - starts >= min_size]
        if ok.size == 0:
            continue
        c = cost(ok, t)
        total = best[ok] + c + penalty
        k = int(np.argmin(total))
        best[t], last[t] = total[k], ok[k]
        # Starts that can never be optimal once t may end a segment (Killick et al. 2012, eq. 4.1).
        beaten = ok[(best[ok] + c > best[t]) & ~marked[ok]]
        if beaten.size and t + min_size <= n:
            doomed[t + min_size] = beaten
            marked[beaten] = True
        if t <= n - min_size:
            starts = np.concatenate([starts, [t]])
    ends = [n]
    while ends[-1] > 0:
        ends.append(int(last[ends[-1]]))
    return sorted(ends[:-1])


def optimal_partition(cost: SegmentCost, n: int, n_changes: int, min_size: int) -> list[int]:
    """Segment ends of the exact least-cost split into ``n_changes + 1`` segments (dynamic programming)."""
    # best[k, t]: least cost of z[:t] in k + 1 segments; arg[k, t]: the start of the last of them.
    best = np.full((n_changes + 1, n + 1), np.inf)
    arg = np.zeros((n_changes + 1, n + 1), dtype=int)
    for t in range(min_size, n + 1):
        best[0, t] = cost(np.array([0]), t)[0]
    for k in range(1, n_changes + 1):
        for t in range((k + 1) * min_size, n + 1):
            starts = np.arange(k * min_size, t - min_size + 1)
            total = best[k - 1, starts] + cost(starts, t)
            j = int(np.argmin(total))
            best[k, t], arg[k, t] = total[j], starts[j]
    ends, t = [n], n
    for k in range(n_changes, 0, -1):
        t = int(arg[k, t])
        ends.append(t)
    return sorted(ends)


class Binseg(_Offline):
    """Binary segmentation (ruptures ``Binseg``, l2 cost): fast, approximate, greedy splits."""

    label: ClassVar[str] = "binseg"

    def _segment(self, z: np.ndarray, min_size: int) -> list[int]:
        import ruptures as rpt

        algo = rpt.Binseg(model="l2", min_size=min_size, jump=1).fit(z)
        if self.n_changes is not None:
            return _predict_n(algo, self.n_changes, len(z), min_size)
        return [int(b) for b in algo.predict(pen=self.penalty_)]


class KernelCPD(_Offline):
    """Kernel change-point detection (ruptures ``KernelCPD``, rbf kernel): changes in distribution."""

    label: ClassVar[str] = "kernel"
    _scale_with_dim = False

    def __init__(
        self,
        *,
        penalty: float | None = None,
        n_changes: int | None = None,
        min_size: int = 5,
        max_points: int | None = 2000,
        kernel: str = "rbf",
    ) -> None:
        super().__init__(penalty=penalty, n_changes=n_changes, min_size=min_size, max_points=max_points)
        _require(self.label, "kernel", kernel, kernel in ("rbf", "linear", "cosine"), "one of rbf, linear, cosine")
        self.kernel = kernel

    def default_penalty(self, n: int, d: int) -> float:
        """``log(n)`` for the bounded rbf/cosine costs, the l2 BIC penalty for the linear kernel."""
        if self.kernel == "linear":
            return (d + 1) * math.log(max(n, 2))
        return math.log(max(n, 2))

    def _segment(self, z: np.ndarray, min_size: int) -> list[int]:
        import ruptures as rpt

        algo = rpt.KernelCPD(kernel=self.kernel, min_size=min_size).fit(z)
        if self.n_changes is not None:
            return _predict_n(algo, self.n_changes, len(z), min_size)
        return [int(b) for b in algo.predict(pen=self.penalty_)]


def _predict_n(algo: object, n_changes: int, n: int, min_size: int) -> list[int]:
    """``algo.predict(n_bkps=...)``, capped at the most changes the series can hold."""
    most = max(0, n // min_size - 1)
    k = min(n_changes, most)
    if k == 0:
        return [n]
    return [int(b) for b in algo.predict(n_bkps=k)]  # type: ignore[attr-defined]


# ---------------------------------------------------------------------------------------
# Online detectors
# ---------------------------------------------------------------------------------------
def _reference(x: np.ndarray, magnitude: float) -> tuple[float, float]:
    """Mean and SD (ddof=1) of a warm-up window, the in-control reference; the SD is at least ``_NOISE_FLOOR`` of
    ``magnitude`` (the series' largest ``|x|``), so a constant warm-up gets a unit in the series' own scale."""
    sd = max(float(x.std(ddof=1)), _NOISE_FLOOR * magnitude)
    return float(x.mean()), sd if sd > 0 else 1.0  # sd 0: the series is all zeros, every z is 0


def _first_column(signal: np.ndarray, name: str) -> np.ndarray:
    x = as_signal(signal)
    if x.shape[1] != 1:
        raise UsageError(f"{name} reads one series; got {x.shape[1]} columns")
    return x[:, 0]


class Cusum:
    """Two-sided CUSUM (Page 1954) on the series standardised by a warm-up window.

    After ``warmup`` samples fix the reference mean and noise level, it accumulates
    ``S+ = max(0, S+ + z - drift)`` and ``S- = max(0, S- - z - drift)`` and signals when either
    exceeds ``threshold`` (both in noise units); it then restarts with a new warm-up.  The noise unit is the
    warm-up's SD, at least 1e-6 of the series' largest ``|x|`` (so a constant warm-up still has one).
    """

    online: ClassVar[bool] = True

    def __init__(self, *, threshold: float = 10.0, drift: float = 0.5, warmup: int = 50) -> None:
        _require("cusum", "threshold", threshold, threshold > 0, "> 0")
        _require("cusum", "drift", drift, drift >= 0, ">= 0")
        _require("cusum", "warmup", warmup, warmup >= 3, ">= 3")
        self.threshold = threshold
        self.drift = drift
        self.warmup = warmup
        self._changes: list[int] = []

    def fit(self, signal: np.ndarray) -> Self:
        """Run over the series once, recording the index of each alarm."""
        x = _first_column(signal, "cusum")
        n, w, h, k = len(x), self.warmup, self.threshold, self.drift
        scale = float(np.abs(x).max()) if n else 0.0
        alarms: list[int] = []
        start = 0
        while start + w < n:
            mu, sigma = _reference(x[start : start + w], scale)
            z = (x[start + w :] - mu) / sigma
            hit = _cusum_first_alarm(z, k, h)
            if hit < 0:
                break
            alarm = start + w + hit
            alarms.append(alarm)
            start = alarm + 1
        self._changes = alarms
        return self

    def predict(self) -> list[int]:
        """Indices at which a change was signalled."""
        return list(self._changes)


def _cusum_first_alarm(z: np.ndarray, drift: float, threshold: float) -> int:
    """Index of the first sample where either CUSUM sum exceeds ``threshold``; -1 if none."""
    hi = lo = 0.0
    for i, v in enumerate(z.tolist()):
        hi = max(0.0, hi + v - drift)
        lo = max(0.0, lo - v - drift)
        if hi > threshold or lo > threshold:
            return i
    return -1


class PageHinkley:
    """Two-sided Page-Hinkley test on the series in warm-up noise units, against its running mean.

    Signals when the cumulative deviation from the running mean (both from the end of the warm-up),
    less ``delta`` per sample, rises more than ``threshold`` above its minimum (or falls below its
    maximum); then restarts.  Noise unit as for :class:`Cusum`.
    """

    online: ClassVar[bool] = True

    def __init__(self, *, threshold: float = 12.0, delta: float = 0.5, warmup: int = 50) -> None:
        _require("page-hinkley", "threshold", threshold, threshold > 0, "> 0")
        _require("page-hinkley", "delta", delta, delta >= 0, ">= 0")
        _require("page-hinkley", "warmup", warmup, warmup >= 3, ">= 3")
        self.threshold = threshold
        self.delta = delta
        self.warmup = warmup
        self._changes: list[int] = []

    def fit(self, signal: np.ndarray) -> Self:
        """Run over the series once, recording the index of each alarm."""
        x = _first_column(signal, "page-hinkley")
        n, w = len(x), self.warmup
        scale = float(np.abs(x).max()) if n else 0.0
        alarms: list[int] = []
        start = 0
        while start + w < n:
            mu, sigma = _reference(x[start : start + w], scale)
            hit = _ph_first_alarm((x[start:] - mu) / sigma, w, self.delta, self.threshold)
            if hit < 0:
                break
            alarms.append(start + hit)
            start = start + hit + 1
        self._changes = alarms
        return self

    def predict(self) -> list[int]:
        """Indices at which a change was signalled."""
        return list(self._changes)


def _ph_first_alarm(z: np.ndarray, warmup: int, delta: float, threshold: float) -> int:
    total = 0.0
    up = down = 0.0
    up_min = down_max = 0.0
    for i, v in enumerate(z.tolist()):
        if i < warmup:  # the warm-up sets the noise scale only: a trend inside it is no alarm
            continue
        total += v
        mean = total / (i + 1 - warmup)
        up += v - mean - delta
        down += v - mean + delta
        up_min = min(up_min, up)
        down_max = max(down_max, down)
        if up - up_min > threshold or down_max - down > threshold:
            return i
    return -1


class Bocpd:
    """Bayesian online change-point detection (Adams & MacKay 2007): Gaussian with unknown mean and variance (Bernoulli
    for a two-valued series).

    Normal-gamma prior on the series standardised by its first ``warmup`` samples (noise unit as for
    :class:`Cusum`), constant hazard ``1 / expected_run``, run lengths truncated at ``max_run``; a series longer than
    ``max_points`` is averaged into bins first and an alarm is dated at the end of its bin.  A
    change is signalled at the first sample where the posterior probability of a run shorter
    than ``lag`` exceeds ``threshold``; the next alarm needs that probability to fall below it again.

    A two-valued series (success, learning flags) is read as Bernoulli instead (:func:`_bernoulli_log_pred`): a
    Gaussian fitted to runs of one value has no spread, so each return to the other value read as a new change.
    """

    online: ClassVar[bool] = True
    #: The model of the last fitted series: ``bernoulli`` for a two-valued one, else ``normal``.
    model_: str = "normal"

    def __init__(
        self,
        *,
        threshold: float = 0.5,
        expected_run: float = 1000.0,
        lag: int = 10,
        warmup: int = 30,
        max_run: int = 300,
        max_points: int | None = 20000,
    ) -> None:
        _require("bocpd", "threshold", threshold, 0 < threshold < 1, "in (0, 1)")
        _require("bocpd", "expected_run", expected_run, expected_run > 1, "> 1")
        _require("bocpd", "lag", lag, lag >= 1, ">= 1")
        _require("bocpd", "warmup", warmup, warmup >= 3, ">= 3")
        _require("bocpd", "max_run", max_run, max_run > lag, f"> lag ({lag})")
        _require("bocpd", "max_points", max_points, max_points is None or max_points >= 2, ">= 2")
        self.threshold = threshold
        self.expected_run = expected_run
        self.lag = lag
        self.warmup = warmup
        self.max_run = max_run
        self.max_points = max_points
        self.resolution_ = 1
        self._changes: list[int] = []
        self.run_length_: np.ndarray = np.zeros(0, dtype=int)

    def fit(self, signal: np.ndarray) -> Self:
        """Filter the run-length posterior over the series, recording alarms and the MAP run length."""
        from scipy.special import gammaln

        raw = _first_column(signal, "bocpd")
        binned, starts = bin_signal(raw[:, None], self.max_points)
        x = binned[:, 0]
        ends = np.append(starts[1:], len(raw)) - 1  # a bin's mean is known at its last sample
        self.resolution_ = int(starts[1] - starts[0]) if len(starts) > 1 else 1
        n = len(x)
        values = np.unique(x)
        self.model_ = "bernoulli" if len(values) == 2 else "normal"
        if n <= self.warmup:
            self._changes = []
            return self
        if self.model_ == "bernoulli":
            z = (x == values[1]).astype(float)  # 1 for the higher value
        else:
            mu, sigma = _reference(x[: self.warmup], float(np.abs(x).max()))
            z = (x - mu) / sigma
        r_max = self.max_run
        log_h = math.log(1.0 / self.expected_run)
        log_1h = math.log1p(-1.0 / self.expected_run)
        # Normal-gamma posterior per run length r (index r): kappa, alpha depend on r only.
        kappa0, alpha0, beta0, mu0 = 1.0, 1.0, 1.0, 0.0
        r = np.arange(r_max + 1)
        kappa = kappa0 + r
        alpha = alpha0 + r / 2.0
        log_norm = gammaln(alpha + 0.5) - gammaln(alpha)
        mean = np.full(r_max + 1, mu0)
        beta = np.full(r_max + 1, beta0)
        cum = np.concatenate([[0.0], np.cumsum(z)])
        cum2 = np.concatenate([[0.0], np.cumsum(z * z)])
        log_p = np.full(r_max + 1, -np.inf)
        log_p[0] = 0.0
        alarms: list[int] = []
        armed = True
        map_run = np.zeros(n, dtype=int)
        lag = self.lag
        log_thr = math.log(self.threshold)
        for t in range(n):
            v = z[t]
            m = min(t + 1, r_max)  # run lengths 0..m-1 are live before this sample
            if self.model_ == "bernoulli":
                log_pred = _bernoulli_log_pred(cum[t] - cum[t - r[:m]], r[:m], bool(v))
            else:  # Student-t predictive (df 2*alpha) of v under each live run length
                c = 2.0 * beta[:m] * (kappa[:m] + 1) / kappa[:m]
                log_pred = (
                    log_norm[:m] - 0.5 * np.log(np.pi * c) - (alpha[:m] + 0.5) * np.log1p((v - mean[:m]) ** 2 / c)
                )
            joint = log_p[:m] + log_pred
            cp = np.logaddexp.reduce(joint) + log_h
            grown = joint + log_1h
            new = np.empty(m + 1)
            new[0] = cp
            new[1:] = grown
            new -= np.logaddexp.reduce(new)
            if m + 1 > r_max:  # the longest run absorbs the one beyond the cap
                new[r_max - 1] = np.logaddexp(new[r_max - 1], new[r_max])
            k = min(m + 1, r_max)
            # Posterior of run length r = the last r samples (batch normal-gamma update from running sums), so
            # the capped run is a sliding window of r_max - 1 samples whose kappa, alpha and beta agree.
            rr = r[1:k]
            s1 = cum[t + 1] - cum[t + 1 - rr]
            s2 = cum2[t + 1] - cum2[t + 1 - rr]
            xbar = s1 / rr
            mean[0], beta[0] = mu0, beta0
            mean[1:k] = (kappa0 * mu0 + s1) / (kappa0 + rr)
            beta[1:k] = beta0 + 0.5 * (s2 - s1 * xbar) + kappa0 * rr * (xbar - mu0) ** 2 / (2.0 * (kappa0 + rr))
            log_p[:k] = new[:k]
            map_run[t] = int(np.argmax(log_p[:k]))
            recent = np.logaddexp.reduce(log_p[1 : min(lag + 1, k)]) if k > 1 else -np.inf
            if t >= self.warmup:
                if armed and recent > log_thr:
                    alarms.append(int(ends[t]))
                    armed = False
                elif not armed and recent <= log_thr:
                    armed = True
        self._changes = alarms
        self.run_length_ = map_run
        return self

    def predict(self) -> list[int]:
        """Indices at which a change was signalled."""
        return list(self._changes)


#: Prior weight of a Bernoulli run being constant (all of one value, either value alike); the rest is uniform on p.
_CONSTANT_RUN = 0.5


def _bernoulli_log_pred(ones: np.ndarray, r: np.ndarray, value: bool) -> np.ndarray:
    """Log predictive of the next 0/1 sample after runs of ``r`` samples with ``ones`` ones each: a prior half on a
    constant run (success 1 every episode, learning off throughout), half uniform on p.  So the first departure from
    a constant stretch is a change, as for a constant warm-up of the Gaussian model, and a mixed run is Beta(1, 1)."""
    from scipy.special import gammaln

    zeros = r - ones
    constant = math.log(_CONSTANT_RUN / 2)
    log_one = np.where(zeros == 0, constant, -np.inf)  # the run so far is all ones (or empty)
    log_zero = np.where(ones == 0, constant, -np.inf)
    log_uniform = math.log1p(-_CONSTANT_RUN) + gammaln(zeros + 1) + gammaln(ones + 1) - gammaln(r + 2)
    same = log_one if value else log_zero
    count = ones if value else zeros
    with np.errstate(divide="ignore"):
        top = np.logaddexp(same, log_uniform + np.log((count + 1) / (r + 2)))
    return top - np.logaddexp(np.logaddexp(log_one, log_zero), log_uniform)


# ---------------------------------------------------------------------------------------
# Discovery
# ---------------------------------------------------------------------------------------
def detector_names() -> list[str]:
    """Names of the registered detectors (entry-point group ``rltool.detectors``)."""
    from rltool import registry

    return list(registry.discover("detector"))


#: Parameters set by their own option, not by ``--detector-opt``.
_OWN_OPTIONS = {"penalty": "--penalty", "threshold": "--penalty", "n_changes": "--n-changes"}


def detector_params(name: str) -> dict[str, inspect.Parameter]:
    """The keyword parameters detector ``name`` takes (what ``--detector-opt KEY=VALUE`` may set, plus
    penalty/threshold and n_changes)."""
    from rltool import registry

    params = inspect.signature(registry.get("detector", name).load()).parameters
    return {k: p for k, p in params.items() if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)}


def _option_value(name: str, key: str, param: inspect.Parameter, text: Any) -> Any:
    """``text`` (a ``--detector-opt`` value) as the type of the parameter's default or annotation."""
    if not isinstance(text, str):
        return text
    default, note = param.default, str(param.annotation)
    kind = type(default) if default not in (None, inspect.Parameter.empty) else None
    if kind is None:
        kind = int if "int" in note else float if "float" in note else str
    if text.strip().lower() == "none" and (default is None or "None" in note):
        return None
    if kind is bool:
        if text.strip().lower() in ("true", "1", "yes", "false", "0", "no"):
            return text.strip().lower() in ("true", "1", "yes")
        raise UsageError(f"--detector-opt {key}={text}: {name}'s {key} is true or false")
    try:
        return kind(text) if kind is not int else int(text.strip())
    except ValueError:
        what = "a whole number" if kind is int else "a number" if kind is float else kind.__name__
        raise UsageError(f"--detector-opt {key}={text}: {name}'s {key} must be {what}") from None


def parse_detector_opts(items: list[str] | None) -> dict[str, str]:
    """``KEY=VALUE`` pairs of repeated ``--detector-opt``; a malformed one is a usage error."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--detector-opt '{item}': expected KEY=VALUE, e.g. min_size=10")
        out[key.strip()] = value.strip()
    return out


def option_error(
    exc: DetectorParamError, *, penalty: float | None = None, options: Mapping[str, Any] | None = None
) -> Exception:
    """``exc`` phrased for the option that set the parameter: ``--penalty 5 (bocpd's threshold) must be in (0, 1)``."""
    key, options = exc.key, options or {}
    if key in ("penalty", "threshold") and penalty is not None and key not in options:
        return UsageError(f"--penalty {penalty:g} ({exc.detector}'s {key}) must be {exc.rule}")
    if key == "n_changes":
        return UsageError(f"--n-changes {exc.value} must be {exc.rule}")
    if key in options:
        return UsageError(f"--detector-opt {key}={options[key]}: {exc.detector}'s {key} must be {exc.rule}")
    return exc


def detector_options(name: str, options: Mapping[str, Any] | None) -> dict[str, Any]:
    """``options`` (``--detector-opt`` KEY=VALUE text) checked against detector ``name``'s parameters and
    converted to their types; an unknown key is a usage error with the closest one."""
    params = detector_params(name)
    settable = [k for k in params if k not in _OWN_OPTIONS]
    out: dict[str, Any] = {}
    for key, text in (options or {}).items():
        if key in _OWN_OPTIONS and key in params:
            raise UsageError(f"--detector-opt {key}: set {name}'s {key} with {_OWN_OPTIONS[key]}")
        if key not in params:
            close = difflib.get_close_matches(key, settable, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise UsageError(f"--detector-opt {key}: {name} has no parameter '{key}'{hint} "
                             f"(valid: {', '.join(settable) or 'none'})")  # fmt: skip
        out[key] = _option_value(name, key, params[key], text)
    return out


def make_detector(
    name: str,
    *,
    penalty: float | None = None,
    n_changes: int | None = None,
    options: Mapping[str, Any] | None = None,
) -> Detector:
    """Instantiate detector ``name``; ``penalty`` is the alarm threshold for online detectors, ``options``
    any other keyword parameters (text from ``--detector-opt`` is converted to the parameter's type).

    Raises :class:`UsageError` for an unknown name (with a suggestion), an option the detector does not
    take (with the closest one), a value out of range (naming the option that set it), ``n_changes`` for a detector
    without that keyword (online or not, as its ``online`` attribute says) or both ``penalty`` and ``n_changes`` (a
    fixed count uses no penalty).
    """
    from rltool import registry

    cls = registry.get("detector", name).load()
    params = detector_params(name)
    kwargs: dict[str, Any] = {}
    if penalty is not None:
        key = "penalty" if "penalty" in params else "threshold" if "threshold" in params else None
        if key is None:
            raise UsageError(f"detector '{name}' takes no penalty or threshold")
        kwargs[key] = penalty
    if n_changes is not None:
        if "n_changes" not in params:  # say why from what the class declares, as the report labels it
            if getattr(cls, "online", False):
                raise UsageError(f"detector '{name}' is online and cannot be given a number of changes; "
                                 "use an offline one (pelt, binseg, kernel)")  # fmt: skip
            raise UsageError(f"detector '{name}' takes no number of changes (its class has no n_changes keyword "
                             "parameter); drop --n-changes, or use pelt, binseg or kernel")  # fmt: skip
        if penalty is not None:  # it would be silently ignored
            raise UsageError("give --penalty or --n-changes, not both: --n-changes fixes the number of changes, "
                             "so no penalty is used")  # fmt: skip
        kwargs["n_changes"] = n_changes
    kwargs.update(detector_options(name, options))
    try:
        detector = cls(**kwargs)
    except DetectorParamError as exc:
        raise option_error(exc, penalty=penalty, options=options or {}) from None
    if not (callable(getattr(detector, "fit", None)) and callable(getattr(detector, "predict", None))):
        raise PluginBroken(f"detector plugin '{name}' has no fit(signal) / predict() methods")
    return CheckedDetector(name, detector)


class CheckedDetector:
    """A detector behind checks: an exception inside its fit/predict, or a change index outside the signal, is
    one line naming the plugin (:class:`PluginBroken`) instead of a traceback from deep inside the analysis.

    Everything else (``online``, ``penalty_``, ``resolution_``, ``min_size``, ...) reads through to the detector.
    """

    def __init__(self, name: str, detector: Any) -> None:
        self._name, self._detector, self._n = name, detector, 0

    def __getattr__(self, key: str) -> Any:
        return getattr(self._detector, key)

    @property
    def label(self) -> str:
        """The detector's own label, else its class name."""
        return getattr(self._detector, "label", type(self._detector).__name__)

    def fit(self, signal: np.ndarray) -> CheckedDetector:
        """The detector's fit; its own parameter errors pass through as they are."""
        self._n = len(signal)
        try:
            self._detector.fit(signal)
        except UsageError:
            raise
        except Exception as exc:  # noqa: BLE001 - a plugin's bug, told as one line
            raise PluginBroken(f"detector '{self._name}' failed in fit: {type(exc).__name__}: {exc}") from None
        return self

    def predict(self) -> list[int]:
        """The detector's change indices, checked: whole numbers within the fitted signal, sorted."""
        try:
            found = list(self._detector.predict())
        except UsageError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise PluginBroken(f"detector '{self._name}' failed in predict: {type(exc).__name__}: {exc}") from None
        try:
            idx = [int(i) for i in found]
        except (TypeError, ValueError):
            raise PluginBroken(f"detector '{self._name}': predict() must return change indices (whole numbers), "
                               f"got {found[:5]!r}") from None  # fmt: skip
        bad = [raw for i, raw in zip(idx, found, strict=True) if i != raw or not 0 <= i < self._n]
        if bad:
            raise PluginBroken(f"detector '{self._name}': predict() returned {bad[0]!r}, not an index of the "
                               f"{self._n}-point signal (0-{self._n - 1}; {len(bad)} such)")  # fmt: skip
        return sorted(set(idx))
