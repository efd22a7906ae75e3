"""Data for ``rltool plot``: learning curves, rule heatmap and performance profile from read-API frames."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rltool.analysis import plots, seeds
from rltool.analysis.changepoints import make_detector
from rltool.analysis.comparison import (
    AGENT_ATTR,
    continued_from,
    group_key,
    label_order,
    no_agent_note,
    pooled_agents_note,
    range_note,
    seed_table,
    select_agent,
    stage_note,
    step_units_note,
)
from rltool.analysis.curves import N_POINTS, align_curves, team_episodes
from rltool.analysis.export import rule_kind, without_rule_log
from rltool.analysis.report import change_episodes, parse_series, true_changes
from rltool.errors import UsageError

KINDS = ("curves", "rules", "profile", "metrics")
#: Metric keys ``plot metrics`` draws when no ``--key`` is given, first found first.
DEFAULT_METRIC_KEYS = ("eval/deterministic_return", "eval/stochastic_return")


def curves_figure(
    runs: pd.DataFrame,
    episodes: pd.DataFrame,
    events: pd.DataFrame,
    path: str | Path,
    *,
    by: str = "algo",
    series: str | None = None,
    detector: str | None = "pelt",
    x: str = "episode",
    notes: list[str] | None = None,
    agent: str | None = None,
    penalty: float | None = None,
    detector_opts: dict[str, Any] | None = None,
) -> Path:
    """Training curves per group (mean ± SD band), the detected series below (``series``, default td_std; a
    series asked for that no episode records is noted), changes and learning marked.  ``penalty`` and
    ``detector_opts`` set the detector as ``rltool analyze`` does.

    ``agent`` names the one agent whose episodes ``episodes`` holds (in the title); several agents' returns
    are averaged per game, and the title says so.

    When one run cuts the common range short, the figure says which, and so does ``notes`` (appended to).
    """
    train = episodes[episodes["mode"] == "train"]
    if train.empty:
        raise UsageError("the selected runs have no training episodes to plot")
    series_named = series is not None
    column = parse_series(series or "td_std")[0]
    labels = dict(zip(runs["id"].astype(int), group_key(runs, by), strict=True))
    team = team_episodes(train)
    ret = align_curves(team, x=x)
    short = range_note(team, x=x)
    mixed = envs_note(runs[runs["id"].isin(train["run_id"])], "drawn on one return axis and cut to one common range")
    for note in (mixed, short):
        if note and notes is not None:
            notes.append(note)
    # The lower panel, its detections and the learning shading follow one agent (``agent``, else the first), as a
    # learning switch reads one agent's TD; the legend names it when there is a choice.
    # Each run's own first agent: a single-agent run beside a two-agent one keeps its series.
    agents = sorted(map(str, train["agent"].unique()))
    own = train.groupby("run_id")["agent"].agg(lambda a: sorted(set(map(str, a.unique())))[0])
    leads = {int(r): agent if agent is not None and agent in agents else str(a) for r, a in own.items()}
    lead = train[train["agent"].astype(str).to_numpy() == train["run_id"].astype(int).map(leads).to_numpy()]
    lead_agents = sorted(set(leads.values()))
    lead_agent = "/".join(lead_agents)
    whose = lead_agent if agent is not None or len(agents) > 1 else None
    has_series = bool(lead[column].notna().any())
    if not has_series and notes is not None and series_named:
        notes.append(f"no training episode of {'this run' if len(ret.run_ids) == 1 else 'these runs'} records "
                     f"{column}{f' (agent {lead_agent})' if whose else ''}: the figure has no lower panel")
    groups = curve_groups(ret, labels)
    lower_label, binned = (lower_panel(groups, lead, ret.grid, labels, x=x, column=column, whose=whose)
                           if has_series else ("", None))  # fmt: skip
    partial = without_series_note(lead, ret.run_ids, column) if has_series else None
    if partial and notes is not None:
        notes.append(partial)
    def detector_now() -> Any:
        return make_detector(detector, penalty=penalty, options=detector_opts) if detector else None

    if detector and has_series and len(ret.run_ids) <= 4:
        for rid in ret.run_ids:
            g = lead[lead["run_id"] == rid].dropna(subset=[column])
            if len(g) < 10:
                continue
            found = detector_now().fit(g[column].to_numpy(float)).predict()
            target = next(gr for gr in groups if gr.label == labels[rid])
            at = g["episode"].to_numpy()[found].astype(float)
            if x == "step":  # at the first step of the episode the change is detected at, as true changes are drawn
                first = episode_starts(lead[lead["run_id"] == rid])
                at = np.array([first[int(e)] for e in at], dtype=float)
            # only where the curves are drawn: detections past the common range would float under nothing
            target.detected += [float(v) for v in at if ret.grid[0] <= v <= ret.grid[-1]]
    truth: list[float] = []
    if not events.empty:  # the changes analyze scores (none at the first episode, none too close to the end)
        played = lead["episode"].to_numpy()
        kept = (true_changes(events, mode="train", episodes=played, detector=detector_now(), notes=notes)
                if detector else change_episodes(events, mode="train", episodes=played))  # none: no detection to place
        ev = events[(events["kind"] == "change") & (events["mode"] == "train") & events["episode"].isin(kept)]
        if x == "episode":
            truth = [float(e) for e in kept]
        else:  # the step where each change episode starts, in the run the events are of
            truth = change_steps(lead, ev, ret.run_ids, notes)
    learning = None
    if len(ret.run_ids) == 1 and lead["learning"].notna().any():
        one = lead.sort_values("episode")
        on = one["learning"].fillna(False).to_numpy(bool)
        if x == "episode":
            learning = (one[x].to_numpy(float), on)
        else:  # an episode spans the steps from the end of the one before to its own end
            ends = one["step"].to_numpy(float)
            learning = (ends, on, np.r_[0.0, ends[:-1]])
    if len(agents) > 1 and agent is None and notes is not None:
        shaded = learning is not None and bool(np.any(learning[1]))
        by_agent = {a: [r for r, la in sorted(leads.items()) if la == a] for a in lead_agents}
        said = lead_agent_note(column, lead_agent, agents, panel=has_series,
                               detected=any(g.detected for g in groups), shaded=shaded,
                               per_run=by_agent if len(lead_agents) > 1 else None)  # fmt: skip
        if said:
            notes.append(said)
    title = (
        ", ".join(sorted({str(e) for e in runs["env"]}))
        + f": training curves of {len(ret.run_ids)} run{'s' if len(ret.run_ids) != 1 else ''}"
        + (f", agent '{agent}'" if agent else ", mean over agents" if train["agent"].nunique() > 1 else "")
    )
    return plots.learning_curves(
        groups,
        path,
        xlabel=x,
        smooth=ret.smooth,
        series_label=lower_label,
        true_changes=truth,
        learning=learning,
        agent=whose,
        title=title,
        note=ret.how + "".join(f"\n{n}" for n in (binned, partial, mixed, short) if n),
    )


def without_series_note(lead: pd.DataFrame, run_ids: Sequence[int], column: str) -> str | None:
    """The note naming the runs drawn that record no ``column`` (a random run has no TD), so that the lower panel is
    of the others only; None when every run records it."""
    bare = [int(r) for r in run_ids if not lead.loc[lead["run_id"] == r, column].notna().any()]
    if not bare:
        return None
    others = [int(r) for r in run_ids if int(r) not in bare]
    who = f"run {bare[0]} records" if len(bare) == 1 else f"runs {', '.join(map(str, bare))} record"
    listed = ", ".join(map(str, others))
    of = f"run {others[0]}'s" if len(others) == 1 else f"of the other {len(others)} runs ({listed})"
    return f"{who} no {column}: the {column} panel is {of}"


def lead_agent_note(column: str, lead: str, agents: Sequence[str], *, panel: bool, detected: bool,
                    shaded: bool, per_run: dict[str, list[int]] | None = None) -> str | None:
    """The note naming the agent whose series the figure draws, listing only what it draws of that agent: the
    ``column`` panel, the detections on it, the learning-on shading (None when it draws none of them).
    ``per_run`` (agent -> run ids): runs whose first agents differ, each drawn with its own."""
    parts = [f"the {column} panel"] if panel else []
    if detected:
        parts.append("its detected changes" if panel else "the detected changes")
    if shaded:
        parts.append("the learning-on shading")
    if not parts:
        return None
    listed = parts[0] if len(parts) == 1 else f"{', '.join(parts[:-1])} and {parts[-1]}"
    verb = "is" if len(parts) == 1 else "are"
    if per_run:
        each = "; ".join(f"{a} for run{'s' if len(ids) > 1 else ''} {', '.join(map(str, ids))}"
                         for a, ids in per_run.items())  # fmt: skip
        return f"{listed} {verb} each run's first agent's ({each}); --agent NAME for one agent's"
    return f"{listed} {verb} agent {lead}'s (the first of {', '.join(agents)}); --agent NAME for another's"


def lower_panel(groups: Sequence[plots.CurveGroup], lead: pd.DataFrame, grid: np.ndarray, labels: dict[int, str],
                *, x: str, column: str, whose: str | None = None) -> tuple[str, str | None]:
    """Set each group's lower-panel ``series`` on ``grid`` (the mean over its runs of :func:`binned_series`, so
    every episode counts: a 0/1 flag or a spike is not lost between points); return the panel's y label and, when
    a bin averages several episodes, a line saying how many (None when each episode is drawn as it is)."""
    counts: list[np.ndarray] = []
    several = False
    drawn = recording = 0  # the runs drawn, and those of them with a value of ``column``
    for group in groups:
        members = [r for r, label in labels.items() if label == group.label and (lead["run_id"] == r).any()]
        rows = [binned_series(lead[lead["run_id"] == rid], grid, x=x, y=column) for rid in dict.fromkeys(members)]
        drawn += len(rows)
        rows = [r for r in rows if r is not None]
        recording += len(rows)
        group.series = np.mean([v for v, _ in rows], axis=0) if rows else None
        counts += [n for _, n in rows]
        several = several or len(rows) > 1
    filled = np.concatenate(counts) if counts else np.zeros(0, int)
    filled = filled[filled > 0]
    binned = bool(filled.size) and int(filled.max()) > 1  # else a bin holds one episode at most: each drawn as is
    how = None
    if binned:
        lo, hi = int(filled.min()), int(filled.max())
        how = (f"{column} below: the mean of the {lo if lo == hi else f'{lo}-{hi}'} episodes in each of {len(grid)} "
               f"bins" + (", then over each group's runs" if several else ""))  # fmt: skip
    # short, as the axis has room for little more (the note under the axes says over how many episodes and runs)
    over = "runs" if recording == drawn else f"the {recording} runs recording it"  # a random run records no TD
    mean = "mean per bin" if binned else f"mean over {over}" if several else None
    what = [w for w in (whose, mean) if w]
    return (f"{column} ({', '.join(what)})" if what else column), how


def binned_series(rows: pd.DataFrame, grid: np.ndarray, *, x: str, y: str) -> tuple[np.ndarray, np.ndarray] | None:
    """One run's ``y`` averaged over the episodes in each bin of ``grid`` (a bin reaches half-way to the points
    beside it; an episode is at its ``x``: its number, or the step it ended at), and each bin's episode count; a bin
    no episode is in (more points than episodes) takes the nearest episode's value.  None when the run has no
    value of ``y``."""
    rows = rows.dropna(subset=[y]).sort_values(x)
    if rows.empty or len(grid) == 0:
        return None
    at = rows[x].to_numpy(float)
    values = rows[y].to_numpy(float)
    inside = (at >= grid[0]) & (at <= grid[-1])
    which = np.searchsorted((grid[:-1] + grid[1:]) / 2, at[inside], side="right")
    n = np.bincount(which, minlength=len(grid))
    sums = np.bincount(which, weights=values[inside], minlength=len(grid))
    after = np.searchsorted(at, grid).clip(max=len(at) - 1)
    before = (after - 1).clip(min=0)
    nearest = np.where(np.abs(at[before] - grid) <= np.abs(at[after] - grid), before, after)
    return np.where(n > 0, sums / n.clip(min=1), values[nearest]), n


def episode_starts(rows: pd.DataFrame) -> dict[int, float]:
    """Episode -> its first step (one past the step the episode before ended at; episode 1 starts at step 1) in one
    run's ``rows``."""
    rows = rows.sort_values("episode")
    ends = dict(zip(rows["episode"].astype(int), rows["step"].astype(float), strict=True))
    return {e: (ends.get(e - 1, 0.0) if e > 1 else 0.0) + 1 for e in ends}


