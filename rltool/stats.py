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
        """Append TD errors; anything but a number or an array-like of numbers is a TypeError saying what it got
        (numpy would turn ``None`` into NaN silently)."""
        if isinstance(deltas, float | int | np.floating):
            self._scalars.append(float(deltas))
            return
        try:
            arr = np.asarray(deltas)
        except (TypeError, ValueError):  # ragged nested lists
            raise TypeError(f"TD errors must be a number or an array of numbers, got {typed_repr(deltas)}") from None
        if arr.dtype.kind not in "biuf":
            raise TypeError(f"TD errors must be a number or an array of numbers, got {typed_repr(deltas)}")
        self._chunks.append(arr.astype(np.float64, copy=False).ravel())

    def __len__(self) -> int:
        """How many TD errors were added."""
        return len(self._scalars) + sum(c.size for c in self._chunks)

    def array(self) -> np.ndarray:
        """All TD errors so far, in report order (chunks first when both kinds were used)."""
        parts = list(self._chunks)
        if self._scalars:
            parts.append(np.asarray(self._scalars, dtype=np.float64))
        return np.concatenate(parts) if parts else np.empty(0)

    def stats(self) -> TDStats:
        """Summary statistics."""
        return TDStats.of(self.array())


class StrengthError(ValueError):
    """A rule's firing strength that is not a finite number ≥ 0 (0: the rule did not fire)."""

    def __init__(self, rule: Any, value: Any) -> None:
        self.rule, self.value = rule, value
        what = f"{value!r}" if isinstance(value, float | int) else typed_repr(value)
        super().__init__(f"rule {str(rule)!r} has strength {what}: a strength must be a finite number ≥ 0 "
                         "(0: not fired)")  # fmt: skip


class LengthError(ValueError):
    """Parallel sequences (rule ids and their strengths or totals) of different lengths."""


def typed_repr(value: Any) -> str:
    """``type repr`` of a bad value (the repr cut to 60 characters), for one-line messages."""
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= 60 else text[:57] + '...'}"


def _lengths(names: Sequence[str], seqs: Sequence[Any]) -> str:
    """``1 ids and 2 strengths`` for sequences that do not match (len() of those that have one)."""
    parts = [f"{len(s) if hasattr(s, '__len__') else '?'} {n}" for n, s in zip(names, seqs, strict=True)]
    return ", ".join(parts[:-1]) + " and " + parts[-1]


@dataclass
class RuleCounter:
    """Sparse per-rule counts of an episode: steps with strength > 0 and the strength sum."""

    fired: dict[str, list[float]] = field(default_factory=dict)

    def add_step(self, ids: Sequence[Any], strengths: Sequence[float]) -> None:
        """One step's firing strengths (zero strengths are ignored). A strength that is negative, NaN, infinite or no
        number is a :class:`StrengthError`; ids and strengths of different lengths are a :class:`LengthError`."""
        fired = self.fired
        try:
            for rule, s in zip(ids, strengths, strict=True):
                try:
                    s = float(s)
                except (TypeError, ValueError):
                    raise StrengthError(rule, s) from None
                if s > 0.0:
                    if s == math.inf:
                        raise StrengthError(rule, s)
                    key = str(rule)
                    slot = fired.get(key)
                    if slot is None:
                        fired[key] = [1, s]
                    else:
                        slot[0] += 1
                        slot[1] += s
                elif s != 0.0:  # negative or NaN (NaN > 0 is False as well)
                    raise StrengthError(rule, s)
        except StrengthError:
            raise
        except ValueError:  # zip(strict=True): one sequence ran out first
            raise LengthError(_lengths(("ids", "strengths"), (ids, strengths))) from None

    def add_totals(self, ids: Sequence[Any], n_fired: Sequence[int], strength_sum: Sequence[float]) -> None:
        """Totals of a whole episode (or part of it); sequences of different lengths are a :class:`LengthError`."""
        fired = self.fired
        try:
            rows = list(zip(ids, n_fired, strength_sum, strict=True))
        except ValueError:
            raise LengthError(_lengths(("ids", "n_fired", "strength_sum"), (ids, n_fired, strength_sum))) from None
        for rule, n, s in rows:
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
