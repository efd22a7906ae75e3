"""Detected changes scored against the environment's true changes, and learning-switch adaptation.

Matching is one-to-one and causal: a detection ``d`` can match the true change ``t`` only when
``t - early <= d <= t + tolerance`` and ``d`` comes before the next true change; each true change
takes the earliest such unmatched detection.  ``early`` is 0 for online detectors (a signal
cannot precede its cause); offline segmentations may place a change a few episodes early.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class ChangeMatch:
    """One true change and the detection matched to it (``None`` when missed)."""

    true: int
    detected: int | None
    delay: int | None


def match_changes(
    true_changes: Sequence[int],
    detected: Sequence[int],
    *,
    tolerance: int = 50,
    early: int = 0,
    left_out: Sequence[int] = (),
) -> list[ChangeMatch]:
    """Match each true change to the earliest unmatched detection in ``[t - early, t + tolerance]``, before the next
    change (a ``left_out`` one, not scored, still ends the window of the change before it)."""
    truth = sorted(int(t) for t in true_changes)
    found = sorted(int(d) for d in detected)
    bounds = sorted({*truth, *(int(c) for c in left_out)})
    used = [False] * len(found)
    out: list[ChangeMatch] = []
    for t in truth:
        upper = t + tolerance
        after = [b for b in bounds if b > t]
        if after:
            upper = min(upper, after[0] - 1)
        hit = None
        for j, d in enumerate(found):
            if not used[j] and t - early <= d <= upper:
                used[j] = True
                hit = d
                break
        out.append(ChangeMatch(t, hit, None if hit is None else hit - t))
    return out


def _ratio(num: int, den: int) -> float:
    return num / den if den else math.nan


def score_changes(
    true_changes: Sequence[int],
    detected: Sequence[int],
    *,
    tolerance: int = 50,
    early: int = 0,
    left_out: Sequence[int] = (),
) -> dict[str, Any]:
    """Precision, recall, F1 and detection delays (episodes) of ``detected`` against ``true_changes``.

    ``left_out``: true changes not scored (too close to the run's end); each ends the window of the change before it,
    and an unmatched detection from ``early`` episodes before the first of them on is set aside (``set_aside``), no
    false alarm. Precision is NaN without detections, recall NaN without true changes; F1 is 0 when recall is 0.
    """
    matches = match_changes(true_changes, detected, tolerance=tolerance, early=early, left_out=left_out)
    delays = [m.delay for m in matches if m.delay is not None]
    n_matched = len(delays)
    hits = {m.detected for m in matches if m.detected is not None}
    start = min((int(c) for c in left_out), default=None)
    aside = [] if start is None else sorted(int(d) for d in detected if int(d) >= start - early and d not in hits)
    n_scored = len(detected) - len(aside)
    precision = _ratio(n_matched, n_scored)
    recall = _ratio(n_matched, len(matches))
    if math.isnan(recall):
        f1 = math.nan
    elif n_matched == 0:  # nothing found (or only false alarms): the worst score, not an undefined one
        f1 = 0.0
    else:
        f1 = 2 * precision * recall / (precision + recall)
    return {
        "tolerance": tolerance,
        "early": early,
        "n_true": len(matches),
        "n_detected": n_scored,
        "set_aside": aside,
        "n_matched": n_matched,
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "mean_delay": float(np.mean(delays)) if delays else math.nan,
        "median_delay": float(np.median(delays)) if delays else math.nan,
        "matches": [asdict(m) for m in matches],
    }


def rolling_rate(flags: np.ndarray, window: int = 100) -> np.ndarray:
    """Rate of true values over the last ``window`` entries (fewer at the start), e.g. success rate."""
    x = np.asarray(flags, dtype=float)
    csum = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - window, 0)
    return (csum[idx] - csum[lo]) / (idx - lo)


def adaptation(
    episode: np.ndarray,
    learning: np.ndarray | None,
    success: np.ndarray | None,
    changes: Sequence[int],
    *,
    window: int = 100,
    settle: int = 100,
    until: int | None = None,
) -> dict[str, Any]:
    """Per-change adaptation of a learning switch, in the form the fuzzy-RL paper reports them.

    Args:
        episode: (n,) sorted episode numbers of one agent in one mode.
        learning: (n,) learning-switch state per episode, or None when the run has no switch.
        success: (n,) success per episode, or None when the env reports none.
        changes: episode numbers at which new dynamics start.
        window: episodes of the rolling success rate.
        settle: episodes after a change taken as adaptation when no success rate says otherwise.
        until: where the last change's stretch ends, when later dynamics start there (a change too close to the
            end to be scored): the episodes from it on are neither stationary nor any change's.

    Per change: ``first_learning_delay`` (episodes from the change to the first learning
    episode), ``learning_episodes`` until the next change, ``pre_success`` (rolling rate just
    before), ``min_success``, ``recovery_episodes`` (from the change until the rolling rate is
    back at ``pre_success`` after its minimum; 0 when it never fell), ``adapted_after`` (episodes
    from the change until the stretch counts as stationary: the later of the recovery and
    ``window - 1``, when the rolling rate first covers post-change episodes only; ``settle``
    without a success rate; None when the rate never recovers), ``reaction_learning`` (learning
    episodes before that) and ``late_learning`` (learning episodes from then on).  A rate that
    never drops says nothing about how long adapting took, so learning right after a change is
    reaction, not a false alarm.  ``false_alarms`` counts learning episodes in stationary
    stretches: before the first change plus every change's ``late_learning``.  A learner on in every episode
    raises no alarms, so its ``reaction_learning``, ``late_learning``, ``false_alarms`` and
    ``learning_before_first_change`` (the false alarms' first term) are None.
    """
    ep = np.asarray(episode, dtype=int)
    learn = None if learning is None else np.asarray(learning, dtype=bool)
    rate = None if success is None else rolling_rate(np.asarray(success, dtype=bool), window)
    end = int(ep[-1]) + 1 if len(ep) else 0
    if until is not None:
        end = min(end, int(until))
    inside = sorted(int(c) for c in changes if len(ep) and ep[0] < c < end)
    stationary = np.zeros(len(ep), dtype=bool)
    first = inside[0] if inside else end
    stationary[ep < first] = True
    always = learn is not None and len(learn) > 0 and bool(learn.all())  # no switch: nothing is an alarm
    rows = []
    for i, c in enumerate(inside):
        nxt = inside[i + 1] if i + 1 < len(inside) else end
        seg = (ep >= c) & (ep < nxt)
        row: dict[str, Any] = {"change": c, "until": nxt, "episodes": int(seg.sum())}
        if learn is not None:
            on = np.flatnonzero(seg & learn)
            row["first_learning_delay"] = int(ep[on[0]] - c) if len(on) else None
            row["learning_episodes"] = int(len(on))
        settled_from: int | None = c + settle
        if rate is not None:
            before = np.flatnonzero(ep < c)
            pre = float(rate[before[-1]]) if len(before) else math.nan
            seg_idx = np.flatnonzero(seg)
            seg_rate = rate[seg_idx]
            low = int(np.argmin(seg_rate))
            back = np.flatnonzero(seg_rate[low:] >= pre - 1e-12)
            recovery = int(ep[seg_idx[low + back[0]]] - c) if len(back) else None
            if seg_rate[low] >= pre - 1e-12:
                recovery = 0
            row.update(pre_success=pre, min_success=float(seg_rate[low]), recovery_episodes=recovery)
            # Until its window holds post-change episodes only, the rate mixes in the old dynamics.
            settled_from = None if recovery is None else c + max(recovery, window - 1)
        row["adapted_after"] = None if settled_from is None else settled_from - c
        if settled_from is not None:
            stationary |= seg & (ep >= settled_from)
        if learn is not None:
            late = seg & stationary & learn
            row["reaction_learning"] = None if always else int((seg & ~stationary & learn).sum())
            row["late_learning"] = None if always else int(late.sum())
        rows.append(row)
    out: dict[str, Any] = {
        "window": window,
        "settle": settle,
        "episodes": int(len(ep)),
        "changes": rows,
        "stationary_episodes": int(stationary.sum()),
    }
    if learn is not None:
        out["learning_episodes"] = int(learn.sum())
        out["false_alarms"] = None if always else int((stationary & learn).sum())
        out["learning_before_first_change"] = None if always else int((learn & (ep < first)).sum())
    return out
