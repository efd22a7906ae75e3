"""Store: migrations from a blank DB match the models, newer schemas are refused, writer batches."""

from __future__ import annotations

import sqlite3
import threading
import time

import pytest
from sqlalchemy import create_engine, inspect, text

from rltool.errors import StoreError
from rltool.store import db as store_db
from rltool.store.models import Base
from rltool.store.writer import EPISODE_COLUMNS, StoreWriter


def test_migrating_a_blank_db_gives_the_models_columns(tmp_path) -> None:
    store = store_db.open_store(str(tmp_path / "m.db"))
    insp = inspect(store.engine)
    for table in Base.metadata.sorted_tables:
        migrated = {c["name"] for c in insp.get_columns(table.name)}
        assert migrated == {c.name for c in table.columns}, table.name
    assert store_db.current_revision(store.engine) == store_db.head_revision() == store_db.SCHEMA_REVISION


def test_sqlite_runs_in_wal_mode_with_foreign_keys(store) -> None:
    with store.engine.connect() as conn:
        assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert conn.execute(text("PRAGMA busy_timeout")).scalar() == 10000


def test_a_db_of_a_newer_schema_is_refused(tmp_path) -> None:
    path = tmp_path / "new.db"
    store_db.open_store(str(path))
    store_db.close_all()
    with create_engine(f"sqlite:///{path}").begin() as conn:
        conn.execute(text("UPDATE alembic_version SET version_num = '9999_future'"))
    with pytest.raises(StoreError, match="'9999_future' is newer than this rltool"):
        store_db.open_store(str(path))


def test_unusable_locations_are_usage_errors(tmp_path) -> None:
    (tmp_path / "afile").write_text("x")
    with pytest.raises(StoreError, match="is not a directory"):
        store_db.open_store(str(tmp_path / "afile" / "x.db"))
    with pytest.raises(StoreError, match="does not exist"):
        store_db.open_store(str(tmp_path / "nodir" / "x.db"))
    with pytest.raises(StoreError, match="cannot use database URL .nosuchdialect"):
        store_db.open_store("nosuchdialect+x://")


def _episode_rows(run_id: int, n: int) -> list[tuple]:
    return [(run_id, "train", "agent", i + 1, i * 10, 1.0, 10, 10, 0.1, 0.2, -0.3, 0.4, 0.15, None, None, True, 0.01,
             None) for i in range(n)]  # fmt: skip


def test_writer_batches_and_the_background_thread_flushes_before_close(store) -> None:
    """The thread writes queued rows on its own (every interval_s); the wait is generous for a loaded machine."""
    from rltool.store.runs import create_run

    run_id = create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                        versions={}, tags=[])  # fmt: skip
    writer = StoreWriter(store, run_id=run_id, interval_s=0.2)
    writer.add_many("episodes", _episode_rows(run_id, 5))
    assert len(EPISODE_COLUMNS) == len(_episode_rows(run_id, 1)[0])
    deadline = time.monotonic() + 20.0
    path = store.engine.url.database
    count = 0
    while time.monotonic() < deadline and count < 5:
        time.sleep(0.05)
        with sqlite3.connect(path) as raw:
            count = raw.execute("SELECT count(*) FROM episodes").fetchone()[0]
    assert count == 5
    writer.close()
    assert writer.rows_written == 5
    assert threading.active_count() >= 1


def test_a_refused_row_costs_only_itself(store) -> None:
    """A batch the database refuses for one row (a duplicate episode) is written in halves: the other rows are
    stored, and the refused one is raised once, by name, when the caller next asks."""
    from rltool.errors import RunFailed
    from rltool.store import read
    from rltool.store.runs import create_run

    run_id = create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                        versions={}, tags=[])  # fmt: skip
    writer = StoreWriter(store, run_id=run_id, background=False)
    writer.add_many("episodes", _episode_rows(run_id, 3) + _episode_rows(run_id, 1))  # episode 1 twice: unique key
    assert writer.flush() == 3 and writer.rows_written == 3
    assert read.episodes(store, run_id)["episode"].tolist() == [1, 2, 3]
    with pytest.raises(RunFailed, match="UNIQUE constraint failed"):
        writer.raise_failure()
    writer.raise_failure()  # said once


