"""Opening a database by URL: SQLite file URIs, mode=ro/rw of a missing file, waiting for a lock, dead runs in a
read-only file."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from rltool.errors import StoreError
from rltool.store import db as store_db


def test_a_file_uri_names_the_file_itself(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    here = tmp_path.resolve()
    assert store_db.normalise_url("file:roc.db?mode=ro") == f"sqlite:///{here}/roc.db?mode=ro"
    assert store_db.normalise_url("file:roc.db") == f"sqlite:///{here}/roc.db"
    assert store_db.normalise_url("file:roc.db?mode=rwc") == f"sqlite:///{here}/roc.db"
    assert store_db.normalise_url("file:///data/x%20y.db?mode=rw") == "sqlite:////data/x y.db?mode=rw"
    assert store_db.normalise_url("file://localhost/data/x.db") == "sqlite:////data/x.db"
    assert store_db.normalise_url("sqlite:///file:roc.db?mode=ro&uri=true") == f"sqlite:///{here}/roc.db?mode=ro"
    # in-memory URIs stay SQLAlchemy's in-memory URIs
    assert store_db.normalise_url("file::memory:") == "sqlite:///file::memory:?uri=true"
    assert store_db.normalise_url("file:m1?mode=memory") == "sqlite:///file:m1?mode=memory&uri=true"
    assert store_db.normalise_url("sqlite:///file::memory:?uri=true") == "sqlite:///file::memory:?uri=true"


@pytest.mark.parametrize(("uri", "message"), [
    ("file:roc.db?cache=shared", "'file:roc.db?cache=shared': parameter 'cache' is not understood here; valid: "
                                 "mode=ro (read-only), mode=rw (an existing file only), mode=rwc"),
    ("file:roc.db?mode=r0", "'file:roc.db?mode=r0': mode='r0' is not valid; valid: mode=ro (read-only)"),
    ("file://otherhost/x.db", "'file://otherhost/x.db' names host 'otherhost': a file: URI opens a file of this "
                              "machine (file:PATH or file:///ABSOLUTE/PATH)"),
    ("file:", "'file:' names no file; give file:PATH"),
])  # fmt: skip
def test_a_file_uri_it_cannot_honour_is_refused_and_makes_no_file(tmp_path, monkeypatch, uri, message) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(StoreError, match="^" + message.replace("(", r"\(").replace(")", r"\)").replace("?", r"\?")):
        store_db.open_store(uri)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("url", ["sqlite:///typo2.db?mode=ro", "file:typo2.db?mode=ro", "sqlite:///typo2.db?mode=rw"])
def test_mode_ro_or_rw_of_a_missing_file_is_refused_even_where_files_are_made(tmp_path, monkeypatch, url) -> None:
    monkeypatch.chdir(tmp_path)
    mode = url.rsplit("=", 1)[1]
    with pytest.raises(StoreError, match=f"^no database at 'typo2.db'; mode={mode} opens an existing file only$"):
        store_db.open_store(url)  # create=True: what run and eval open with
    assert list(tmp_path.iterdir()) == []


def test_a_missing_file_is_created_only_when_asked(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(StoreError, match=r"^no database at 'new.db' \(nothing recorded there yet: 'rltool run' creates "
                                         r"it; --db / RLTOOL_DB choose another\)$"):  # fmt: skip
        store_db.open_store("new.db", create=False)
    assert list(tmp_path.iterdir()) == []
    store = store_db.open_store("new.db")
    assert not store.read_only and (tmp_path / "new.db").is_file()
    assert not store_db.open_store("file:new.db?mode=rw").read_only  # the file now there, opened writable
    assert store_db.open_store("file:new.db?mode=ro").read_only


def test_a_file_uri_with_mode_ro_reads_the_file_read_only(tmp_path, monkeypatch) -> None:
    from rltool.store import read
    from rltool.store.runs import create_run, sha256_of

    monkeypatch.chdir(tmp_path)
    store = store_db.open_store("roc.db")
    create_run(store, name="kept", env="e", algo="a", seed=0, config={}, env_params={}, algo_params={}, versions={},
               tags=[])  # fmt: skip
    store_db.close_all()
    before = sha256_of("roc.db")
    ro = store_db.open_store("file:roc.db?mode=ro")
    assert ro.read_only and ro.engine.url.database == str(tmp_path.resolve() / "roc.db")
    assert read.runs(ro)["name"].tolist() == ["kept"]
    with pytest.raises(StoreError, match="is read-only here"):
        ro.require_writable("its runs cannot be changed")
    store_db.close_all()
    assert sha256_of("roc.db") == before and not any(p.name.startswith("file:") for p in tmp_path.iterdir())


def _hold_lock(path, seconds: float) -> subprocess.Popen:
    """Another process holding the SQLite file's write lock for ``seconds``; returns once it holds it."""
    code = ("import sqlite3, sys, time; c = sqlite3.connect(sys.argv[1], isolation_level=None); "
            "c.execute('BEGIN EXCLUSIVE'); print('locked', flush=True); time.sleep(float(sys.argv[2])); "
            "c.execute('COMMIT')")  # fmt: skip
    holder = subprocess.Popen([sys.executable, "-c", code, str(path), str(seconds)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    return holder


def test_a_write_waits_for_a_lock_another_process_holds_and_says_so(tmp_path, monkeypatch, capsys) -> None:
    """The default wait (two minutes) covers a lock of a few seconds; a lock outlasting the wait is one line."""
    from rltool.errors import RltoolError, UsageError
    from rltool.store import read
    from rltool.store import runs as store_runs

    store = store_db.open_store(str(tmp_path / "lock.db"))
    rid = store_runs.create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={},
                                algo_params={}, versions={}, tags=[])  # fmt: skip
    monkeypatch.setattr(store_runs, "LOCK_NOTICE_S", 1.6)  # after the first, shorter wait gave up
    holder = _hold_lock(tmp_path / "lock.db", 4.0)
    try:
        monkeypatch.setattr(store_runs, "LOCK_WAIT_S", 1.5)
        started = time.monotonic()
        with pytest.raises(RltoolError, match=r"database '.*lock.db' stayed locked by another process for 2 s; "
                                              "try again once that process is done$") as exc:
            store_runs.set_tags(store, rid, ["early"])
        assert not isinstance(exc.value, UsageError) and exc.value.exit_code == 1  # not bad input
        assert 1.5 <= time.monotonic() - started < 3.0
        monkeypatch.setattr(store_runs, "LOCK_WAIT_S", 120.0)
        store_runs.set_tags(store, rid, ["locked"])  # waits until the holder commits
        waited = time.monotonic() - started
    finally:
        holder.wait(timeout=30)
    assert waited >= 3.5 and read.run(store, rid)["tags"] == ["locked"]
    err = capsys.readouterr().err
    assert err.count("note: waiting for the database lock held by another process (up to 120 s)...\n") == 1
    # the pool's connections are back at the usual busy timeout
    with store.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == store_db.BUSY_TIMEOUT_MS


def test_dead_runs_of_a_read_only_file_show_as_crashed_with_their_stored_counts(tmp_path) -> None:
    """The file keeps saying running (it is not changed); what is read says crashed, with the episodes stored."""
    from sqlalchemy import text

    from rltool.store import read
    from rltool.store.runs import PRESUMED_ERROR, create_run, sha256_of
    from rltool.store.writer import StoreWriter

    path = tmp_path / "kr.db"
    store = store_db.open_store(str(path))
    live = create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                      versions={}, tags=[])  # fmt: skip
    dead = create_run(store, name=None, env="e", algo="a", seed=1, config={}, env_params={}, algo_params={},
                      versions={}, tags=[])  # fmt: skip
    writer = StoreWriter(store, run_id=dead, background=False)
    writer.add_many("episodes", [(dead, "train", a, i, 10 * i, 1.0, 10, 0, None, None, None, None, None, None, None,
                                  True, 0.01, None) for a in ("p0", "p1") for i in range(1, 8)])  # fmt: skip
    writer.close()
    with store.engine.begin() as conn:  # its last heartbeat stored 3 episodes; the process is gone
        conn.execute(text("UPDATE runs SET pid = 999999999, n_episodes = 3, n_steps = 30 WHERE id = :id"), {"id": dead})
        conn.execute(text("UPDATE runs SET pid = :pid WHERE id = :id"), {"pid": os.getpid(), "id": live})
    store_db.close_all()
    before = sha256_of(path)

    ro = store_db.open_store(f"sqlite:///{path}?mode=ro")
    rows = read.runs(ro).set_index("id")
    assert rows.loc[dead, ["status", "n_episodes", "n_steps", "error"]].tolist() == ["crashed", 7, 70, PRESUMED_ERROR]
    assert rows.loc[live, ["status", "n_episodes"]].tolist() == ["running", 0]  # its process (this one) is alive
    assert read.runs(ro, status="crashed")["id"].tolist() == [dead]
    assert read.runs(ro, status="running")["id"].tolist() == [live]
    store_db.close_all()
    assert sha256_of(path) == before
