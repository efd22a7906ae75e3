"""Learning curves of unequal length aligned on one grid, and their area."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from rltool.errors import UsageError

#: Points of the common grid that learning curves are aligned on, in ``compare`` and in every figure.
N_POINTS = 200


@dataclass
class AlignedCurves:
    """Curves of several runs on one grid: ``values`` is (n_runs, n_points), row i is ``run_ids[i]``."""

    x: str
    grid: np.ndarray
    values: np.ndarray
    run_ids: list[int]
    smooth: int
    how: str

    def auc(self) -> np.ndarray:
        """Normalised area under each curve (n_runs,): trapezoid area over the grid divided by its width."""
        if len(self.grid) < 2:
            return self.values[:, 0] if self.values.size else np.zeros(0)
        width = self.grid[-1] - self.grid[0]
        return np.trapezoid(self.values, self.grid, axis=1) / width


def moving_average(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over ``window`` values (fewer at the start)."""
    y = np.asarray(y, dtype=float)
    if window <= 1:
        return y
    csum = np.concatenate([[0.0], np.cumsum(y)])
    idx = np.arange(1, len(y) + 1)
    lo = np.maximum(idx - window, 0)
    return (csum[idx] - csum[lo]) / (idx - lo)


def team_episodes(episodes: pd.DataFrame) -> pd.DataFrame:
    """One row per (run, mode, episode): return, length and success averaged over agents."""
    if episodes.empty or episodes["agent"].nunique() <= 1:
        return episodes
    agg = {"return": "mean", "length": "mean", "step": "max"}
    if "success" in episodes:
        agg["success"] = "mean"
    out = episodes
    if "success" in episodes:
        out = episodes.assign(success=episodes["success"].astype("Float64"))
    return out.groupby(["run_id", "mode", "episode"], as_index=False, sort=True).agg(agg)


def align_curves(
    episodes: pd.DataFrame,
    *,
    x: str = "episode",
    y: str = "return",
    n_points: int = N_POINTS,
    smooth: int | None = None,
) -> AlignedCurves:
    """Align per-run curves of ``y`` against ``x`` ('episode' or 'step') on their common range.

    Each run's values are first smoothed by a trailing moving average over ``smooth`` episodes
    (default: 1% of the shortest run, at least 1), then linearly interpolated at ``n_points``
    evenly spaced points between the largest first and the smallest last ``x`` of the runs, so
    no curve is extrapolated and runs stopped early shorten the grid for all.
    """
    if x not in ("episode", "step"):
        raise UsageError(f"curves align on 'episode' or 'step', not {x!r}")
    groups = [(int(rid), g) for rid, g in episodes.dropna(subset=[y]).groupby("run_id", sort=True)]
    if not groups:
        return AlignedCurves(x, np.zeros(0), np.zeros((0, 0)), [], 1, "no episodes")
    shortest = min(len(g) for _, g in groups)
    window = smooth if smooth is not None else max(1, shortest // 100)
    start = max(float(g[x].iloc[0]) for _, g in groups)
    stop = min(float(g[x].iloc[-1]) for _, g in groups)
    if stop < start:
        raise UsageError(f"the runs share no common range of '{x}'; align on the other axis")
    grid = np.linspace(start, stop, n_points) if stop > start else np.array([start])
    values = np.empty((len(groups), len(grid)))
    for i, (_, g) in enumerate(groups):
        values[i] = np.interp(grid, g[x].to_numpy(dtype=float), moving_average(g[y].to_numpy(float), window))
    runs = f"{len(groups)} run" + ("s" if len(groups) != 1 else "")
    how = (
        f"{runs} aligned on {len(grid)} points of '{x}' from {start:g} to {stop:g} (common range), "
        f"trailing mean over {window} episode{'s' if window != 1 else ''}, linear interpolation"
    )
    return AlignedCurves(x, grid, values, [rid for rid, _ in groups], window, how)
