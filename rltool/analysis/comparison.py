"""``rltool compare`` as data: per-seed table, per-group table and pairwise tests over stored runs.

Only ``completed`` runs are compared unless asked otherwise.  Returns of different environments
are not comparable: the IQM bootstrap and P(a > b) are stratified by env, the pairwise tests use
only the envs both groups have (none shared: no test), and :func:`compare` returns notes that name
groups spanning several envs or configs, duplicate seeds, and the run that shortens the curves.
"""

from __future__ import annotations

import difflib
import json
import math
import re
from collections.abc import Iterable, Sequence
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
    "(ddof=1), median, IQM (scipy trim_mean 0.25, which trims nothing below 4 seeds: the mean there) with a "
    "stratified bootstrap 95% CI and the "
    "probability of improvement with its CI (Agarwal et al. 2021), Welch's t-test and Mann-Whitney U "
    "(two-sided; Holm-corrected when more than two groups; over several envs these, and mean a - b, are taken "
    "within each env and balanced over them), seeds needed for Welch at alpha=0.05, "
    "power 0.8 (Colas et al. 2018) from the SD of each group's seeds within each env, pooled over its envs"
)


#: The run columns ``--by`` groups on, besides ``grid`` and ``config.KEY`` / ``algo_params.KEY`` / ``env_params.KEY``.
BY_COLUMNS = ("algo", "env", "name", "seed", "sweep_id", "status")
BY_KEYS = f"{', '.join(BY_COLUMNS)}, grid or config.KEY / algo_params.KEY / env_params.KEY (several: algo,env)"


def group_key(runs: pd.DataFrame, by: str) -> pd.Series:
    """The label of each run under ``by``: a run column (algo, env, name) or ``config.KEY`` (dotted).

    Several keys joined by commas (``algo,env``) give labels joined by '/' (``ppo/CartPole-v1``).
    """
    if "," in by:
        parts = [p.strip() for p in by.split(",")]
        if not all(parts):
            raise UsageError(f"--by {by!r}: an empty key between commas")
        keys = [group_key(runs, p) for p in parts]
        return pd.Series(["/".join(v) for v in zip(*keys, strict=True)], index=runs.index, dtype=object)
    if by in BY_COLUMNS:  # a run without a name or sweep: "-"
        return pd.Series(["-" if pd.isna(v) else str(v) for v in runs[by]], index=runs.index, dtype=object)
    if by == "grid":  # the values a `run --grid` sweep gave each run, as typed
        grids = [(c or {}).get("grid") or {} for c in runs["config"]]
        if len(runs) and not any(grids):  # one group "-" of every run: no grouping at all
            raise UsageError(f"--by grid: the selected runs have no grid values (none comes from a 'run --grid' "
                             f"sweep); use {BY_KEYS.replace(', grid or', ' or')}")  # fmt: skip
        labels = ["/".join(f"{k}={v}" for k, v in g.items()) or "-" for g in grids]
        return pd.Series(labels, index=runs.index, dtype=object)
    head, _, path = by.partition(".")
    if head not in ("config", "algo_params", "env_params") or not path:
        close = difflib.get_close_matches(by, [*BY_COLUMNS, "grid"], n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        raise UsageError(f"--by {by!r}: {hint}use {BY_KEYS}")
    labels = []
    for blob in runs[head]:
        value: Any = blob or {}
        for part in path.split("."):
            if not isinstance(value, dict) or part not in value:
                known = sorted(_keys(blob or {}))
                nested = [k for k in known if k.rsplit(".", 1)[-1] == path]  # config.n_steps → algo_params.n_steps
                close = nested or difflib.get_close_matches(path, known, n=1)
                more = ", …" if len(known) > 20 else ""
                hint = (f"; did you mean '{head}.{close[0]}'?" if close
                        else f"; keys: {', '.join(known[:20])}{more} ({len(known)} in all)")  # fmt: skip
                raise UsageError(f"--by {by!r}: a run has no {head} key '{path}'{hint}")
            value = value[part]
        labels.append(f"{path}={label_value(value, head)}")
    return pd.Series(labels, index=runs.index)


def label_value(value: Any, head: str = "config") -> str:
    """A parameter value as a group label shows it: JSON text for a dict or list (as the mixes-configs note writes
    it), ``None (default)`` for an algo or env parameter left unset (the plugin picks its value), else as is."""
    if isinstance(value, dict | list):
        return json.dumps(value, sort_keys=True, default=str)
    if value is None and head in ("algo_params", "env_params"):
        return "None (default)"
    return str(value)


#: A number inside a group label (``size=10``, ``lr=3e-4``, ``ppo/n_steps=64``).
_NUMBER = re.compile(r"(?:(?<==)[-+])?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")  # a sign only after '=': run-10


def label_key(label: Any) -> tuple[tuple[int, float, str], ...]:
    """Sort key of a group label that orders the numbers in it by value (``size=9`` before ``size=10``, ``lr=3e-4``
    before ``lr=1e-3``) and the text between them as text."""
    text, parts, at = str(label), [], 0
    for m in _NUMBER.finditer(text):
        if m.start() > at:
            parts.append((1, 0.0, text[at : m.start()]))
        parts.append((0, float(m.group()), m.group()))
        at = m.end()
    if at < len(text):
        parts.append((1, 0.0, text[at:]))
    return tuple(parts)


def label_order(labels: Iterable[Any]) -> list[Any]:
    """The distinct ``labels`` sorted by :func:`label_key`: the order of the groups in every compare table."""
    return sorted(dict.fromkeys(labels), key=label_key)


def _by_label(frame: pd.DataFrame, columns: Sequence[str], label: str = "group") -> pd.DataFrame:
    """``frame`` sorted by ``columns``, the ``label`` column among them in :func:`label_order`."""
    rank = {g: i for i, g in enumerate(label_order(frame[label]))} if len(frame) else {}
    return frame.sort_values(list(columns), kind="stable",
                             key=lambda c: c.map(rank) if c.name == label else c)  # fmt: skip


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
    episode_range: tuple[int, int] | None = None,
) -> pd.DataFrame:
    """One row per (run, mode): return mean, SD (ddof=1), median, p25, mean length, success rate.

    Training episodes are taken over the last ``window`` episodes of each run (all when None), or over the
    episodes numbered ``episode_range`` (first, last; e.g. the 500 after a change) when given; an evaluation
    mode uses all its episodes.  Multi-agent returns are averaged over agents.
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
    if episode_range is not None:
        first, last = episode_range
        ep = ep[(ep["mode"] != "train") | ep["episode"].between(first, last)]
    elif window is not None and "train" in modes:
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
    return _by_label(table[cols], ["mode", "group", "seed", "run_id"]).reset_index(drop=True)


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
    difference against a group of the same spread: the SD of its seeds within each env, pooled over its envs
    (the spread between env means is no seed noise; one env: the group's SD).
    """
    rows = []
    for (mode, group), g in per_seed.groupby(["mode", "group"], sort=True):
        row: dict[str, Any] = {"mode": mode, "group": group}
        with np.errstate(over="ignore"):  # a target near the float limit: the gap is summed again below
            row.update(
                seeds.aggregate(
                    g["mean"].to_numpy(), target=target, n_boot=n_boot, seed=seed, tasks=g["env"].tolist()
                )
            )
        gap = row.get("optimality_gap", math.nan)
        if target is not None and len(g) and not math.isfinite(gap):  # the sum of shortfalls overflowed; the mean not
            row["optimality_gap"] = float(np.sum(np.maximum(target - g["mean"].to_numpy(float), 0.0) / len(g)))
        row["success_rate"] = float(g["success_rate"].mean()) if g["success_rate"].notna().any() else math.nan
        if auc is not None:
            row["auc"], row["auc_sd"] = auc.get(group, (math.nan, math.nan))
        if power_diff is not None:
            sd = seeds.pooled_sd([g.loc[g["env"] == e, "mean"].to_numpy() for e in dict.fromkeys(g["env"])])
            row["seeds_needed"] = seeds.seeds_needed(sd, sd, power_diff)
        rows.append(row)
    table = pd.DataFrame(rows)
    return _by_label(table, ["mode", "group"]).reset_index(drop=True) if len(table) else table


