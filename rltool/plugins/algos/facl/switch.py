"""The learning switch: when should the low-level FACL learn? A higher-level FACL, and a threshold baseline.

The switch's step is one episode. Its state is the (TD mean, TD std) of the episode just played; its output
plus exploration noise decides the next episode (positive → learning on); its reward is that of the next
episode's TD, R = exp(−μ²/a²) + exp(−σ²/d²) (Eq. 18), less a cost c when that episode learned (a deviation,
0 by default: see docs/FUZZY.md). The threshold baseline turns learning on when the last
episode's TD std or |TD mean| exceeds a threshold (the approach the paper reports as failing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rltool.plugins.algos.facl.fis import FIS, weighted_sum


def td_stats(td: np.ndarray) -> tuple[float, float]:
    """(mean, std with ddof=1) of one episode's TD errors; std is 0 for a one-step episode (Eqs. 19-20)."""
    n = len(td)
    if n == 0:
        return 0.0, 0.0
    mean = float(np.mean(td))
    std = float(np.std(td, ddof=1)) if n > 1 else 0.0
    return mean, std


@dataclass(frozen=True)
class SwitchConfig:
    """Shape and rates of the higher-level FACL."""

    mfs: int
    mean_range: tuple[float, float]
    std_range: tuple[float, float]
    a: float
    d: float
    gamma: float
    alpha: float
    beta: float
    sigma: float
    cost: float = 0.0


class LearningSwitch:
    """Higher-level FACL over (TD mean, TD std); output in [−1, 1], positive → learning on next episode."""

    def __init__(
        self, config: SwitchConfig, actor: np.ndarray | None = None, critic: np.ndarray | None = None
    ):
        self.config = config
        c = config
        self.fis = FIS([c.mean_range[0], c.std_range[0]], [c.mean_range[1], c.std_range[1]], [c.mfs, c.mfs])
        self.actor = np.zeros(self.fis.n_rules) if actor is None else np.array(actor, dtype=np.float64)
        self.critic = np.zeros(self.fis.n_rules) if critic is None else np.array(critic, dtype=np.float64)
        self._last: tuple[np.ndarray, np.ndarray, float, float, float] | None = None

    def reward(self, stats: tuple[float, float]) -> float:
        """R = exp(−μ²/a²) + exp(−σ²/d²) of an episode's TD statistics (Eq. 18)."""
        mean, std = stats
        return math.exp(-(mean * mean) / (self.config.a**2)) + math.exp(-(std * std) / (self.config.d**2))

    def observe(self, stats: tuple[float, float], *, train: bool) -> float:
        """Take the TD stats of the episode just played: reward the decision that led to it; return R.

        R is Eq. 18 less ``cost`` when the decision turned learning on (o' > 0). Updates (when ``train``)
        ζ += α Δ φ, ω += β Δ φ (o' − o), Δ = R + γ V(s') − V(s).
        Returns NaN when no decision preceded this episode (the very first one).
        """
        if self._last is None:
            return float("nan")
        idx, phi, greedy, played, value = self._last
        r = self.reward(stats) - (self.config.cost if played > 0.0 else 0.0)
        if train:
            c = self.config
            next_value = self.fis.output(self.critic, stats)
            delta = r + c.gamma * next_value - value
            explore = played - greedy
            for j in range(len(idx)):
                rule = idx[j]
                self.critic[rule] += c.alpha * delta * phi[j]
                self.actor[rule] = min(max(self.actor[rule] + c.beta * delta * phi[j] * explore, -1.0), 1.0)
        return r

    def decide(self, stats: tuple[float, float], z: float, *, train: bool) -> float:
        """The output for the next episode from the last one's TD stats; noise ``σ z`` only when training."""
        idx, phi = self.fis.fire(stats)
        greedy = weighted_sum(self.actor, idx, phi)
        value = weighted_sum(self.critic, idx, phi)
        played = min(max(greedy + self.config.sigma * z if train else greedy, -1.0), 1.0)
        self._last = (idx, phi, greedy, played, value)
        return played


class ThresholdSwitch:
    """Learning on for the next episode when the last one's TD std or |TD mean| exceeds its threshold."""

    def __init__(self, mean_threshold: float, std_threshold: float) -> None:
        self.mean_threshold = mean_threshold
        self.std_threshold = std_threshold

    def decide(self, stats: tuple[float, float]) -> float:
        """A positive margin (learning on) or a non-positive one (off): the larger exceedance ratio − 1."""
        mean, std = stats
        return max(abs(mean) / self.mean_threshold, std / self.std_threshold) - 1.0
