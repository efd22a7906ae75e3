"""``rltool diff RUN RUN...``: what differs between stored runs (env, algo, seed, budget, every param, versions)."""

from __future__ import annotations

import json
from typing import Annotated, Any

import typer

from rltool.cli.common import DbOption, JsonOption, console, open_db, print_table


def flat(row: dict[str, Any]) -> dict[str, Any]:
    """One run as ``key → value``: run fields, budget (a training run's) and final evaluation, the checkpoint an
    evaluation run replayed (``evaluation.X``), what its params resolved to (``sources.X``), ``env.X``/``algo.X``
    params, ``versions.X``."""
    cfg = row.get("config") or {}
    out: dict[str, Any] = {k: row.get(k) for k in ("name", "env", "algo", "seed", "status", "n_episodes", "n_steps")}
    out["tags"] = list(row.get("tags") or [])
    evaluation = cfg.get("evaluation") or {}
    if not evaluation:  # an evaluation trains nothing: no budget (one stored before said 1 episode), its games below
        out.update({f"budget.{k}": v for k, v in (cfg.get("budget") or {}).items()})
    out.update({f"eval.{k}": v for k, v in (cfg.get("eval") or {}).items()})
    out.update({f"evaluation.{k}": evaluation.get(k) for k in ("of_run", "checkpoint", "step", "env_regime")
                if evaluation})  # which checkpoint an evaluation replayed (eval.episodes: its games per mode)
    out.update({f"grid.{k}": _grid_value(row, k, v) for k, v in (cfg.get("grid") or {}).items()})
    for key, source in (cfg.get("sources") or {}).items():  # the run and file a name like init_from resolved to
        out.update({f"sources.{key}.{k}": v for k, v in source.items()} if isinstance(source, dict)
                   else {f"sources.{key}": source})  # fmt: skip
    out["parent"] = None if row.get("parent_id") != row.get("parent_id") else row.get("parent_id")
    out["sweep"] = row.get("sweep_id") if isinstance(row.get("sweep_id"), str) else None
    for group in ("env", "algo"):
        for key, value in sorted((row.get(f"{group}_params") or {}).items()):
            out[f"{group}.{key}"] = value
    out.update({f"versions.{k}": v for k, v in sorted((row.get("versions") or {}).items()) if k != "platform"})
    return out


def _grid_value(row: dict[str, Any], key: str, given: Any) -> Any:
    """A grid value as the param it set was typed (the config keeps the text given, ``--grid beta=0.1``: 0.1 as a
    number, as ``algo.beta`` says); the text where the param is not found in either group."""
    group, dot, bare = key.partition(".")
    if dot and group in ("env", "algo"):
        groups = [row.get(f"{group}_params") or {}]
    else:
        bare = key
        groups = [row.get("algo_params") or {}, row.get("env_params") or {}]  # as split_overrides routes a bare key
    found = [params[bare] for params in groups if bare in params]
    return found[0] if found else given


def _cell(value: Any) -> str:
    if value is None or value != value:  # None or NaN
        return "-"
    return value if isinstance(value, str) else json.dumps(value, default=str)


def diff(
    refs: Annotated[list[str], typer.Argument(help="Two or more run ids or names.")],
    show_all: Annotated[bool, typer.Option("--all", help="Every key, not only those that differ.")] = False,
    as_json: JsonOption = False,
    db: DbOption = None,
) -> None:
    """Show what differs between runs: env, algo, seed, budget, every env/algo param, package versions."""
    from rltool.errors import UsageError
    from rltool.store import read

    if len(refs) < 2:
        raise UsageError("diff compares runs: name at least two")
    store = open_db(db, create=False)
    ids = list(dict.fromkeys(read.resolve_run(store, r) for r in refs))
    if len(ids) < 2:
        raise UsageError(f"{', '.join(refs)} are all run {ids[0]}: name at least two different runs")
    flats = [flat(read.run(store, rid)) for rid in ids]
    keys = list(dict.fromkeys(k for f in flats for k in f))
    cells = {k: [_cell(f.get(k)) for f in flats] for k in keys}
    rows = {k: v for k, v in cells.items() if show_all or len(set(v)) > 1}
    if as_json:
        from rltool.analysis.tables import jsonable

        values = {k: {str(rid): jsonable(f.get(k)) for rid, f in zip(ids, flats, strict=True)} for k in rows}
        typer.echo(json.dumps({"runs": ids, "keys": values}, indent=2, default=str))
        return
    from rich.markup import escape
    from rich.table import Table

    same = len(keys) - sum(1 for k in keys if len(set(cells[k])) > 1)
    title = f"runs {', '.join(map(str, ids))}: " + (f"{len(rows)} keys" if show_all
                                                  else f"{len(rows)} differ, {same} the same (--all shows them)")
    con = console()
    con.print(title, soft_wrap=True, markup=False, highlight=False)
    table = Table()
    table.add_column("key")
    for rid in ids:
        table.add_column(f"run {rid}")
    for key, values in rows.items():
        table.add_row(*(escape(v) for v in (key, *values)))  # stored text: '[red]' shows as typed
    print_table(con, table)


def register(app: typer.Typer) -> None:
    """Add ``diff`` to the app."""
    app.command("diff")(diff)
