"""Buffered batch writer: rows go to the DB in driver-level ``executemany`` batches.

Rows are written by a background thread at least every ``interval_s`` seconds, and sooner when
a buffer holds ``batch_rows`` rows, so a ``kill -9`` loses at most the last second.  The caller
usually only appends to a list (the driver releases the GIL while SQLite works, so writing overlaps
with compiled or torch code on a second core).  A caller busy in pure Python starves that thread
(the driver re-takes the GIL for every row), so the caller writes inline when no flush has
succeeded for ``2 * interval_s``, when ``max_pending`` rows wait, or when there is no thread.  The
same thread refreshes the run's heartbeat, which is how a crashed run is told from a
running one.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Iterator, Sequence
from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import Table, text
from sqlalchemy.exc import DataError, IntegrityError, OperationalError

from rltool.errors import RunFailed
from rltool.store.db import Store
from rltool.store.models import N_FIRED_DTYPE, STRENGTH_DTYPE, Episode, EpisodeRules, Event, Metric

EPISODE_COLUMNS = (
    "run_id", "mode", "agent", "episode", "step", "return", "length", "td_n", "td_mean", "td_std",
    "td_min", "td_max", "td_abs_mean", "learning", "success", "terminated", "wall_s", "extra",
)  # fmt: skip
RULE_COLUMNS = ("run_id", "mode", "agent", "episode", "rules", "n_fired", "strength_sum")
EVENT_COLUMNS = ("run_id", "mode", "episode", "agent", "kind", "data")
METRIC_COLUMNS = ("run_id", "step", "key", "value")

_TABLES: dict[str, tuple[Table, tuple[str, ...]]] = {
    "episodes": (Episode.__table__, EPISODE_COLUMNS),  # type: ignore[dict-item]
    "episode_rules": (EpisodeRules.__table__, RULE_COLUMNS),  # type: ignore[dict-item]
    "events": (Event.__table__, EVENT_COLUMNS),  # type: ignore[dict-item]
    "metrics": (Metric.__table__, METRIC_COLUMNS),  # type: ignore[dict-item]
}
# Flush order respects nothing but readability: no foreign keys between these tables.
_ORDER = ("episodes", "episode_rules", "events", "metrics")


class RuleBlock:
    """One episode's rule totals as the caller gave them; turned into an ``episode_rules`` row at flush.

    Queuing one costs the caller about a microsecond; the JSON is made at flush time, usually on the writer
    thread while the caller runs compiled code.
    """

    __slots__ = ("counts", "head", "ids", "sums")

    def __init__(self, head: tuple, ids: Sequence[Any], counts: Sequence[int], sums: Sequence[float]) -> None:
        self.head, self.ids, self.counts, self.sums = head, ids, counts, sums

    def row(self) -> tuple | None:
        """(run_id, mode, agent, episode, rules, n_fired, strength_sum) over the rules with n_fired > 0."""
        counts = np.asarray(self.counts, dtype=N_FIRED_DTYPE)
        sums = np.asarray(self.sums, dtype=STRENGTH_DTYPE)
        numbered = isinstance(self.ids, np.ndarray) and self.ids.dtype.kind in "iu"
        ids = as_list(self.ids)
        if not len(ids) == len(counts) == len(sums):
            raise ValueError(f"rule totals: {len(ids)} ids, {len(counts)} counts, {len(sums)} sums")
        if not ids:
            return None
        if counts.min() <= 0:
            fired = counts > 0
            ids = [r for r, keep in zip(ids, fired.tolist(), strict=True) if keep]
            counts, sums = counts[fired], sums[fired]
            if not ids:
                return None
        # a list of Python ints (an integer array's) prints as its JSON, in half the time of the encoder
        text = repr(ids) if numbered else _ENCODER.encode(ids)
        return (*self.head, text, counts.tobytes(), sums.tobytes())


def as_list(values: Sequence[Any]) -> list:
    """A plain list of a sequence or numpy array."""
    return values.tolist() if hasattr(values, "tolist") else list(values)  # type: ignore[union-attr]


def utcnow() -> datetime:
    """Naive UTC timestamp (portable across SQLite and PostgreSQL ``TIMESTAMP``)."""
    return datetime.now(UTC).replace(tzinfo=None)


def insert_sql(store: Store, table: str, columns: Sequence[str]) -> str:
    """A driver-level INSERT statement in the dialect's positional paramstyle."""
    style = store.engine.dialect.paramstyle
    mark = "?" if style == "qmark" else "%s"
    prep = store.engine.dialect.identifier_preparer
    cols = ", ".join(prep.quote(c) for c in columns)
    return f"INSERT INTO {prep.quote(table)} ({cols}) VALUES ({', '.join([mark] * len(columns))})"


