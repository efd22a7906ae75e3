"""Run rows: create, finish, detect crashed runs, register artifacts (the store's write side)."""

from __future__ import annotations

import hashlib
import os
import shutil
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from sqlalchemy import Connection, delete, func, insert, select, update
from sqlalchemy.exc import OperationalError

from rltool.errors import RltoolError
from rltool.store.db import BUSY_TIMEOUT_MS, Store
from rltool.store.models import DELETED, Artifact, Episode, EpisodeRules, Event, Metric, Run
from rltool.store.writer import utcnow

#: A running run whose heartbeat is older than this (and whose process is not known alive) is crashed.
STALE_AFTER_S = 30.0

#: How long a write of run rows waits for an SQLite file another process holds locked (the episode writer's
#: ``retry_for_s`` too), and after how many seconds of waiting it says so on stderr.
LOCK_WAIT_S = 120.0
LOCK_NOTICE_S = 3.0
#: One attempt's busy timeout: the transaction is tried again after each, so that the wait can be told.
_ATTEMPT_S = 1.0

T = TypeVar("T")


def _is_locked(exc: OperationalError) -> bool:
    """True for SQLite's "database is locked" / "busy": another connection holds the lock; worth waiting for."""
    message = str(exc.orig).lower()
    return "locked" in message or "busy" in message