def change_steps(lead: pd.DataFrame, changes: pd.DataFrame, run_ids: Sequence[int],
                 notes: list[str] | None = None) -> list[float]:
    """The first step of each change episode (one past the step the episode before ended at) in the run the change
    events are of; ``notes`` says so when the other runs drawn reach those episodes at other steps."""
    if changes.empty:
        return []
    rid = int(changes["run_id"].iloc[0])
    episodes = sorted({int(e) for e in changes.loc[changes["run_id"] == rid, "episode"]})

    def starts(run: int) -> dict[int, float]:
        first = episode_starts(lead[lead["run_id"] == run])
        return {e: first[e] for e in episodes if e in first}

    found = starts(rid)
    others = [r for r in run_ids if r != rid and starts(r) != found]
    if others and notes is not None:
        shown = ", ".join(f"episode {e} at step {v:g}" for e, v in found.items())
        which = f"runs {', '.join(map(str, others))} reach" if len(others) > 1 else f"run {others[0]} reaches"
        notes.append(f"true changes drawn at the steps where run {rid} starts its change episodes ({shown}); "
                     f"{which} them at other steps")  # fmt: skip
    return sorted(found.values())


def envs_note(runs: pd.DataFrame, how: str) -> str | None:
    """A note when the figure's runs span several envs, whose returns are not comparable (``compare`` tests no
    pair of groups across envs); ``how`` says what the figure does with them."""
    envs = sorted({str(e) for e in runs["env"]})
    if len(envs) < 2:
        return None
    return (f"runs of {len(envs)} envs ({', '.join(envs)}) {how}, though returns of different envs are not "
            "comparable; plot each env's runs apart")  # fmt: skip