def test_a_starved_writer_thread_makes_the_caller_write_inline(store) -> None:
    """When no flush has succeeded for 2 * interval_s (a starved thread), the next add writes inline."""
    from rltool.store.runs import create_run

    run_id = create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                        versions={}, tags=[])  # fmt: skip
    writer = StoreWriter(store, run_id=run_id, interval_s=60.0)  # the thread sleeps through the test
    rows = _episode_rows(run_id, 3)
    writer.add("episodes", rows[0])
    assert writer.rows_written == 0  # a fresh flush: the row only waits in the buffer
    writer._last_flush = time.monotonic() - 119.0  # still < 2 * interval_s: not stale yet
    writer.add("episodes", rows[1])
    assert writer.rows_written == 0
    writer._last_flush = time.monotonic() - 121.0  # stale: the thread has not flushed for > 2 * interval_s
    writer.add("episodes", rows[2])
    assert writer.rows_written == 3  # written by the caller itself, before add returned
    writer.close()
    assert writer.rows_written == 3


def test_rule_totals_become_one_row_per_episode_of_the_fired_rules_only(store) -> None:
    """add_rules keeps an episode's totals as given; the flush writes one row without the n = 0 rules."""
    import numpy as np

    from rltool.store import read
    from rltool.store.runs import create_run

    run_id = create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                        versions={}, tags=[])  # fmt: skip
    writer = StoreWriter(store, run_id=run_id, background=False)
    head = (run_id, "train", "agent_0", 1)
    writer.add_rules(head, np.array([3, 7, 9]), np.array([2, 0, 5]), np.array([0.5, 0.0, 1.25]))
    writer.add_rules((run_id, "train", "agent_1", 1), [12, "wall_hit"], [1, 4], [0.25, 4.0])
    writer.add_rules((run_id, "train", "agent_1", 2), [5], [0], [0.0])  # nothing fired: no row
    writer.add_rules((run_id, "train", "agent_1", 3), [np.int64(4)], [np.int32(2)], [np.float32(0.5)])  # numpy scalars
    assert writer.flush() == 3
    with sqlite3.connect(store.engine.url.database) as raw:
        rows = raw.execute("SELECT agent, episode, rules, n_fired, strength_sum FROM episode_rules").fetchall()
        # the rule ids stay queryable in SQL
        total = raw.execute("SELECT count(*) FROM episode_rules, json_each(episode_rules.rules) "
                            "WHERE json_each.value = 9 OR json_each.value = 'wall_hit'").fetchone()
    assert sorted((a, e, r) for a, e, r, _, _ in rows) == [("agent_0", 1, "[3, 9]"), ("agent_1", 1, '[12, "wall_hit"]'),
                                                          ("agent_1", 3, "[4]")]  # fmt: skip
    assert [np.frombuffer(r[3], "<i4").tolist() for r in sorted(rows)] == [[2, 5], [1, 4], [2]]
    assert [np.frombuffer(r[4], "<f8").tolist() for r in sorted(rows)] == [[0.5, 1.25], [0.25, 4.0], [0.5]]
    assert total == (2,)  # the number of rule ids
    df = read.rule_firings(store, run_id)
    assert df[["agent", "episode", "rule", "n_fired", "strength_sum"]].values.tolist() == [
        ["agent_0", 1, "3", 2, 0.5], ["agent_0", 1, "9", 5, 1.25],
        ["agent_1", 1, "12", 1, 0.25], ["agent_1", 1, "wall_hit", 4, 4.0], ["agent_1", 3, "4", 2, 0.5],
    ]  # fmt: skip
    assert writer.flush() == 0


