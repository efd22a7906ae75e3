"""``rltool analyze`` as data: one run's report per agent and mode, built from read-API DataFrames."""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from rltool.analysis.changepoints import DetectorParamError, make_detector, option_error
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


def true_changes(
    events: pd.DataFrame, *, mode: str, agent: str | None = None, episodes: np.ndarray | None = None
) -> list[int]:
    """Episodes where the env's dynamics changed, for this mode and agent (None: any; agent-less events apply
    to all): the truth that analyze's scores, switch figures and rule shifts and export's changes table use.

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
) -> dict[str, Any]:
    """The report of one (agent, mode): counts, trends, detected vs true changes, switch, rules."""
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
        trends["success"] = _trend(rate, lo=0.0, hi=1.0)
    out: dict[str, Any] = {
        "agent": agent,
        "mode": mode,
        "n_episodes": int(len(ep)),
        "episodes": [int(ep[0]), int(ep[-1])],
        "trends": trends,
    }
    # ---- change points --------------------------------------------------------------
    signal = episodes[series].astype(float).to_numpy(na_value=np.nan)
    valid = np.isfinite(signal).all(axis=1)
    det = make_detector(detector, penalty=penalty, n_changes=n_changes, options=detector_opts)
    truth = true_changes(events, mode=mode, agent=agent, episodes=ep)
    found: list[int] = []
    notes: list[str] = []
    n_used = int(valid.sum())
    segmented = n_used >= 10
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
        "score": score_changes(truth, found, tolerance=tolerance, early=early) if truth else None,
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
                    **shift_windows(ep, c, truth, window=window),
                    "shifts": rule_shifts(rules, ep, c, window=window, n=5, changes=truth),
                }
                for c in truth
            ],
        }
    return out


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
        if n_used < SHORT_SEGMENTS * min_size:
            stricter = "" if forced else "--penalty higher or "
            notes.append(f"{n_used} episodes are few for {name} (segments of at least {min_size}): short segments "
                         f"fit noise, so detections here are unreliable; {stricter}--detector-opt min_size=N larger "
                         "to be stricter")  # fmt: skip
        gaps = np.diff(found)
        spacing = min_size * int(getattr(det, "resolution_", 1))
        if not forced and int((gaps == spacing).sum()) >= 2 and n_used >= SHORT_SEGMENTS * min_size:
            notes.append(f"detections {spacing} episodes apart, the minimum segment: the cost is fitting noise "
                         "there; --penalty higher to be stricter")  # fmt: skip
    elif isinstance(warmup, int) and n_used <= warmup:
        notes.append(f"{n_used} episodes are no longer than {name}'s warm-up ({warmup}): nothing can be signalled")
    return notes


def build_report(
    run: dict[str, Any],
    episodes: pd.DataFrame,
    events: pd.DataFrame,
    rules: pd.DataFrame,
    *,
    series: str = "td_std",
    detector: str = "pelt",
    penalty: float | None = None,
    n_changes: int | None = None,
    tolerance: int = 50,
    detector_opts: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The whole report of one run from its read-API frames (see :func:`section` for each part)."""
    columns = parse_series(series)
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
            )
        )
    n_switch = int((events["kind"] == "switch").sum()) if not events.empty else 0
    info = {k: run.get(k) for k in ("id", "name", "env", "algo", "seed", "status", "n_episodes", "n_steps")}
    return {"run": info, "tolerance": tolerance, "switch_events": n_switch, "sections": sections}


def run_report(
    store: Any,
    ref: str,
    *,
    series: str = "td_std",
    detector: str = "pelt",
    penalty: float | None = None,
    n_changes: int | None = None,
    tolerance: int = 50,
    detector_opts: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Read one run through the store's read API and build its report."""
    from rltool.store import read

    parse_series(series)  # fail on a bad name before reading anything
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