def rules_figure(
    rules: pd.DataFrame,
    episodes: pd.DataFrame,
    events: pd.DataFrame,
    path: str | Path,
    *,
    n_bins: int = 50,
    top: int = 30,
    agent: str | None = None,
    notes: list[str] | None = None,
) -> Path:
    """Firing steps per episode of the ``top`` most-fired rules of one agent of a run (``agent``, default the
    one whose rules fired most), in ``n_bins`` episode bins."""
    train = episodes[episodes["mode"] == "train"]
    rules = rules[rules["mode"] == "train"] if not rules.empty else rules
    if rules.empty or train.empty:
        return plots.rule_heatmap({}, np.zeros(0), path)
    stored = sorted(map(str, rules["agent"].unique()))
    if agent is not None and agent not in stored:
        raise UsageError(f"--agent {agent!r}: this run's rule firings are of {', '.join(stored)}")
    if agent is None:
        agent = str(rules.groupby("agent")["n_fired"].sum().idxmax())
        if len(stored) > 1 and notes is not None:
            notes.append(f"rules of {agent} (the agent whose rules fired most; --agent NAME for another of "
                         f"{', '.join(stored)})")  # fmt: skip
    rules = rules[rules["agent"] == agent]
    scripted = rules[rule_kind(rules["rule"]) == "scripted"]
    if len(scripted) and len(scripted) < len(rules):  # an env's counter (e.g. wall_hit) would set the colour scale
        rules = rules[rule_kind(rules["rule"]) == "fuzzy"]
        n_ep = max(1, int((train["agent"] == agent).sum()))
        rates = scripted.groupby("rule")["n_fired"].sum() / n_ep
        if notes is not None:
            shown = rates.sort_values(ascending=False).items()
            listed = ", ".join(f"{r} ({v:.3g} steps per episode)" for r, v in shown)
            notes.append(f"scripted rules left out of the heatmap of fuzzy rules: {listed}; "
                         "'rltool export rules RUN' lists them")  # fmt: skip
    ep = train.loc[train["agent"] == agent, "episode"].to_numpy(int)
    edges = np.linspace(ep.min(), ep.max() + 1, min(n_bins, len(ep)) + 1)
    per_bin = np.histogram(ep, bins=edges)[0].clip(min=1)
    names = rules.groupby("rule")["n_fired"].sum().sort_values(ascending=False).head(top).index
    rates = {}
    for name in sorted(names, key=lambda r: (len(str(r)), str(r))):
        r = rules[rules["rule"] == name]
        rates[str(name)] = np.histogram(r["episode"], bins=edges, weights=r["n_fired"])[0] / per_bin
    truth = [float(e) for e in true_changes(events, mode="train", agent=agent, episodes=ep, notes=notes)]
    return plots.rule_heatmap(
        rates,
        edges,
        path,
        true_changes=truth,
        title=f"rule firings of agent '{agent}' (top {len(rates)} rules)",
    )