def pair_table(
    per_seed: pd.DataFrame,
    *,
    n_boot: int = seeds.DEFAULT_BOOT,
    seed: int = seeds.DEFAULT_SEED,
    power_diff: float | None = None,
) -> pd.DataFrame:
    """One row per (mode, a, b): P(a > b) with CI, Welch and Mann-Whitney p (Holm-corrected if > 1 pair).

    Only the seeds of the envs both groups have enter a pair; groups sharing no env get no row. Over several envs
    the difference, both tests and P(a > b) are taken within each env and balanced over them (stratified).
    """
    rows = []
    for mode, m in per_seed.groupby("mode", sort=True):
        groups = label_order(m["group"])
        envs = sorted(m["env"].unique())
        mode_rows = []
        for a, b in combinations(groups, 2):
            ga, gb = m[m["group"] == a], m[m["group"] == b]
            xa = [ga.loc[ga["env"] == e, "mean"].to_numpy() for e in envs]
            xb = [gb.loc[gb["env"] == e, "mean"].to_numpy() for e in envs]
            keep = [i for i in range(len(envs)) if len(xa[i]) and len(xb[i])]
            if not keep:
                continue  # no env in common: returns of different envs say nothing about a vs b
            row: dict[str, Any] = {"mode": mode, "a": a, "b": b}
            p, lo, hi = seeds.probability_of_improvement(
                [xa[i] for i in keep], [xb[i] for i in keep], n_boot=n_boot, seed=seed
            )
            # Within each shared env, then balanced over them: an uneven mix of envs must not decide the pair.
            diff, t, p_t = seeds.stratified_welch([xa[i] for i in keep], [xb[i] for i in keep])
            u, p_u = seeds.stratified_mann_whitney([xa[i] for i in keep], [xb[i] for i in keep])
            row.update(
                p_improve=p,
                p_improve_low=lo,
                p_improve_high=hi,
                diff=diff,
                welch_t=t,
                welch_p=p_t,
                mwu_u=u,
                mwu_p=p_u,
            )
            if power_diff is not None:  # the SD the group column uses: within each shared env, pooled
                sda = seeds.pooled_sd([xa[i] for i in keep])
                sdb = seeds.pooled_sd([xb[i] for i in keep])
                row["seeds_needed"] = seeds.seeds_needed(sda, sdb, power_diff)
            mode_rows.append(row)
        if len(mode_rows) > 1:
            for key in ("welch_p", "mwu_p"):
                adjusted = seeds.holm([r[key] for r in mode_rows])
                for r, q in zip(mode_rows, adjusted, strict=True):
                    r[key + "_holm"] = q
        rows.extend(mode_rows)
    return pd.DataFrame(rows)


#: Runs with this status are compared by default; the others stopped early or are still running.
COMPLETED = "completed"
#: A note names the run that limits the curves when the common range is below this share of the longest.
SHORT_RANGE = 0.5


def _ids(ids: Sequence[Any], limit: int = 8) -> str:
    shown = ", ".join(str(int(i)) for i in ids[:limit])
    return shown + (f", … (+{len(ids) - limit})" if len(ids) > limit else "")


def completed_runs(runs: pd.DataFrame, *, include_incomplete: bool = False) -> tuple[pd.DataFrame, str | None]:
    """The runs to compare (``completed`` only unless ``include_incomplete``) and a note on the others.

    Failed, interrupted, crashed and still-running runs stopped short of their budget: as seeds they
    would drag a group's mean towards early-training returns.  Runs without a status column all count.
    """
    if "status" not in runs or runs.empty:
        return runs, None
    other = runs[runs["status"].astype(str) != COMPLETED]
    if other.empty:
        return runs, None
    by_status = "; ".join(
        f"{status}: run{'s' if len(g) > 1 else ''} {_ids(sorted(g['id'].astype(int)))}"
        for status, g in other.groupby("status", sort=True)
    )
    n = len(other)
    plural = "s" if n != 1 else ""
    if include_incomplete:
        return runs, f"kept {n} run{plural} not completed ({by_status}) as seeds (--include-incomplete)"
    if len(other) == len(runs):
        which = "the selected run did not complete" if n == 1 else f"none of the {n} selected runs completed"
        raise UsageError(f"{which} ({by_status}); --include-incomplete to count {'it' if n == 1 else 'them'} anyway")
    note = f"left out {n} run{plural} not completed ({by_status}); --include-incomplete to keep them"
    return runs[runs["status"].astype(str) == COMPLETED], note


def _flat(blob: Any, prefix: str) -> dict[str, str]:
    """Dotted key -> JSON text of each leaf of a parameter blob (an empty dict is a leaf)."""
    if not isinstance(blob, dict) or (not blob and prefix):
        return {prefix.rstrip("."): json.dumps(blob, sort_keys=True, default=str)} if prefix else {}
    out: dict[str, str] = {}
    for k, v in blob.items():
        out.update(_flat(v, f"{prefix}{k}."))
    return out


