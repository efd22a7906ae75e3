"""``rltool export TABLE [RUN...]``: a table as CSV, Markdown, LaTeX, JSON or Parquet."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from rltool.cli.common import DbOption, episode_modes, open_db, selected_runs
from rltool.cli.compare import ALIGN_HELP, POWER_HELP, SEED_HELP, TARGET_HELP

#: File extensions that name an export format: ``-o x.md`` writes Markdown without ``-f``.
EXTENSIONS = {".csv": "csv", ".md": "md", ".markdown": "md", ".tex": "latex", ".latex": "latex", ".json": "json",
              ".parquet": "parquet", ".pq": "parquet"}  # fmt: skip


def output_format(fmt: str | None, output: Path | None) -> str:
    """The format to write: ``-f`` if given, else the one ``-o``'s extension names, else CSV; an ``-f`` that
    contradicts the extension (Markdown into ``x.parquet``) is a usage error."""
    from rltool.analysis import tables
    from rltool.errors import UsageError

    implied = EXTENSIONS.get(output.suffix.lower()) if output is not None else None
    if fmt is None:
        if output is not None and output.suffix and implied is None:  # out.xlsx, out.txt: not CSV by surprise
            raise UsageError(f"cannot tell the format of {output.name} from its extension; give -f csv, md, latex, "
                             "json or parquet, or name a .csv, .md, .tex, .json or .parquet file")  # fmt: skip
        return implied or "csv"
    name = tables.check_format(fmt)
    if implied is not None and implied != name:
        ext = next(e for e, f in EXTENSIONS.items() if f == name)
        raise UsageError(f"-f {fmt} contradicts the output file {output.name} ({implied}); "
                         f"drop -f to write {implied}, or name a {ext} file")  # fmt: skip
    return name


def _package_of(kind: str, name: str) -> str | None:
    """The package that provides plugin ``name`` of ``kind`` here; None when it is not installed or is disabled."""
    from rltool import registry
    from rltool.errors import PluginNotFound

    try:
        return registry.get(kind, name).package
    except PluginNotFound:
        return None


def missing_plugin_message(store: Any, table: str, refs: list[str]) -> str | None:
    """For a table that is not rltool's own: the first named run whose algo plugin is not installed (or disabled)
    here, said as ``eval`` says it, with the plugin package the run was made with; None when each run's plugin is
    available (the table is then looked up as usual), or when the name looks like a typo of one of rltool's tables."""
    import difflib

    from rltool import registry
    from rltool.analysis.export import TABLES, plugin_tables
    from rltool.store import read

    if table in TABLES or not refs:
        return None
    if table not in plugin_tables() and difflib.get_close_matches(table, TABLES, n=1):
        return None  # 'chnages': the usual error names 'changes'
    for ref in refs:
        run_id = read.resolve_run(store, ref)
        row = read.run(store, run_id)
        algo = str(row["algo"])
        if _package_of("algo", algo) is not None:
            continue
        hidden = registry.disabled_message(algo, "algo")
        if hidden:
            return f"run {run_id}'s {hidden}"
        stored = {k.removeprefix("plugin:"): v for k, v in (row.get("versions") or {}).items()
                  if k.startswith("plugin:") and k != "plugin:rltool"}  # fmt: skip
        if len(stored) > 1:  # the env's package and the algo's: leave out the env's, installed here
            stored.pop(_package_of("env", str(row["env"])) or "", None)
        made = f"; it was made with {', '.join(f'{k} {v}' for k, v in stored.items())}" if stored else ""
        return (f"run {run_id}'s algo plugin '{algo}' is not installed here{made}: install its package to export "
                f"its {table} table (rltool's own tables need no plugin: {', '.join(TABLES)})")  # fmt: skip
    return None


