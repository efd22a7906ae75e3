"""PNG figures with matplotlib's Agg backend: learning curves, rule-firing heatmap, performance profile.

Each function takes arrays already computed by the analysis layer and writes one file.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rltool.errors import UsageError


@dataclass
class CurveGroup:
    """Curves of one group (algorithm or config) on a common grid: ``values`` is (n_runs, n_points)."""

    label: str
    grid: np.ndarray
    values: np.ndarray
    #: Optional second panel, e.g. the per-episode TD spread the detector read (same grid).
    series: np.ndarray | None = None
    #: x positions where a detector signalled a change.
    detected: list[float] = field(default_factory=list)


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def group_colors(labels: Sequence[str]) -> dict[str, str]:
    """One colour per group, the same in every figure: the sorted group names take the colour cycle in turn."""
    colors = _pyplot().rcParams["axes.prop_cycle"].by_key()["color"]
    return {label: colors[i % len(colors)] for i, label in enumerate(sorted(set(labels)))}


#: The figure formats a plot is written in, by the file's suffix (PDF and SVG are vector: for papers).
FIGURE_SUFFIXES = (".png", ".pdf", ".svg")


def _save(fig: Any, path: str | Path) -> Path:
    target = Path(path)
    if target.suffix.lower() not in FIGURE_SUFFIXES:
        raise UsageError(f"cannot tell the figure format of '{target.name}': give a file ending in "
                         f"{', '.join(FIGURE_SUFFIXES[:-1])} or {FIGURE_SUFFIXES[-1]}")  # fmt: skip
    if not target.parent.exists():
        raise UsageError(f"cannot write {target}: folder {target.parent} does not exist")
    from rltool.analysis.tables import replace_atomically

    try:
        replace_atomically(target, lambda tmp: fig.savefig(tmp, dpi=120, bbox_inches="tight",
                                                           format=target.suffix[1:].lower()))  # fmt: skip
    finally:
        _pyplot().close(fig)
    return target


def _spans(x: np.ndarray, on: np.ndarray, start: np.ndarray | None = None) -> list[tuple[float, float]]:
    """Contiguous stretches of ``x`` where ``on`` holds, as (start, end) pairs: from half a unit before the first
    point to half a unit after the last (episodes), or from ``start`` of the first to the last point (steps: an
    episode's points are its last step, ``start`` where it began)."""
    on = np.asarray(on, dtype=bool)
    if not on.any():
        return []
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(int), 0]))
    if start is not None:
        return [(float(start[a]), float(x[b - 1])) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    return [(float(x[a]) - 0.5, float(x[b - 1]) + 0.5) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def value_label(groups: Sequence[CurveGroup], ylabel: str = "return", smooth: int = 1) -> str:
    """The y label of :func:`learning_curves`, saying what is drawn: the mean ± SD band over a group's runs, or, for
    one run per group, the curve itself (its trailing mean over ``smooth`` episodes when smoothed)."""
    sizes = {len(g.values) for g in groups}
    if sizes and min(sizes) > 1:
        return f"{ylabel} (mean ± SD over runs)"
    if sizes and max(sizes) > 1:
        return f"{ylabel} (mean, ± SD band where n > 1)"
    return f"{ylabel} (trailing mean over {smooth} episodes)" if smooth > 1 else ylabel


def _two_lines(label: str, width: int = 28) -> str:
    """A long axis label with its parenthetical on a second line, so that it fits beside a short panel."""
    head, sep, rest = label.partition(" (")
    return f"{head}\n({rest}" if sep and len(label) > width else label


def learning_curves(
    groups: Sequence[CurveGroup],
    path: str | Path,
    *,
    xlabel: str = "episode",
    ylabel: str = "return",
    smooth: int = 1,
    series_label: str = "td_std",
    true_changes: Sequence[float] = (),
    learning: tuple[np.ndarray, ...] | None = None,
    agent: str | None = None,
    title: str = "",
    note: str = "",
) -> Path:
    """Mean over runs with a ±1 SD band per group (a group of one run: its curve, smoothed over ``smooth``
    episodes, as the y label says); true changes as dashed lines, detections as markers.

    ``learning`` is (x, on) of one run's learning switch, or (x, on, start) with each point's start on a step axis,
    drawn as shaded stretches; ``agent`` names, in the legend, the agent whose series the detections and the
    learning shading are of; ``note`` (e.g. how the curves were aligned) is printed small under the axes.
    """
    of = f" ({agent})" if agent else ""
    plt = _pyplot()
    two = any(g.series is not None for g in groups)
    fig, axes = plt.subplots(
        2 if two else 1, 1, figsize=(10, 6.5 if two else 4.2), sharex=True, squeeze=False
    )
    axes = axes[:, 0]
    colors = group_colors([g.label for g in groups])
    for g in groups:
        color = colors[g.label]
        mean = g.values.mean(axis=0)
        n = len(g.values)
        label = f"{g.label} (n={n})"
        axes[0].plot(g.grid, mean, color=color, lw=1.6, label=label, marker="o" if len(g.grid) < 3 else None)
        if n > 1:
            sd = g.values.std(axis=0, ddof=1)
            axes[0].fill_between(g.grid, mean - sd, mean + sd, color=color, alpha=0.2, lw=0)
        if g.detected:
            y = np.interp(g.detected, g.grid, mean)
            axes[0].scatter(
                g.detected,
                y,
                marker="v",
                s=70,
                color=color,
                edgecolor="black",
                zorder=5,
                label=f"{g.label}: detected change{of}",
            )
        if two and g.series is not None:
            axes[1].plot(g.grid, g.series, color=color, lw=0.9, label=g.label)
            if g.detected:
                axes[1].scatter(
                    g.detected,
                    np.interp(g.detected, g.grid, g.series),
                    marker="v",
                    s=70,
                    color=color,
                    edgecolor="black",
                    zorder=5,
                )
    for ax in axes:
        for k, c in enumerate(true_changes):
            ax.axvline(c, color="black", ls="--", lw=1.0, alpha=0.8, label="true change" if k == 0 else None)
        if learning is not None:
            for k, (a, b) in enumerate(_spans(*learning)):
                ax.axvspan(a, b, color="tab:green", alpha=0.18, lw=0, label=f"learning on{of}" if k == 0 else None)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(_two_lines(value_label(groups, ylabel, smooth)))
    if two:
        axes[1].set_ylabel(_two_lines(series_label))
    axes[-1].set_xlabel(xlabel)
    from matplotlib.ticker import MaxNLocator

    # episodes and steps are whole numbers
    axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True, steps=[1, 2, 5, 10]))
    axes[0].legend(loc="best", fontsize=8, framealpha=0.85)
    if title:
        axes[0].set_title(title)
    if note:
        fig.text(0.01, -0.01, note, fontsize=7, color="0.35", ha="left", va="top")
    return _save(fig, path)


