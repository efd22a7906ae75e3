"""Zero-order Takagi-Sugeno fuzzy inference: triangular MFs on uniform grid partitions, evaluated sparsely.

With n MFs over [lo, hi] the half-width is w = (hi − lo)/(n + 1) and centre_k = lo + w (k + 1), so the outer
feet sit on lo and hi. Inputs are clamped to [centre_0, centre_{n−1}] (the outer MFs act as shoulders). Rules
are the product of one MF per input (product t-norm), numbered from 1 with the first input most significant:
rule = 1 + Σ_i k_i Π_{j>i} n_j. At any input at most 2^d rules have non-zero strength; only those are used.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


class FIS:
    """The antecedent part shared by an actor and a critic: partitions, rule numbering, firing strengths."""

    def __init__(self, lows: Sequence[float], highs: Sequence[float], counts: Sequence[int]) -> None:
        if not (len(lows) == len(highs) == len(counts)) or not counts:
            raise ValueError("lows, highs and counts need one entry per input")
        if any(n < 2 for n in counts) or any(h <= lo for lo, h in zip(lows, highs, strict=True)):
            raise ValueError("each input needs at least 2 MFs and hi > lo")
        self.lows = np.asarray(lows, dtype=np.float64)
        self.highs = np.asarray(highs, dtype=np.float64)
        self.counts = np.asarray(counts, dtype=np.int64)
        self.widths = (self.highs - self.lows) / (self.counts + 1)
        self.first_centres = self.lows + self.widths
        self.last_centres = self.lows + self.widths * self.counts
        strides = np.ones(len(counts), dtype=np.int64)
        for i in range(len(counts) - 2, -1, -1):
            strides[i] = strides[i + 1] * self.counts[i + 1]
        self.strides = strides
        self.n_inputs = len(counts)
        self.n_rules = int(np.prod(self.counts))
        self.n_corners = 2**self.n_inputs

    # -- structure -------------------------------------------------------------------------------------------
    def rule_number(self, mf_indices: Sequence[int]) -> int:
        """The 1-based rule number of one MF index (0-based) per input."""
        return 1 + int(sum(int(k) * int(s) for k, s in zip(mf_indices, self.strides, strict=True)))

    def mf_indices(self, rule: int) -> list[int]:
        """The 0-based MF index per input of 1-based ``rule``."""
        rest = rule - 1
        out = []
        for s in self.strides:
            out.append(int(rest // s))
            rest %= int(s)
        return out

    def rule_mfs(self, rule: int) -> list[tuple[float, float, float]]:
        """(left foot, centre, right foot) of each input's MF in 1-based ``rule``, rounded to 12 decimals for
        tables: the grid arithmetic leaves feet like -4.4e-16 where the partition puts 0 (inference is unrounded)."""
        out = []
        for i, k in enumerate(self.mf_indices(rule)):
            centre = float(self.first_centres[i] + self.widths[i] * k)
            width = float(self.widths[i])
            out.append((_tidy(centre - width), _tidy(centre), _tidy(centre + width)))
        return out

    # -- inference -------------------------------------------------------------------------------------------
    def fire(self, x: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """Sparse firing: 0-based indices of the rules with non-zero strength and their normalised strengths.

        The order (increasing rule number) and arithmetic are those of the compiled kernel, term for term.
        """
        base = 0
        low_mu = [0.0] * self.n_inputs
        for i in range(self.n_inputs):
            k, t = locate(float(x[i]), self.first_centres[i], self.widths[i], int(self.counts[i]))
            base += k * int(self.strides[i])
            low_mu[i] = t
        idx = []
        raw = []
        total = 0.0
        for corner in range(self.n_corners):
            rule = base
            strength = 1.0
            for i in range(self.n_inputs):
                if (corner >> (self.n_inputs - 1 - i)) & 1:
                    rule += int(self.strides[i])
                    strength *= low_mu[i]
                else:
                    strength *= 1.0 - low_mu[i]
            idx.append(rule)
            raw.append(strength)
            total += strength
        keep = [j for j in range(self.n_corners) if raw[j] > 0.0]
        return (
            np.array([idx[j] for j in keep], dtype=np.int64),
            np.array([raw[j] / total for j in keep], dtype=np.float64),
        )

    def fire_dense(self, x: Sequence[float]) -> np.ndarray:
        """Normalised strengths of all n^d rules (Eq. 10), computed the slow way: for tests and small FIS."""
        strengths = np.ones(1)
        for i in range(self.n_inputs):
            xi = min(max(float(x[i]), self.first_centres[i]), self.last_centres[i])
            centres = self.first_centres[i] + self.widths[i] * np.arange(self.counts[i])
            mu = np.maximum(0.0, 1.0 - np.abs(xi - centres) / self.widths[i])
            strengths = np.outer(strengths, mu).ravel()
        return strengths / strengths.sum()

    def output(self, consequents: np.ndarray, x: Sequence[float]) -> float:
        """Σ φ_l c_l over the fired rules (sequential sum, as in the kernel)."""
        idx, phi = self.fire(x)
        return weighted_sum(consequents, idx, phi)


def _tidy(x: float) -> float:
    """``x`` rounded to 12 decimals, with no negative zero."""
    return round(x, 12) + 0.0


def locate(x: float, first_centre: float, width: float, count: int) -> tuple[int, float]:
    """Lower MF index k of the clamped input and the strength t of MF k+1 (MF k has 1 − t)."""
    if x != x:
        raise ValueError("an observation is NaN; the game's dynamics overflowed")
    last = first_centre + width * (count - 1)
    xc = min(max(x, first_centre), last)
    pos = (xc - first_centre) / width
    k = min(int(math.floor(pos)), count - 2)
    return k, pos - k


def weighted_sum(values: np.ndarray, idx: np.ndarray, phi: np.ndarray) -> float:
    """Σ_j φ_j values[idx_j], summed left to right so that every engine rounds alike."""
    total = 0.0
    for j in range(len(idx)):
        total += phi[j] * values[idx[j]]
    return float(total)