def _write(
    store: Store, work: Callable[[Connection], T], *, wait_s: float | None = None, patient: bool = True
) -> T:
    """``work(conn)`` in one transaction. While another process holds an SQLite file locked it is tried again for up
    to ``wait_s`` (default :data:`LOCK_WAIT_S`; after :data:`LOCK_NOTICE_S` saying that it waits), then refused in
    one line; ``patient=False``: one wait of ``wait_s``, then the driver's "locked" error, for writes that may be
    left for later."""
    if not store.is_sqlite:  # a server database waits for its locks itself
        with store.engine.begin() as conn:
            return work(conn)
    wait_s = LOCK_WAIT_S if wait_s is None else wait_s
    started, told = time.monotonic(), False
    while True:
        left = wait_s - (time.monotonic() - started)
        attempt = left if not patient else min(_ATTEMPT_S, left)
        with store.engine.connect() as conn:
            conn.exec_driver_sql(f"PRAGMA busy_timeout={max(int(attempt * 1000), 10)}")
            conn.commit()
            try:
                with conn.begin():
                    return work(conn)
            except OperationalError as exc:
                if not patient or not _is_locked(exc):
                    raise
            finally:
                conn.exec_driver_sql(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")  # the pool's connections as opened
        waited = time.monotonic() - started
        if waited >= wait_s:
            raise RltoolError(f"database '{store.engine.url.database}' stayed locked by another process for "
                              f"{waited:.0f} s; try again once that process is done")  # fmt: skip
        if not told and waited >= LOCK_NOTICE_S:
            print(f"note: waiting for the database lock held by another process (up to {wait_s:.0f} s)...",
                  file=sys.stderr, flush=True)  # fmt: skip
            told = True
        time.sleep(0.05)  # a lock refused at once (another writer's newer snapshot): not a busy loop


def create_run(
    store: Store,
    *,
    name: str | None,
    env: str,
    algo: str,
    seed: int,
    config: dict[str, Any],
    env_params: dict[str, Any],
    algo_params: dict[str, Any],
    versions: dict[str, Any],
    tags: list[str],
    parent_id: int | None = None,
    sweep_id: str | None = None,
) -> int:
    """Insert a run in status ``running`` and return its id."""
    now = utcnow()

    def insert_run(conn: Connection) -> int:
        result = conn.execute(
            insert(Run).values(
                name=name,
                env=env,
                algo=algo,
                seed=seed,
                status="running",
                config=config,
                env_params=env_params,
                algo_params=algo_params,
                versions=versions,
                tags=tags,
                parent_id=parent_id,
                sweep_id=sweep_id,
                host=socket.gethostname(),
                pid=os.getpid(),
                created_at=now,
                started_at=now,
                heartbeat_at=now,
                n_episodes=0,
                n_steps=0,
            )  # fmt: skip
        )
        return int(result.inserted_primary_key[0])

    return _write(store, insert_run)


def finish_run(
    store: Store, run_id: int, *, status: str, n_episodes: int, n_steps: int, error: str | None = None
) -> None:
    """Set the final status, counts, finish time and (for a failed run) the traceback."""
    now = utcnow()
    values = dict(status=status, finished_at=now, heartbeat_at=now, n_episodes=n_episodes, n_steps=n_steps, error=error)
    _write(store, lambda conn: conn.execute(update(Run).where(Run.id == run_id).values(**values)))


def delete_run(store: Store, run_id: int) -> dict[str, Any]:
    """Delete a run's episodes, rule firings, events, metrics and files; its row stays, marked ``deleted``, so
    that the id is not given to a later run. Returns what was removed (rows per table, files, bytes) and the
    files ``left`` because they lie outside this store's folders (another copy of the database may use them)."""
    removed: dict[str, Any] = {}

    def delete_rows(conn: Connection) -> list[str]:
        paths = [p for (p,) in conn.execute(select(Artifact.path).where(Artifact.run_id == run_id))]
        for model in (Episode, EpisodeRules, Event, Metric, Artifact):
            removed[model.__tablename__] = conn.execute(delete(model).where(model.run_id == run_id)).rowcount
        conn.execute(update(Run).where(Run.id == run_id).values(status=DELETED, error=None))
        return paths

    paths = _write(store, delete_rows)
    files, size, left = 0, 0, []
    # only files in this database's own artifacts folder: a copy of a database must not delete the original's
    for path in dict.fromkeys(store.artifact_file(p, run_id) for p in paths):
        if not store.owns_file(path):
            if path.is_file():  # e.g. under $RLTOOL_ARTIFACTS's folder of this file before it was moved
                left.append(str(path))
            continue
        try:
            size += os.path.getsize(path)
            os.remove(path)
            files += 1
        except OSError:  # already gone: nothing to free
            pass
    for root in store.artifact_folders:
        run_dir = root / f"run-{run_id}"
        if run_dir.is_dir():  # what else the run wrote there (files it never registered)
            shutil.rmtree(run_dir)
    removed.update(files=files, bytes=size, left=left)
    return removed


def set_name(store: Store, run_id: int, name: str | None) -> None:
    """Rename a run (None: no name); its stored config says the new name too."""
    _write(store, lambda conn: _set_row_and_config(conn, run_id, "name", name))


def set_tags(store: Store, run_id: int, tags: list[str]) -> None:
    """Replace a run's tags, in its row and in its stored config."""
    _write(store, lambda conn: _set_row_and_config(conn, run_id, "tags", list(tags)))


def _set_row_and_config(conn: Connection, run_id: int, key: str, value: Any) -> None:
    """Set a run's ``name`` or ``tags`` column and the same key of its config (where the config has it), in one
    transaction: ``show --json``, ``export runs`` and ``diff`` then say one value, not the one it started with."""
    from rltool.store.read import _json  # read imports this module

    config = _json(conn.execute(select(Run.config).where(Run.id == run_id)).scalar())  # a JSON text: decoded
    values: dict[str, Any] = {key: value}
    if isinstance(config, dict) and key in config:
        values["config"] = {**config, key: value}
    conn.execute(update(Run).where(Run.id == run_id).values(**values))


def _pid_alive(pid: int) -> bool:
    """True while process ``pid`` exists and is not a zombie (killed, waiting for its parent to reap it)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    try:  # Linux: the state is the field after the parenthesised command name
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:  # ended meanwhile, or no /proc at all (macOS): then what kill said
        return not Path("/proc/self/stat").exists()
    except OSError:  # /proc hidden from this user: what kill said
        return True
    return stat[stat.rfind(")") + 2 :][:1] not in ("Z", "X")


#: The error of a run found crashed; in a read-only file (not changed) the listing says that it still reads running.
CRASHED_ERROR = "process ended without finishing the run (killed or crashed)"
PRESUMED_ERROR = CRASHED_ERROR + "; not marked crashed: this read-only file still says running"


def _dead_runs(conn: Connection) -> dict[int, dict[str, Any]]:
    """The ``running`` runs whose process is gone (same host) or whose heartbeat is stale, each with what marks it
    crashed: status, error and the counts of the episode rows that made it in."""
    host = socket.gethostname()
    now = utcnow()
    crashed: list[int] = []
    rows = conn.execute(select(Run.id, Run.host, Run.pid, Run.heartbeat_at).where(Run.status == "running"))
    for run_id, run_host, pid, beat in rows:
        if run_host == host:
            dead = not _pid_alive(pid)
            if not dead and beat is not None and (now - beat).total_seconds() > 10 * STALE_AFTER_S:
                dead = True  # pid reused by another process long after the crash
        else:
            dead = beat is None or (now - beat).total_seconds() > STALE_AFTER_S
        if dead:
            crashed.append(run_id)
    found: dict[int, dict[str, Any]] = {}
    for run_id in crashed:
        # The counts the last heartbeat stored can be seconds old: take them from the rows that made it.
        n_eps, n_steps = conn.execute(
            select(func.max(Episode.episode), func.max(Episode.step))
            .where(Episode.run_id == run_id, Episode.mode == "train")
        ).one()
        values: dict[str, Any] = {"status": "crashed", "error": CRASHED_ERROR}
        if n_eps is not None:
            values.update(n_episodes=int(n_eps), n_steps=int(n_steps or 0))
        found[run_id] = values
    return found


def reap_crashed(store: Store) -> list[int]:
    """Mark ``running`` runs whose process is gone (same host) or whose heartbeat is stale as crashed (not in a
    read-only database: :func:`presumed_crashed` says which of its runs would be). A file another process holds
    locked is left for a later read rather than waited for."""
    if store.read_only:
        return []

    def reap(conn: Connection) -> list[int]:
        dead = _dead_runs(conn)
        for run_id, values in dead.items():
            conn.execute(update(Run).where(Run.id == run_id).values(**values))
        return list(dead)

    try:
        return _write(store, reap, wait_s=_ATTEMPT_S, patient=False)
    except OperationalError as exc:
        if not _is_locked(exc):
            raise
        return []


def presumed_crashed(store: Store) -> dict[int, dict[str, Any]]:
    """In a read-only database, the runs :func:`reap_crashed` would mark crashed, with the values it would set (the
    error saying the file still reads ``running``); nothing is written. Empty for a writable one."""
    if not store.read_only:
        return {}
    with store.engine.connect() as conn:
        found = _dead_runs(conn)
    for values in found.values():
        values["error"] = PRESUMED_ERROR
    return found


def sha256_of(path: str | Path) -> str:
    """Hex SHA-256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def add_artifact(
    store: Store, run_id: int, *, kind: str, path: str, step: int | None = None, episode: int | None = None
) -> None:
    """Register a file of a run with its checksum (its path as :meth:`Store.artifact_ref` keeps it)."""
    row = dict(run_id=run_id, kind=kind, step=step, episode=episode, path=store.artifact_ref(path),
               sha256=sha256_of(path), created_at=utcnow())  # fmt: skip
    _write(store, lambda conn: conn.execute(insert(Artifact).values(**row)))