def profile_figure(
    runs: pd.DataFrame,
    episodes: pd.DataFrame,
    path: str | Path,
    *,
    by: str = "algo",
    window: int | None = 100,
    modes: Sequence[str] = ("train",),
    seed: int = seeds.DEFAULT_SEED,
    notes: list[str] | None = None,
) -> Path:
    """Performance profile (score distribution) of each group's per-seed mean returns; ``notes`` (appended to)
    says when the seeds span several envs."""
    per_seed = seed_table(runs, episodes, by=by, window=window, modes=modes)
    if per_seed.empty:
        raise UsageError(f"the selected runs have no episodes in mode {', '.join(modes)}")
    mixed = envs_note(runs[runs["id"].isin(per_seed["run_id"])], "pooled on one score axis")
    if mixed and notes is not None:
        notes.append(mixed)
    if notes is not None:  # what compare says of the same seeds: short windows, mixed configs, too few seeds
        from rltool.analysis.comparison import few_seeds_note, mixing_notes, window_notes

        said = window_notes(per_seed, window) + [n for n in mixing_notes(runs, per_seed, by=by)
                                                 if " spans " not in n]  # the envs: said above  # fmt: skip
        sizes = per_seed.groupby(["group", "mode"], sort=True).size()
        few = few_seeds_note(((g, m, n) for (g, m), n in sizes.items()), power_option="rltool compare --power DIFF")
        if few:  # a profile's band is a bootstrap CI too
            said.append(few)
        notes.extend(n for n in said if n not in notes)
    lo, hi = float(per_seed["mean"].min()), float(per_seed["mean"].max())
    pad = 0.05 * (hi - lo) if hi > lo else 1.0
    tau = np.linspace(lo - pad, hi + pad, 200)
    profiles: dict[str, Any] = {}
    group_of: dict[str, str] = {}
    dashed = []
    order = {g: i for i, g in enumerate(label_order(per_seed["group"]))}  # size=9 before size=10, as compare
    for (mode, group), g in sorted(per_seed.groupby(["mode", "group"]), key=lambda kg: (kg[0][0], order[kg[0][1]])):
        label = f"{group} ({mode}, n={len(g)})" if len(modes) > 1 else f"{group} (n={len(g)})"
        profiles[label] = seeds.performance_profile(g["mean"].to_numpy(), tau, seed=seed)
        group_of[label] = str(group)
        if len(modes) > 1 and mode != modes[0]:
            dashed.append(label)
    return plots.performance_profile(profiles, tau, path, title=profile_title(per_seed),
                                     groups=group_of, dashed=dashed)  # fmt: skip


