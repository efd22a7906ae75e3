"""Run rows: create, finish, detect crashed runs, register artifacts (the store's write side)."""

from __future__ import annotations

import hashlib
import os
import shutil
import socket
from pathlib import Path
from typing import Any

from sqlalchemy import delete, func, insert, select, update

from rltool.store.db import Store
from rltool.store.models import DELETED, Artifact, Episode, EpisodeRules, Event, Metric, Run
from rltool.store.writer import utcnow

#: A running run whose heartbeat is older than this (and whose process is not known alive) is crashed.
STALE_AFTER_S = 30.0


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
    with store.engine.begin() as conn:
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


def finish_run(
    store: Store, run_id: int, *, status: str, n_episodes: int, n_steps: int, error: str | None = None
) -> None:
    """Set the final status, counts, finish time and (for a failed run) the traceback."""
    now = utcnow()
    with store.engine.begin() as conn:
        conn.execute(
            update(Run)
            .where(Run.id == run_id)
            .values(
                status=status,
                finished_at=now,
                heartbeat_at=now,
                n_episodes=n_episodes,
                n_steps=n_steps,
                error=error,
            )  # fmt: skip
        )


def delete_run(store: Store, run_id: int) -> dict[str, Any]:
    """Delete a run's episodes, rule firings, events, metrics and files; its row stays, marked ``deleted``, so
    that the id is not given to a later run. Returns what was removed (rows per table, files, bytes) and the
    files ``left`` because they lie outside this store's folders (another copy of the database may use them)."""
    removed: dict[str, Any] = {}
    with store.engine.begin() as conn:
        paths = [p for (p,) in conn.execute(select(Artifact.path).where(Artifact.run_id == run_id))]
        for model in (Episode, EpisodeRules, Event, Metric, Artifact):
            removed[model.__tablename__] = conn.execute(delete(model).where(model.run_id == run_id)).rowcount
        conn.execute(update(Run).where(Run.id == run_id).values(status=DELETED, error=None))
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
    """Rename a run (None: no name)."""
    with store.engine.begin() as conn:
        conn.execute(update(Run).where(Run.id == run_id).values(name=name))


def set_tags(store: Store, run_id: int, tags: list[str]) -> None:
    """Replace a run's tags."""
    with store.engine.begin() as conn:
        conn.execute(update(Run).where(Run.id == run_id).values(tags=list(tags)))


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


def reap_crashed(store: Store) -> list[int]:
    """Mark ``running`` runs whose process is gone (same host) or whose heartbeat is stale as crashed (not in a
    read-only database: its runs show the status they were left with)."""
    if store.read_only:
        return []
    host = socket.gethostname()
    now = utcnow()
    crashed: list[int] = []
    with store.engine.begin() as conn:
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
        for run_id in crashed:
            # The counts the last heartbeat stored can be seconds old: take them from the rows that made it.
            n_eps, n_steps = conn.execute(
                select(func.max(Episode.episode), func.max(Episode.step))
                .where(Episode.run_id == run_id, Episode.mode == "train")
            ).one()
            values: dict[str, Any] = {"status": "crashed",
                                      "error": "process ended without finishing the run (killed or crashed)"}
            if n_eps is not None:
                values.update(n_episodes=int(n_eps), n_steps=int(n_steps or 0))
            conn.execute(update(Run).where(Run.id == run_id).values(**values))
    return crashed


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
    with store.engine.begin() as conn:
        conn.execute(
            insert(Artifact).values(
                run_id=run_id,
                kind=kind,
                step=step,
                episode=episode,
                path=store.artifact_ref(path),
                sha256=sha256_of(path),
                created_at=utcnow(),
            )  # fmt: skip
        )
