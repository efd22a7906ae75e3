"""The read API: stored runs as pandas DataFrames (the analysis layer's only door into the DB)."""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from sqlalchemy import Select, and_, column, func, or_, select, table

from rltool.errors import RunNotFound, StoreError
from rltool.store.db import Store
from rltool.store.models import (
    DELETED,
    MODES,
    N_FIRED_DTYPE,
    STRENGTH_DTYPE,
    Artifact,
    Episode,
    EpisodeRules,
    Event,
    Metric,
    Run,
)
from rltool.store.runs import presumed_crashed, reap_crashed, sha256_of

RUN_COLUMNS = (
    "id", "name", "env", "algo", "seed", "status", "config", "env_params", "algo_params", "versions",
    "tags", "parent_id", "sweep_id", "host", "pid", "created_at", "started_at", "finished_at",
    "heartbeat_at", "n_episodes", "n_steps", "error",
)  # fmt: skip


def _json(value: Any) -> Any:
    if isinstance(value, str):
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value
    return value


def is_evaluation(config: Any) -> bool:
    """True for the config of an evaluation run (``rltool eval``'s child run), which trains nothing."""
    config = _json(config)
    return isinstance(config, dict) and bool(config.get("evaluation"))


def resolve_run(store: Store, ref: str | int, *, training: bool = False) -> int:
    """Run id from an id, a name or ``latest``; raises :class:`RunNotFound` with close names. ``training``:
    ``latest`` is the newest training run, not an evaluation (``rltool eval``) child, for the commands that need
    one to play or repeat."""
    ref_s = str(ref).strip()
    kept = Run.status != DELETED
    with store.engine.connect() as conn:
        if ref_s == "latest":
            rid = conn.execute(select(func.max(Run.id)).where(kept)).scalar()
            if rid is None:
                raise RunNotFound("no runs stored yet in this database; start one with 'rltool run ENV ALGO'")
            if not training:
                return int(rid)
            for rid, config in conn.execute(select(Run.id, Run.config).where(kept).order_by(Run.id.desc())):
                if not is_evaluation(config):
                    return int(rid)
            raise RunNotFound("no training run stored yet in this database, only evaluations; start one with "
                              "'rltool run ENV ALGO'")
        if ref_s.isdigit():
            found = conn.execute(select(Run.id, Run.status).where(Run.id == int(ref_s))).first()
            if found is not None and found.status == DELETED:
                raise RunNotFound(f"run {found.id} was deleted ('rltool rm'): its episodes are gone, and the files "
                                  "in its database's own folders; its row is kept so that the id is not reused "
                                  "('rltool runs --status deleted')")
            if found is not None:
                return int(found.id)
        rid = conn.execute(select(func.max(Run.id)).where(Run.name == ref_s, kept)).scalar()
        if rid is not None:
            return int(rid)
        names = [n for (n,) in conn.execute(select(Run.name).where(Run.name.is_not(None), kept).distinct())]
    import difflib

    close = difflib.get_close_matches(ref_s, [*names, "latest"], n=1)
    hint = f"; did you mean '{close[0]}'?" if close else "; use an id, a name or 'latest' (see 'rltool runs')"
    raise RunNotFound(f"no run '{ref_s}'{hint}")


Filter = str | Sequence[str] | None


def _values(value: Filter) -> list[str]:
    """A filter's values: none (None or empty), one (a string) or several."""
    if not value:
        return []
    return [value] if isinstance(value, str) else [v for v in value if v]