def profile_title(per_seed: pd.DataFrame) -> str:
    """The profile's title, naming the bands drawn: a group of one seed has no spread to resample (its band is its
    own step), so none is claimed for it."""
    sizes = per_seed.groupby(["mode", "group"]).size()
    if sizes.min() > 1:
        return "performance profile, 95% bootstrap bands"
    if sizes.max() > 1:
        return "performance profile, 95% bootstrap bands where n > 1"
    return "performance profile, one seed per group, so no bootstrap band"


def metric_groups(runs: pd.DataFrame, data: pd.DataFrame, *, by: str = "algo", n_points: int = N_POINTS) -> list[Any]:
    """One metric's rows (run_id, step, value) per group, interpolated on the runs' common step range."""
    aligned = align_curves(data.rename(columns={"value": "metric"}), x="step", y="metric", n_points=n_points,
                           smooth=1)  # fmt: skip
    return curve_groups(aligned, dict(zip(runs["id"].astype(int), group_key(runs, by), strict=True)))


def curve_groups(aligned: Any, labels: dict[int, str]) -> list[plots.CurveGroup]:
    """Aligned curves split by each run's group label, groups in the order their first run comes."""
    groups = []
    for label in dict.fromkeys(labels[r] for r in aligned.run_ids):
        rows = [i for i, r in enumerate(aligned.run_ids) if labels[r] == label]
        groups.append(plots.CurveGroup(label, aligned.grid, aligned.values[rows]))
    return groups