def _params(run: pd.Series) -> dict[str, str]:
    """A run's algo and env parameters and its budget as ``algo_params.KEY`` / ``env_params.KEY`` /
    ``config.budget.KEY`` / ``config.sources.KEY`` -> JSON text: what makes two runs of one seed the same
    experiment."""
    out: dict[str, str] = {}
    for head in ("algo_params", "env_params"):  # one level: a dict parameter (a schedule) is one value
        blob = run[head] if head in run.index else None
        if isinstance(blob, dict):
            out.update({f"{head}.{k}": json.dumps(v, sort_keys=True, default=str) for k, v in blob.items()})
    config = run["config"] if "config" in run.index and isinstance(run["config"], dict) else {}
    if isinstance(config.get("budget"), dict):
        out.update(_flat(config["budget"], "config.budget."))
    if isinstance(config.get("sources"), dict):  # the runs a name like init_from resolved to, with their sha256
        out.update(_flat(config["sources"], "config.sources."))
    return out


def _shown(value: str | None, key: str = "") -> str:
    """A parameter value of ``key`` as ``group_key`` labels it (:func:`label_value`: ``None (default)``, ``64``, JSON
    text for dicts and lists); ``unset`` where a run lacks the key."""
    if value is None:
        return "unset"
    return label_value(json.loads(value), key.partition(".")[0])


def _value_order(text: str) -> tuple[int, float, str]:
    try:
        return (0, float(text), text)
    except ValueError:
        return (1, 0.0, text)


def mixing_notes(runs: pd.DataFrame, per_seed: pd.DataFrame, *, by: str,
                 power_diff: float | None = None) -> list[str]:
    """Notes on what a group pools silently: several envs, several configs, runs repeating a seed (with
    ``power_diff``, the SD a several-env group's seeds needed come from)."""
    notes: list[str] = []
    labels = group_key(runs, by)
    used = set(per_seed["run_id"].astype(int))
    runs = runs.assign(_group=labels.to_numpy())
    runs = runs[runs["id"].astype(int).isin(used)]
    stages = continued_from(runs)
    staged = stage_note(stages)
    if staged:
        notes.append(staged)
    for group, g in runs.groupby("_group", sort=True):
        algos = sorted({str(a) for a in g["algo"]}) if "algo" in g else []
        if len(algos) > 1:
            notes.append(f"group {group} pools algorithms {', '.join(algos)}; --by {by},algo to split")
        envs = sorted({str(e) for e in g["env"]})
        if len(envs) > 1:
            power = _within_env_sd_text(per_seed[per_seed["group"] == group]) if power_diff is not None else ""
            notes.append(
                f"group {group} spans {len(envs)} envs ({', '.join(envs)}); raw returns of different envs "
                f"are pooled in its statistics and AUC (not between groups: 'mean a - b', the tests and P(a > b) "
                f"are taken within each shared env and balanced over them) — select one env with --env or group "
                f"by {by},env{power}"
            )
        g = g[~g["id"].astype(int).isin(list(stages.replays))]  # an eval run's config is its parent's, replayed
        params = [_params(r) for _, r in g.iterrows()]
        keys = sorted(set().union(*params)) if params else []
        # The parameters of different algorithms (or envs) are not comparable: their differences follow from those.
        unlike = (("algo_params.",) if len(algos) > 1 else ()) + (("env_params.",) if len(envs) > 1 else ())
        differ = {}
        for k in (k for k in keys if not k.startswith(unlike)):
            values = {p.get(k) for p in params}
            if len(values) > 1:
                differ[k] = values
        if differ:
            parts = []
            for k, values in list(differ.items())[:3]:
                shown = sorted({_shown(v, k) for v in values}, key=_value_order)
                listed = ", ".join(shown[:6]) + (", …" if len(shown) > 6 else "")
                parts.append(f"{k} ∈ {{{listed}}}")
            more = f" (+{len(differ) - 3} more keys)" if len(differ) > 3 else ""
            first = next(iter(differ))
            notes.append(f"group {group} mixes configs: {', '.join(parts)}{more}; --by {by},{first} to split")
        same: dict[tuple, list[int]] = {}
        for (_, r), p in zip(g.iterrows(), params, strict=True):
            key = (str(r.get("algo")), str(r["env"]), str(r["seed"]), json.dumps(p, sort_keys=True))
            same.setdefault(key, []).append(int(r["id"]))
        same = {k: [i for i in ids if stages.get(i) not in ids] for k, ids in same.items()}  # noted above
        dups = [(k[2], ids) for k, ids in same.items() if len(ids) > 1]
        if dups:
            listed = "; ".join(f"runs {_ids(sorted(ids))} (seed {s})" for s, ids in dups)
            notes.append(
                f"group {group} repeats a seed with an identical config: {listed}; "
                "they count as separate seeds but are not independent"
            )
    return notes


def _within_env_sd_text(rows: pd.DataFrame) -> str:
    """What ``seeds (same SD)`` uses for a group spanning envs: the SD within its envs, pooled (per mode)."""
    sds = []
    for mode, m in rows.groupby("mode", sort=True):
        sd = seeds.pooled_sd([m.loc[m["env"] == e, "mean"].to_numpy() for e in dict.fromkeys(m["env"])])
        sds.append((str(mode), "none (one seed per env)" if math.isnan(sd) else f"{sd:.3f}"))
    shown = sds[0][1] if len(sds) == 1 else ", ".join(f"{mode} {sd}" for mode, sd in sds)
    return (f"; its 'seeds (same SD)' uses the SD of its seeds within each env, pooled over the envs ({shown}), "
            "not its SD across envs, and so does 'seeds needed' between groups (over the envs both groups have)")


def pair_notes(per_seed: pd.DataFrame) -> list[str]:
    """Notes on the pairwise tests: pairs skipped for sharing no env, pairs restricted to shared envs."""
    skipped: dict[str, None] = {}
    partial: dict[str, None] = {}
    for _, m in per_seed.groupby("mode", sort=True):
        envs = {g: set(map(str, v)) for g, v in m.groupby("group")["env"]}
        for a, b in combinations(sorted(envs), 2):
            shared = envs[a] & envs[b]
            if not shared:
                skipped[f"{a} vs {b}"] = None
            elif shared != envs[a] or shared != envs[b]:
                partial[f"{a} vs {b} ({', '.join(sorted(shared))})"] = None
    notes = []
    if skipped:
        notes.append(f"no tests between groups that share no env: {', '.join(skipped)}")
    if partial:
        notes.append(f"tests use only the seeds of the envs both groups have: {', '.join(partial)}")
    return notes