def test_a_db_of_the_first_schema_is_migrated_with_its_rule_firings(tmp_path) -> None:
    """Revision 0001 kept one row per rule; 0002 packs them per episode and reads back the same table."""
    from alembic import command

    path = tmp_path / "old.db"
    engine = create_engine(f"sqlite:///{path}")
    command.upgrade(store_db._alembic_config(engine), "0001_initial")
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO runs (id, env, algo, seed, status, config, env_params, algo_params, versions, "
                          "tags, host, pid, created_at, n_episodes, n_steps) VALUES (1, 'e', 'a', 0, 'completed', "
                          "'{}', '{}', '{}', '{}', '[]', 'h', 1, '2026-01-01', 2, 20)"))  # fmt: skip
        for agent, ep, rule, n, s in [("a0", 1, "112", 3, 0.5), ("a0", 1, "113", 1, 0.25), ("a0", 2, "7", 2, 1.0),
                                      ("a1", 1, "wall_hit", 4, 4.0)]:  # fmt: skip
            conn.execute(text("INSERT INTO rule_firings (run_id, mode, agent, episode, rule, n_fired, strength_sum) "
                              f"VALUES (1, 'train', '{agent}', {ep}, '{rule}', {n}, {s})"))  # fmt: skip
    engine.dispose()
    with sqlite3.connect(path) as raw:  # the migration gives the old table's pages back
        raw.executemany("INSERT INTO rule_firings (run_id, mode, agent, episode, rule, n_fired, strength_sum) "
                        "VALUES (1, 'train', 'a2', ?, ?, 1, 0.5)", [(e, str(r)) for e in range(3, 203)
                                                                     for r in range(50)])  # fmt: skip
    size_before = path.stat().st_size
    store = store_db.open_store(str(path))
    assert store_db.current_revision(store.engine) == "0002_episode_rules"
    assert path.stat().st_size < size_before
    from rltool.store import read

    df = read.rule_firings(store, 1)
    assert df[df["agent"] != "a2"][["agent", "episode", "rule", "n_fired", "strength_sum"]].values.tolist() == [
        ["a0", 1, "112", 3, 0.5], ["a0", 1, "113", 1, 0.25], ["a0", 2, "7", 2, 1.0], ["a1", 1, "wall_hit", 4, 4.0],
    ]  # fmt: skip
    assert (df["agent"] == "a2").sum() == 200 * 50
    with store.engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM episode_rules")).scalar() == 3 + 200
        assert not inspect(conn).has_table("rule_firings")


def test_a_flush_cut_short_before_its_commit_loses_and_doubles_nothing(store, monkeypatch) -> None:
    """A second Ctrl-C while rule rows are encoded, or a locked database: the taken rows go back in the queue."""
    from sqlalchemy import text

    from rltool.store import writer as writer_mod
    from rltool.store.runs import create_run

    run_id = create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                        versions={}, tags=[])  # fmt: skip
    writer = StoreWriter(store, run_id=run_id, background=False)
    writer.add_many("episodes", _episode_rows(run_id, 3))
    writer.add_rules((run_id, "train", "agent", 1), [1, 2], [3, 4], [0.5, 1.5])
    real_row = writer_mod.RuleBlock.row

    def interrupted(self):  # noqa: ANN001, ANN202
        raise KeyboardInterrupt

    monkeypatch.setattr(writer_mod.RuleBlock, "row", interrupted)
    with pytest.raises(KeyboardInterrupt):
        writer.flush()
    monkeypatch.setattr(writer_mod.RuleBlock, "row", real_row)
    assert writer.flush() == 4
    writer.close()
    with store.engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM episodes")).scalar() == 3
        assert conn.execute(text("SELECT count(*) FROM episode_rules")).scalar() == 1