def export(
    table: Annotated[
        str,
        typer.Argument(
            help="runs | episodes | summary | compare | compare-seeds | compare-pairs | changes | rules | metrics | "
            "events, or a table of the runs' algo plugin (facl: consequents)."
        ),
    ],
    runs: Annotated[
        list[str] | None, typer.Argument(help="Run ids or names (runs/summary/compare: default all).")
    ] = None,
    fmt: Annotated[
        str | None,
        typer.Option("--format", "-f", help="csv | md | latex | json | parquet (default: -o's extension, else csv).",
                     show_default=False),
    ] = None,
    output: Annotated[Path | None, typer.Option("--output", "-o", help="File to write (default: stdout).")] = None,
    by: Annotated[
        str | None, typer.Option(help="compare, compare-seeds, compare-pairs: group by algo, env, name, seed, "
                                      "sweep_id, status, grid (a --grid sweep's values) or config.KEY / "
                                      "algo_params.KEY / env_params.KEY; several: algo,env.  [default: algo]",
                                 show_default=False)
    ] = None,
    window: Annotated[
        int | None, typer.Option(help="compare, summary: last K training episodes per run.  [default: 100]",
                                 show_default=False)
    ] = None,
    episodes: Annotated[
        str | None, typer.Option("--episodes", help="compare: training episodes FIRST-LAST instead of the last "
                                                    "--window.")
    ] = None,
    mode: Annotated[
        str | None,
        typer.Option(help="compare: train | deterministic | stochastic | both (default train); summary: only "
                     "these episodes (default all).", show_default=False),
    ] = None,
    agent: Annotated[
        str | None, typer.Option(help="compare: only this agent's episodes (default: the mean over agents).")
    ] = None,
    target: Annotated[float | None, typer.Option(help=f"compare: {TARGET_HELP}")] = None,
    power: Annotated[float | None, typer.Option(help=f"compare, compare-pairs: {POWER_HELP}")] = None,
    seed: Annotated[
        int | None, typer.Option(help=f"compare, compare-pairs: {SEED_HELP}  [default: 0]", show_default=False)
    ] = None,
    align: Annotated[
        str | None, typer.Option(help=f"compare: {ALIGN_HELP}  [default: episode]", show_default=False)
    ] = None,
    series: Annotated[
        str | None,
        typer.Option(help="changes: the series to segment.  [default: td_std; td_mean where no episode records "
                     "td_std]", show_default=False),
    ] = None,
    detector: Annotated[
        str | None, typer.Option(help="changes: the detector.  [default: pelt]", show_default=False)
    ] = None,
    penalty: Annotated[
        float | None, typer.Option(help="changes: penalty per change, or an online detector's threshold.")
    ] = None,
    n_changes: Annotated[int | None, typer.Option(help="changes: exact number of changes (offline).")] = None,
    tolerance: Annotated[
        int | None, typer.Option(help="changes: episodes after a true change in which a detection counts.  "
                                      "[default: 50]", show_default=False)
    ] = None,
    detector_opt: Annotated[
        list[str] | None,
        typer.Option("--detector-opt", help="changes: KEY=VALUE for another detector parameter (repeatable)."),
    ] = None,
    include_incomplete: Annotated[
        bool, typer.Option("--include-incomplete", help="compare: also count runs that did not complete.")
    ] = False,
    opt: Annotated[
        list[str] | None,
        typer.Option("--opt", help="KEY=VALUE for a plugin table (repeatable; e.g. rules=112,113) or events "
                     "(kind=change,loaded)."),
    ] = None,
    env: Annotated[str | None, typer.Option(help="Only runs of this env (all of them when none are named).")] = None,
    algo: Annotated[str | None, typer.Option(help="Only runs of this algo (all of them when none are named).")] = None,
    sweep: Annotated[str | None, typer.Option(help="Only runs of this sweep (all of it when none are named).")] = None,
    tag: Annotated[str | None, typer.Option(help="Only runs with this tag (all of them when none are named).")] = None,
    db: DbOption = None,
) -> None:
    """Export a table; CSV cells that would run as spreadsheet formulas are prefixed with '.

    Each table reads only its own options (compare, compare-seeds, compare-pairs: --by, --window or --episodes, --mode,
    --agent, and compare's --target, --power, --seed, --align where they change the table; changes: analyze's
    --series, --detector, --penalty, --n-changes, --tolerance, --detector-opt); another one is an error."""
    from rltool.analysis import tables
    from rltool.analysis.changepoints import parse_detector_opts
    from rltool.analysis.comparison import scored_episodes
    from rltool.analysis.export import check_options, check_table, empty_note, table_from_store
    from rltool.cli.analyze import detector_settings
    from rltool.cli.compare import check_statistics_options
    from rltool.errors import UsageError

    if not runs:
        check_table(table)
    given = {
        "--by": by, "--window": window, "--episodes": episodes, "--mode": mode, "--agent": agent, "--series": series,
        "--detector": detector, "--penalty": penalty, "--n-changes": n_changes, "--tolerance": tolerance,
        "--detector-opt": detector_opt, "--include-incomplete": include_incomplete or None, "--opt": opt,
        "--target": target, "--power": power, "--seed": seed, "--align": align,
    }  # fmt: skip
    check_options(table, [k for k, v in given.items() if v is not None])
    check_statistics_options(power=power, seed=seed, align=align)
    fmt = output_format(fmt, output)
    window, episode_range = scored_episodes(window, episodes)
    options = {}
    for item in opt or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--opt '{item}': expected KEY=VALUE")
        options[key.strip()] = value.strip()
    modes = episode_modes(mode) if mode is not None else (None if table == "summary" else ("train",))
    detector_opts = parse_detector_opts(detector_opt)
    if table == "changes":
        detector_opts = detector_settings(detector or "pelt", penalty=penalty, n_changes=n_changes,
                                          detector_opt=detector_opt)  # fmt: skip
        if tolerance is not None and tolerance < 0:
            raise UsageError(f"--tolerance {tolerance} must be >= 0")
    if fmt == "parquet" and output is None:
        raise UsageError("Parquet is binary: give an output file with -o FILE.parquet")
    notes: list[str] = []
    store = open_db(db, create=False)
    runs = selected_runs(store, runs or [], env=env, algo=algo, sweep=sweep, tag=tag)
    gone = missing_plugin_message(store, table, runs or [])
    if gone is not None:  # not "unknown table": the table may be that plugin's
        raise UsageError(gone)
    df = table_from_store(
        store, table, runs or [], series=series, detector=detector or "pelt", penalty=penalty,
        n_changes=n_changes, tolerance=50 if tolerance is None else tolerance, detector_opts=detector_opts,
        by=by or "algo", window=window, modes=modes, agent=agent, options=options,
        include_incomplete=include_incomplete, notes=notes, episode_range=episode_range, target=target,
        power_diff=power, seed=0 if seed is None else seed, align=align or "episode",
    )  # fmt: skip
    if df.empty:
        notes.append(empty_note(store, table, runs or []))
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