def range_note(curves: pd.DataFrame, *, x: str = "episode", y: str = "return") -> str | None:
    """Which run limits the curves' common range, when it is under :data:`SHORT_RANGE` of the longest run."""
    spans = curves.dropna(subset=[y]).groupby("run_id")[x].agg(["min", "max"])
    if len(spans) < 2:
        return None
    start, stop = float(spans["min"].max()), float(spans["max"].min())
    width = spans["max"] - spans["min"]
    longest = int(width.idxmax())
    if width[longest] <= 0 or stop < start or (stop - start) >= SHORT_RANGE * width[longest]:
        return None
    limits, culprits = [], set()
    ends = sorted(int(r) for r in spans.index[spans["max"] == stop])
    if stop < spans["max"].max():
        culprits.update(ends)
        word = "ends" if len(ends) == 1 else "end"
        limits.append(f"run{'s' if len(ends) > 1 else ''} {_ids(ends, 4)} {word} at {x} {stop:g}")
    starts = sorted(int(r) for r in spans.index[spans["min"] == start])
    if start > spans["min"].min():
        culprits.update(starts)
        word = "starts" if len(starts) == 1 else "start"
        limits.append(f"run{'s' if len(starts) > 1 else ''} {_ids(starts, 4)} {word} at {x} {start:g}")
    share = 100 * (stop - start) / width[longest]
    shown = f"{share:.0f}" if share >= 1 or share == 0 else f"{share:.1g}"  # 0.47%: "0.5%", not "0%"
    lo, hi = spans.loc[longest, "min"], spans.loc[longest, "max"]
    them = "it" if len(culprits) == 1 else "them"
    return (
        f"curves cut to the common range {start:g}–{stop:g} of '{x}', {shown}% of the longest run "
        f"(run {longest}: {lo:g}–{hi:g}): {' and '.join(limits)}; leave {them} out for longer curves"
    )


def env_aucs(team: pd.DataFrame, runs: pd.DataFrame, *, x: str = "episode") -> tuple[dict[int, float], str, list[str]]:
    """Each run's normalised AUC with the runs' curves aligned per env (returns of different envs share no range:
    a group's area does not depend on another env's runs), how they were aligned, and notes on short ranges."""
    env_of = dict(zip(runs["id"].astype(int), runs["env"].astype(str), strict=True))
    envs = sorted({env_of[int(r)] for r in team["run_id"].unique()})
    per_run: dict[int, float] = {}
    hows, notes, single = [], [], []
    for env in envs:
        part = team[team["run_id"].astype(int).map(env_of) == env]
        prefix = f"{env}: " if len(envs) > 1 else ""
        curves = align_curves(part, x=x)
        hows.append(prefix + curves.how)
        short = range_note(part, x=x)
        if short:
            notes.append(prefix + short)
        if len(curves.grid) < 2:  # an "area" over one point is the first episode's return: not a learning curve
            single.append(env)
        else:
            per_run.update(zip(curves.run_ids, curves.auc().tolist(), strict=True))
    if single:
        which = "the runs' training curves" if len(envs) == 1 else f"the training curves of {', '.join(single)}"
        notes.append(f"no AUC: {which} share a single point (a run with one training episode cuts the common "
                     "range); leave that run out for an area under the curves")  # fmt: skip
    how = "; ".join(hows) if len(envs) == 1 else "aligned per env: " + "; ".join(hows)
    return per_run, how, notes


#: Keys of the ``attrs`` in which :func:`select_agent` and :func:`drop_replays` record what they left out, for
#: :func:`compare`'s notes (``export`` hands their frames to it as they are).
AGENT_ATTR = "rltool.no_agent"
REPLAYS_ATTR = "rltool.replays"


def _runs(ids: Sequence[int]) -> str:
    return f"run{'s' if len(ids) > 1 else ''} {_ids(sorted(ids))}"


def evaluations_hint(run_ids: Sequence[int], evaluations: dict[int, list[int]] | None,
                     skip: Sequence[int] = ()) -> str:
    """``; their evaluation games are in evaluation runs 33 (of run 6), ...: name those to include them`` for those
    of ``run_ids`` with ``rltool eval`` runs (other than ``skip``); '' when none has."""
    kids = {int(r): [k for k in sorted(evaluations[int(r)]) if k not in skip]
            for r in run_ids if (evaluations or {}).get(int(r))}  # fmt: skip
    kids = {p: k for p, k in kids.items() if k}
    if not kids:
        return ""
    n = sum(len(k) for k in kids.values())
    if len(kids) == 1:
        ((parent, k),) = kids.items()
        return (f"; run {parent}'s evaluation games are in its evaluation run{'s' if n > 1 else ''} "
                f"{', '.join(map(str, k))}: name {'it' if n == 1 else 'them'} to include them")  # fmt: skip
    listed = ", ".join(f"{', '.join(map(str, k))} (of run {p})" for p, k in sorted(kids.items()))
    return f"; their evaluation games are in evaluation runs {listed}: name those to include them"


def replays_hint(replays: Sequence[int]) -> str:
    """``; the filter left out evaluation runs ...`` (:func:`drop_replays`): where a filter's runs have no
    evaluation games, those runs may be the ones asked for; '' when it left out none."""
    if not replays:
        return ""
    n = len(replays)
    return (f"; the filter left out {n} evaluation run{'s' if n > 1 else ''} ({_ids(sorted(replays))}), replays "
            f"of stored runs' checkpoints: name {'it' if n == 1 else 'them'} to compare "
            f"{'its' if n == 1 else 'their'} evaluation games")  # fmt: skip


