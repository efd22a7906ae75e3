"""``rltool compare`` as data: per-seed table, per-group table and pairwise tests over stored runs."""

from __future__ import annotations

import difflib
import math
from collections.abc import Sequence
from itertools import combinations
from typing import Any

import numpy as np
import pandas as pd

from rltool.analysis import seeds
from rltool.analysis.curves import align_curves, team_episodes
from rltool.errors import UsageError

EVAL_MODES = ("deterministic", "stochastic")
METHOD = (
    "per seed: the mean return over the window; per group: mean of seed means, SD across seeds "
    "(ddof=1), median, IQM (scipy trim_mean 0.25) with a stratified bootstrap 95% CI and the "
    "probability of improvement with its CI (Agarwal et al. 2021), Welch's t-test and Mann-Whitney U "
    "(two-sided; Holm-corrected when more than two groups), seeds needed for Welch at alpha=0.05, "
    "power 0.8 (Colas et al. 2018)"
)


def group_key(runs: pd.DataFrame, by: str) -> pd.Series:
    """The label of each run under ``by``: a run column (algo, env, name) or ``config.KEY`` (dotted)."""
    if by in ("algo", "env", "name", "seed", "sweep_id", "status"):
        return runs[by].astype(str)
    head, _, path = by.partition(".")
    if head not in ("config", "algo_params", "env_params") or not path:
        raise UsageError(f"--by {by!r}: use algo, env, name or config.KEY / algo_params.KEY / env_params.KEY")
    labels = []
    for blob in runs[head]:
        value: Any = blob or {}
        for part in path.split("."):
            if not isinstance(value, dict) or part not in value:
                known = sorted(_keys(blob or {}))
                close = difflib.get_close_matches(path, known, n=1)
                hint = f"; did you mean '{head}.{close[0]}'?" if close else f"; keys: {', '.join(known[:20])}"
                raise UsageError(f"--by {by!r}: a run has no {head} key '{path}'{hint}")
            value = value[part]
        labels.append(f"{path}={value}")
    return pd.Series(labels, index=runs.index)