def runs(
    store: Store,
    *,
    ids: Sequence[int] | None = None,
    env: Filter = None,
    algo: Filter = None,
    status: Filter = None,
    tag: Filter = None,
    sweep: Filter = None,
    limit: int | None = None,
) -> pd.DataFrame:
    """Runs matching the filters, newest first, at most ``limit`` (``None`` = all) of them.

    A filter takes one value or several: a run has any of the envs, algos, statuses and sweeps given, and every
    tag given. Stale ``running`` rows are first marked ``crashed`` (in a read-only file only in what is returned,
    with the counts of their stored episodes); a negative ``limit`` is a ``ValueError``.
    """
    if limit is not None and limit < 0:
        raise ValueError(f"limit must be >= 0 or None, got {limit}")
    reap_crashed(store)
    presumed = presumed_crashed(store)
    q: Select = select(*[getattr(Run, c) for c in RUN_COLUMNS]).order_by(Run.id.desc())
    if ids:
        q = q.where(Run.id.in_(list(ids)))
    for col, value in ((Run.env, env), (Run.algo, algo), (Run.sweep_id, sweep)):
        if _values(value):
            q = q.where(col.in_(_values(value)))
    statuses = _values(status)
    if statuses:
        wanted = []
        for one in dict.fromkeys(statuses):
            if one == "crashed" and presumed:
                wanted.append(or_(Run.status == one, Run.id.in_(list(presumed))))
            elif one == "running" and presumed:
                wanted.append(and_(Run.status == one, Run.id.not_in(list(presumed))))
            else:
                wanted.append(Run.status == one)
        q = q.where(or_(*wanted))
    elif not ids:  # deleted runs are tombstones: listed only when asked for, or by id
        q = q.where(Run.status != DELETED)
    with store.engine.connect() as conn:
        rows = [dict(r._mapping) for r in conn.execute(q)]
    for r in rows:
        for key in ("config", "env_params", "algo_params", "versions", "tags"):
            r[key] = _json(r[key])
        r.update(presumed.get(r["id"], {}))
    tags = _values(tag)
    if tags:
        rows = [r for r in rows if all(t in (r["tags"] or []) for t in tags)]
    if limit is not None:
        rows = rows[:limit]
    return pd.DataFrame(rows, columns=list(RUN_COLUMNS))


#: Run columns whose distinct values :func:`stored_values` lists (for "did you mean" hints).
_VALUE_COLUMNS = ("name", "env", "algo", "status", "sweep_id")


def stored_values(store: Store, column: str) -> list[str]:
    """Distinct non-null values of a run column (env, algo, name, status, sweep_id), sorted: for hints on a
    filter that matches nothing."""
    if column not in _VALUE_COLUMNS:
        raise ValueError(f"unknown run column '{column}'; valid: {', '.join(_VALUE_COLUMNS)}")
    col = getattr(Run, column)
    with store.engine.connect() as conn:
        return sorted(str(v) for (v,) in conn.execute(select(col).where(col.is_not(None)).distinct()))