def left_out_notes(
    runs: pd.DataFrame,
    episodes: pd.DataFrame,
    per_seed: pd.DataFrame,
    modes: Sequence[str],
    *,
    no_agent: dict[str, Any] | None = None,
    evaluations: dict[int, list[int]] | None = None,
) -> tuple[list[str], set[int]]:
    """Notes naming the runs of ``runs`` in no row of ``per_seed``, and why: they lack the ``--agent``
    (``no_agent``: :func:`select_agent`'s record), have no episodes, or none in ``modes`` (then the modes they
    have and their evaluation runs); and the ids so named. Runs with training episodes only outside an
    ``--episodes`` range are not among them."""
    scored = set(per_seed["run_id"].astype(int))
    missing = [int(r) for r in runs["id"] if int(r) not in scored]
    notes: list[str] = []
    lacking = {int(r): a for r, a in (no_agent or {}).get("runs", {}).items()}
    agentless = [r for r in missing if r in lacking]
    if agentless:
        notes.append(no_agent_note({r: lacking[r] for r in agentless}, (no_agent or {}).get("agent")))
    # unique() first: a Python loop over every episode row cost about a second for 500,000 rows
    have = {int(r): tuple(sorted(set(map(str, m.unique())))) for r, m in episodes.groupby("run_id")["mode"]}
    rest = [r for r in missing if r not in lacking]
    empty = [r for r in rest if r not in have]
    if empty:
        notes.append(f"left out {_runs(empty)}: no episodes")
    other = [r for r in rest if r in have and not set(have[r]) & set(modes)]
    if other:
        by_have: dict[tuple, list[int]] = {}
        for r in other:
            by_have.setdefault(have[r], []).append(r)
        if len(by_have) == 1:
            ((modes_had, _),) = by_have.items()
            detail = f"{'it has' if len(other) == 1 else 'they have'} {', '.join(modes_had)}"
        else:
            detail = "; ".join(f"{_runs(ids)} {'has' if len(ids) == 1 else 'have'} {', '.join(m)}"
                               for m, ids in sorted(by_have.items(), key=lambda kv: min(kv[1])))  # fmt: skip
        named = runs["id"].astype(int).tolist()
        hint = evaluations_hint(other, evaluations, named) if set(modes) & set(EVAL_MODES) else ""
        notes.append(f"left out {_runs(other)}: no {' or '.join(modes)} episodes ({detail}){hint}")
    return notes, set(agentless) | set(empty) | set(other)


def no_agent_note(lacking: dict[int, Any], asked: str | None) -> str:
    """``left out runs 16, 17: no agent 'agent_0' (their agents: agent)`` for the runs ``lacking`` maps to their
    agents (:func:`select_agent`'s record)."""
    ids = sorted(lacking)
    theirs = sorted(set().union(*(set(a) for a in lacking.values())))
    return (f"left out {_runs(ids)}: no agent '{asked}' ({'its' if len(ids) == 1 else 'their'} agents: "
            f"{', '.join(theirs) or 'none'})")  # fmt: skip


def evaluation_runs(store: Any, run_ids: Sequence[int]) -> dict[int, list[int]]:
    """Run id -> its completed ``rltool eval`` runs, for those of ``run_ids`` that have any (the evaluation games
    of a run's checkpoints are stored in those, not in the run); for :func:`compare`'s notes."""
    from rltool.store import read

    wanted = {int(r) for r in run_ids}
    every = read.runs(store, status=COMPLETED)
    out: dict[int, list[int]] = {}
    for rid, parent, config in zip(every["id"].astype(int), every["parent_id"], every["config"], strict=True):
        if not pd.isna(parent) and int(parent) in wanted and (config or {}).get("evaluation"):
            out.setdefault(int(parent), []).append(rid)
    return {p: sorted(k) for p, k in out.items()}


MIN_SEEDS = 3  # below this a group's bootstrap CI collapses and the tests have (almost) no power


def few_seeds_note(sizes: Iterable[tuple[Any, Any, Any]], *, power_option: str = "--power DIFF") -> str | None:
    """The note on groups of fewer than :data:`MIN_SEEDS` seeds, from (group, mode, seeds) triples, as compare,
    export and plot profile say it; ``power_option`` is how the command at hand asks for the seeds needed."""
    few = [f"{g} ({m}): {int(n)}" for g, m, n in sizes if int(n) < MIN_SEEDS]
    if not few:
        return None
    return (f"fewer than {MIN_SEEDS} seeds in {', '.join(few)}; their CIs collapse and the tests have little or no "
            f"power: run more seeds ('{power_option}' says how many)")  # fmt: skip


def window_notes(per_seed: pd.DataFrame, window: int | None,
                 episode_range: tuple[int, int] | None = None) -> list[str]:
    """Say when the training window is longer than some runs (their rows then average early training in), or
    when some runs end inside the episode range (their rows cover only its start)."""
    train = per_seed[per_seed["mode"] == "train"]
    if episode_range is not None:
        first, last = episode_range
        short = train[train["n"] < last - first + 1]
        if short.empty:
            return []
        low = short.sort_values("n").iloc[0]
        return [f"{len(short)} of {len(train)} runs have fewer than {last - first + 1} training episodes in "
                f"{first}-{last} (fewest: run {int(low['run_id'])}, {int(low['n'])})"]  # fmt: skip
    if window is None:
        return []
    short = train[train["n"] < window]
    if short.empty:
        return []
    first = short.sort_values("n").iloc[0]
    return [f"{len(short)} of {len(train)} runs have fewer than {window} training episodes (shortest: run "
            f"{int(first['run_id'])}, {int(first['n'])}); their rows cover the whole run, early training "
            "included"]  # fmt: skip


def scored_episodes(window: int | None, episodes: str | None) -> tuple[int, tuple[int, int] | None]:
    """``--window`` (default 100) and ``--episodes FIRST-LAST`` checked together: the window and the range to
    score (None: the last ``window`` training episodes); giving both, or a window below 1, is a usage error."""
    if window is not None and episodes is not None:
        raise UsageError("give --window (the last K training episodes) or --episodes FIRST-LAST, not both")
    if window is not None and window < 1:
        raise UsageError(f"--window {window} must be >= 1")
    return (100 if window is None else window), (parse_episode_range(episodes) if episodes is not None else None)


def parse_episode_range(text: str) -> tuple[int, int]:
    """``FIRST-LAST`` (training episode numbers, both counted, from 1) as a pair; a usage error otherwise."""
    first, sep, last = text.partition("-")
    try:
        lo, hi = int(first), int(last)
    except ValueError:
        lo = hi = 0
        sep = ""
    if not sep or lo < 1 or hi < lo:
        raise UsageError(f"--episodes '{text}' must be FIRST-LAST with 1 <= FIRST <= LAST, e.g. 501-1000")
    return lo, hi


