"""``rltool analyze`` as data: one run's report per agent and mode, built from read-API DataFrames."""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from rltool.analysis.changepoints import DetectorParamError, bin_signal, make_detector, option_error
from rltool.analysis.rules import rule_shifts, shift_windows, top_rules
from rltool.analysis.scoring import adaptation, rolling_rate, score_changes
from rltool.analysis.sparkline import sparkline
from rltool.errors import UsageError

#: Per-episode columns a detector can read.
SERIES = (
    "td_std",
    "td_mean",
    "td_abs_mean",
    "td_min",
    "td_max",
    "td_n",
    "return",
    "length",
    "success",
    "learning",
    "wall_s",
)
MODE_ORDER = {"train": 0, "deterministic": 1, "stochastic": 2}


def parse_series(series: str) -> list[str]:
    """Column names from ``a,b``; an unknown one is a usage error with the closest name."""
    names = [s.strip() for s in series.split(",") if s.strip()]
    if not names:
        raise UsageError("--series needs at least one column, e.g. td_std or td_mean,td_std")
    for name in names:
        if name not in SERIES:
            close = difflib.get_close_matches(name, SERIES, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise UsageError(f"unknown series '{name}'{hint} (valid: {', '.join(SERIES)})")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:  # a repeated column would weigh twice in a joint segmentation (and raise its default penalty)
        raise UsageError(f"--series names {', '.join(twice)} twice; give each column once")
    return names


def _trend(values: np.ndarray, *, lo: float | None = None, hi: float | None = None) -> dict[str, Any]:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return {"spark": "", "first": None, "last": None}
    k = max(1, len(finite) // 10)
    return {
        "spark": sparkline(values, 40, lo=lo, hi=hi),
        "first": float(finite[:k].mean()),
        "last": float(finite[-k:].mean()),
    }


#: Fewest episodes played from a true change on (its own included) for it to count as a change the run saw, when
#: the detector has no minimum segment (the online ones): the offline detectors' default ``min_size``. A change
#: closer to the run's end cannot be located (an offline segment needs ``min_size`` episodes after it) or hardly
#: signalled, so it is neither scored nor drawn, with a note.
MIN_EPISODES_AFTER = 5


def min_episodes_after(detector: Any = None, n: int = 0) -> tuple[int, str]:
    """Episodes a change needs from it to the end of a series of ``n`` to be detectable, and what sets that: the
    ``detector``'s minimum segment in episodes (``min_size``, times its bin width once ``n`` is binned) where it
    has one, else :data:`MIN_EPISODES_AFTER`."""
    min_size = getattr(detector, "min_size", None)
    if getattr(detector, "online", False) or not isinstance(min_size, int):
        return MIN_EPISODES_AFTER, "episodes a change needs to be detectable"
    starts = bin_signal(np.zeros((max(n, 1), 1)), getattr(detector, "max_points", None))[1]
    res = int(starts[1] - starts[0]) if len(starts) > 1 else 1
    name = getattr(detector, "label", type(detector).__name__)
    return max(2, math.ceil(min_size / res)) * res, f"episodes of {name}'s minimum segment"  # as _Offline.fit bins


def change_episodes(
    events: pd.DataFrame, *, mode: str, agent: str | None = None, episodes: np.ndarray | None = None
) -> list[int]:
    """Episodes where the env's dynamics changed, for this mode and agent (None: any; agent-less events apply
    to all), before :func:`true_changes` leaves out those too close to the end.

    The dynamics in force from the first episode (1, or the first of ``episodes``, the episode numbers played)
    are no change; with ``episodes``, a change after the last one played is left out too (nothing saw it).
    """
    if events.empty:
        return []
    ev = events[(events["kind"] == "change") & (events["mode"] == mode)]
    if agent is not None:
        ev = ev[ev["agent"].isna() | (ev["agent"] == agent)]
    played = None if episodes is None else np.asarray(episodes, dtype=int)
    first = 1 if played is None or not len(played) else int(played.min())
    last = None if played is None or not len(played) else int(played.max())
    return sorted({int(e) for e in ev["episode"] if int(e) > first and (last is None or int(e) <= last)})


def too_late(changes: list[int], episodes: np.ndarray | None, detector: Any = None) -> list[int]:
    """The ``changes`` with fewer than :func:`min_episodes_after` of the played ``episodes`` from them on: too
    close to the end for any detection, so not scored (the one rule for analyze, export changes and plot)."""
    if episodes is None or not len(changes):
        return []
    played = np.unique(np.asarray(episodes, dtype=int))  # several runs' episodes (a figure) count once
    need = min_episodes_after(detector, len(played))[0]
    return [c for c in changes if len(played) - int(np.searchsorted(played, c)) < need]


def true_changes(
    events: pd.DataFrame,
    *,
    mode: str,
    agent: str | None = None,
    episodes: np.ndarray | None = None,
    detector: Any = None,
    notes: list[str] | None = None,
) -> list[int]:
    """The env's changes (:func:`change_episodes`) that analyze scores and tables, export's changes table and
    plot's truth lines use: with ``episodes``, those :func:`too_late` for the ``detector`` are left out, and
    ``notes`` (appended to) says which and why."""
    changes = change_episodes(events, mode=mode, agent=agent, episodes=episodes)
    late = too_late(changes, episodes, detector)
    if late and notes is not None:
        notes.append(late_note(late, episodes, detector))
    return [c for c in changes if c not in late]


def late_note(late: list[int], episodes: Any, detector: Any = None) -> str:
    """Which true changes :func:`too_late` left out, with the episodes played from each and the threshold."""
    played = np.unique(np.asarray(episodes, dtype=int))
    need, what = min_episodes_after(detector, len(played))
    counts = [int((played >= c).sum()) for c in late]
    s, them = ("", "it") if len(late) == 1 else ("s", "them")
    return (
        f"true change{s} at episode{s} {', '.join(map(str, late))} left out: {' and '.join(map(str, counts))} "
        f"episode{'' if counts == [1] else 's'} played from {them} to the last ({played.max()}), fewer than the "
        f"{need} {what}, so no detection could place {them}"
    )


def section(
    episodes: pd.DataFrame,
    events: pd.DataFrame,
    rules: pd.DataFrame,
    *,
    series: list[str],
    detector: str,
    penalty: float | None,
    n_changes: int | None,
    tolerance: int,
    window: int = 100,
    detector_opts: Mapping[str, Any] | None = None,
    fallback: bool = False,
) -> dict[str, Any]:
    """The report of one (agent, mode): counts, trends, detected vs true changes, switch, rules.  With ``fallback``
    (no series asked for), a default td_std that no episode records (one-step episodes have one TD error) gives way
    to td_mean, with a note."""
    agent, mode = str(episodes["agent"].iloc[0]), str(episodes["mode"].iloc[0])
    ep = episodes["episode"].to_numpy(dtype=int)
    success = episodes["success"]
    has_success = bool(success.notna().any())
    learning = episodes["learning"]
    has_learning = bool(learning.notna().any())
    trends = {
        "return": _trend(episodes["return"].to_numpy(dtype=float)),
        "td_mean": _trend(episodes["td_mean"].to_numpy(dtype=float, na_value=np.nan)),
        "td_std": _trend(episodes["td_std"].to_numpy(dtype=float, na_value=np.nan)),
    }
    if has_success:
        rate = rolling_rate(success.fillna(False).to_numpy(dtype=bool), window)
        # A section shorter than the window never fills it: its rate is over all its episodes so far.
        trends["success"] = {**_trend(rate, lo=0.0, hi=1.0), "window": min(window, int(len(ep)))}
    out: dict[str, Any] = {
        "agent": agent,
        "mode": mode,
        "n_episodes": int(len(ep)),
        "episodes": [int(ep[0]), int(ep[-1])],
        "trends": trends,
    }
    # ---- change points --------------------------------------------------------------
    notes: list[str] = []
    if fallback and series == ["td_std"] and not episodes["td_std"].notna().any() and episodes["td_mean"].notna().any():
        series = ["td_mean"]
        notes.append("no episode here records td_std (it needs two TD errors in an episode): td_mean segmented "
                     "instead (--series td_std to keep it)")
    signal = episodes[series].astype(float).to_numpy(na_value=np.nan)
    valid = np.isfinite(signal).all(axis=1)
    det = make_detector(detector, penalty=penalty, n_changes=n_changes, options=detector_opts)
    every = change_episodes(events, mode=mode, agent=agent, episodes=ep)  # the late ones still bound the others
    truth = true_changes(events, mode=mode, agent=agent, episodes=ep, detector=det, notes=notes)
    found: list[int] = []
    n_used = int(valid.sum())
    segmented = n_used >= 10
    if n_used == 0 and len(ep):
        notes.append(f"{NOT_RECORDED} {'+'.join(series)}: nothing to segment")
    if segmented:
        try:
            det.fit(signal[valid])
        except DetectorParamError as exc:
            if exc.key != "n_changes" or mode == "train":
                raise option_error(exc, penalty=penalty, options=detector_opts) from None
            notes.append(f"not segmented: --n-changes {n_changes} does not fit {n_used} episodes")  # short eval
            segmented = False
        else:
            found = [int(e) for e in ep[valid][det.predict()]]
    resolution = int(getattr(det, "resolution_", 1))
    online = bool(getattr(det, "online", False))
    early = 0 if online else max(3, resolution)
    if segmented:  # a section left unsegmented has no detections to doubt
        notes += short_series_notes(det, detector, n_used, found)
    late = [c for c in every if c not in truth]
    out["changes"] = {
        "series": series,
        "detector": detector,
        "online": online,
        "penalty": getattr(det, "penalty_", None) if not online else getattr(det, "threshold", None),
        "n_changes": n_changes,
        "detector_opts": dict(detector_opts or {}),
        "resolution": resolution,
        "n_used": n_used,
        "detected": found,
        "true": truth,
        "score": score_changes(truth, found, tolerance=tolerance, early=early, left_out=late) if truth else None,
        "notes": notes,
    }
    # ---- learning switch ------------------------------------------------------------
    if has_learning:
        switch = adaptation(
            ep,
            learning.fillna(False).to_numpy(dtype=bool),
            success.fillna(False).to_numpy(dtype=bool) if has_success else None,
            truth,
            window=window,
            until=next((c for c in every if c not in truth), None),
        )
        switch["learning_spark"] = sparkline(learning.fillna(False).to_numpy(dtype=float), 40, lo=0, hi=1)
        out["switch"] = switch
    # ---- rules ----------------------------------------------------------------------
    if not rules.empty:
        out["rules"] = {
            "top": top_rules(rules, n=10),
            "around_changes": [
                {
                    "change": c,
                    "window": window,
                    **shift_windows(ep, c, every, window=window),
                    "shifts": rule_shifts(rules, ep, c, window=window, n=5, changes=every),
                }
                for c in truth
            ],
        }
    return out


#: How the note on a series no episode of a section holds begins (export passes it on).
NOT_RECORDED = "no episode here records"

#: How the note on a series the detector's minimum segment leaves no split of begins (export passes it on).
NO_SPLIT = "nothing can be detected"

#: An offline detector's segmentation of fewer than this many minimum segments gets a note: the cost of a
#: segment of a few samples fits their noise (a Gaussian cost most of all: their spread looks small).
SHORT_SEGMENTS = 20


def short_series_notes(det: Any, name: str, n_used: int, found: list[int]) -> list[str]:
    """Say when a series is too short for the detector to be trusted: under :data:`SHORT_SEGMENTS` minimum
    segments (offline), or not longer than the warm-up (online), and when detections sit at the minimum spacing."""
    if n_used < 10:
        return []
    notes = []
    min_size = getattr(det, "min_size", None)
    warmup = getattr(det, "warmup", None)
    if not getattr(det, "online", False) and isinstance(min_size, int):
        forced = getattr(det, "n_changes", None) is not None  # a count asked for: no penalty to raise
        largest = getattr(det, "largest_min_size_", None)
        if isinstance(largest, int) and min_size > largest:  # no split at all: "be stricter" would be no advice
            return [] if getattr(det, "n_changes", None) == 0 else [no_split_note(det, name, n_used, largest)]
        if n_used < SHORT_SEGMENTS * min_size:
            stricter = "" if forced else "--penalty higher or "
            most = f" (at most {largest}: a larger one leaves no split)" if isinstance(largest, int) else ""
            notes.append(f"{n_used} episodes are few for {name} (segments of at least {min_size}): short segments "
                         f"fit noise, so detections here are unreliable; {stricter}--detector-opt min_size=N larger "
                         f"to be stricter{most}")  # fmt: skip
        gaps = np.diff(found)
        spacing = min_size * int(getattr(det, "resolution_", 1))
        if not forced and int((gaps == spacing).sum()) >= 2 and n_used >= SHORT_SEGMENTS * min_size:
            notes.append(f"detections {spacing} episodes apart, the minimum segment: the cost is fitting noise "
                         "there; --penalty higher to be stricter")  # fmt: skip
    elif isinstance(warmup, int) and n_used <= warmup:
        notes.append(f"{n_used} episodes are no longer than {name}'s warm-up ({warmup}): nothing can be signalled")
    return notes


def no_split_note(det: Any, name: str, n_used: int, largest: int) -> str:
    """Why an offline detector found nothing in a series its ``min_size`` (or ``max_points``) leaves unsplittable,
    and what value would let it split."""
    if largest == 0:  # binned into fewer than 4 points: no min_size helps
        return (f"{NO_SPLIT}: {name} cannot split {n_used} episodes binned into fewer than 4 points (max_points="
                f"{det.max_points}); --detector-opt max_points=4 or more lets it")
    return (f"{NO_SPLIT}: {name} cannot split {n_used} episodes with min_size={det.min_size} (a change needs a "
            f"segment of at least min_size episodes on each side); --detector-opt min_size={largest} or less lets "
            "it split them")


def build_report(
    run: dict[str, Any],
    episodes: pd.DataFrame,
    events: pd.DataFrame,
    rules: pd.DataFrame,
    *,
    series: str | None = None,
    detector: str = "pelt",
    penalty: float | None = None,
    n_changes: int | None = None,
    tolerance: int = 50,
    detector_opts: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The whole report of one run from its read-API frames (see :func:`section` for each part); ``series`` None:
    td_std, or td_mean where no episode records td_std."""
    columns = parse_series(series or "td_std")
    if tolerance < 0:
        raise UsageError(f"--tolerance {tolerance} must be >= 0")
    sections = []
    keys = sorted(episodes.groupby(["mode", "agent"]).groups, key=lambda k: (MODE_ORDER.get(k[0], 9), k[1]))
    for mode, agent in keys:
        part = episodes[(episodes["mode"] == mode) & (episodes["agent"] == agent)]
        part_rules = rules[(rules["mode"] == mode) & (rules["agent"] == agent)] if not rules.empty else rules
        sections.append(
            section(
                part,
                events,
                part_rules,
                series=columns,
                detector=detector,
                penalty=penalty,
                n_changes=n_changes,
                tolerance=tolerance,
                detector_opts=detector_opts,
                fallback=series is None,
            )
        )
    n_switch = int((events["kind"] == "switch").sum()) if not events.empty else 0
    info = {k: run.get(k) for k in ("id", "name", "env", "algo", "seed", "status", "n_episodes", "n_steps")}
    return {"run": info, "tolerance": tolerance, "switch_events": n_switch, "sections": sections}


def run_report(
    store: Any,
    ref: str,
    *,
    series: str | None = None,
    detector: str = "pelt",
    penalty: float | None = None,
    n_changes: int | None = None,
    tolerance: int = 50,
    detector_opts: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Read one run through the store's read API and build its report (``series`` as :func:`build_report`)."""
    from rltool.store import read

    parse_series(series or "td_std")  # fail on a bad name before reading anything
    run_id = read.resolve_run(store, ref)
    return build_report(
        read.run(store, run_id),
        read.episodes(store, run_id),
        read.events(store, run_id),
        read.rule_firings(store, run_id),
        series=series,
        detector=detector,
        penalty=penalty,
        n_changes=n_changes,
        tolerance=tolerance,
        detector_opts=detector_opts,
    )