def dumps(value: Any, *, what: str = "the value") -> str | None:
    """JSON text for a JSON column (None stays NULL). Numpy scalars become numbers and arrays (anything with
    ``tolist``) lists; any other object JSON cannot hold is a ValueError naming where it is in ``what``."""
    if value is None:
        return None
    try:
        return _ENCODER.encode(value)
    except (TypeError, ValueError) as exc:
        place, bad = _unstorable(value, what)
        if bad is _NOT_FOUND:  # e.g. a dict holding itself
            raise ValueError(f"{what} cannot be stored as JSON: {exc}") from None
        raise ValueError(
            f"{place} is {type(bad).__name__} {short_repr(bad)}, which JSON cannot store: give numbers, strings, "
            "booleans, None, lists or dicts (numpy scalars and arrays are stored as numbers and lists)"
        ) from None


def _json_default(obj: Any) -> Any:
    """Numpy scalars as numbers, arrays (and tensors: anything with ``tolist``) as lists; nothing else."""
    if isinstance(obj, np.generic):
        return obj.item()
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


_NOT_FOUND = object()


def _unstorable(value: Any, place: str) -> tuple[str, Any]:
    """Where in ``value`` the first object JSON cannot store is (``place['key'][2]``), and that object."""
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str | int | float | bool | type(None)):
                return f"a key of {place}", key
            found = _unstorable(item, f"{place}[{key!r}]")
            if found[1] is not _NOT_FOUND:
                return found
        return place, _NOT_FOUND
    if isinstance(value, list | tuple):
        for i, item in enumerate(value):
            found = _unstorable(item, f"{place}[{i}]")
            if found[1] is not _NOT_FOUND:
                return found
        return place, _NOT_FOUND
    try:
        _ENCODER.encode(value)
    except (TypeError, ValueError):
        return place, value
    return place, _NOT_FOUND


def short_repr(obj: Any) -> str:
    """``repr(obj)``, cut to 60 characters for a one-line message."""
    text = repr(obj)
    return text if len(text) <= 60 else text[:57] + "..."


_ENCODER = json.JSONEncoder(default=_json_default)  # json.dumps(default=...) builds a new encoder per call