def check_target(target: float | None) -> None:
    """Refuse a ``--target`` that is NaN or infinite: the optimality gap it sets would be NaN or infinite."""
    if target is not None and not math.isfinite(target):
        raise UsageError(f"--target {target:g} must be a finite number: the score the optimality gap falls short of")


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
    include_incomplete: bool = False,
    episode_range: tuple[int, int] | None = None,
    power_option: str = "--power DIFF",
    evaluations: dict[int, list[int]] | None = None,
) -> dict[str, Any]:
    """Every table of ``rltool compare``: seeds, groups, pairs, how the curves were aligned, and notes.

    Only completed runs count unless ``include_incomplete``; ``notes`` says what was left out or pooled.
    ``episode_range`` scores the training episodes so numbered instead of the last ``window``. ``power_option`` is
    how the command printing the notes asks for the seeds needed (``rltool compare --power DIFF`` where it cannot).
    ``evaluations`` (:func:`evaluation_runs`) names the eval runs of runs left out for lacking an evaluation mode;
    what :func:`select_agent` and :func:`drop_replays` left out, they record in the frames' ``attrs``.
    """
    check_target(target)
    if runs.empty:
        raise UsageError("no runs match; check the ids or filters (see 'rltool runs')")
    no_agent = episodes.attrs.get(AGENT_ATTR)
    replays = list(runs.attrs.get(REPLAYS_ATTR, ()))
    runs, status_note = completed_runs(runs, include_incomplete=include_incomplete)
    notes = [status_note] if status_note else []
    episodes = episodes[episodes["run_id"].isin(runs["id"].astype(int))]
    per_seed = seed_table(runs, episodes, by=by, window=window, modes=modes, episode_range=episode_range)
    if per_seed.empty:
        within = f" within training episodes {episode_range[0]}-{episode_range[1]}" if episode_range else ""
        have = sorted(set(episodes["mode"].astype(str))) if len(episodes) else []
        hint = f" (they have {', '.join(have)}: --mode {'|'.join(have)})" if have else ""
        train = episodes[episodes["mode"] == "train"]
        if episode_range is not None and "train" in modes and len(train):
            last = train.groupby("run_id")["episode"].max()
            if last.max() < episode_range[0]:  # the range, not the mode, is what the runs lack
                raise UsageError(f"no selected run reaches training episode {episode_range[0]} (the longest, run "
                                 f"{int(last.idxmax())}, has {int(last.max())}); give --episodes within it")
        if set(modes) & set(EVAL_MODES):
            named = runs["id"].astype(int).tolist()
            hint += replays_hint(replays) + evaluations_hint(named, evaluations, [*named, *replays])
        raise UsageError(f"the selected runs have no episodes in mode {', '.join(modes)}{within}{hint}")
    left, noted = left_out_notes(runs, episodes, per_seed, modes, no_agent=no_agent, evaluations=evaluations)
    notes += (left + mixing_notes(runs, per_seed, by=by, power_diff=power_diff)
              + pair_notes(per_seed) + window_notes(per_seed, window, episode_range))  # fmt: skip
    if episode_range is not None and "train" in modes:
        scored = set(per_seed.loc[per_seed["mode"] == "train", "run_id"].astype(int))
        missing = sorted(set(runs["id"].astype(int)) - scored - noted)
        if missing:
            notes.append(f"left out run{'s' if len(missing) > 1 else ''} {_ids(missing)}: no training episodes in "
                         f"{episode_range[0]}-{episode_range[1]}")  # fmt: skip
    pooled = pooled_agents_note(episodes)
    if pooled:
        notes.append(pooled)
    auc: dict[str, tuple[float, float]] | None = None
    how = "no training episodes: no learning curve"
    # Curves and AUC over the runs the tables compare (with --mode both, runs without evaluations are not).
    train = episodes[(episodes["mode"] == "train") & episodes["run_id"].isin(per_seed["run_id"])]
    if not train.empty:
        per_run, how, curve_notes = env_aucs(team_episodes(train), runs, x=align)
        notes += curve_notes
        if per_run:
            labels = dict(zip(runs["id"].astype(int), group_key(runs, by), strict=True))
            members: dict[str, list[int]] = {}
            for rid in sorted(set(train["run_id"].astype(int))):
                members.setdefault(labels[rid], []).append(rid)
            auc = {}  # a group with a run of no area (its env's curves share one point) gets none
            for g, rids in members.items():
                v = np.array([per_run.get(r, math.nan) for r in rids])
                auc[g] = (math.nan, math.nan) if np.isnan(v).any() else (
                    float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else math.nan)
    groups = group_table(per_seed, target=target, auc=auc, n_boot=n_boot, seed=seed, power_diff=power_diff)
    pairs = pair_table(per_seed, n_boot=n_boot, seed=seed, power_diff=power_diff)
    few = few_seeds_note(zip(groups["group"], groups["mode"], groups["n_seeds"], strict=True) if len(groups) else [],
                         power_option=power_option)  # fmt: skip
    if few:
        notes.append(few)
    return {
        "by": by,
        "window": None if episode_range else window,
        "episodes": list(episode_range) if episode_range else None,
        "modes": list(modes),
        "target": target,
        "n_boot": n_boot,
        "seed": seed,
        "method": METHOD,
        "alignment": how,
        "seeds": per_seed,
        "groups": groups,
        "pairs": pairs,
        "notes": notes,
    }


def _lookup(run: pd.Series, key: str) -> tuple[bool, Any]:
    """The value of a ``--set`` key for one run: ``env.X`` (env param), ``algo.X``, ``config.A.B``, or, bare as
    ``rltool run --set`` takes it, the algo's param of that name, else the env's (:func:`check_set_keys` refuses a
    bare key that is both)."""
    if key.startswith("env."):
        blob, path = run["env_params"] or {}, key[4:]
    elif key.startswith("algo."):
        blob, path = run["algo_params"] or {}, key[5:]
    elif key.startswith("config."):
        blob, path = run["config"] or {}, key[7:]
    else:
        found = _lookup(run, "algo." + key)
        return found if found[0] else _lookup(run, "env." + key)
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


def _set_keys(runs: pd.DataFrame) -> list[str]:
    """Every ``--set`` key some run has: algo params bare, ``env.KEY``, ``config.A.B``."""
    keys: set[str] = set()
    for _, run in runs.iterrows():
        keys.update(_keys(run["algo_params"] or {}))
        keys.update("env." + k for k in _keys(run["env_params"] or {}))
        keys.update("config." + k for k in _keys(run["config"] or {}))
    return sorted(keys)