def filter_misses(store: Store, **filters: Filter) -> list[str]:
    """One phrase per filter value (env, algo, sweep, tag; one or several each) that no stored run has, naming the
    stored values (the first ten) and the closest one: for the error of a command whose filters matched nothing."""
    import difflib

    out = []
    for field, given in filters.items():
        values = _values(given)
        if not values:
            continue
        if field == "tag":
            stored = sorted({t for tags in runs(store)["tags"] for t in (tags or [])})
        else:
            stored = stored_values(store, "sweep_id" if field == "sweep" else field)
        for value in dict.fromkeys(values):
            if value in stored:
                continue
            if not stored:
                out.append(f"no run has a{'n' if field[0] in 'ae' else ''} {field}")
                break
            shown = ", ".join(stored[:10]) + (f", … ({len(stored)} in all)" if len(stored) > 10 else "")
            close = difflib.get_close_matches(value, stored, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            out.append(f"no run has {field} '{value}' (stored: {shown}{hint})")
    return out


def run(store: Store, run_id: int) -> dict[str, Any]:
    """One run as a dict (every column)."""
    df = runs(store, ids=[run_id])
    if df.empty:
        raise RunNotFound(f"no run with id {run_id}")
    return df.iloc[0].to_dict()


_EPISODE_COLUMNS = (
    "run_id", "mode", "agent", "episode", "step", "return", "length", "td_n", "td_mean", "td_std", "td_min",
    "td_max", "td_abs_mean", "learning", "success", "terminated", "wall_s", "extra",
)  # fmt: skip


_INT_COLUMNS = {"run_id", "episode", "step", "length", "td_n"}
_BOOL_COLUMNS = {"learning", "success", "terminated"}
_KEY_COLUMNS = ("run_id", "mode", "agent")


def episodes(
    store: Store,
    run_ids: int | Iterable[int],
    *,
    mode: str | None = None,
    agent: str | None = None,
    columns: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Episode rows (1-based ``episode`` per run, mode and agent), ordered by run, mode, agent, episode.

    ``columns`` limits the fetch to what the caller needs.  Rows are fetched per (run, mode, agent)
    through the unique index and converted column by column, which keeps 500k rows to about a second.
    """
    ids = [run_ids] if isinstance(run_ids, int) else [int(i) for i in run_ids]
    cols = list(columns) if columns is not None else list(_EPISODE_COLUMNS)
    unknown = [c for c in cols if c not in _EPISODE_COLUMNS]
    if unknown:
        raise ValueError(f"unknown episode columns {unknown}; valid: {', '.join(_EPISODE_COLUMNS)}")
    t = Episode.__table__
    value_cols = [c for c in cols if c not in _KEY_COLUMNS]
    groups_q = select(t.c.run_id, t.c.mode, t.c.agent).where(t.c.run_id.in_(ids)).distinct()
    if mode:
        groups_q = groups_q.where(t.c.mode == mode)
    if agent:
        groups_q = groups_q.where(t.c.agent == agent)
    prep = store.engine.dialect.identifier_preparer
    mark = "?" if store.engine.dialect.paramstyle == "qmark" else "%s"
    sql = (
        f"SELECT {', '.join(prep.quote(c) for c in value_cols) or '1'} FROM episodes "
        f"WHERE run_id = {mark} AND mode = {mark} AND agent = {mark} ORDER BY episode"
    )
    parts: dict[str, list] = {c: [] for c in cols}
    with store.engine.connect() as conn:
        groups = sorted(tuple(g) for g in conn.execute(groups_q))
        raw = conn.connection.dbapi_connection
        cur = raw.cursor()
        try:
            for run_id, mode_g, agent_g in groups:
                cur.execute(sql, (run_id, mode_g, agent_g))
                rows = cur.fetchall()
                n = len(rows)
                for key, value in zip(_KEY_COLUMNS, (run_id, mode_g, agent_g), strict=True):
                    if key in parts:
                        parts[key].append(np.full(n, value, dtype=np.int64 if key == "run_id" else object))
                if value_cols and n:
                    for c, values in zip(value_cols, zip(*rows, strict=True), strict=True):
                        parts[c].append(_column(c, values))
        finally:
            cur.close()
    data = {c: (np.concatenate(v) if v else _column(c, ())) for c, v in parts.items()}
    df = pd.DataFrame({c: data[c] for c in cols})
    for c in cols:
        if c in _BOOL_COLUMNS:
            df[c] = df[c].astype("boolean")
        elif c == "extra" and len(df) and df[c].map(lambda v: isinstance(v, str)).any():
            df[c] = df[c].map(_json)
    return df


def last_episodes(store: Store, run_id: int, n: int, *, columns: Sequence[str] | None = None) -> pd.DataFrame:
    """The last ``n`` episode numbers of each mode of a run, with the rows of every agent of those episodes.

    Modes come train first, then the evaluation modes (then any other, by name); rows within a mode by
    episode, then agent, so a two-agent run gives ``n`` × 2 rows per mode.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    cols = list(columns) if columns is not None else list(_EPISODE_COLUMNS)
    fetch = cols + [c for c in ("mode", "agent", "episode") if c not in cols]
    eps = episodes(store, run_id, columns=fetch)
    order = {m: i for i, m in enumerate(MODES)}
    parts = []
    for mode in sorted(eps["mode"].unique(), key=lambda m: (order.get(m, len(order)), m)):
        rows = eps[eps["mode"] == mode]
        keep = np.sort(rows["episode"].unique())[-n:]
        parts.append(rows[rows["episode"].isin(keep)].sort_values(["episode", "agent"], kind="stable"))
    out = pd.concat(parts) if parts else eps
    return out[cols].reset_index(drop=True)


def _column(name: str, values: Sequence[Any]) -> np.ndarray:
    """One fetched column as a numpy array of the right kind (NULL floats become NaN)."""
    if name in _INT_COLUMNS:
        return np.asarray(values, dtype=np.int64)
    if name in _BOOL_COLUMNS or name in ("extra", "mode", "agent"):
        return np.asarray(values, dtype=object)
    return np.asarray(values, dtype=np.float64)


def rule_firings(store: Store, run_id: int, *, mode: str | None = None) -> pd.DataFrame:
    """Per (agent, episode, rule): steps fired and strength sum, one row per rule that fired (long format)."""
    if store.rules_per_row:
        return _first_schema_rule_firings(store, run_id, mode=mode)
    t = EpisodeRules.__table__
    q = select(t.c.mode, t.c.agent, t.c.episode, t.c.rules, t.c.n_fired, t.c.strength_sum).where(
        t.c.run_id == run_id
    )
    if mode:
        q = q.where(t.c.mode == mode)
    with store.engine.connect() as conn:
        rows = conn.execute(q.order_by(t.c.agent, t.c.episode, t.c.mode)).all()
    lengths = np.array([len(r[3]) for r in rows], dtype=np.int64)
    parts = ([np.frombuffer(r[4], dtype=N_FIRED_DTYPE) for r in rows],
             [np.frombuffer(r[5], dtype=STRENGTH_DTYPE) for r in rows])  # fmt: skip
    df = pd.DataFrame(
        {
            "run_id": np.full(int(lengths.sum()), run_id, dtype=np.int64),
            "mode": np.repeat(np.array([r[0] for r in rows], dtype=object), lengths),
            "agent": np.repeat(np.array([r[1] for r in rows], dtype=object), lengths),
            "episode": np.repeat(np.array([r[2] for r in rows], dtype=np.int64), lengths),
            "rule": np.array([str(x) for r in rows for x in r[3]], dtype=object),
            "n_fired": np.concatenate(parts[0]).astype(np.int64) if rows else np.empty(0, dtype=np.int64),
            "strength_sum": np.concatenate(parts[1]).astype(np.float64) if rows else np.empty(0),
        }
    )
    return df.sort_values(["agent", "episode", "rule"], kind="stable", ignore_index=True)


#: The first schema's rule table (one row per rule that fired), read from a read-only store of that revision.
_RULE_ROWS = table("rule_firings", *(column(c) for c in ("run_id", "mode", "agent", "episode", "rule", "n_fired",
                                                          "strength_sum")))  # fmt: skip


def _first_schema_rule_firings(store: Store, run_id: int, *, mode: str | None = None) -> pd.DataFrame:
    """:func:`rule_firings` of a store at the first schema revision, whose rows are already one per rule."""
    t = _RULE_ROWS
    q = select(t.c.mode, t.c.agent, t.c.episode, t.c.rule, t.c.n_fired, t.c.strength_sum).where(t.c.run_id == run_id)
    if mode:
        q = q.where(t.c.mode == mode)
    with store.engine.connect() as conn:
        rows = conn.execute(q).all()
    df = pd.DataFrame(
        {
            "run_id": np.full(len(rows), run_id, dtype=np.int64),
            "mode": np.array([r[0] for r in rows], dtype=object),
            "agent": np.array([r[1] for r in rows], dtype=object),
            "episode": np.array([r[2] for r in rows], dtype=np.int64),
            "rule": np.array([str(r[3]) for r in rows], dtype=object),
            "n_fired": np.array([r[4] for r in rows], dtype=np.int64),
            "strength_sum": np.array([r[5] for r in rows], dtype=np.float64),
        }
    )
    return df.sort_values(["agent", "episode", "rule"], kind="stable", ignore_index=True)


def events(store: Store, run_id: int, *, kind: str | None = None) -> pd.DataFrame:
    """Events of a run (``change`` = true env changes, ``switch``, ``checkpoint``), by episode."""
    t = Event.__table__
    cols = ("run_id", "mode", "episode", "agent", "kind", "data")
    q = select(*[t.c[c] for c in cols]).where(t.c.run_id == run_id)
    if kind:
        q = q.where(t.c.kind == kind)
    q = q.order_by(t.c.episode, t.c.id)
    with store.engine.connect() as conn:
        df = pd.read_sql(q, conn)
    df["data"] = df["data"].map(_json)
    return df


def agent_step_runs(store: Store, run_ids: Iterable[int]) -> set[int]:
    """The runs among ``run_ids`` whose steps count once per acting agent (a ``step_unit`` event: shared-policy SB3
    on a multi-agent env); every other run counts env (game) steps."""
    ids = [int(r) for r in run_ids]
    if not ids:
        return set()
    t = Event.__table__
    q = select(t.c.run_id).where(t.c.run_id.in_(ids), t.c.kind == "step_unit").distinct()
    with store.engine.connect() as conn:
        return {int(r) for (r,) in conn.execute(q)}


def metrics(store: Store, run_ids: int | Iterable[int], *, key: str | None = None) -> pd.DataFrame:
    """Per-update scalars of a run (or of several, ordered by run, key and step)."""
    t = Metric.__table__
    ids = [int(run_ids)] if isinstance(run_ids, int | np.integer) else [int(r) for r in run_ids]
    q = select(t.c.run_id, t.c.step, t.c.key, t.c.value).where(t.c.run_id.in_(ids))
    if key:
        q = q.where(t.c.key == key)
    with store.engine.connect() as conn:
        return pd.read_sql(q.order_by(t.c.run_id, t.c.key, t.c.step), conn)


def artifacts(store: Store, run_id: int, *, kind: str | None = None) -> pd.DataFrame:
    """Files kept for a run (checkpoints, snapshots), oldest first; ``path`` is the file's absolute path (the
    store keeps it relative to the artifacts folder: :meth:`Store.artifact_file`)."""
    t = Artifact.__table__
    q = select(t.c.run_id, t.c.kind, t.c.step, t.c.episode, t.c.path, t.c.sha256, t.c.created_at).where(
        t.c.run_id == run_id
    )
    if kind:
        q = q.where(t.c.kind == kind)
    with store.engine.connect() as conn:
        df = pd.read_sql(q.order_by(t.c.id), conn)
    df["path"] = [str(store.artifact_file(p, int(r))) for p, r in zip(df["path"], df["run_id"], strict=True)]
    return df


def artifact_run(store: Store, path: str | Path, *, kind: str | None = None) -> int | None:
    """The run that keeps the file at ``path`` as an artifact (of ``kind``), or None when no row names it: what
    a file given by path came from."""
    target = Path(path).resolve()
    t = Artifact.__table__
    q = select(t.c.run_id, t.c.path)
    if kind:
        q = q.where(t.c.kind == kind)
    with store.engine.connect() as conn:
        rows = conn.execute(q.order_by(t.c.id)).all()
    for run_id, stored in rows:
        if Path(store.artifact_file(stored, int(run_id))).resolve() == target:
            return int(run_id)
    return None


def checkpoint_name(path: Any) -> str:
    """What a checkpoint file is called by (``final``, ``best``, ``step-N``): its name without folder or suffix."""
    return str(path).rsplit("/", 1)[-1].split(".")[0]


def verified_file(row: Mapping[str, Any]) -> str:
    """The path of an artifact row, once its file is known to be the one stored (same sha256).

    Raises :class:`StoreError` for a missing or replaced file: loading another run's weights silently is
    worse than stopping.
    """
    path = str(row["path"])
    if not Path(path).is_file():
        raise StoreError(f"run {row['run_id']}'s {row['kind']} file '{path}' is missing")
    stored = row.get("sha256")
    if stored and sha256_of(path) != stored:
        raise StoreError(
            f"run {row['run_id']}'s {row['kind']} file '{path}' changed after it was stored (sha256 differs): "
            "was it overwritten, e.g. by another database sharing RLTOOL_ARTIFACTS?"
        )
    return path


def counts(store: Store, run_id: int) -> dict[str, int]:
    """Row counts per table for a run."""
    out = {}
    with store.engine.connect() as conn:
        for name, model in (("episodes", Episode), ("episode_rules", EpisodeRules), ("events", Event),
                            ("metrics", Metric), ("artifacts", Artifact)):  # fmt: skip
            if name == "episode_rules" and store.rules_per_row:  # the first schema: its episodes with rule rows
                t = _RULE_ROWS
                keys = select(t.c.mode, t.c.agent, t.c.episode).where(t.c.run_id == run_id).distinct().subquery()
                out[name] = int(conn.execute(select(func.count()).select_from(keys)).scalar() or 0)
                continue
            out[name] = int(conn.execute(select(func.count()).where(model.run_id == run_id)).scalar() or 0)
    return out


def lineage(store: Store, run_id: int) -> list[dict[str, Any]]:
    """The chain of ancestors of a run, root first, then the run itself."""
    chain = []
    seen = set()
    current: int | None = run_id
    while current is not None and current not in seen:
        seen.add(current)
        r = run(store, current)
        chain.append(r)
        pid = r.get("parent_id")
        current = int(pid) if pid is not None and pid == pid else None
    return list(reversed(chain))
