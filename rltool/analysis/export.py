"""The tables ``rltool export`` writes: runs, episodes, summary, compare, changes, rules, and plugin tables.

A name that is not one of :data:`TABLES` is looked up in the tables of the runs' algo plugins
(``AlgoPlugin.tables``), so an algorithm can export what only it can read (FACL: ``consequents``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import pandas as pd

from rltool.errors import UsageError

TABLES = ("runs", "episodes", "summary", "compare", "compare-seeds", "changes", "rules", "metrics")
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


def check_table(name: str) -> str:
    """The table name, or a usage error with the closest valid one."""
    if name in TABLES:
        return name
    import difflib

    close = difflib.get_close_matches(name, TABLES, n=1)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    raise UsageError(f"unknown table '{name}'{hint} (valid: {', '.join(TABLES)})")


def summary_table(runs: pd.DataFrame, episodes: pd.DataFrame, window: int | None = 100) -> pd.DataFrame:
    """One row per (run, mode, agent): episodes, return mean/SD/median/min/max, mean length, success, TD over
    all its episodes, then ``last_n``, ``return_last`` and ``success_last`` over the last ``window`` training
    episodes (all of an evaluation mode's), the window ``compare`` scores runs by."""
    if episodes.empty:
        return pd.DataFrame(columns=["run_id", "mode", "agent", "episodes"])
    ep = episodes.assign(success=episodes["success"].astype("Float64").astype(float))
    keys = ["run_id", "mode", "agent"]
    g = ep.groupby(keys, sort=True)
    out = g.agg(
        episodes=("episode", "size"),
        steps=("step", "max"),
        return_mean=("return", "mean"),
        return_std=("return", "std"),
        return_median=("return", "median"),
        return_min=("return", "min"),
        return_max=("return", "max"),
        length_mean=("length", "mean"),
        success_rate=("success", "mean"),
        td_mean=("td_mean", "mean"),
        td_std=("td_std", "mean"),
    ).reset_index()
    last = ep
    if window is not None:
        rank = ep.groupby(keys)["episode"].rank(method="first", ascending=False)
        last = ep[(ep["mode"] != "train") | (rank <= window)]
    tail = last.groupby(keys, sort=True).agg(
        last_n=("episode", "size"), return_last=("return", "mean"), success_last=("success", "mean")
    )
    out = out.merge(tail.reset_index(), on=keys, how="left")
    meta = runs[["id", "name", "env", "algo", "seed"]].rename(columns={"id": "run_id"})
    return meta.merge(out, on="run_id", how="right")


def changes_table(report: dict[str, Any]) -> pd.DataFrame:
    """One row per true or detected change of a run report: agent, mode, true, detected, delay."""
    rows = []
    for sec in report["sections"]:
        ch = sec["changes"]
        base = {
            "run_id": report["run"]["id"],
            "agent": sec["agent"],
            "mode": sec["mode"],
            "series": "+".join(ch["series"]),
            "detector": ch["detector"],
        }
        matched = set()
        if ch["score"] is not None:
            for m in ch["score"]["matches"]:
                rows.append({**base, "true": m["true"], "detected": m["detected"], "delay": m["delay"]})
                matched.add(m["detected"])
        for d in ch["detected"]:
            if d not in matched:
                rows.append({**base, "true": None, "detected": d, "delay": None})
    cols = ["run_id", "agent", "mode", "series", "detector", "true", "detected", "delay"]
    df = pd.DataFrame(rows, columns=cols)
    for c in ("true", "detected", "delay"):
        df[c] = df[c].astype("Int64")
    return df


def rules_table(rules: pd.DataFrame) -> pd.DataFrame:
    """Rule firings per (run, mode, agent, rule): steps fired, strength sum, episodes fired in."""
    if rules.empty:
        return pd.DataFrame(
            columns=["run_id", "mode", "agent", "rule", "n_fired", "strength_sum", "episodes"]
        )
    g = rules.groupby(["run_id", "mode", "agent", "rule"], sort=True)
    out = g.agg(
        n_fired=("n_fired", "sum"), strength_sum=("strength_sum", "sum"), episodes=("episode", "nunique")
    )
    return out.reset_index().sort_values(
        ["run_id", "mode", "agent", "n_fired"], ascending=[True, True, True, False]
    )


def table_from_store(
    store: Any,
    name: str,
    refs: Sequence[str],
    *,
    series: str = "td_std",
    detector: str = "pelt",
    tolerance: int = 50,
    by: str = "algo",
    window: int | None = 100,
    modes: Sequence[str] = ("train",),
    options: Mapping[str, str] | None = None,
    include_incomplete: bool = False,
    notes: list[str] | None = None,
) -> pd.DataFrame:
    """Build table ``name`` for the runs ``refs`` (all runs when empty, for runs/summary/compare)."""
    from rltool.analysis.comparison import compare
    from rltool.analysis.report import run_report
    from rltool.store import read

    ids = [read.resolve_run(store, r) for r in refs] if refs else None
    if name not in TABLES and ids:
        return plugin_table(store, name, ids, options or {})
    check_table(name)
    if name in ("changes", "rules", "episodes", "metrics") and not ids:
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
        return summary_table(runs, read.episodes(store, run_ids), window=window)
    if name == "metrics":
        return read.metrics(store, run_ids)[["run_id", "key", "step", "value"]]
    if name in ("compare", "compare-seeds"):
        result = compare(runs, read.episodes(store, run_ids), by=by, window=window, modes=modes,
                         include_incomplete=include_incomplete)  # fmt: skip
        if notes is not None:
            notes.extend(result.get("notes", []))
        return result["groups"] if name == "compare" else result["seeds"]
    if name == "rules":
        return rules_table(pd.concat([read.rule_firings(store, r) for r in run_ids], ignore_index=True))
    frames = [
        changes_table(run_report(store, str(r), series=series, detector=detector, tolerance=tolerance))
        for r in run_ids
    ]
    return pd.concat(frames, ignore_index=True)


def plugin_table(store: Any, name: str, run_ids: Sequence[int], options: Mapping[str, str]) -> pd.DataFrame:
    """Table ``name`` built by the algo plugin of each run (rows of all runs, with a ``run_id`` column)."""
    import difflib

    from rltool import registry
    from rltool.store import read

    frames = []
    for run_id in run_ids:
        run = read.run(store, run_id)
        plugin = registry.get("algo", str(run["algo"])).instance()
        offered = dict(getattr(plugin, "tables", {}) or {})
        if name not in offered:
            valid = list(TABLES) + list(offered)
            close = difflib.get_close_matches(name, valid, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise UsageError(
                f"unknown table '{name}' for run {run_id} ({run['algo']}){hint} (valid: {', '.join(valid)})"
            )
        df = plugin.table(name, run, read.artifacts(store, run_id), options)
        frames.append(df.assign(run_id=run_id)[["run_id", *[c for c in df.columns if c != "run_id"]]])
    return pd.concat(frames, ignore_index=True)