def check_set_keys(runs: pd.DataFrame, sets: dict[str, str]) -> None:
    """A ``--set`` key none of ``runs`` has is a usage error naming the closest key; so is a bare key that is an env
    parameter and an algo parameter of the selected runs (``rltool run`` refuses it too): which one it filters on
    would be a guess, so the error names ``env.KEY`` and ``algo.KEY``."""
    for key in sets:
        if not key.startswith(("env.", "algo.", "config.")):
            homes = [h for h in ("env", "algo") if any(_lookup(run, f"{h}.{key}")[0] for _, run in runs.iterrows())]
            if len(homes) == 2:
                raise UsageError(f"--set {key}: '{key}' is both an env and an algo parameter of the selected runs; "
                                 f"write env.{key} or algo.{key}")  # fmt: skip
        if any(_lookup(run, key)[0] for _, run in runs.iterrows()):
            continue
        known = _set_keys(runs)
        known += [k[4:] for k in known if k.startswith("env.")]  # bare, as a bare key finds them
        close = difflib.get_close_matches(key, known, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise UsageError(f"--set {key}: no parameter '{key}' in the selected runs{hint} (a bare key is an algo or "
                         "env param; or algo.KEY, env.KEY, config.KEY)")  # fmt: skip


def select_runs(runs: pd.DataFrame, sets: dict[str, str]) -> pd.DataFrame:
    """Runs whose parameters match every ``key=value`` (keys as in ``rltool run --set``); a key that none
    of the runs has is a usage error (see :func:`check_set_keys`), not an empty selection."""
    if not sets or runs.empty:
        return runs
    check_set_keys(runs, sets)
    keep = []
    for _, run in runs.iterrows():
        ok = True
        for key, wanted in sets.items():
            found, value = _lookup(run, key)
            ok = ok and found and _same(value, wanted)
        keep.append(ok)
    return runs[np.asarray(keep, dtype=bool)]


def filter_words(*, sets: dict[str, str] | None = None, **filters: str | None) -> str:
    """The filters a selection was made with, in a note's words: ``env 'x' and tag 'y' and --set k=v``."""
    return " and ".join([f"{k} {v!r}" for k, v in filters.items() if v]
                        + [f"--set {k}={v}" for k, v in (sets or {}).items()])  # fmt: skip


def not_selected_note(named: Sequence[int], kept: Iterable[int], which: str) -> str | None:
    """The note on runs named on the command line that the filters (``which``, :func:`filter_words`) left out."""
    pool = {int(i) for i in kept}
    left = [str(i) for i in dict.fromkeys(named) if i not in pool]
    return f"left out run{'s' if len(left) > 1 else ''} {', '.join(left)}: not of {which}" if left else None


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
    include_incomplete: bool = False,
    agent: str | None = None,
    episode_range: tuple[int, int] | None = None,
) -> dict[str, Any]:
    """Select runs by ids/names and filters through the read API, then :func:`compare` them (one ``agent``'s
    episodes when given: the players of a competitive game should not be averaged)."""
    from rltool.store import read

    ids = [read.resolve_run(store, r) for r in refs] if refs else None
    runs = read.runs(store, ids=ids, env=env, algo=algo, tag=tag, sweep=sweep)
    runs = select_runs(runs, sets or {}).sort_values("id").reset_index(drop=True)
    replays: list[str] = []
    if not refs:
        runs, replays = drop_replays(runs)
    elif not runs.empty:  # named, but not what the filters select
        which = filter_words(env=env, algo=algo, sweep=sweep, tag=tag, sets=sets)
        replays += [n for n in [not_selected_note(ids or [], runs["id"].astype(int), which)] if n]
    if runs.empty:
        misses = read.filter_misses(store, env=env, algo=algo, sweep=sweep, tag=tag)
        why = "; ".join(misses) if misses else "no runs match; check the ids or filters"
        raise UsageError(f"{why} (see 'rltool runs')")
    episodes = read.episodes(
        store, runs["id"].astype(int).tolist(),
        columns=("run_id", "mode", "agent", "episode", "step", "return", "length", "success"),
    )  # fmt: skip
    episodes = select_agent(episodes, agent)
    evaluations = evaluation_runs(store, runs["id"].astype(int).tolist()) if set(modes) & set(EVAL_MODES) else None
    result = compare(
        runs,
        episodes,
        evaluations=evaluations,
        by=by,
        window=window,
        modes=modes,
        target=target,
        power_diff=power_diff,
        align=align,
        n_boot=n_boot,
        seed=seed,
        include_incomplete=include_incomplete,
        episode_range=episode_range,
    )
    grids = {json.dumps((c or {}).get("grid") or {}, sort_keys=True) for c in runs["config"]}
    hint = ["these runs come from a --grid sweep: --by grid compares its combinations"] \
        if by != "grid" and len(grids) > 1 and "{}" not in grids else []  # fmt: skip
    units = step_units_note(store, runs["id"].astype(int).tolist(), "the curves aligned on steps hold steps") \
        if align == "step" else None  # fmt: skip
    result["notes"] = replays + hint + list(result.get("notes", [])) + ([units] if units else [])
    return result


def step_units_note(store: Any, run_ids: Sequence[int], how: str) -> str | None:
    """A note when some runs count a step once per acting agent and others once per env step (a shared policy
    beside e.g. ``random`` on one multi-agent env), so that one step axis holds two units; ``how`` says what the
    figure or table does with the steps."""
    from rltool.store import read

    ids = [int(r) for r in dict.fromkeys(run_ids)]
    agent_steps = read.agent_step_runs(store, ids)
    if not agent_steps or len(agent_steps) == len(ids):
        return None
    env_steps = [r for r in ids if r not in agent_steps]
    verb = "counts" if len(agent_steps) == 1 else "count"
    return (f"{_runs(sorted(agent_steps))} {verb} a step once per acting agent (agent-steps), "
            f"{_runs(env_steps)} once per env step: {how} in two units (apart by the number of agents)")


def pooled_agents_note(episodes: pd.DataFrame) -> str | None:
    """A note when some run's episodes hold several agents, whose returns are then averaged per game: the agents of
    those runs only, and which runs they are when some of the others are single-agent."""
    if not len(episodes):
        return None
    per_run = episodes.groupby("run_id")["agent"].agg(lambda a: sorted(set(map(str, a.unique()))))
    multi = per_run[per_run.map(len) > 1]
    if multi.empty:
        return None
    agents = sorted(set().union(*multi))
    which = "" if len(multi) == len(per_run) else \
        f" of the multi-agent run{'s' if len(multi) > 1 else ''} {_ids(sorted(multi.index.astype(int)))}"  # fmt: skip
    return (f"returns are averaged over the agents {', '.join(agents)} of each game{which}; --agent NAME "
            "takes one (for a competitive game, the only meaningful choice)")  # fmt: skip