def _keys(blob: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in blob.items():
        out.append(prefix + str(k))
        if isinstance(v, dict):
            out.extend(_keys(v, prefix + str(k) + "."))
    return out


def seed_table(
    runs: pd.DataFrame,
    episodes: pd.DataFrame,
    *,
    by: str = "algo",
    window: int | None = 100,
    modes: Sequence[str] = ("train",),
) -> pd.DataFrame:
    """One row per (run, mode): return mean, SD (ddof=1), median, p25, mean length, success rate.

    Training episodes are taken over the last ``window`` episodes of each run (all when None);
    an evaluation mode uses all its episodes.  Multi-agent returns are averaged over agents.
    """
    labels = group_key(runs, by)
    meta = pd.DataFrame(
        {
            "run_id": runs["id"].astype(int),
            "group": labels.to_numpy(),
            "env": runs["env"].to_numpy(),
            "seed": runs["seed"].to_numpy(),
        }
    )
    ep = team_episodes(episodes[episodes["mode"].isin(list(modes))])
    if window is not None and "train" in modes:
        train = ep["mode"] == "train"
        rank = ep[train].groupby("run_id")["episode"].rank(ascending=False, method="first")
        keep = pd.Series(True, index=ep.index)
        keep[train] = rank <= window
        ep = ep[keep]
    success = ep["success"].astype("Float64").astype(float) if "success" in ep else np.nan
    ep = ep.assign(success=success)
    grouped = ep.groupby(["run_id", "mode"], sort=True)
    ret = grouped["return"]
    table = pd.DataFrame(
        {
            "n": grouped.size(),
            "mean": ret.mean(),
            "std": ret.std(ddof=1),
            "median": ret.median(),
            "p25": ret.quantile(0.25),
            "mean_length": grouped["length"].mean(),
            "success_rate": grouped["success"].mean(),
        }
    ).reset_index()
    table = meta.merge(table, on="run_id", how="inner")
    cols = [
        "group",
        "mode",
        "env",
        "run_id",
        "seed",
        "n",
        "mean",
        "std",
        "median",
        "p25",
        "mean_length",
        "success_rate",
    ]
    return table[cols].sort_values(["mode", "group", "seed", "run_id"], kind="stable").reset_index(drop=True)


def group_table(
    per_seed: pd.DataFrame,
    *,
    target: float | None = None,
    auc: dict[str, tuple[float, float]] | None = None,
    n_boot: int = seeds.DEFAULT_BOOT,
    seed: int = seeds.DEFAULT_SEED,
    power_diff: float | None = None,
) -> pd.DataFrame:
    """One row per (mode, group) aggregating the seed means (bootstrap stratified by env).

    With ``power_diff``, ``seeds_needed`` is the Welch sample size per group to detect that
    difference against a group of the same spread.
    """
    rows = []
    for (mode, group), g in per_seed.groupby(["mode", "group"], sort=True):
        row: dict[str, Any] = {"mode": mode, "group": group}
        row.update(
            seeds.aggregate(
                g["mean"].to_numpy(), target=target, n_boot=n_boot, seed=seed, tasks=g["env"].tolist()
            )
        )
        row["success_rate"] = float(g["success_rate"].mean()) if g["success_rate"].notna().any() else math.nan
        if auc is not None:
            row["auc"], row["auc_sd"] = auc.get(group, (math.nan, math.nan))
        if power_diff is not None:
            row["seeds_needed"] = seeds.seeds_needed(row["sd"], row["sd"], power_diff)
        rows.append(row)
    return pd.DataFrame(rows)


def pair_table(
    per_seed: pd.DataFrame,
    *,
    n_boot: int = seeds.DEFAULT_BOOT,
    seed: int = seeds.DEFAULT_SEED,
    power_diff: float | None = None,
) -> pd.DataFrame:
    """One row per (mode, a, b): P(a > b) with CI, Welch and Mann-Whitney p (Holm-corrected if > 2 groups)."""
    rows = []
    for mode, m in per_seed.groupby("mode", sort=True):
        groups = sorted(m["group"].unique())
        envs = sorted(m["env"].unique())
        mode_rows = []
        for a, b in combinations(groups, 2):
            ga, gb = m[m["group"] == a], m[m["group"] == b]
            xa = [ga.loc[ga["env"] == e, "mean"].to_numpy() for e in envs]
            xb = [gb.loc[gb["env"] == e, "mean"].to_numpy() for e in envs]
            keep = [i for i in range(len(envs)) if len(xa[i]) and len(xb[i])]
            row: dict[str, Any] = {"mode": mode, "a": a, "b": b}
            if keep:
                p, lo, hi = seeds.probability_of_improvement(
                    [xa[i] for i in keep], [xb[i] for i in keep], n_boot=n_boot, seed=seed
                )
            else:
                p = lo = hi = math.nan
            va, vb = ga["mean"].to_numpy(), gb["mean"].to_numpy()
            t, p_t = seeds.welch(va, vb)
            u, p_u = seeds.mann_whitney(va, vb)
            row.update(
                p_improve=p,
                p_improve_low=lo,
                p_improve_high=hi,
                diff=float(va.mean() - vb.mean()),
                welch_t=t,
                welch_p=p_t,
                mwu_u=u,
                mwu_p=p_u,
            )
            if power_diff is not None:
                sda = float(va.std(ddof=1)) if len(va) > 1 else math.nan
                sdb = float(vb.std(ddof=1)) if len(vb) > 1 else math.nan
                row["seeds_needed"] = seeds.seeds_needed(sda, sdb, power_diff)
            mode_rows.append(row)
        if len(groups) > 2:
            for key in ("welch_p", "mwu_p"):
                adjusted = seeds.holm([r[key] for r in mode_rows])
                for r, q in zip(mode_rows, adjusted, strict=True):
                    r[key + "_holm"] = q
        rows.extend(mode_rows)
    return pd.DataFrame(rows)


def compare(
    runs: pd.DataFrame,
    episodes: pd.DataFrame,
    *,
    by: str = "algo",
    window: int | None = 100,
    modes: Sequence[str] = ("train",),
    target: float | None = None,
    power_diff: float | None = None,
    align: str = "episode",
    n_boot: int = seeds.DEFAULT_BOOT,
    seed: int = seeds.DEFAULT_SEED,
) -> dict[str, Any]:
    """Every table of ``rltool compare``: seeds, groups, pairs, and how the learning curves were aligned."""
    if runs.empty:
        raise UsageError("no runs match; check the ids or filters (see 'rltool runs')")
    per_seed = seed_table(runs, episodes, by=by, window=window, modes=modes)
    if per_seed.empty:
        raise UsageError(f"the selected runs have no episodes in mode {', '.join(modes)}")
    auc: dict[str, tuple[float, float]] | None = None
    how = "no training episodes: no learning curve"
    train = episodes[episodes["mode"] == "train"]
    if not train.empty:
        curves = align_curves(team_episodes(train), x=align)
        labels = dict(zip(runs["id"].astype(int), group_key(runs, by), strict=True))
        per_run = pd.DataFrame({"group": [labels[r] for r in curves.run_ids], "auc": curves.auc()})
        auc = {
            g: (float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else math.nan)
            for g, v in per_run.groupby("group")["auc"]
        }
        how = curves.how
    groups = group_table(per_seed, target=target, auc=auc, n_boot=n_boot, seed=seed, power_diff=power_diff)
    pairs = pair_table(per_seed, n_boot=n_boot, seed=seed, power_diff=power_diff)
    return {
        "by": by,
        "window": window,
        "modes": list(modes),
        "target": target,
        "n_boot": n_boot,
        "seed": seed,
        "method": METHOD,
        "alignment": how,
        "seeds": per_seed,
        "groups": groups,
        "pairs": pairs,
    }


def _lookup(run: pd.Series, key: str) -> tuple[bool, Any]:
    """The value of a ``--set`` key for one run: ``env.X`` (env param), ``config.A.B`` or an algo param."""
    if key.startswith("env."):
        blob, path = run["env_params"] or {}, key[4:]
    elif key.startswith("algo."):
        blob, path = run["algo_params"] or {}, key[5:]
    elif key.startswith("config."):
        blob, path = run["config"] or {}, key[7:]
    else:
        blob, path = run["algo_params"] or {}, key
    value: Any = blob
    for part in path.split("."):
        if not isinstance(value, dict) or part not in value:
            return False, None
        value = value[part]
    return True, value


def _same(stored: Any, wanted: str) -> bool:
    if str(stored) == wanted or str(stored).lower() == wanted.lower():
        return True
    try:
        return math.isclose(float(stored), float(wanted), rel_tol=1e-9)
    except (TypeError, ValueError):
        return False


def select_runs(runs: pd.DataFrame, sets: dict[str, str]) -> pd.DataFrame:
    """Runs whose parameters match every ``key=value`` (keys as in ``rltool run --set``)."""
    if not sets or runs.empty:
        return runs
    keep = []
    for _, run in runs.iterrows():
        ok = True
        for key, wanted in sets.items():
            found, value = _lookup(run, key)
            ok = ok and found and _same(value, wanted)
        keep.append(ok)
    return runs[np.asarray(keep, dtype=bool)]


def compare_from_store(
    store: Any,
    refs: Sequence[str] = (),
    *,
    env: str | None = None,
    algo: str | None = None,
    tag: str | None = None,
    sweep: str | None = None,
    sets: dict[str, str] | None = None,
    by: str = "algo",
    window: int | None = 100,
    modes: Sequence[str] = ("train",),
    target: float | None = None,
    power_diff: float | None = None,
    align: str = "episode",
    n_boot: int = seeds.DEFAULT_BOOT,
    seed: int = seeds.DEFAULT_SEED,
) -> dict[str, Any]:
    """Select runs by ids/names and filters through the read API, then :func:`compare` them."""
    from rltool.store import read

    ids = [read.resolve_run(store, r) for r in refs] if refs else None
    runs = read.runs(store, ids=ids, env=env, algo=algo, tag=tag, sweep=sweep)
    runs = select_runs(runs, sets or {}).sort_values("id").reset_index(drop=True)
    if runs.empty:
        raise UsageError("no runs match; check the ids or filters (see 'rltool runs')")
    episodes = read.episodes(
        store, runs["id"].astype(int).tolist(),
        columns=("run_id", "mode", "agent", "episode", "step", "return", "length", "success"),
    )  # fmt: skip
    return compare(
        runs,
        episodes,
        by=by,
        window=window,
        modes=modes,
        target=target,
        power_diff=power_diff,
        align=align,
        n_boot=n_boot,
        seed=seed,
    )
