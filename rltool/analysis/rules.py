"""Rule firings: which rules fire most, and which change their firing rate most around a change."""

from __future__ import annotations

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


def rule_shifts(
    rules: pd.DataFrame, episodes: np.ndarray, change: int, *, window: int = 100, n: int = 5
) -> list[dict[str, Any]]:
    """Rules whose firing steps per episode differ most in the ``window`` episodes before vs after ``change``.

    Rates divide by the number of episodes played in each window (``episodes``: the episode
    numbers of this agent and mode), so episodes in which a rule did not fire count as zero.
    """
    ep = np.asarray(episodes, dtype=int)
    n_before = int(((ep >= change - window) & (ep < change)).sum())
    n_after = int(((ep >= change) & (ep < change + window)).sum())
    if n_before == 0 or n_after == 0 or rules.empty:
        return []
    near = rules[(rules["episode"] >= change - window) & (rules["episode"] < change + window)]
    after = near["episode"] >= change
    before_rate = near[~after].groupby("rule")["n_fired"].sum() / n_before
    after_rate = near[after].groupby("rule")["n_fired"].sum() / n_after
    both = pd.concat([before_rate.rename("before"), after_rate.rename("after")], axis=1).fillna(0.0)
    both["delta"] = both["after"] - both["before"]
    both = both.reindex(both["delta"].abs().sort_values(ascending=False, kind="stable").index).head(n)
    return [
        {"rule": str(rule), "before": float(r.before), "after": float(r.after), "delta": float(r.delta)}
        for rule, r in both.iterrows()
    ]
