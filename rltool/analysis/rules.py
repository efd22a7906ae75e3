"""Rule firings: which rules fire most, and which change their firing rate most around a change."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd


def top_rules(rules: pd.DataFrame, *, n: int = 10) -> list[dict[str, Any]]:
    """The ``n`` rules with the most firing steps: rule, n_fired, strength_sum, episodes fired in."""
    if rules.empty:
        return []
    g = rules.groupby("rule", sort=False).agg(
        n_fired=("n_fired", "sum"), strength_sum=("strength_sum", "sum"), episodes=("episode", "nunique")
    )
    g = g.sort_values(["n_fired", "strength_sum"], ascending=False, kind="stable").head(n)
    return [
        {
            "rule": str(rule),
            "n_fired": int(r.n_fired),
            "strength_sum": float(r.strength_sum),
            "episodes": int(r.episodes),
        }
        for rule, r in g.iterrows()
    ]


def shift_windows(
    episodes: np.ndarray, change: int, changes: Sequence[int] = (), *, window: int = 100
) -> dict[str, Any]:
    """The episodes played before and after ``change`` that :func:`rule_shifts` compares: at most ``window`` on
    each side, cut at the neighbouring ``changes`` so that neither side mixes in another change's dynamics.

    Returns ``before`` and ``after`` as ``[first, last]`` episode numbers (None when empty) and their counts.
    """
    ep = np.asarray(episodes, dtype=int)
    others = sorted(int(c) for c in changes if int(c) != change)
    lo = max([change - window] + [c for c in others if c < change])
    hi = min([change + window] + [c for c in others if c > change])
    out: dict[str, Any] = {}
    for side, mask in (("before", (ep >= lo) & (ep < change)), ("after", (ep >= change) & (ep < hi))):
        used = ep[mask]
        out[side] = [int(used.min()), int(used.max())] if len(used) else None
        out[f"n_{side}"] = int(len(used))
    return out


def rule_shifts(
    rules: pd.DataFrame,
    episodes: np.ndarray,
    change: int,
    *,
    window: int = 100,
    n: int = 5,
    changes: Sequence[int] = (),
) -> list[dict[str, Any]]:
    """Rules whose firing steps per episode differ most in the episodes before vs after ``change`` (the
    :func:`shift_windows`: up to ``window`` each side, cut at the other true ``changes``).

    Rates divide by the number of episodes played in each window (``episodes``: the episode
    numbers of this agent and mode), so episodes in which a rule did not fire count as zero.
    """
    win = shift_windows(episodes, change, changes, window=window)
    if win["before"] is None or win["after"] is None or rules.empty:
        return []
    (b0, b1), (a0, a1) = win["before"], win["after"]
    before = rules[(rules["episode"] >= b0) & (rules["episode"] <= b1)]
    after = rules[(rules["episode"] >= a0) & (rules["episode"] <= a1)]
    before_rate = before.groupby("rule")["n_fired"].sum() / win["n_before"]
    after_rate = after.groupby("rule")["n_fired"].sum() / win["n_after"]
    both = pd.concat([before_rate.rename("before"), after_rate.rename("after")], axis=1).fillna(0.0)
    both["delta"] = both["after"] - both["before"]
    both = both.reindex(both["delta"].abs().sort_values(ascending=False, kind="stable").index).head(n)
    return [
        {"rule": str(rule), "before": float(r.before), "after": float(r.after), "delta": float(r.delta)}
        for rule, r in both.iterrows()
    ]
