"""The tables ``rltool export`` writes: runs, episodes, summary, compare, changes, rules, and plugin tables.

A name that is not one of :data:`TABLES` is looked up in the tables of the runs' algo plugins
(``AlgoPlugin.tables``), so an algorithm can export what only it can read (FACL: ``consequents``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import pandas as pd

from rltool.api import EVENT_CHANGE, EVENT_CHECKPOINT, EVENT_LOADED, EVENT_RESOLVED, EVENT_STEP_UNIT, EVENT_SWITCH
from rltool.errors import UsageError

TABLES = ("runs", "episodes", "summary", "compare", "compare-seeds", "compare-pairs", "changes", "rules", "metrics",
          "events")
#: The ``rltool export`` options each built-in table reads; any other option given is refused, not ignored.
TABLE_OPTIONS: dict[str, tuple[str, ...]] = {
    "summary": ("--window", "--mode"),
    # compare's --target and --align change only the group table, --power and --seed the group and pair tables
    "compare": ("--by", "--window", "--episodes", "--mode", "--agent", "--include-incomplete", "--target", "--power",
                "--seed", "--align"),
    "compare-seeds": ("--by", "--window", "--episodes", "--mode", "--agent", "--include-incomplete"),
    "compare-pairs": ("--by", "--window", "--episodes", "--mode", "--agent", "--include-incomplete", "--power",
                      "--seed"),
    "changes": ("--series", "--detector", "--penalty", "--n-changes", "--tolerance", "--detector-opt"),
    "events": ("--opt",),
}
#: ``--opt`` keys of the built-in tables (plugin tables check their own).
TABLE_OPTS: dict[str, tuple[str, ...]] = {"events": ("kind",)}
#: The event kinds rltool and its built-in plugins store (``RunContext.event``); a plugin's own kinds are valid
#: ``--opt kind=`` values too, once a run named stored them.
EVENT_KINDS = (EVENT_CHANGE, EVENT_SWITCH, EVENT_LOADED, EVENT_CHECKPOINT, EVENT_RESOLVED, EVENT_STEP_UNIT)
#: Why a table can be empty, said on stderr beside its header (default: the table has no rows for these runs).
EMPTY_NOTES = {
    "rules": "no rule firings stored for these runs; only fuzzy or rule-reporting runs have them",
    "changes": "no true or detected changes for these runs",
    "events": "no events stored for these runs (of the kinds asked for)",
}
RUN_COLUMNS = (
    "id",
    "name",
    "env",
    "algo",
    "seed",
    "status",
    "tags",
    "parent_id",
    "sweep_id",
    "created_at",
    "started_at",
    "finished_at",
    "n_episodes",
    "n_steps",
    "config",
    "env_params",
    "algo_params",
    "versions",
    "error",
)


def plugin_tables() -> dict[str, list[str]]:
    """Table name -> the algo plugins that offer it (``AlgoPlugin.tables``); broken plugins are skipped."""
    from rltool import registry

    out: dict[str, list[str]] = {}
    for name, info in registry.discover("algo").items():
        try:
            offered = getattr(info.load(), "tables", None) or {}
        except UsageError:
            continue
        for table in offered:
            out.setdefault(str(table), []).append(name)
    return out


def check_table(name: str, *, has_runs: bool = False) -> str:
    """The table name, or a usage error: a plugin table without a RUN says so; an unknown name gets the
    closest valid one (plugin tables included)."""
    if name in TABLES:
        return name
    import difflib

    from rltool.analysis.tables import FORMAT_ALIASES, FORMATS

    offered = plugin_tables()
    if name in offered:
        if has_runs:
            return name
        raise UsageError(f"the {name} table ({', '.join(offered[name])} runs) needs a RUN: "
                         f"rltool export {name} RUN [--opt KEY=VALUE]")  # fmt: skip
    valid = [*TABLES, *offered]
    if name.lower() in FORMATS or name.lower() in FORMAT_ALIASES:
        raise UsageError(f"'{name}' is a format, not a table: rltool export TABLE -f {name} "
                         f"(tables: {', '.join(valid)})")  # fmt: skip
    close = difflib.get_close_matches(name, valid, n=1)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    raise UsageError(f"unknown table '{name}'{hint} (valid: {', '.join(valid)})")


def check_options(name: str, given: Sequence[str]) -> None:
    """Refuse an ``rltool export`` option that table ``name`` does not read (it would be silently ignored)."""
    if name not in TABLES:  # a plugin table reads --opt only
        reads: tuple[str, ...] = ("--opt",)
    else:
        reads = TABLE_OPTIONS.get(name, ())
    for option in given:
        if option not in reads:
            users = [t for t, opts in TABLE_OPTIONS.items() if option in opts]
            if option == "--opt":
                users.append("plugin tables such as consequents")
            raise UsageError(f"{option} does not apply to the {name} table; it is for {', '.join(users)}")


def check_opts(name: str, options: Mapping[str, str]) -> None:
    """The ``--opt`` keys of a built-in table, or a usage error with the closest valid key."""
    import difflib

    valid = TABLE_OPTS.get(name, ())
    for key in options:
        if key not in valid:
            close = difflib.get_close_matches(key, valid, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise UsageError(f"--opt {key}: the {name} table has no option '{key}'{hint} "
                             f"(valid: {', '.join(valid) or 'none'})")  # fmt: skip


def check_event_kinds(kinds: Sequence[str], stored: Sequence[str] = ()) -> None:
    """Refuse an ``--opt kind=`` value that is neither an event kind rltool stores nor one stored for the runs
    (it would select nothing), naming the closest valid kind."""
    import difflib

    valid = list(dict.fromkeys([*EVENT_KINDS, *sorted(str(k) for k in stored)]))
    for kind in kinds:
        if kind not in valid:
            close = difflib.get_close_matches(kind, valid, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise UsageError(f"--opt kind={kind}: unknown event kind '{kind}'{hint} (valid: {', '.join(valid)})")


def without_rule_log(runs: pd.DataFrame) -> list[int]:
    """Ids of the runs whose algo params say ``log_rules=false``: fuzzy runs that stored no rule firings on purpose."""
    if runs.empty or "algo_params" not in runs:
        return []
    return [int(r["id"]) for r in runs.to_dict("records")
            if isinstance(r["algo_params"], Mapping) and r["algo_params"].get("log_rules") is False]  # fmt: skip


def empty_note(store: Any, name: str, refs: Sequence[str]) -> str:
    """Why table ``name`` of the runs ``refs`` has no rows: for rules, the runs made with ``log_rules=false``."""
    from rltool.store import read

    if name == "rules" and refs:
        runs = read.runs(store, ids=[read.resolve_run(store, r) for r in refs]).sort_values("id")
        off = without_rule_log(runs)
        if off:
            which = f"run {off[0]} was" if len(off) == 1 else f"runs {', '.join(map(str, off))} were"
            if len(off) == len(runs):
                return f"no rule firings stored for these runs: {which} run with log_rules=false"
            return (f"no rule firings stored for these runs: {which} run with log_rules=false, and only fuzzy or "
                    "rule-reporting runs have them")  # fmt: skip
    return EMPTY_NOTES.get(name, f"the {name} table has no rows for these runs")


def grid_columns(runs: pd.DataFrame) -> pd.DataFrame:
    """One column per ``--grid`` key of the runs (the value each run was given, as typed; whole numbers as such
    where some run lacks the key), and ``run_id``; a key that is also a table column gets the prefix ``grid.``."""
    configs = runs["config"] if "config" in runs else [None] * len(runs)
    grids = [(c.get("grid") or {}) if isinstance(c, dict) else {} for c in configs]
    keys = list(dict.fromkeys(k for g in grids for k in g))
    out = pd.DataFrame({"run_id": runs["id"].astype(int).to_numpy()})
    params = [(_mapping(r.get("env_params")), _mapping(r.get("algo_params"))) for r in runs.to_dict("records")]
    for key in keys:
        values = [_typed(g.get(key), key, env, algo) if key in g else None
                  for g, (env, algo) in zip(grids, params, strict=True)]  # fmt: skip
        given = [v for v in values if v is not None]
        whole = given and all(isinstance(v, int) and not isinstance(v, bool) for v in given)
        # whole numbers stay whole beside a run without the key (9, not 9.0 as a float column would show it)
        out[key] = pd.array(values, dtype="Int64") if whole else values
    return out


def _mapping(value: Any) -> Mapping[str, Any]:
    return value if isinstance(value, Mapping) else {}


def _typed(given: Any, key: str, env: Mapping[str, Any], algo: Mapping[str, Any]) -> Any:
    """A grid value as the run's param holds it (typed: 0.1, not '0.1'); the text as given when the run's params
    do not name it (``env.KEY`` / ``algo.KEY``, else a bare key of the algo's, then the env's params)."""
    prefix, _, rest = key.partition(".")
    if rest and prefix in ("env", "algo"):
        found = (env if prefix == "env" else algo).get(rest, given)
    else:
        found = algo.get(key, env.get(key, given))
    return found if isinstance(found, bool | int | float | str) else given


def summary_table(
    runs: pd.DataFrame,
    episodes: pd.DataFrame,
    window: int | None = 100,
    modes: Sequence[str] | None = None,
) -> pd.DataFrame:
    """One row per (run, mode, agent): the run's name and ``--grid`` values, episodes, the step at the end of its
    last episode, return mean/SD/median/min/max, mean length, success, TD over all its episodes (:func:`td_pooled`),
    then ``last_n``, ``return_last`` and ``success_last`` over the last ``window`` training episodes (all of an
    evaluation mode's), the window ``compare`` scores runs by.  ``modes`` keeps only those episode modes (default:
    all)."""
    if modes is not None and not episodes.empty:
        episodes = episodes[episodes["mode"].isin(list(modes))]
    ep = episodes.assign(success=episodes["success"].astype("Float64").astype(float))
    keys = ["run_id", "mode", "agent"]
    g = ep.groupby(keys, sort=True)
    out = g.agg(
        episodes=("episode", "size"),
        last_episode_step=("step", "max"),
        return_mean=("return", "mean"),
        return_std=("return", "std"),
        return_median=("return", "median"),
        return_min=("return", "min"),
        return_max=("return", "max"),
        length_mean=("length", "mean"),
        success_rate=("success", "mean"),
    ).reset_index()
    out = out.merge(td_pooled(ep, keys), on=keys, how="left")
    last = ep
    if window is not None:
        rank = ep.groupby(keys)["episode"].rank(method="first", ascending=False)
        last = ep[(ep["mode"] != "train") | (rank <= window)]
    tail = last.groupby(keys, sort=True).agg(
        last_n=("episode", "size"), return_last=("return", "mean"), success_last=("success", "mean")
    )
    out = out.merge(tail.reset_index(), on=keys, how="left")
    meta = runs[["id", "name", "env", "algo", "seed"]].rename(columns={"id": "run_id"})
    grid = grid_columns(runs)
    taken = set(meta.columns) | set(out.columns)
    grid = grid.rename(columns={k: f"grid.{k}" for k in grid.columns if k != "run_id" and k in taken})
    return meta.merge(grid, on="run_id").merge(out, on="run_id", how="right")


def td_pooled(episodes: pd.DataFrame, keys: Sequence[str]) -> pd.DataFrame:
    """TD errors over all transitions of each ``keys`` group, pooled from each episode's (td_n, td_mean, td_std):
    ``td_n`` transitions, ``td_mean`` their mean (weighted by td_n), ``td_std`` their SD (ddof=1:
    ``sqrt((sum (n_i - 1) s_i^2 + sum n_i (m_i - M)^2) / (N - 1))``), and ``td_std_episode_mean``, the unweighted
    mean of the per-episode SDs (the level of the ``td_std`` series the detectors read)."""
    cols = ["td_n", "td_mean", "td_std"]
    ep = episodes[list(keys)].copy()
    for c in cols:
        ep[c] = pd.to_numeric(episodes[c], errors="coerce").astype(float) if c in episodes else float("nan")
    n, m, sd = ep["td_n"], ep["td_mean"], ep["td_std"]
    ok = (n >= 1) & m.notna() & ((n == 1) | sd.notna())  # an SD is undefined for one transition only
    w = n.where(ok, 0.0)
    ep = ep.assign(_w=w, _wm=(w * m).where(ok, 0.0), _within=((n - 1) * sd.fillna(0.0) ** 2).where(ok, 0.0))
    g = ep.groupby(list(keys), sort=True)
    total = g["_w"].transform("sum")
    mean = g["_wm"].transform("sum") / total.where(total > 0)
    ep = ep.assign(_between=(w * (m - mean) ** 2).where(ok, 0.0))
    g = ep.groupby(list(keys), sort=True)
    out = g.agg(td_n=("_w", "sum"), _wm=("_wm", "sum"), _within=("_within", "sum"), _between=("_between", "sum"),
                td_std_episode_mean=("td_std", "mean")).reset_index()  # fmt: skip
    big_n = out["td_n"]
    out["td_mean"] = out["_wm"] / big_n.where(big_n > 0)
    out["td_std"] = ((out["_within"] + out["_between"]) / (big_n - 1).where(big_n > 1)) ** 0.5
    out["td_n"] = out["td_n"].astype("int64")
    return out[[*keys, "td_n", "td_mean", "td_std", "td_std_episode_mean"]]


def changes_table(report: dict[str, Any]) -> pd.DataFrame:
    """One row per true or detected change of a run report: agent, mode, the detector's settings (penalty or
    threshold used, n_changes, tolerance, other detector options), true, detected, delay."""
    rows = []
    for sec in report["sections"]:
        ch = sec["changes"]
        base = {
            "run_id": report["run"]["id"],
            "agent": sec["agent"],
            "mode": sec["mode"],
            "series": "+".join(ch["series"]),
            "detector": ch["detector"],
            "penalty": ch.get("penalty"),
            "n_changes": ch.get("n_changes"),
            "tolerance": report.get("tolerance"),
            "detector_opts": dict(ch.get("detector_opts") or {}),
        }
        matched = set()
        if ch["score"] is not None:
            for m in ch["score"]["matches"]:
                rows.append({**base, "true": m["true"], "detected": m["detected"], "delay": m["delay"]})
                matched.add(m["detected"])
        for d in ch["detected"]:
            if d not in matched:
                rows.append({**base, "true": None, "detected": d, "delay": None})
    cols = ["run_id", "agent", "mode", "series", "detector", "penalty", "n_changes", "tolerance", "detector_opts",
            "true", "detected", "delay"]  # fmt: skip
    df = pd.DataFrame(rows, columns=cols)
    for c in ("true", "detected", "delay", "n_changes", "tolerance"):
        df[c] = df[c].astype("Int64")
    df["penalty"] = df["penalty"].astype(float)
    return df


def events_table(events: pd.DataFrame, kinds: Sequence[str] | None = None) -> pd.DataFrame:
    """One row per stored event (``change``: the dynamics' new values; ``switch``; ``loaded``: a file a run
    read, with its sha256; ``checkpoint``): run_id, mode, episode, agent, kind, ``data`` (the payload, JSON text
    outside JSON output) and one ``data.KEY`` column per top-level payload key."""
    base = ["run_id", "mode", "episode", "agent", "kind", "data"]
    if events.empty:
        return pd.DataFrame(columns=base)
    if kinds:
        events = events[events["kind"].isin(list(kinds))]
    out = events[base].reset_index(drop=True).copy()
    payloads = [d if isinstance(d, dict) else {} for d in out["data"]]
    for key in dict.fromkeys(k for d in payloads for k in d):
        out[f"data.{key}"] = [d.get(key) for d in payloads]
    return out


def rule_kind(names: pd.Series) -> pd.Series:
    """``fuzzy`` for a numbered rule (of an algo's rule base, e.g. FACL's 1..n), ``scripted`` for a named one
    (an env's scripted rule such as ``wall_hit`` or ``boundary_hit``)."""
    return names.astype(str).map(lambda r: "fuzzy" if r.isdigit() else "scripted")


def rules_table(rules: pd.DataFrame) -> pd.DataFrame:
    """Rule firings per (run, mode, agent, rule): kind (fuzzy, scripted), steps fired, strength sum, episodes
    fired in.  ``rule`` is the rule's number (an integer, as in ``consequents``; empty for a scripted rule) and
    ``name`` the stored name (the number as text, or e.g. ``wall_hit``)."""
    cols = ["run_id", "mode", "agent", "kind", "rule", "name", "n_fired", "strength_sum", "episodes"]
    if rules.empty:
        return pd.DataFrame(columns=cols)
    g = rules.groupby(["run_id", "mode", "agent", "rule"], sort=True)
    out = g.agg(
        n_fired=("n_fired", "sum"), strength_sum=("strength_sum", "sum"), episodes=("episode", "nunique")
    ).reset_index()
    out = out.rename(columns={"rule": "name"})
    out["kind"] = rule_kind(out["name"])
    numbers = [int(n) if k == "fuzzy" else None for n, k in zip(out["name"], out["kind"], strict=True)]
    out["rule"] = pd.array(numbers, dtype="Int64")
    return out[cols].sort_values(["run_id", "mode", "agent", "kind", "n_fired"],
                                 ascending=[True, True, True, True, False])  # fmt: skip


def table_from_store(
    store: Any,
    name: str,
    refs: Sequence[str],
    *,
    series: str | None = None,  # td_std, or td_mean where none is recorded
    detector: str = "pelt",
    penalty: float | None = None,
    n_changes: int | None = None,
    tolerance: int = 50,
    detector_opts: Mapping[str, Any] | None = None,
    by: str = "algo",
    window: int | None = 100,
    modes: Sequence[str] | None = ("train",),
    agent: str | None = None,
    options: Mapping[str, str] | None = None,
    include_incomplete: bool = False,
    notes: list[str] | None = None,
    episode_range: tuple[int, int] | None = None,
    target: float | None = None,
    power_diff: float | None = None,
    seed: int = 0,
    align: str = "episode",
) -> pd.DataFrame:
    """Build table ``name`` for the runs ``refs`` (all runs when empty, for runs/summary/compare).

    ``modes`` selects the episode modes of compare (default train) and summary (None: all); ``agent`` one
    agent's episodes for compare, ``episode_range`` the training episodes it scores, ``target``, ``power_diff``,
    ``seed`` and ``align`` its other settings (as ``rltool compare`` takes them); ``penalty``, ``n_changes``,
    ``tolerance`` and ``detector_opts`` are ``rltool analyze``'s settings for the changes table.
    """
    from rltool.analysis.comparison import EVAL_MODES, compare, evaluation_runs, select_agent
    from rltool.analysis.report import NO_SPLIT, NOT_RECORDED, run_report
    from rltool.store import read

    ids = [read.resolve_run(store, r) for r in refs] if refs else None
    check_table(name, has_runs=bool(ids))
    if name not in TABLES:
        return plugin_table(store, name, ids or [], options or {}, notes=notes)
    check_opts(name, options or {})
    if name in ("changes", "rules", "episodes", "metrics", "events") and not ids:
        raise UsageError(f"the {name} table needs at least one run (id, name or 'latest')")
    runs = read.runs(store, ids=ids).sort_values("id").reset_index(drop=True)
    if name == "runs":
        out = runs[list(RUN_COLUMNS)].copy()
        if "parent_id" in out:  # ids, not floats (a missing parent made the column float: 1.0)
            out["parent_id"] = out["parent_id"].astype("Int64")
        return out
    run_ids = runs["id"].astype(int).tolist()
    if name == "episodes":
        return read.episodes(store, run_ids)
    if name == "summary":
        return summary_table(runs, read.episodes(store, run_ids), window=window, modes=modes)
    if name == "metrics":
        return read.metrics(store, run_ids)[["run_id", "key", "step", "value"]]
    if name == "events":
        kinds = [k.strip() for k in (options or {}).get("kind", "").split(",") if k.strip()]
        events = pd.concat([read.events(store, r) for r in run_ids], ignore_index=True)
        check_event_kinds(kinds, events["kind"].unique().tolist())
        return events_table(events, kinds or None)
    if name in ("compare", "compare-seeds", "compare-pairs"):
        if not refs:  # all runs: leave out eval replays and --from stages, as compare does
            from rltool.analysis.comparison import drop_replays

            runs, left = drop_replays(runs)
            run_ids = runs["id"].astype(int).tolist()
            if notes is not None:
                notes.extend(left)
        episodes = select_agent(read.episodes(store, run_ids), agent)
        asked = tuple(modes or ("train",))
        evaluations = evaluation_runs(store, run_ids) if set(asked) & set(EVAL_MODES) else None  # for its notes
        # the seeds-needed column is in this file when --power reads it (compare, compare-pairs), else compare's
        power = "--power DIFF" if "--power" in TABLE_OPTIONS[name] else "rltool compare --power DIFF"
        result = compare(runs, episodes, by=by, window=window, modes=asked, include_incomplete=include_incomplete,
                         episode_range=episode_range, power_option=power, evaluations=evaluations, target=target,
                         power_diff=power_diff, seed=seed, align=align)  # fmt: skip
        if notes is not None:
            notes.extend(result.get("notes", []))
        table = {"compare": result["groups"], "compare-seeds": result["seeds"], "compare-pairs": result["pairs"]}[name]
        # what was scored, so that a file says it: training window or episode range, one agent or the mean of all
        scored = (f"training episodes {episode_range[0]}-{episode_range[1]}" if episode_range is not None
                  else f"last {window} training episodes")  # fmt: skip
        if "mode" in table and len(table):
            scored = [scored if m == "train" else "every evaluation game" for m in table["mode"]]
        return table.assign(scored=scored, agent=agent if agent is not None else "mean over agents")
    if name == "rules":
        return rules_table(pd.concat([read.rule_firings(store, r) for r in run_ids], ignore_index=True))
    frames = []
    for r in run_ids:
        report = run_report(store, str(r), series=series, detector=detector, penalty=penalty, n_changes=n_changes,
                            tolerance=tolerance, detector_opts=detector_opts)  # fmt: skip
        frames.append(changes_table(report))
        if notes is not None:  # a true change left out (too close to the end), or no split at all, said as analyze does
            for sec in report["sections"]:
                for note in sec["changes"].get("notes", []):
                    text = note if len(run_ids) == 1 else f"run {r}: {note}"
                    if note.startswith(("true change", NOT_RECORDED, NO_SPLIT)) and text not in notes:
                        notes.append(text)
    return pd.concat(frames, ignore_index=True)


def plugin_table(
    store: Any,
    name: str,
    run_ids: Sequence[int],
    options: Mapping[str, str],
    *,
    notes: list[str] | None = None,
) -> pd.DataFrame:
    """Table ``name`` built by the algo plugin of each run (rows of all runs, with a ``run_id`` column).

    A run the plugin cannot build the table for (e.g. a FACL run that saved no snapshots) is skipped with a
    note, as long as another run gives rows; when none does, the first run's reason is the error.
    """
    import difflib

    from rltool import registry
    from rltool.store import read

    frames, skipped = [], []
    for run_id in run_ids:
        run = read.run(store, run_id)
        plugin = registry.get("algo", str(run["algo"])).instance()
        offered = dict(getattr(plugin, "tables", {}) or {})
        if name not in offered:
            valid = list(TABLES) + list(offered)
            close = difflib.get_close_matches(name, valid, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            skipped.append(UsageError(
                f"unknown table '{name}' for run {run_id} ({run['algo']}){hint} (valid: {', '.join(valid)})"
            ))  # fmt: skip
            continue
        try:
            df = plugin.table(name, run, read.artifacts(store, run_id), options)
        except UsageError as exc:
            skipped.append(exc)
            continue
        frames.append(df.assign(run_id=run_id)[["run_id", *[c for c in df.columns if c != "run_id"]]])
    if not frames:
        raise skipped[0]
    if notes is not None:
        notes.extend(f"skipped: {exc}" for exc in skipped)
    return pd.concat(frames, ignore_index=True)