class StoreWriter:
    """Collects rows of one process and writes them in batches; thread-safe."""

    def __init__(
        self,
        store: Store,
        *,
        run_id: int | None = None,
        batch_rows: int = 20_000,
        max_pending: int = 500_000,
        interval_s: float = 0.5,
        heartbeat_s: float = 2.0,
        retry_for_s: float = 120.0,
        background: bool = True,
    ) -> None:
        self.store = store
        self.run_id = run_id
        self.batch_rows = batch_rows
        self.max_pending = max_pending
        self._wake = threading.Event()
        self.interval_s = interval_s
        self.heartbeat_s = heartbeat_s
        self.retry_for_s = retry_for_s
        self._sql = {name: insert_sql(store, name, cols) for name, (_t, cols) in _TABLES.items()}
        self._buffers: dict[str, list[tuple]] = {name: [] for name in _TABLES}
        self._blocks: list[RuleBlock] = []  # episode_rules rows not yet encoded
        self._lock = threading.Lock()
        self._io_lock = threading.Lock()
        self._stop = threading.Event()
        self._last_heartbeat = 0.0
        self._last_flush = time.monotonic()
        self.rows_written = 0
        self._error: BaseException | None = None
        #: Rows the database refused, not stored: (table, row, reason); raised once by :meth:`raise_failure`.
        self._refused: list[tuple[str, tuple, str]] = []
        self._hold = 0  # > 0: add leaves failures to close (see held_failures)
        self._thread: threading.Thread | None = None
        if background:
            self._thread = threading.Thread(target=self._loop, name="rltool-writer", daemon=True)
            self._thread.start()

    # -- adding rows ---------------------------------------------------------------------------
    def add(self, table: str, row: tuple) -> None:
        """Queue one row (a tuple in the table's column order)."""
        with self._lock:
            buf = self._buffers[table]
            buf.append(row)
            n = len(buf)
        self._after_add(n)

    def add_many(self, table: str, rows: Sequence[tuple]) -> None:
        """Queue many rows at once."""
        with self._lock:
            buf = self._buffers[table]
            buf.extend(rows)
            n = len(buf)
        self._after_add(n)

    def add_rules(self, head: tuple, ids: Sequence[Any], counts: Sequence[int], sums: Sequence[float]) -> None:
        """Queue one episode's rule totals, ``head`` = (run_id, mode, agent, episode); rules with n = 0 are dropped."""
        block = RuleBlock(head, ids, counts, sums)
        with self._lock:
            self._blocks.append(block)
            n = len(self._blocks) + len(self._buffers["episode_rules"])
        self._after_add(n)

    def add_episode(
        self, row: tuple, head: tuple, rules: tuple[Sequence[Any], Sequence[int], Sequence[float]] | None
    ) -> None:
        """Queue one ``episodes`` row and, unless ``rules`` is None, its rule totals (as :meth:`add_rules`), under
        one lock: the recorder's path for every episode."""
        with self._lock:
            buf = self._buffers["episodes"]
            buf.append(row)
            n = len(buf)
            if rules is not None:
                self._blocks.append(RuleBlock(head, *rules))
                n = max(n, len(self._blocks) + len(self._buffers["episode_rules"]))
        self._after_add(n)

    def _after_add(self, n: int) -> None:
        """``n`` rows wait in the buffer just added to: wake the thread at a full batch, write inline when
        the backlog is too long, there is no thread, or no flush has succeeded for ``2 * interval_s``; then
        raise in the caller what went wrong in the writer since (the row just added stays queued)."""
        stale = time.monotonic() - self._last_flush >= 2 * self.interval_s
        if n >= self.batch_rows or stale:
            if self._thread is None or n >= self.max_pending or stale:
                try:
                    self.flush()
                except OperationalError:  # locked by another writer: the rows stay queued, the thread retries
                    if self._thread is None or time.monotonic() - self._last_flush > self.retry_for_s:
                        raise
            else:
                self._wake.set()
        if (self._refused or self._error is not None) and not self._hold:
            self.raise_failure()

    @contextlib.contextmanager
    def held_failures(self) -> Iterator[None]:
        """Inside, ``add`` raises no failure of the writer: a caller emptying its queues before closing the run (the
        recorder's drain) gets through them all, and :meth:`close` raises the failure."""
        self._hold += 1
        try:
            yield
        finally:
            self._hold -= 1

    def raise_failure(self) -> None:
        """Raise, once, what the writer could not do: rows the database refused (:class:`RunFailed` naming them;
        every other row was written), or the error that stopped the background thread."""
        if self._refused:
            refused, self._refused = self._refused, []
            raise RunFailed(_refused_message(refused))
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    # -- flushing -------------------------------------------------------------------------------
    def flush(self) -> int:
        """Write every queued row in one transaction; returns the number of rows written.

        Any exception before the commit (a locked database, a Ctrl-C while rule rows are encoded) puts
        every taken row back in front of the queue, so a later flush writes them; none is lost or doubled.
        A batch the database refuses for a value in it (a NOT NULL or unique constraint) is written again in
        halves until the refused rows are alone: those are left out and named by :meth:`raise_failure`.
        """
        with self._io_lock:
            with self._lock:
                pending = {name: buf for name, buf in self._buffers.items() if buf}
                for name in pending:
                    self._buffers[name] = []
                blocks, self._blocks = self._blocks, []
            committed = False
            refused: list[tuple[str, tuple, str]] = []
            try:
                if blocks:
                    rules = []
                    for block in blocks:
                        try:
                            row = block.row()
                        except (TypeError, ValueError) as exc:  # arrays that do not line up
                            refused.append(("episode_rules", block.head, str(exc)))
                            continue
                        if row is not None:
                            rules.append(row)
                    if rules:
                        pending["episode_rules"] = pending.get("episode_rules", []) + rules
                    blocks = []  # encoded: from here on they travel as rows
                if not pending:
                    self._last_flush = time.monotonic()
                    return 0
                n = 0
                try:
                    with self.store.engine.begin() as conn:
                        for name in _ORDER:
                            rows = pending.get(name)
                            if rows:
                                conn.exec_driver_sql(self._sql[name], rows)
                                n += len(rows)
                except (IntegrityError, DataError):
                    n = self._write_apart(pending, refused)
                committed = True
            except BaseException:
                if not committed:
                    with self._lock:
                        for name, rows in pending.items():
                            self._buffers[name] = rows + self._buffers[name]
                        self._blocks = blocks + self._blocks
                raise
            finally:
                self._refused.extend(refused)  # however the flush ends: refused rows are never put back
            self.rows_written += n
            self._last_flush = time.monotonic()
            return n

    def _write_apart(self, pending: dict[str, list[tuple]], refused: list[tuple[str, tuple, str]]) -> int:
        """Write a batch the database refused, one table and then one half at a time, so that only the rows it
        refuses themselves (appended to ``refused``) are left out; returns the rows written. On any other error
        the rows not yet written go back to the queue and ``pending`` is emptied, so the caller puts back none."""
        todo = [(name, pending[name]) for name in reversed(_ORDER) if pending.get(name)]
        n = 0
        try:
            while todo:
                name, rows = todo[-1]
                try:
                    with self.store.engine.begin() as conn:
                        conn.exec_driver_sql(self._sql[name], rows)
                except (IntegrityError, DataError) as exc:
                    todo.pop()
                    if len(rows) == 1:
                        refused.append((name, rows[0], " ".join(str(getattr(exc, "orig", exc)).split())))
                    else:
                        half = len(rows) // 2
                        todo += [(name, rows[half:]), (name, rows[:half])]
                    continue
                todo.pop()
                n += len(rows)
        except BaseException:
            with self._lock:
                for name, rows in todo:  # reversed: the first rows end up in front
                    self._buffers[name] = rows + self._buffers[name]
            pending.clear()
            self.rows_written += n
            raise
        return n

    def flush_retrying(self) -> int:
        """:meth:`flush`, retried for ``retry_for_s`` while the database is busy or locked by another writer."""
        started = time.monotonic()
        while True:
            try:
                return self.flush()
            except OperationalError:
                if time.monotonic() - started > self.retry_for_s:
                    raise
                time.sleep(min(0.5, self.interval_s))

    def heartbeat(self, **counts: int) -> None:
        """Mark the run alive now (and store its episode/step counts)."""
        if self.run_id is None:
            return
        # A run shown as crashed (stopped with Ctrl-Z past the stale limit) that beats again is running.
        sets = ", ".join(["heartbeat_at = :now", "status = CASE WHEN status = 'crashed' THEN 'running' ELSE status END"]
                         + [f"{k} = :{k}" for k in counts])  # fmt: skip
        with self._io_lock, self.store.engine.begin() as conn:
            conn.execute(text(f"UPDATE runs SET {sets} WHERE id = :id"), {"now": utcnow(), "id": self.run_id, **counts})
        self._last_heartbeat = time.monotonic()

    def _loop(self) -> None:
        failing_since: float | None = None
        while not self._stop.is_set():
            self._wake.wait(self.interval_s)
            self._wake.clear()
            if self._stop.is_set():
                break
            try:
                self.flush()
                if time.monotonic() - self._last_heartbeat >= self.heartbeat_s:
                    self.heartbeat(**self.counts())
                failing_since = None
            except OperationalError as exc:
                # A busy or locked database (another writer, a reader opening it) is retried for a while.
                now = time.monotonic()
                failing_since = failing_since if failing_since is not None else now
                if now - failing_since > self.retry_for_s:
                    self._error = exc
                    return
            except BaseException as exc:  # noqa: BLE001 - kept and re-raised in close()
                self._error = exc
                return

    def counts(self) -> dict[str, int]:
        """Counters to store with each heartbeat; the run context overrides this."""
        return {}

    def close(self) -> None:
        """Stop the background thread and write what is left."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.flush_retrying()
        self.raise_failure()


def _refused_message(refused: Sequence[tuple[str, tuple, str]]) -> str:
    """One line on the rows the database refused (or that could not be encoded): the first, why, and how many more."""
    table, row, reason = refused[0]
    if table in ("episodes", "episode_rules"):
        what = f"{'episode' if table == 'episodes' else 'the rule firings of episode'} {row[3]} of agent {row[2]!r}"
        what += f" ({row[1]})"
    elif table == "events":
        what = f"event {row[4]!r} at episode {row[2]} ({row[1]})"
    else:
        what = f"metric {row[2]!r} at step {row[1]} (value {row[3]!r})"
    more = f" and {len(refused) - 1} more row{'s' if len(refused) > 2 else ''}" if len(refused) > 1 else ""
    return f"{what}{more} could not be stored: {reason}; every other row was stored"
