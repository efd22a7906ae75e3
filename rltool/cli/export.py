"""``rltool export TABLE [RUN...]``: a table as CSV, Markdown, LaTeX, JSON or Parquet."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rltool.cli.common import DbOption, episode_modes, open_db, selected_runs

EMPTY_HINTS = {
    "rules": "no rule firings stored for these runs; only fuzzy or rule-reporting runs have them",
    "changes": "no true or detected changes for these runs",
}


def export(
    table: Annotated[
        str,
        typer.Argument(
            help="runs | episodes | summary | compare | compare-seeds | changes | rules | metrics, or a table of "
            "the runs' algo plugin (facl: consequents)."
        ),
    ],
    runs: Annotated[
        list[str] | None, typer.Argument(help="Run ids or names (runs/summary/compare: default all).")
    ] = None,
    fmt: Annotated[str, typer.Option("--format", "-f", help="csv | md | latex | json | parquet.")] = "csv",
    output: Annotated[Path | None, typer.Option("--output", "-o", help="File to write (default: stdout).")] = None,
    by: Annotated[
        str, typer.Option(help="compare: group by algo, env, name, grid, config.KEY or algo_params.KEY; "
                               "several: algo,env.")
    ] = "algo",
    window: Annotated[int, typer.Option(help="compare, summary: last K training episodes per run.")] = 100,
    mode: Annotated[
        str, typer.Option(help="compare: train | deterministic | stochastic | both (evaluation modes side by side).")
    ] = "train",
    series: Annotated[str, typer.Option(help="changes: the series to segment.")] = "td_std",
    detector: Annotated[str, typer.Option(help="changes: the detector.")] = "pelt",
    include_incomplete: Annotated[
        bool, typer.Option("--include-incomplete", help="compare: also count runs that did not complete.")
    ] = False,
    opt: Annotated[
        list[str] | None, typer.Option("--opt", help="KEY=VALUE for a plugin table (repeatable; e.g. rules=112,113).")
    ] = None,
    sweep: Annotated[str | None, typer.Option(help="Only runs of this sweep (all of it when none are named).")] = None,
    tag: Annotated[str | None, typer.Option(help="Only runs with this tag (all of them when none are named).")] = None,
    db: DbOption = None,
) -> None:
    """Export a table; CSV cells that would run as spreadsheet formulas are prefixed with '."""
    from rltool.analysis import tables
    from rltool.analysis.export import check_table, table_from_store
    from rltool.errors import UsageError

    if not runs:
        check_table(table)
    fmt = tables.check_format(fmt)
    if window < 1:
        raise UsageError(f"--window {window} must be >= 1")
    options = {}
    for item in opt or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--opt '{item}': expected KEY=VALUE")
        options[key.strip()] = value.strip()
    modes = episode_modes(mode)
    if fmt == "parquet" and output is None:
        raise UsageError("Parquet is binary: give an output file with -o FILE.parquet")
    notes: list[str] = []
    store = open_db(db)
    runs = selected_runs(store, runs or [], sweep=sweep, tag=tag)
    df = table_from_store(
        store, table, runs or [], series=series, detector=detector, by=by, window=window, modes=modes,
        options=options, include_incomplete=include_incomplete, notes=notes,
    )
    if df.empty:
        notes.append(EMPTY_HINTS.get(table, f"the {table} table has no rows for these runs"))
    text = tables.write(df, fmt, output)
    for note in notes:  # on stderr: stdout holds the table
        typer.echo(f"note: {note}", err=True)
    if text is not None:
        typer.echo(text, nl=False)
    else:
        typer.echo(f"wrote {len(df)} rows to {output}", err=True)


def register(app: typer.Typer) -> None:
    """Add ``export`` to the rltool app."""
    app.command("export")(export)
