"""Which commands create a database, file URIs and mode=ro from the command line, waiting for a locked file, and
tag --name checked as run --name."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

MISSING = ("error: no database at '{}' (nothing recorded there yet: 'rltool run' creates it; --db / RLTOOL_DB choose "
           "another)")


@pytest.mark.parametrize("args", [
    ["runs"], ["show", "1"], ["diff", "1", "2"], ["analyze", "1"], ["compare"], ["export", "summary", "-o", "out.csv"],
    ["plot", "returns", "1", "-o", "out.png"], ["tag", "1", "--add", "x"], ["rm", "1", "--yes"],
])  # fmt: skip
def test_commands_that_only_read_or_change_runs_refuse_a_missing_file(cli, tmp_path, monkeypatch, args) -> None:
    monkeypatch.chdir(tmp_path)
    res = cli(*args, "--db", "nonexist.db")
    assert res.exit_code == 2 and res.output.splitlines() == [MISSING.format("nonexist.db")]
    monkeypatch.delenv("RLTOOL_DB")  # the default file, ./rltool.db
    res = cli(*args)
    assert res.exit_code == 2 and res.output.splitlines() == [MISSING.format("rltool.db")]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args", [["runs"], ["show", "1"], ["analyze", "1"], ["tag", "1", "--add", "x"]])
def test_an_empty_file_is_not_made_a_database_by_a_read(cli, tmp_path, monkeypatch, args) -> None:
    """A 0-byte file is refused by the commands that read (they would write rltool's tables into it); run fills it."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "e.db").write_bytes(b"")
    res = cli(*args, "--db", "e.db")
    assert res.exit_code == 2 and res.output.splitlines() == [
        "error: 'e.db' is an empty file, not an rltool database (nothing recorded there yet: 'rltool run' creates "
        "one; --db / RLTOOL_DB choose another)"]
    assert (tmp_path / "e.db").stat().st_size == 0
    assert cli("run", "CartPole-v1", "random", "--episodes", "2", "-q", "--db", "e.db").exit_code == 0
    assert cli("runs", "--db", "e.db").exit_code == 0


@pytest.mark.parametrize("args", [["run", "CartPole-v1", "random", "--episodes", "2"], ["runs"], ["show", "1"]])
def test_an_empty_db_option_is_refused_not_read_as_the_default(cli, tmp_path, monkeypatch, args) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("RLTOOL_DB")
    res = cli(*args, "--db", "")
    assert res.exit_code == 2 and res.output.splitlines()[-1] == (
        "error: --db is empty: give an SQLite path or a database URL (leave --db out for $RLTOOL_DB or ./rltool.db)")
    assert list(tmp_path.iterdir()) == []


def test_run_creates_the_missing_file_and_the_read_commands_then_read_it(cli, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert cli("run", "CartPole-v1", "random", "--episodes", "2", "--seed", "0", "-q", "--db", "new.db").exit_code == 0
    res = cli("runs", "--db", "new.db", "--json")
    assert res.exit_code == 0 and [(r["id"], r["n_episodes"]) for r in json.loads(res.stdout)] == [(1, 2)]


@pytest.mark.parametrize("url", ["sqlite:///typo2.db?mode=ro", "file:typo2.db?mode=ro"])
def test_mode_ro_of_a_missing_file_is_refused_by_every_command(cli, tmp_path, monkeypatch, url) -> None:
    monkeypatch.chdir(tmp_path)
    line = "error: no database at 'typo2.db'; mode=ro opens an existing file only"
    for args in (["run", "CartPole-v1", "random", "--episodes", "1"], ["eval", "1"], ["runs"]):
        res = cli(*args, "--db", url)
        assert res.exit_code == 2 and res.output.splitlines() == [line], args
    assert list(tmp_path.iterdir()) == []


def test_a_file_uri_reads_the_file_it_names(cli, tmp_path, monkeypatch) -> None:
    """Not a new empty database called 'file:roc.db' beside it."""
    from rltool.store.runs import sha256_of

    monkeypatch.chdir(tmp_path)
    assert cli("run", "CartPole-v1", "random", "--episodes", "3", "--seed", "0", "-q", "--db", "roc.db").exit_code == 0
    from rltool.store.db import close_all

    close_all()
    before = sha256_of(tmp_path / "roc.db")
    for url in ("file:roc.db?mode=ro", f"file://{tmp_path}/roc.db?mode=ro", "sqlite:///file:roc.db?mode=ro&uri=true"):
        res = cli("runs", "--db", url, "--json")
        assert res.exit_code == 0 and [(r["id"], r["n_episodes"]) for r in json.loads(res.stdout)] == [(1, 3)], url
    res = cli("tag", "1", "--add", "x", "--db", "file:roc.db?mode=ro")
    assert res.exit_code == 2 and "is read-only here: its runs cannot be changed" in res.output
    close_all()
    assert sha256_of(tmp_path / "roc.db") == before
    res = cli("tag", "1", "--add", "x", "--db", "file:roc.db")  # no mode: read-write
    assert res.exit_code == 0 and res.stdout == "run 1: tags x\n"
    res = cli("runs", "--db", "file:roc.db?vfs=unix")
    assert res.exit_code == 2 and res.output.startswith("error: 'file:roc.db?vfs=unix': parameter 'vfs' is not "
                                                        "understood here; valid: mode=ro (read-only)")  # fmt: skip
    assert not any(p.name.startswith("file:") for p in tmp_path.iterdir())  # no look-alike database


def test_tag_waits_for_a_database_another_process_holds_locked(cli, tmp_path, db_path, monkeypatch) -> None:
    from rltool.store import runs as store_runs

    assert cli("run", "CartPole-v1", "random", "--episodes", "1", "-q").exit_code == 0
    monkeypatch.setattr(store_runs, "LOCK_NOTICE_S", 1.0)  # the usual 3 s would make the test slower
    code = ("import sqlite3, sys, time; c = sqlite3.connect(sys.argv[1], isolation_level=None); "
            "c.execute('BEGIN EXCLUSIVE'); print('locked', flush=True); time.sleep(3); c.execute('COMMIT')")
    holder = subprocess.Popen([sys.executable, "-c", code, str(db_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        started = time.monotonic()
        res = cli("tag", "1", "--add", "locked")
        waited = time.monotonic() - started
    finally:
        holder.wait(timeout=30)
    assert res.exit_code == 0 and res.stdout == "run 1: tags locked\n"
    assert res.stderr == "note: waiting for the database lock held by another process (up to 120 s)...\n"
    assert waited >= 2.0  # it waited for the holder, where it failed after 10 s before


def test_tag_name_follows_the_rule_of_run_name(cli) -> None:
    """An empty name cannot name a run: refused as run --name '' is, the run's name kept."""
    assert cli("run", "CartPole-v1", "random", "--episodes", "1", "-q", "--name", "first").exit_code == 0
    line = "error: --name '' is empty; give a word"
    hint = " (--unname removes a run's name)"
    for args, want in ((["tag", "1", "--name", ""], line + hint),
                       (["tag", "1", "--name", "  "], line.replace("''", "'  '") + hint),
                       (["run", "CartPole-v1", "random", "--name", ""], line)):  # fmt: skip
        res = cli(*args)
        assert res.exit_code == 2 and res.output.splitlines()[-1] == want, args
    res = cli("runs", "--json")
    assert [(r["id"], r["name"]) for r in json.loads(res.stdout)] == [(1, "first")]
    res = cli("tag", "1", "--unname")  # the one way to remove a name, said
    assert res.exit_code == 0 and res.output.splitlines() == ["run 1: name 'first' removed", "run 1: tags (none)"]
    assert json.loads(cli("runs", "--json").stdout)[0]["name"] is None
    res = cli("tag", "1", "--unname", "--name", "x")
    assert res.exit_code == 2 and "give one of them" in res.output


def test_runs_of_a_read_only_file_names_a_run_shown_crashed(cli, tmp_path, db_path) -> None:
    """A killed run (dead pid) in a read-only file: shown crashed with its stored episode count, and a note says the
    file still reads running."""
    from sqlalchemy import text

    from rltool.store.db import close_all, open_store

    assert cli("run", "CartPole-v1", "random", "--episodes", "4", "--seed", "0", "-q").exit_code == 0
    with open_store(str(db_path)).engine.begin() as conn:  # as a kill -9 leaves it: running, an old count
        conn.execute(text("UPDATE runs SET status = 'running', pid = 999999999, n_episodes = 1, finished_at = NULL"))
    close_all()
    res = cli("runs", "--db", f"sqlite:///{db_path}?mode=ro", "--json")
    assert res.exit_code == 0
    assert [(r["id"], r["status"], r["n_episodes"]) for r in json.loads(res.stdout)] == [(1, "crashed", 4)]
    assert res.stderr == ("note: run 1 shows as crashed (process gone, no recent heartbeat; counts from the stored "
                          "episodes), though this read-only file still says running\n")  # fmt: skip
    with open_store(f"sqlite:///{db_path}?mode=ro").engine.connect() as conn:
        assert conn.execute(text("SELECT status, n_episodes FROM runs")).one() == ("running", 1)


def test_a_db_before_the_command_serves_every_command_and_a_commands_own_wins(cli, tmp_path, db_path) -> None:  # noqa: ANN001
    other, own = tmp_path / "other.db", tmp_path / "own.db"
    assert cli("--db", str(other), "run", "hallway", "facl", "--episodes", "2", "-q").exit_code == 0
    assert other.exists() and not db_path.exists()  # not the default (RLTOOL_DB)
    assert "1 run " in cli("--db", str(other), "runs").output
    res = cli("--db", str(other), "run", "hallway", "facl", "--episodes", "2", "-q", "--db", str(own))
    assert res.exit_code == 0 and own.exists()
    assert "1 run " in cli("runs", "--db", str(own)).output and "1 run " in cli("--db", str(other), "runs").output


@pytest.mark.parametrize("args", [["runs"], ["run", "hallway", "facl", "--episodes", "2"]])
def test_an_unknown_sqlite_driver_is_named_before_a_missing_file(cli, tmp_path, args) -> None:  # noqa: ANN001
    url = f"sqlite+nodriver:///{tmp_path / 'nd.db'}"
    res = cli(*args, "--db", url)
    assert res.exit_code == 2 and not (tmp_path / "nd.db").exists()
    assert res.output.strip() == (f"error: cannot use database URL '{url}': Can't load plugin: "
                                  "sqlalchemy.dialects:sqlite.nodriver")


def test_an_unknown_sqlite_mode_is_refused_not_ignored(cli, db_path) -> None:  # noqa: ANN001
    """The driver ignored ``?mode=bogus`` with a warning and opened the file read-write; rltool names the valid ones."""
    assert cli("run", "hallway", "facl", "--episodes", "2", "-q").exit_code == 0
    url = f"sqlite:///{db_path}?mode=bogus"
    res = cli("runs", "--db", url)
    assert res.exit_code == 2 and res.output.strip() == (
        f"error: '{url}': mode='bogus' is not valid; valid: mode=ro (read-only), mode=rw (an existing file only), "
        "mode=rwc (created when missing, the default)")  # fmt: skip
    assert cli("runs", "--db", f"sqlite:///{db_path}?mode=ro").exit_code == 0