def rule_heatmap(
    rules: Mapping[str, np.ndarray],
    bins: np.ndarray,
    path: str | Path,
    *,
    true_changes: Sequence[float] = (),
    title: str = "",
) -> Path:
    """Heatmap of firing steps per episode: one row per rule, one column per episode bin.

    ``rules`` maps a rule to its (n_bins,) rates; ``bins`` holds the n_bins + 1 episode edges.
    """
    if not rules:
        raise UsageError("no rule firings stored for this run; only fuzzy or rule-reporting runs have them")
    plt = _pyplot()
    names = list(rules)
    matrix = np.vstack([rules[r] for r in names])
    fig, ax = plt.subplots(figsize=(10, max(2.5, 0.22 * len(names) + 1.2)))
    mesh = ax.pcolormesh(bins, np.arange(len(names) + 1), matrix, cmap="viridis", shading="flat")
    ax.set_yticks(np.arange(len(names)) + 0.5, labels=names, fontsize=7)
    ax.set_ylabel("rule")
    ax.set_xlabel("episode")
    for c in true_changes:
        ax.axvline(c, color="white", ls="--", lw=1.2)
    fig.colorbar(mesh, ax=ax, label="firing steps per episode")
    if title:
        ax.set_title(title)
    return _save(fig, path)


def performance_profile(
    profiles: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    thresholds: np.ndarray,
    path: str | Path,
    *,
    xlabel: str = "score (mean return per seed)",
    title: str = "",
    groups: Mapping[str, str] | None = None,
    dashed: Sequence[str] = (),
) -> Path:
    """Fraction of runs scoring above each threshold per group, with its bootstrap 95% band.

    ``groups`` maps a label to its group, whose colour (:func:`group_colors`) it takes (default: the label
    itself); labels in ``dashed`` are drawn dashed (e.g. the stochastic mode beside the deterministic one)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    group_of = dict(groups or {})
    colors = group_colors([group_of.get(label, label) for label in profiles])
    for label, (frac, lo, hi) in profiles.items():
        color = colors[group_of.get(label, label)]
        ls = "--" if label in dashed else "-"
        ax.step(thresholds, frac, where="post", lw=1.8, label=label, color=color, ls=ls)
        ax.fill_between(thresholds, lo, hi, step="post", color=color, alpha=0.2, lw=0)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of runs with score > τ")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return _save(fig, path)
