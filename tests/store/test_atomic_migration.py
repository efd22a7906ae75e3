"""A first migration cut short (Ctrl-C, a crash) leaves no half-made schema: the next open makes it whole."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
from sqlalchemy import Engine, event

from rltool.store import read
from rltool.store.db import close_all, open_store


def test_an_interrupted_first_migration_leaves_no_table_and_the_next_open_migrates(tmp_path: Path) -> None:
    db = tmp_path / "new.db"
    made: list[str] = []

    def cut_short(_conn, _cursor, statement, *_args) -> None:  # noqa: ANN001
        if statement.lstrip().upper().startswith("CREATE TABLE"):
            made.append(statement.split("(")[0].split()[-1])
            if len(made) == 3:  # after alembic_version and two of rltool's tables
                raise KeyboardInterrupt

    event.listen(Engine, "before_cursor_execute", cut_short)
    try:
        with pytest.raises(KeyboardInterrupt):
            open_store(str(db))
    finally:
        event.remove(Engine, "before_cursor_execute", cut_short)
        close_all()
    assert len(made) == 3  # two CREATE TABLEs ran before the third was cut
    with sqlite3.connect(db) as conn:  # autocommitted one by one, they were a file no command could open
        assert conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'").fetchall() == []
    store = open_store(str(db), create=False)
    assert read.runs(store).empty
    with sqlite3.connect(db) as conn:
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        (rev,) = conn.execute("SELECT version_num FROM alembic_version").fetchone()
    assert {"runs", "episodes", "episode_rules", "events", "metrics", "artifacts", "alembic_version"} <= tables
    assert rev == store.revision


def test_a_half_made_file_from_an_older_rltool_is_named_with_what_to_do(tmp_path: Path, cli) -> None:  # noqa: ANN001
    """Tables without a revision or a run (an older rltool's first migration, committed table by table, cut short):
    one line that says so and what to do, exit 2, instead of 'table runs already exists'."""
    db = tmp_path / "half.db"
    open_store(str(db))
    close_all()
    with sqlite3.connect(db) as conn:
        conn.execute("DELETE FROM alembic_version")
        conn.execute("DROP TABLE episode_rules")
    res = cli("runs", "--db", str(db))
    assert res.exit_code == 2
    assert res.output.strip() == (f"error: cannot open database 'sqlite:///{db}': it holds rltool's tables but no "
                                  "schema revision and no run, what a first migration cut short leaves: delete the "
                                  "file and run again")  # fmt: skip


@pytest.mark.parametrize("url", ["sqlite://", "sqlite:///:memory:"])
def test_an_in_memory_store_from_python_gets_its_schema(url: str) -> None:
    """The migration runs on the store's own connection there: a second engine would open another, empty database."""
    try:
        store = open_store(url)
        assert read.runs(store).empty and store.revision
    finally:
        close_all()