def select_agent(episodes: pd.DataFrame, agent: str | None) -> pd.DataFrame:
    """Only ``agent``'s episodes (``--agent``; all when None); an agent the runs do not have is a usage error
    naming the ones they have, with the closest. The runs without it, and their agents, are recorded in the
    result's ``attrs[AGENT_ATTR]`` (``{"agent": ..., "runs": {run_id: [agents]}}``) for :func:`compare`'s note."""
    if agent is None:
        return episodes
    stored = sorted(map(str, episodes["agent"].unique()))
    if agent not in stored:
        close = difflib.get_close_matches(agent, stored, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise UsageError(f"--agent {agent!r}: the selected runs have agents {', '.join(stored) or 'none'}{hint}")
    agents = episodes.groupby("run_id")["agent"].agg(lambda a: sorted(set(map(str, a.unique()))))
    out = episodes[episodes["agent"] == agent]
    out.attrs[AGENT_ATTR] = {"agent": agent, "runs": {int(r): a for r, a in agents.items() if agent not in a}}
    return out


class Stages(dict[int, int]):
    """Run id -> parent id of the ``--from`` stages :func:`continued_from` finds; ``fresh`` holds those that started
    from new weights with their parent's seed (they replay its random stream)."""

    def __init__(self, items: dict[int, int] | None = None, fresh: set[int] | None = None,
                 replays: dict[int, str] | None = None) -> None:
        super().__init__(items or {})
        self.fresh = frozenset(fresh or ())
        #: ``rltool eval`` runs among them: run id -> the parent's checkpoint they replay.
        self.replays = dict(replays or {})


def continued_from(runs: pd.DataFrame) -> Stages:
    """Run id -> parent id of each ``--from`` stage among ``runs`` whose parent is among them too and that is no
    seed of its own: it continued from the parent's trained weights, or it is a ``fresh`` stage (its parent kept no
    checkpoint: new weights) with the parent's seed, whose episodes replay the parent's first ones. A fresh stage
    with another seed is an independent seed."""
    if runs.empty or "parent_id" not in runs:
        return Stages()
    seed_of = dict(zip(runs["id"].astype(int), runs["seed"], strict=True)) if "seed" in runs else {}
    out: dict[int, int] = {}
    fresh: set[int] = set()
    replays: dict[int, str] = {}
    for rid, parent, config in zip(runs["id"].astype(int), runs["parent_id"], runs["config"], strict=True):
        if pd.isna(parent) or int(parent) not in seed_of or not isinstance(config, dict):
            continue
        evaluation = config.get("evaluation")
        if isinstance(evaluation, dict):  # an `rltool eval` run: the parent's own weights, played again
            out[rid] = int(parent)
            replays[rid] = str(evaluation.get("checkpoint") or "final")
            continue
        lineage = config.get("lineage")
        if not isinstance(lineage, dict):
            continue
        if lineage.get("kind") != "fresh":
            out[rid] = int(parent)
        elif _same_seed(seed_of.get(rid), seed_of.get(int(parent))):
            out[rid] = int(parent)
            fresh.add(rid)
    return Stages(out, fresh, replays)


def _same_seed(a: Any, b: Any) -> bool:
    if a is None or b is None or pd.isna(a) or pd.isna(b):
        return False
    return str(a) == str(b)


def _stage_what(child: int, parent: int, stages: Stages) -> str:
    """What a stage is, in a note's words: it continues its parent, or it repeats its seed from new weights (an
    evaluation run: it replays the parent's checkpoint)."""
    if child in stages.replays:
        return f"run {child} replays run {parent}'s {stages.replays[child]} checkpoint (an rltool eval run)"
    if child in stages.fresh:
        return f"run {child} repeats run {parent}'s seed from new weights (a fresh --from stage: it replays run " \
               f"{parent}'s random stream)"  # fmt: skip
    return f"run {child} continues run {parent} (a --from stage, from its trained weights)"


def stage_note(stages: dict[int, int]) -> str | None:
    """Say which selected runs continue another selected run or repeat its seed (:func:`continued_from`): counted
    as seeds, they are not independent ones."""
    if not stages:
        return None
    if not isinstance(stages, Stages):
        stages = Stages(stages)
    listed = "; ".join(_stage_what(child, parent, stages) for child, parent in sorted(stages.items()))
    if len(stages) == 1:
        return f"{listed}: not an independent seed, though counted as one"
    return f"{listed}: not independent seeds, though counted as such"


def drop_replays(runs: pd.DataFrame) -> tuple[pd.DataFrame, list[str]]:
    """Leave out what a filter picks that is no seed of its own: ``rltool eval`` runs (they carry their parent's
    tags), a replay of a stored run's checkpoint, and ``--from`` stages whose parent is selected too (they carry
    its tags and continue from its trained weights or, fresh, repeat its seed). Named by id, they count."""
    notes: list[str] = []
    is_replay = [bool((c or {}).get("evaluation")) for c in runs["config"]] if len(runs) else []
    ids = runs["id"].astype(int).tolist() if len(runs) else []
    if any(is_replay):
        mask = np.asarray(is_replay, dtype=bool)
        left = ", ".join(str(int(i)) for i in runs.loc[mask, "id"])
        notes.append(f"left out {int(mask.sum())} evaluation run{'s' if mask.sum() > 1 else ''} ({left}): replays "
                     "of stored runs' checkpoints, not seeds; name them (with --mode deterministic, stochastic or "
                     "both: they play evaluation games only) to include them")  # fmt: skip
        runs = runs[~mask].reset_index(drop=True)
    stages = continued_from(runs)
    if stages:
        if len(stages) == 1:
            ((child, parent),) = stages.items()
            if child in stages.fresh:
                notes.append(f"left out run {child}, a fresh --from stage of run {parent} (it repeats run {parent}'s "
                             "seed from new weights, so it replays its random stream: not a seed); name it to include "
                             "it")  # fmt: skip
            else:
                notes.append(f"left out run {child}, a --from stage of run {parent} (continued from its trained "
                             "weights, not a seed); name it to include it")  # fmt: skip
        else:
            listed = ", ".join(
                f"{child} (a fresh --from stage repeating run {parent}'s seed)" if child in stages.fresh
                else f"{child} (a --from stage of run {parent})" for child, parent in sorted(stages.items())
            )  # fmt: skip
            why = ("repeating their parents' seeds from new weights" if len(stages.fresh) == len(stages)
                   else "continued from their parents' trained weights"
                   + (" or repeating their seeds from new weights" if stages.fresh else ""))  # fmt: skip
            notes.append(f"left out runs {listed}: {why}, not seeds; name them to include them")
        runs = runs[~runs["id"].astype(int).isin(list(stages))].reset_index(drop=True)
    if any(is_replay):  # for compare's error when the runs kept have no evaluation games
        runs.attrs[REPLAYS_ATTR] = sorted(int(i) for i, r in zip(ids, is_replay, strict=True) if r)
    return runs, notes