def test_a_run_shown_as_crashed_that_beats_again_is_running(store) -> None:
    """Ctrl-Z past the stale limit marks a live run crashed; its next heartbeat (after fg) takes that back."""
    from sqlalchemy import text

    from rltool.store.runs import create_run

    run_id = create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                        versions={}, tags=[])  # fmt: skip
    with store.engine.begin() as conn:
        conn.execute(text("UPDATE runs SET status = 'crashed' WHERE id = :id"), {"id": run_id})
    writer = StoreWriter(store, run_id=run_id, background=False)
    writer.heartbeat(n_episodes=3)
    with store.engine.connect() as conn:
        assert conn.execute(text("SELECT status, n_episodes FROM runs")).one() == ("running", 3)
    writer.close()


def test_databases_sharing_an_artifacts_directory_get_their_own_subfolders(tmp_path, monkeypatch) -> None:
    """Run 1 of a.db and run 1 of b.db must not write the same final.zip under one RLTOOL_ARTIFACTS."""
    from rltool.store.db import open_store

    monkeypatch.setenv("RLTOOL_ARTIFACTS", str(tmp_path / "shared"))
    a, b = open_store(str(tmp_path / "a.db")), open_store(str(tmp_path / "x" / ".." / "b.db"))
    assert a.artifacts_root.parent == b.artifacts_root.parent == tmp_path / "shared"
    assert a.artifacts_root.name.startswith("a-") and b.artifacts_root.name.startswith("b-")
    assert open_store(str(tmp_path / "a.db")).artifacts_root == a.artifacts_root  # stable per database
    monkeypatch.delenv("RLTOOL_ARTIFACTS")
    assert a.artifacts_root == tmp_path / "a-artifacts"  # beside the file when not shared


def test_a_replaced_checkpoint_is_refused_at_load(tmp_path) -> None:
    from rltool.errors import StoreError
    from rltool.store import read

    path = tmp_path / "final.npz"
    path.write_bytes(b"first")
    from rltool.store.runs import sha256_of

    row = {"run_id": 3, "kind": "checkpoint", "path": str(path), "sha256": sha256_of(path)}
    assert read.verified_file(row) == str(path)
    path.write_bytes(b"other")
    with pytest.raises(StoreError, match="run 3's checkpoint file .* changed after it was stored"):
        read.verified_file(row)


def test_a_read_only_database_is_read_as_it_is_and_refuses_new_runs(tmp_path) -> None:
    """``?mode=ro`` (or a file this process may not write): read commands work, the file's bytes stay the same,
    a dead run is not marked crashed in it (only shown so, saying the file reads running), and recording a run is
    one clear error."""
    from rltool.runner import RunSpec, execute
    from rltool.store import read
    from rltool.store.runs import PRESUMED_ERROR, create_run, sha256_of

    path = tmp_path / "ro.db"
    store = store_db.open_store(str(path))
    done = execute(store, RunSpec(env="CartPole-v1", algo="random", episodes=3, seed=0)).run_id
    dead = create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                      versions={}, tags=[])  # fmt: skip
    with store.engine.begin() as conn:
        conn.execute(text("UPDATE runs SET pid = 999999999 WHERE id = :id"), {"id": dead})
    store_db.close_all()
    before = sha256_of(path)

    ro = store_db.open_store(f"sqlite:///{path}?mode=ro")
    assert ro.read_only and not store_db.open_store(str(path)).read_only
    runs = read.runs(ro).set_index("id")
    assert runs.loc[done, "status"] == "completed" and runs.loc[dead, "status"] == "crashed"
    assert runs.loc[dead, "error"] == PRESUMED_ERROR and runs.loc[dead, "n_episodes"] == 0
    with sqlite3.connect(f"{path.as_uri()}?mode=ro", uri=True) as conn:
        assert conn.execute("SELECT status FROM runs WHERE id = ?", (dead,)).fetchone() == ("running",)
    assert len(read.episodes(ro, done)) == 3
    with pytest.raises(StoreError, match="is read-only here: a run cannot be recorded into it"):
        execute(ro, RunSpec(env="CartPole-v1", algo="random", episodes=1, seed=0))
    store_db.close_all()
    assert sha256_of(path) == before


