"""Per-episode accumulators: TD-error statistics and sparse rule-firing counters."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class TDStats:
    """Summary of one episode's TD errors; std uses ddof=1 (None below two samples)."""

    n: int = 0
    mean: float | None = None
    std: float | None = None
    min: float | None = None
    max: float | None = None
    abs_mean: float | None = None

    @classmethod
    def of(cls, deltas: np.ndarray) -> TDStats:
        """Statistics of an array of TD errors."""
        d = np.asarray(deltas, dtype=np.float64).ravel()
        n = int(d.size)
        if n == 0:
            return cls()
        mean = float(d.sum()) / n
        dev = d - mean
        std = math.sqrt(float(dev.dot(dev)) / (n - 1)) if n > 1 else None
        return cls(
            n=n, mean=mean, std=std, min=float(d.min()), max=float(d.max()), abs_mean=float(np.abs(d).sum()) / n
        )


class TDAccumulator:
    """Collects an episode's TD errors in chunks (scalars or arrays) and summarises them once."""

    __slots__ = ("_chunks", "_scalars")

    def __init__(self) -> None:
        self._chunks: list[np.ndarray] = []
        self._scalars: list[float] = []

    def add(self, deltas: Iterable[float] | float | np.ndarray) -> None:
        """Append TD errors."""
        if isinstance(deltas, float | int | np.floating):
            self._scalars.append(float(deltas))
        else:
            self._chunks.append(np.asarray(deltas, dtype=np.float64).ravel())

    def array(self) -> np.ndarray:
        """All TD errors so far, in report order (chunks first when both kinds were used)."""
        parts = list(self._chunks)
        if self._scalars:
            parts.append(np.asarray(self._scalars, dtype=np.float64))
        return np.concatenate(parts) if parts else np.empty(0)

    def stats(self) -> TDStats:
        """Summary statistics."""
        return TDStats.of(self.array())


@dataclass
class RuleCounter:
    """Sparse per-rule counts of an episode: steps with strength > 0 and the strength sum."""

    fired: dict[str, list[float]] = field(default_factory=dict)

    def add_step(self, ids: Sequence[Any], strengths: Sequence[float]) -> None:
        """One step's firing strengths (zero strengths are ignored)."""
        fired = self.fired
        for rule, s in zip(ids, strengths, strict=True):
            s = float(s)
            if s > 0.0 and not math.isnan(s):
                slot = fired.get(str(rule))
                if slot is None:
                    fired[str(rule)] = [1, s]
                else:
                    slot[0] += 1
                    slot[1] += s

    def add_totals(self, ids: Sequence[Any], n_fired: Sequence[int], strength_sum: Sequence[float]) -> None:
        """Totals of a whole episode (or part of it)."""
        fired = self.fired
        for rule, n, s in zip(ids, n_fired, strength_sum, strict=True):
            if n <= 0:
                continue
            slot = fired.get(str(rule))
            if slot is None:
                fired[str(rule)] = [int(n), float(s)]
            else:
                slot[0] += int(n)
                slot[1] += float(s)

    def merge(self, other: RuleCounter) -> None:
        """Add another counter's totals."""
        for rule, (n, s) in other.fired.items():
            slot = self.fired.get(rule)
            if slot is None:
                self.fired[rule] = [n, s]
            else:
                slot[0] += n
                slot[1] += s

    def rows(self) -> list[tuple[str, int, float]]:
        """(rule, n_fired, strength_sum) sorted by rule."""
        return [(r, int(v[0]), float(v[1])) for r, v in sorted(self.fired.items())]
