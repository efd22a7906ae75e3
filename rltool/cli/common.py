"""Options and helpers shared by the command modules."""

from __future__ import annotations

from typing import Annotated, Any

import typer

DbOption = Annotated[
    str | None,
    typer.Option("--db", help="Database URL or SQLite path (default: $RLTOOL_DB or ./rltool.db).", show_default=False),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]


def whole_number(value: Any) -> int:
    """An integer from text that may be written 100000, 100_000 or 1e5 (as budgets are in papers and RL Zoo
    configs); anything else is refused as a bad value of the option."""
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    text = str(value).strip().replace("_", "")
    try:
        return int(text)
    except ValueError:
        pass
    try:
        number = float(text)
    except ValueError:
        raise typer.BadParameter(f"'{value}' is not a whole number (e.g. 20000, 20_000 or 2e4)") from None
    if not number.is_integer():
        raise typer.BadParameter(f"'{value}' is not a whole number (e.g. 20000, 20_000 or 2e4)")
    return int(number)


def open_db(db: str | None, *, create: bool) -> Any:
    """Open the store named by ``--db`` (or the default); a directory is named as one, not as a file SQLite could
    not open. ``create``: make a missing SQLite file (``run``, once its input passed its checks); a command that reads
    or changes stored runs, or needs one (``eval``, ``run --from``), says there is no database instead, and refuses an
    in-memory one (always empty)."""
    from pathlib import Path

    from rltool.errors import StoreError
    from rltool.store.db import default_url, is_memory_url, normalise_url, open_store

    if db is not None and not db.strip():  # --db "$DB" with DB unset: not the default database
        raise StoreError("--db is empty: give an SQLite path or a database URL (leave --db out for $RLTOOL_DB or "
                         "./rltool.db)")  # fmt: skip
    url = normalise_url(db or default_url())
    if not create and is_memory_url(url):  # a new, empty database: there is no run to read or change in it
        raise StoreError(f"'{url}' is an in-memory database: it holds no runs (nothing in one outlives the command "
                         "that made it); give an SQLite file or a server URL with --db")  # fmt: skip
    if url.startswith("sqlite:"):
        from sqlalchemy.engine import make_url
        from sqlalchemy.exc import ArgumentError

        try:
            path = make_url(url).database
        except ArgumentError:  # open_store says what is wrong with the URL
            path = None
        if path and path != ":memory:" and Path(path).is_dir():
            raise StoreError(f"cannot open database '{path}': it is a directory; give an SQLite file in it (e.g. "
                             f"{Path(path) / 'rltool.db'}) or a database URL")
    return open_store(db, create=create)


#: ``--mode`` of compare, export and plot: the stored episode modes each value reads.
MODES = {
    "train": ("train",),
    "deterministic": ("deterministic",),
    "stochastic": ("stochastic",),
    "both": ("deterministic", "stochastic"),
}


def episode_modes(mode: str) -> tuple[str, ...]:
    """The episode modes a ``--mode`` value reads; an unknown value is a usage error listing the valid ones."""
    from rltool.errors import UsageError, did_you_mean

    if mode not in MODES:
        raise UsageError(f"unknown --mode '{mode}'; valid: {', '.join(MODES)}{did_you_mean(mode, MODES)}")
    return MODES[mode]


def parse_sets(values: list[str] | None) -> dict[str, str]:
    """``key=value`` pairs from repeated ``--set``; a malformed one is a usage error, and a key given twice with
    different values takes the last, with a note (so that an appended override wins, but not unseen)."""
    from rltool.errors import UsageError

    out: dict[str, str] = {}
    for item in values or []:
        if "=" not in item:
            raise UsageError(f"--set expects key=value, got '{item}'")
        key, value = (part.strip() for part in item.split("=", 1))
        if key in out and out[key] != value:
            typer.echo(f"note: --set {key} is given twice ({out[key]}, then {value}): {key}={value} is used", err=True)
        out[key] = value
    return out


def console(stderr: bool = False) -> Any:
    """A rich console."""
    from rich.console import Console

    return Console(stderr=stderr)


def print_table(con: Any, table: Any) -> None:
    """Print ``table`` at its natural width when the terminal (or a pipe, 80 columns) is narrower: long
    lines wrap in the terminal, but rich never drops or crops a column of ids or numbers."""
    from rich.measure import Measurement

    natural = Measurement.get(con, con.options.update_width(10_000), table).maximum
    width = con.width
    con.width = max(width, natural)  # print() caps its own width argument at the console's
    try:
        con.print(table, crop=False)
    finally:
        con.width = width


def selected_runs(
    store: Any, refs: list[str], *, env: str | None = None, algo: str | None = None, sweep: str | None = None,
    tag: str | None = None,
) -> list[str]:
    """The runs a command works on: those named, narrowed to ``--env``/``--algo``/``--sweep``/``--tag`` when given
    (as ``compare`` selects), or every run those filters select when none is named."""
    from rltool.analysis.comparison import filter_words, not_selected_note
    from rltool.errors import UsageError
    from rltool.store import read

    filters = {"env": env, "algo": algo, "sweep": sweep, "tag": tag}
    if not any(filters.values()):
        return list(refs)
    found = read.runs(store, **filters)
    if not refs:  # picked by a filter: `rltool eval` replays carry their parent's tags but are not seeds
        from rltool.analysis.comparison import drop_replays

        found, notes = drop_replays(found)
        for note in notes:
            typer.echo(f"note: {note}", err=True)
    pool = set(found["id"].astype(int))
    named = [read.resolve_run(store, r) for r in refs] if refs else sorted(pool)
    keep = [i for i in dict.fromkeys(named) if i in pool]
    which = filter_words(**filters)
    note = not_selected_note(named, pool, which) if keep and refs else None
    if note:
        typer.echo(f"note: {note}", err=True)
    if not keep:
        if refs and len(found):
            raise UsageError(f"none of the runs named ({', '.join(refs)}) has {which} (see 'rltool runs')")
        misses = read.filter_misses(store, **filters)
        raise UsageError(f"{'; '.join(misses) if misses else f'no run has {which}'} (see 'rltool runs')")
    return [str(i) for i in keep]


def name_holder(store: Any, name: str) -> int | None:
    """The run a name finds now (its newest), or None: what a new run of that name takes it over from."""
    from rltool.errors import RunNotFound
    from rltool.store import read

    if name.strip().isdigit() or name.strip() == "latest":
        return None  # refused where the name is checked
    try:
        return read.resolve_run(store, name)
    except RunNotFound:
        return None


def note_name_taken(store: Any, name: str, *, run_id: int) -> None:
    """A name finds the newest run that has it: say which run another run of that name leaves it to when run
    ``run_id`` is renamed (a new run says so itself once it passed its checks, from :func:`name_holder`)."""
    holder = name_holder(store, name)
    if holder is None:
        return
    if holder > run_id:
        typer.echo(f"note: run {holder} is also named '{name}' and is newer: '{name}' keeps meaning run {holder}; "
                   f"use the id {run_id} for this one", err=True)  # fmt: skip
    elif holder != run_id:
        typer.echo(f"note: run {holder} is also named '{name}'; '{name}' will mean run {run_id} (the newer)", err=True)