def _tables(path) -> list[str]:
    with sqlite3.connect(path) as conn:
        return sorted(n for (n,) in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'"))


@pytest.mark.parametrize("ddl", ["CREATE TABLE users (id INTEGER)", "CREATE TABLE runs (id INTEGER, who TEXT)"])
def test_another_applications_database_is_refused_and_left_as_it_was(tmp_path, ddl) -> None:
    """Even a table called ``runs``: without rltool's revision and columns it is not rltool's."""
    path = tmp_path / "app.db"
    with sqlite3.connect(path) as conn:
        conn.execute(ddl)
    from rltool.store.runs import sha256_of

    name, before = ddl.split()[2], sha256_of(path)
    for url in (str(path), f"sqlite:///{path}?mode=ro"):
        with pytest.raises(StoreError) as err:
            store_db.open_store(url)
        assert str(err.value).startswith(f"'{path}' is not an rltool database (it has tables: {name});")
    assert _tables(path) == [name]
    assert sha256_of(path) == before  # not even switched to WAL mode


def test_a_refused_wal_mode_file_gets_no_wal_or_shm_files_beside_it(tmp_path) -> None:
    """A read-only look at a WAL-mode file makes its -shm and -wal; those it made are removed once it is refused,
    and those another connection has open are left alone."""
    from rltool.store.runs import sha256_of

    path = tmp_path / "f5.db"
    conn = sqlite3.connect(path)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("CREATE TABLE users (id INTEGER)")
    conn.commit()
    conn.close()
    before, stamp = sha256_of(path), path.stat().st_mtime_ns
    for url in (str(path), f"sqlite:///{path}?mode=ro"):
        with pytest.raises(StoreError, match="is not an rltool database"):
            store_db.open_store(url)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["f5.db"]
    assert (sha256_of(path), path.stat().st_mtime_ns) == (before, stamp)
    other = sqlite3.connect(path)  # the other application, with the file open
    other.execute("SELECT * FROM users").fetchall()
    with pytest.raises(StoreError, match="is not an rltool database"):
        store_db.open_store(str(path))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f5.db", "f5.db-shm", "f5.db-wal"]
    other.execute("INSERT INTO users VALUES (1)")
    other.commit()
    assert other.execute("SELECT count(*) FROM users").fetchone() == (1,)
    other.close()


def test_an_empty_file_and_a_first_migration_under_way_are_not_refused(tmp_path) -> None:
    """A 0-byte file is a blank database; a file where another process has begun rltool's first migration
    (alembic's table, no revision yet, some of rltool's tables) is rltool's."""
    (tmp_path / "empty.db").touch()
    assert store_db.current_revision(store_db.open_store(str(tmp_path / "empty.db")).engine) == store_db.SCHEMA_REVISION
    path = tmp_path / "racing.db"
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE alembic_version (version_num VARCHAR(32) NOT NULL)")
    engine = create_engine(f"sqlite:///{path}")
    Base.metadata.tables["runs"].create(engine)
    engine.dispose()
    assert store_db._foreign_tables(create_engine(f"sqlite:///{path}")) == []


def test_a_run_whose_process_is_a_zombie_is_reaped_as_crashed(store) -> None:
    """A killed run's process stays a zombie until its parent waits for it; it is dead all the same."""
    import subprocess
    import sys
    from pathlib import Path

    from rltool.store.runs import create_run, reap_crashed

    if not Path("/proc/self/stat").exists():
        pytest.skip("zombie states are read from /proc")
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        deadline = time.monotonic() + 10
        while Path(f"/proc/{child.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
            assert time.monotonic() < deadline, "the child never became a zombie"
            time.sleep(0.02)
        run_id = create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                            versions={}, tags=[])  # fmt: skip
        with store.engine.begin() as conn:
            conn.execute(text("UPDATE runs SET pid = :pid WHERE id = :id"), {"pid": child.pid, "id": run_id})
        assert reap_crashed(store) == [run_id]
        create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                   versions={}, tags=[])  # fmt: skip
        assert reap_crashed(store) == []  # a run of this live process stays running
    finally:
        child.wait()