def metrics_figure(
    runs: pd.DataFrame,
    metrics: pd.DataFrame,
    path: str | Path,
    *,
    key: str | None = None,
    by: str = "algo",
    notes: list[str] | None = None,
) -> Path:
    """One logged metric against steps (e.g. the periodic evaluation's ``eval/deterministic_return``), mean ±
    SD over each group's runs on their common step range; ``key`` defaults to an evaluation return."""
    import difflib

    have = sorted(set(metrics["key"])) if not metrics.empty else []
    if not have:
        raise UsageError("the selected runs logged no metrics (SB3 runs log losses; eval_freq=N adds eval/*)")
    if key is None:
        key = next((k for k in DEFAULT_METRIC_KEYS if k in have), None)
        if key is None:
            raise UsageError(f"name the metric with --key (logged: {', '.join(have)})")
    if key not in have:
        close = difflib.get_close_matches(key, have, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise UsageError(f"no run logged metric '{key}'{hint} (logged: {', '.join(have)})")
    data = metrics[metrics["key"] == key].sort_values(["run_id", "step"])
    missing = sorted(set(runs["id"].astype(int)) - set(data["run_id"].astype(int)))
    if missing and notes is not None:
        notes.append(f"run{'s' if len(missing) > 1 else ''} {', '.join(map(str, missing))} logged no '{key}'")
    groups = metric_groups(runs, data, by=by)
    n = sum(len(g.values) for g in groups)
    grid = groups[0].grid
    return plots.learning_curves(
        groups, path, xlabel="step", ylabel=key,
        title=f"{key} of {n} run{'s' if n != 1 else ''}",
        note=f"{n} run{'s' if n != 1 else ''} on the common step range {grid[0]:g}-{grid[-1]:g}, "
             "linear interpolation between logged points",
    )  # fmt: skip


def _runs_of(runs: pd.DataFrame) -> str:
    ids = ", ".join(f"{int(r.id)} ({r.status})" for r in runs.itertuples())
    return f"run{'s' if len(runs) > 1 else ''} {ids}"


def plot(
    store: Any,
    kind: str,
    refs: Sequence[str],
    path: str | Path,
    *,
    by: str = "algo",
    series: str | None = None,
    detector: str | None = "pelt",
    x: str = "episode",
    window: int | None = 100,
    modes: Sequence[str] = ("train",),
    notes: list[str] | None = None,
    agent: str | None = None,
    key: str | None = None,
    include_incomplete: bool = False,
    penalty: float | None = None,
    detector_opts: dict[str, Any] | None = None,
) -> Path:
    """Read the runs named by ``refs`` and draw figure ``kind`` (curves, rules, profile, metrics) to ``path``.

    Remarks for the user (e.g. the run that shortens the curves) are appended to ``notes``.  A profile, a
    score distribution over seeds, counts only completed runs unless ``include_incomplete``, as compare does.
    """
    from rltool.store import read

    if kind not in KINDS:
        import difflib

        close = difflib.get_close_matches(kind, KINDS, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise UsageError(f"unknown plot '{kind}'{hint} (valid: {', '.join(KINDS)})")
    if not refs:
        raise UsageError("name at least one run (id, name or 'latest'), or select them with --env, --algo, --sweep or "
                         "--tag")
    ids = list(dict.fromkeys(read.resolve_run(store, r) for r in refs))
    runs = read.runs(store, ids=ids)
    if kind == "metrics":
        logged = read.metrics(store, ids)
        units = step_units_note(store, ids, "the step axis holds steps")
        if units and notes is not None:
            notes.append(units)
        return metrics_figure(runs, logged, path, key=key, by=by, notes=notes)
    episodes = read.episodes(store, ids)
    first_events = read.events(store, ids[0])
    if kind in ("curves", "profile"):  # one agent's returns (--agent), or the mean over agents, said in a note
        episodes = select_agent(episodes, agent)
        lacking = (episodes.attrs.get(AGENT_ATTR) or {}).get("runs", {})
        if lacking and notes is not None:  # as compare says it: a run without the agent is not silently gone
            notes.append(no_agent_note(lacking, agent))
        pooled = pooled_agents_note(episodes)
        staged = stage_note(continued_from(runs))  # named with their parent (a filter leaves them out)
        for note in (pooled, staged):
            if note and notes is not None:
                notes.append(note)
    if kind == "rules":
        if len(ids) != 1:
            raise UsageError("a rule heatmap shows one run; name exactly one")
        firings = read.rule_firings(store, ids[0])
        if firings.empty and ids[0] in without_rule_log(runs):
            raise UsageError(f"no rule firings stored for run {ids[0]}: it was run with log_rules=false")
        return rules_figure(firings, episodes, first_events, path, agent=agent, notes=notes)
    if kind == "profile":
        from rltool.analysis.comparison import completed_runs

        runs, status_note = completed_runs(runs, include_incomplete=include_incomplete)
        if status_note and notes is not None:
            notes.append(status_note)
        episodes = episodes[episodes["run_id"].isin(runs["id"])]
        return profile_figure(runs, episodes, path, by=by, window=window, modes=modes, notes=notes)
    unfinished = runs[runs["status"] != "completed"]
    if len(unfinished) and notes is not None:
        notes.append(f"{_runs_of(unfinished)} did not complete: drawn as far as they got")
    units = step_units_note(store, ids, "the step axis holds steps") if x == "step" else None
    if units and notes is not None:
        notes.append(units)
    return curves_figure(
        runs, episodes, first_events, path, by=by, series=series, detector=detector, x=x, notes=notes, agent=agent,
        penalty=penalty, detector_opts=detector_opts,
    )
