"""Open the experiment store: engine from a URL or path, SQLite pragmas, schema migrations."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import Engine, create_engine, event, inspect, text
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError, DatabaseError, SQLAlchemyError

from rltool.errors import StoreError
from rltool.store.models import SCHEMA_REVISION

DEFAULT_DB = "rltool.db"
MIGRATIONS_DIR = Path(__file__).parent / "migrations"


def default_url() -> str:
    """The store used when no ``--db`` is given: ``$RLTOOL_DB`` or ``./rltool.db``."""
    return os.environ.get("RLTOOL_DB") or DEFAULT_DB


def normalise_url(url_or_path: str) -> str:
    """Accept any SQLAlchemy URL, an SQLite ``file:`` URI, or a plain file path meaning an SQLite file."""
    if url_or_path.startswith("file:"):
        return _from_file_uri(url_or_path)
    if "://" in url_or_path:
        return _sqlalchemy_file_uri(url_or_path)
    if url_or_path == ":memory:":  # SQLite's own name for an in-memory database, not a file called so
        return "sqlite:///:memory:"
    return f"sqlite:///{os.path.abspath(url_or_path)}"


#: What ``mode`` of an SQLite file URL means here (``sqlite:///FILE?mode=...``, ``file:FILE?mode=...``).
FILE_MODES = {"ro": "read-only", "rw": "an existing file only", "rwc": "created when missing, the default"}


def _from_file_uri(uri: str) -> str:
    """An SQLite ``file:`` URI as the URL rltool opens: ``file:PATH?mode=ro|rw|rwc`` is ``sqlite:///PATH`` with that
    mode (never a file named ``file:PATH``); ``file::memory:`` (or ``mode=memory``) stays an in-memory URI."""
    from urllib.parse import parse_qsl, unquote

    rest = uri.removeprefix("file:").partition("#")[0]
    path, _, query = rest.partition("?")
    params = dict(parse_qsl(query, keep_blank_values=True))
    if path.startswith("//"):  # file://HOST/PATH: only this host
        host, slash, tail = path[2:].partition("/")
        if host not in ("", "localhost"):
            raise StoreError(f"'{uri}' names host '{host}': a file: URI opens a file of this machine "
                             "(file:PATH or file:///ABSOLUTE/PATH)")  # fmt: skip
        path = slash + tail
    path = unquote(path)
    if path == ":memory:" or params.get("mode") == "memory":
        return f"sqlite:///{uri}{'&' if '?' in uri else '?'}uri=true"
    if not path:
        raise StoreError(f"'{uri}' names no file; give file:PATH (e.g. file:rltool.db?mode=ro)")
    valid = ", ".join(f"mode={m} ({what})" for m, what in FILE_MODES.items())
    unknown = sorted(set(params) - {"mode"})
    if unknown:
        raise StoreError(f"'{uri}': parameter {unknown[0]!r} is not understood here; valid: {valid}")
    mode = params.get("mode", "rwc")
    if mode not in FILE_MODES:
        raise StoreError(f"'{uri}': mode={mode!r} is not valid; valid: {valid}, or file::memory: for an in-memory "
                         "database")  # fmt: skip
    return f"sqlite:///{os.path.abspath(path)}" + ("" if mode == "rwc" else f"?mode={mode}")


def _sqlalchemy_file_uri(url: str) -> str:
    """SQLAlchemy's spelling of an SQLite file URI (``sqlite:///file:PATH?mode=ro&uri=true``) as rltool's
    ``sqlite:///PATH?mode=ro``, so that the store sees the file itself; every other URL is kept as given."""
    try:
        parsed = make_url(url)
    except ArgumentError:  # make_engine says what is wrong with it
        return url
    uri = str(parsed.query.get("uri", "")).lower() in ("true", "1")
    if parsed.get_backend_name() != "sqlite" or not uri or not (parsed.database or "").startswith("file:"):
        return url
    from urllib.parse import urlencode

    query = {k: v for k, v in parsed.query.items() if k != "uri"}
    file_uri = parsed.database + (f"?{urlencode(query, doseq=True)}" if query else "")
    converted = _from_file_uri(file_uri)
    return url if converted.endswith("uri=true") else converted  # an in-memory URI: as it was


def _is_memory_url(parsed: URL) -> bool:
    """True for an SQLite URL of an in-memory database: ``sqlite://``, ``sqlite:///:memory:``, or a ``file:`` URI
    (``uri=true``) named ``:memory:`` or with ``mode=memory``."""
    if parsed.get_backend_name() != "sqlite":
        return False
    db = parsed.database
    if db in (None, "", ":memory:"):
        return True
    if str(parsed.query.get("uri", "")).lower() in ("true", "1"):
        return db.removeprefix("file:").split("?")[0] == ":memory:" or parsed.query.get("mode") == "memory"
    return parsed.query.get("mode") == "memory"


def is_memory_url(url: str) -> bool:
    """True for a URL (as :func:`normalise_url` gives it) of an in-memory SQLite database; False for anything else,
    an unparsable URL included (opening it says what is wrong)."""
    try:
        return _is_memory_url(make_url(url))
    except ArgumentError:
        return False


@dataclass
class Store:
    """An open store: its engine and where its artifacts live."""

    engine: Engine
    url: str
    #: An SQLite file this process may not write (permissions, a read-only mount): it is read as it is.
    read_only: bool = False
    #: The schema revision its tables are at: this code's, or an older one a read-only store is read at.
    revision: str = SCHEMA_REVISION

    @property
    def rules_per_row(self) -> bool:
        """True for a store of the first schema (read as it is, read-only): one ``rule_firings`` row per rule that
        fired, not one ``episode_rules`` row per episode."""
        return self.revision == FIRST_REVISION

    @property
    def is_sqlite(self) -> bool:
        """True for the embedded SQLite backend."""
        return self.engine.dialect.name == "sqlite"

    @property
    def artifacts_root(self) -> Path:
        """Directory for checkpoints and snapshots: beside an SQLite file, else ``./rltool-artifacts``; under
        ``$RLTOOL_ARTIFACTS`` when set. A shared directory gets one subfolder per database, so that two
        databases' run N never write the same files."""
        if self.owns_artifacts_folder:
            return self.own_folders[0]
        return Path(os.environ.get("RLTOOL_ARTIFACTS") or "rltool-artifacts").absolute() / self.key

    @property
    def own_folders(self) -> list[Path]:
        """An SQLite file's own ``<stem>-artifacts`` folders, whatever ``$RLTOOL_ARTIFACTS`` says: first the one
        beside the file itself (links resolved), then, for a file opened through a link, the one beside the link
        (where runs stored through the link before links were resolved have their files). Empty for others."""
        if not self.is_sqlite or self.is_memory or not self.engine.url.database:
            return []
        given = Path(self.engine.url.database).absolute()
        return list(dict.fromkeys(p.with_name(p.stem + "-artifacts") for p in (given.resolve(), given)))

    @property
    def artifact_folders(self) -> list[Path]:
        """Every folder whose files are this store's: its own folders (an SQLite file) and its artifacts root."""
        return list(dict.fromkeys([*self.own_folders, self.artifacts_root.absolute()]))

    @property
    def is_memory(self) -> bool:
        """True for an in-memory SQLite database (``sqlite://``, ``:memory:``, a ``file::memory:`` URI): nothing
        written to it outlives the process."""
        return self.is_sqlite and _is_memory_url(self.engine.url)

    @property
    def owns_artifacts_folder(self) -> bool:
        """True when the artifacts root is the SQLite file's own ``<stem>-artifacts`` folder beside it (no
        ``$RLTOOL_ARTIFACTS``): the two are moved or copied together."""
        return self.is_sqlite and not self.is_memory and not os.environ.get("RLTOOL_ARTIFACTS")

    def artifact_ref(self, path: str | Path) -> str:
        """What the store keeps for an artifact file: in the database's own folder, its path relative to that
        folder (so the database and its folder can move together); else the absolute path."""
        full = Path(path).absolute()
        if self.owns_artifacts_folder:
            root = self.artifacts_root.absolute()
            for a, b in ((full, root), (full.resolve(), root.resolve())):
                if a.is_relative_to(b):
                    return a.relative_to(b).as_posix()
        return str(full)

    def artifact_file(self, stored: str, run_id: int) -> Path:
        """The file an artifact row names, by :meth:`artifact_ref`'s rule: a relative path is looked for in the
        database's own folder (also with ``$RLTOOL_ARTIFACTS`` set: rows written without it are relative). A file
        not found there (a row written before paths were relative, a moved folder) or one outside this store's
        folders is looked for at its ``run-N/...`` part under each of them, so that a database copied with its
        folder uses its own copy."""
        folders = self.artifact_folders
        p = Path(stored)
        if not p.is_absolute():
            for root in folders:
                if (root / p).is_file():
                    return root / p
        parts, mark = p.parts, f"run-{run_id}"
        if mark in parts:
            last = len(parts) - 1 - parts[::-1].index(mark)
            for root in folders:
                rebased = root.joinpath(*parts[last:])
                if rebased.is_file():
                    return rebased
        if p.is_absolute():
            return p
        return p.absolute() if p.is_file() else folders[0] / p  # older rows: relative to the working directory

    def owns_file(self, path: str | Path) -> bool:
        """True for a file inside one of this store's :attr:`artifact_folders`: the only files ``rm`` may delete."""
        return any(_inside(Path(path), root) for root in self.artifact_folders)

    @property
    def key(self) -> str:
        """A short name unique to this database: its file or database name and a hash of its URL."""
        import hashlib

        url = make_url(self.url)
        name = "memory" if self.is_memory else Path(url.database or "db").stem or "db"
        plain = url.render_as_string(hide_password=True)
        if self.is_sqlite and url.database:
            plain = str(Path(url.database).resolve())
        return f"{name}-{hashlib.sha256(plain.encode()).hexdigest()[:8]}"

    def require_writable(self, refused: str) -> None:
        """Raise :class:`StoreError` saying ``refused`` (what cannot be done) when the store is read-only, or in
        memory: a run recorded there would be gone when the command ends, though it reported success."""
        if self.is_memory:
            raise StoreError(
                f"'{self.url}' is an in-memory database, discarded when this command ends: nothing would "
                "be kept; use a file path or a server URL with --db"
            )
        if self.read_only:
            raise StoreError(f"database '{self.engine.url.database}' is read-only here: {refused}")

    def dispose(self) -> None:
        """Close all pooled connections."""
        self.engine.dispose()


def _inside(path: Path, root: Path) -> bool:
    """True when ``path`` (links resolved) lies under ``root``."""
    try:
        return Path(path).resolve().is_relative_to(Path(root).resolve())
    except OSError:
        return False


#: How long one SQLite statement waits for a lock another connection holds before it fails as "locked" (writes of
#: run rows retry for longer: :data:`rltool.store.runs.LOCK_WAIT_S`).
BUSY_TIMEOUT_MS = 10_000


def _sqlite_pragmas(dbapi_conn, _record) -> None:  # noqa: ANN001 - SQLAlchemy event signature
    cur = dbapi_conn.cursor()
    cur.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")  # first: switching to WAL may wait for a lock too
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute("PRAGMA synchronous=NORMAL")
    cur.close()


def _read_only_pragmas(dbapi_conn, _record) -> None:  # noqa: ANN001 - SQLAlchemy event signature
    cur = dbapi_conn.cursor()
    cur.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
    cur.execute("PRAGMA query_only=ON")
    cur.close()


def _connect_read_only(path: str):  # noqa: ANN202 - a DB-API connection
    """Open an SQLite file read-only. A WAL database whose -shm file cannot be made (read-only directory) is
    opened immutable: no other process can be writing a file nobody may write."""
    import sqlite3

    uri = Path(path).resolve().as_uri()
    try:
        conn = sqlite3.connect(f"{uri}?mode=ro", uri=True, timeout=BUSY_TIMEOUT_MS / 1000, check_same_thread=False)
        conn.execute("SELECT count(*) FROM sqlite_master").fetchone()
        return conn
    except sqlite3.OperationalError:
        return sqlite3.connect(f"{uri}?immutable=1", uri=True, check_same_thread=False)


def sqlite_read_only(url: str) -> bool:
    """True for an existing SQLite file asked for read-only (``sqlite:///FILE?mode=ro``) or that this process may
    not write (the file or its directory)."""
    try:
        parsed = make_url(url)
    except ArgumentError:
        return False
    db = parsed.database if parsed.get_backend_name() == "sqlite" else None
    if not db or _is_memory_url(parsed) or not Path(db).is_file():
        return False
    asked = parsed.query.get("mode") == "ro"
    return asked or not (os.access(db, os.W_OK) and os.access(Path(db).parent, os.W_OK))


def make_engine(url: str, *, read_only: bool = False) -> Engine:
    """Create an engine; for SQLite apply WAL, busy timeout and foreign keys on every connection (``read_only``:
    open the file without writing anything to it or beside it)."""
    try:
        parsed = make_url(url)
    except ArgumentError as exc:
        raise StoreError(f"not a database URL or path: '{url}' ({exc})") from None
    if parsed.get_backend_name() == "sqlite":
        db = parsed.database
        if read_only and db:
            plain = parsed.set(query={}).render_as_string(hide_password=False)  # mode=ro is ours, not the driver's
            engine = create_engine(plain, creator=lambda: _connect_read_only(db))
            event.listen(engine, "connect", _read_only_pragmas)
            return engine
        if db and not _is_memory_url(parsed):
            if parsed.query.get("mode") in FILE_MODES and "uri" not in parsed.query:  # ours, not the driver's
                url = parsed.difference_update_query(["mode"]).render_as_string(hide_password=False)
            parent = Path(db).parent
            if not parent.exists():
                raise StoreError(f"cannot open database '{db}': directory '{parent}' does not exist")
            if not parent.is_dir():
                raise StoreError(f"cannot open database '{db}': '{parent}' is not a directory")
            if not os.access(parent, os.W_OK) or (Path(db).exists() and not os.access(db, os.W_OK)):
                raise StoreError(f"cannot write database '{db}': permission denied")
        engine = create_engine(url, connect_args={"timeout": BUSY_TIMEOUT_MS / 1000})
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    try:
        return create_engine(url, pool_pre_ping=True)
    except ImportError as exc:
        hint = _DRIVER_HINTS.get(exc.name or "", f"install the Python package that provides '{exc.name}'")
        raise StoreError(f"cannot use database URL '{parsed.render_as_string()}': {exc}; {hint}") from None
    except (ArgumentError, SQLAlchemyError) as exc:
        raise StoreError(f"cannot use database URL '{parsed.render_as_string()}': {one_line(exc)}") from None


#: What to install for a database driver SQLAlchemy could not import (the module it named).
_DRIVER_HINTS = {
    "MySQLdb": "install a MySQL driver, e.g. pip install mysqlclient",
    "pymysql": "install it: pip install pymysql",
    "psycopg": "install it: pip install 'rltool[postgres]'",
    "psycopg2": "install it (pip install psycopg2-binary) or use postgresql+psycopg:// (pip install rltool[postgres])",
}


def one_line(message: object) -> str:
    """A driver's message on one line: PostgreSQL's put hints on further lines, indented with a tab."""
    return " ".join(str(message).split())


def _alembic_config(engine: Engine):  # noqa: ANN202 - alembic type imported lazily
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.attributes["engine"] = engine
    return cfg


def known_revisions() -> set[str]:
    """Every schema revision this version of rltool knows."""
    from alembic.script import ScriptDirectory

    script = ScriptDirectory(str(MIGRATIONS_DIR))
    return {rev.revision for rev in script.walk_revisions()}


def head_revision() -> str:
    """The newest schema revision of this code."""
    from alembic.script import ScriptDirectory

    return ScriptDirectory(str(MIGRATIONS_DIR)).get_current_head() or ""


def current_revision(engine: Engine) -> str | None:
    """The DB's schema revision, or None for a blank database."""
    with engine.connect() as conn:
        if not inspect(conn).has_table("alembic_version"):
            return None
        row = conn.execute(text("SELECT version_num FROM alembic_version")).first()
        return row[0] if row else None


def migrate(engine: Engine) -> None:
    """Bring the schema to this code's head; refuse a DB made by a newer rltool."""
    rev = current_revision(engine)
    if rev == SCHEMA_REVISION:  # the common case: no alembic import at all
        return
    head = head_revision()
    if rev == head:
        return
    if rev is not None and rev not in known_revisions():
        raise StoreError(
            f"database schema revision '{rev}' is newer than this rltool understands (head '{head}'); "
            "upgrade rltool to use this database"
        )
    from alembic import command

    if engine.dialect.name == "sqlite" and not _is_memory_url(engine.url):  # a second engine on memory: another DB
        atomic = _atomic_sqlite_engine(engine)
        try:
            command.upgrade(_alembic_config(atomic), "head")
        finally:
            atomic.dispose()
    else:  # PostgreSQL's DDL is transactional already; an in-memory database outlives no interruption
        command.upgrade(_alembic_config(engine), "head")
    if rev is not None and engine.dialect.name == "sqlite":
        # a migration that moved data (0002 packs rule firings) leaves the old pages free: give them back
        with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
            conn.exec_driver_sql("VACUUM")
            conn.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)")


def _atomic_sqlite_engine(engine: Engine) -> Engine:
    """An engine on ``engine``'s SQLite file whose transactions are SQLite's own, ``BEGIN IMMEDIATE`` ... ``COMMIT``:
    pysqlite commits each ``CREATE TABLE`` by itself, so a first migration cut short (Ctrl-C, a crash) left tables
    without a revision, a file no command could open; in one transaction it is all or nothing. The write lock taken
    at the start also makes a second process creating the same file wait, then find the schema made."""
    from sqlalchemy.pool import NullPool

    atomic = create_engine(engine.url, connect_args={"timeout": BUSY_TIMEOUT_MS / 1000}, poolclass=NullPool)
    event.listen(atomic, "connect", _sqlite_pragmas)

    def driver_autocommit(dbapi_conn, _record) -> None:  # noqa: ANN001 - SQLAlchemy event signature
        dbapi_conn.isolation_level = None  # the driver opens no transaction of its own; BEGIN below opens ours

    def begin(conn) -> None:  # noqa: ANN001
        conn.exec_driver_sql("BEGIN IMMEDIATE")

    event.listen(atomic, "connect", driver_autocommit)
    event.listen(atomic, "begin", begin)
    return atomic


def _foreign_tables(engine: Engine) -> list[str]:
    """The tables of a database that is not rltool's (another application's file); empty for a blank database,
    one of rltool's (of any revision), or one whose first migration another process is running right now."""
    from rltool.store.models import Base

    with engine.connect() as conn:
        insp = inspect(conn)
        tables = set(insp.get_table_names())
        others = sorted(tables - {"alembic_version"})
        if not others:  # blank (alembic makes its own table before any other)
            return []
        if "alembic_version" not in tables:
            return others
        row = conn.execute(text("SELECT version_num FROM alembic_version")).first()
        if row is not None:  # a revision: rltool's if it has rltool's main table
            return [] if "runs" in tables else others
        # no revision yet: a first migration under way in another process makes only rltool's tables, and a
        # runs table with rltool's columns (those of the first schema: later ones may not be there yet)
        ours = {t.name for t in Base.metadata.sorted_tables} | {"rule_firings"}  # + the first schema's table
        if not set(others) <= ours:
            return others
        if "runs" in tables and not _RUNS_COLUMNS <= {c["name"] for c in insp.get_columns("runs")}:
            return others
    return []


#: Columns of rltool's runs table since its first schema: a table called runs without them is someone else's.
_RUNS_COLUMNS = {"env", "algo", "seed", "status", "config", "env_params", "algo_params", "heartbeat_at"}


def _check_is_rltool(engine: Engine, url: str) -> None:
    """Refuse another application's database before anything is written to it: an SQLite file is looked at
    through a read-only connection (the engine's own connections switch the file to WAL mode)."""
    db = engine.url.database if engine.dialect.name == "sqlite" else None
    if db and not _is_memory_url(engine.url):
        if not Path(db).is_file() or Path(db).stat().st_size == 0:
            return
        beside = [Path(f"{Path(db).resolve()}{end}") for end in ("-wal", "-shm")]
        had_wal = any(p.exists() for p in beside)
        probe = make_engine(url, read_only=True)
        try:
            tables = _foreign_tables(probe)
        finally:
            probe.dispose()
        if tables and not had_wal and any(p.exists() for p in beside):
            _drop_wal_files(Path(db).resolve())
    else:
        tables = _server_clashes(engine)
        if tables:
            raise StoreError(
                f"'{_file_or_url(url)}' holds tables of another application that rltool's would clash with "
                f"({', '.join(tables)}); use another database or schema with --db"
            )
    if tables:
        shown = ", ".join(tables[:8]) + (f" and {len(tables) - 8} more" if len(tables) > 8 else "")
        raise StoreError(
            f"'{_file_or_url(url)}' is not an rltool database (it has tables: {shown}); "
            "use a new file or an rltool database with --db"
        )


def _server_clashes(engine: Engine) -> list[str]:
    """A server database is often shared by several applications: rltool's tables may stand beside others'.
    What it refuses is a clash: another application's table of one of rltool's names, or its alembic_version
    (rltool's migrations would read that application's revision as their own)."""
    foreign = _foreign_tables(engine)
    if not foreign:
        return []
    from rltool.store.models import Base

    with engine.connect() as conn:
        present = set(inspect(conn).get_table_names())
    ours = {t.name for t in Base.metadata.sorted_tables} | {"alembic_version"}
    return sorted(present & ours)


def _drop_wal_files(db: Path) -> None:
    """Remove the -wal and -shm files a read-only look at a WAL-mode file made beside it, through SQLite: the last
    connection to close removes them, and only if no other connection has the file open (a read-only one cannot).
    The connection only reads: the file itself is not changed."""
    import sqlite3

    if Path(f"{db}-journal").exists():  # a hot journal would be rolled back by a writable connection
        return
    try:
        conn = sqlite3.connect(f"{db.as_uri()}?mode=rw", uri=True, timeout=0)
        try:
            conn.execute("SELECT count(*) FROM sqlite_master").fetchone()
        finally:
            conn.close()
    except sqlite3.Error:  # not writable here, or in use: the files stay
        pass


def _file_or_url(url: str) -> str:
    """An SQLite database named by its file, any other by its URL without the password."""
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite" and parsed.database and not _is_memory_url(parsed):
        return parsed.database
    return _display(url)


#: The first schema revision: its tables are this code's but for the rule firings (one row per rule), which the read
#: API reads as they are, so a read-only store of it is read without a migration.
FIRST_REVISION = "0001_initial"
#: Older revisions a read-only store is read at as it is (every read command works on them).
READ_COMPATIBLE = (FIRST_REVISION,)


def _check_readable_schema(engine: Engine, url: str) -> str:
    """A read-only database is read as it is (no migration can run): its revision must be this code's or one it
    reads as it is (:data:`READ_COMPATIBLE`). Returns that revision."""
    rev = current_revision(engine)
    if rev in (SCHEMA_REVISION, head_revision(), *READ_COMPATIBLE):
        return str(rev)
    where = f"database '{_display(url)}' is read-only and"
    if rev is None:
        raise StoreError(f"{where} holds no rltool tables yet (a blank file): there are no runs to read in it")
    if rev not in known_revisions():
        raise StoreError(f"{where} was written by a newer rltool (schema revision '{rev}'; this rltool knows up to "
                         f"'{SCHEMA_REVISION}'): upgrade rltool to read it")  # fmt: skip
    raise StoreError(f"{where} its schema is at revision '{rev}', older than this rltool's '{SCHEMA_REVISION}' and "
                     "not readable as it is: copy it to a writable place (rltool upgrades it on first use "
                     "there)")  # fmt: skip


def _migrate_racing(engine: Engine, attempts: int = 6) -> None:
    """:func:`migrate`, tolerating another process creating the same new database at the same moment (a seed
    sweep started into a fresh file): its tables then exist when ours are made, and a retry finds them."""
    for attempt in range(attempts):
        try:
            migrate(engine)
            return
        except DatabaseError as exc:
            if "already exists" not in str(exc.orig):
                raise
            half = _half_made(engine)
            if half or attempt == attempts - 1:
                raise StoreError(half or f"cannot open database '{_display(str(engine.url))}': "
                                 f"{one_line(exc.orig)}") from None  # fmt: skip
            time.sleep(0.2 * (attempt + 1))


def _half_made(engine: Engine) -> str | None:
    """The message for a file holding rltool's tables, no schema revision and no run: a first migration an older
    rltool committed table by table was cut short there (no command could open it); None otherwise."""
    try:
        with engine.connect() as conn:
            if conn.execute(text("SELECT count(*) FROM alembic_version")).scalar() or conn.execute(
                text("SELECT count(*) FROM runs")
            ).scalar():
                return None
    except DatabaseError:
        return None
    return (f"cannot open database '{_display(str(engine.url))}': it holds rltool's tables but no schema revision "
            "and no run, what a first migration cut short leaves: delete the file and run again")  # fmt: skip


_OPEN: dict[str, Store] = {}


def open_store(url_or_path: str | None = None, *, migrate_schema: bool = True, create: bool = True) -> Store:
    """Open (and migrate) the store at ``url_or_path`` (default :func:`default_url`). A missing SQLite file is
    created only with ``create`` (commands that record runs) and never for ``mode=ro``/``mode=rw``."""
    url = normalise_url(url_or_path or default_url())
    _check_dialect(url)
    _check_file_exists(url, create=create)
    if url in _OPEN:
        return _OPEN[url]
    read_only = sqlite_read_only(url)
    engine = make_engine(url, read_only=read_only)
    revision = SCHEMA_REVISION
    try:
        _check_is_rltool(engine, url)
        if read_only:
            revision = _check_readable_schema(engine, url)
        elif migrate_schema:
            _migrate_racing(engine)
        else:
            with engine.connect():
                pass
    except DatabaseError as exc:  # OperationalError (cannot open) or a file that is not an SQLite database
        engine.dispose()
        raise StoreError(f"cannot open database '{_display(url)}': {one_line(exc.orig)}") from None
    except StoreError:
        engine.dispose()
        raise
    store = Store(engine=engine, url=url, read_only=read_only, revision=revision)
    _OPEN[url] = store
    return store


def _check_dialect(url: str) -> None:
    """Refuse a URL whose dialect or driver name SQLAlchemy does not know (``sqlite+nodriver://``) before anything
    else is said of it (a missing file, say); a known driver that is not installed is named by :func:`make_engine`."""
    try:
        parsed = make_url(url)
    except ArgumentError:  # make_engine says what is wrong with it
        return
    try:
        parsed.get_dialect()
    except (ArgumentError, ImportError) as exc:
        raise StoreError(f"cannot use database URL '{_display(url)}': {one_line(exc)}") from None
    mode = parsed.query.get("mode")
    if parsed.get_backend_name() == "sqlite" and "uri" not in parsed.query and mode is not None \
            and mode not in FILE_MODES:  # the driver would ignore it with a warning, opening the file read-write
        valid = ", ".join(f"mode={m} ({what})" for m, what in FILE_MODES.items())
        raise StoreError(f"'{_display(url)}': mode={mode!r} is not valid; valid: {valid}")


def _check_file_exists(url: str, *, create: bool) -> None:
    """Refuse to open a missing SQLite file that is not to be created: a read of a mistyped path would otherwise
    leave an empty database there and report no runs."""
    try:
        parsed = make_url(url)
    except ArgumentError:  # make_engine says what is wrong with it
        return
    db = parsed.database if parsed.get_backend_name() == "sqlite" else None
    if not db or _is_memory_url(parsed) or "uri" in parsed.query:
        return
    # a path under the working directory is shown relative to it, as typed (from / every path is under it)
    shown = os.path.relpath(db) if Path(db).is_relative_to(Path.cwd()) and Path.cwd() != Path("/") else db
    if os.path.exists(db):
        if not create and os.path.isfile(db) and os.path.getsize(db) == 0:  # a read would write rltool's tables there
            raise StoreError(f"'{shown}' is an empty file, not an rltool database (nothing recorded there yet: "
                             "'rltool run' creates one; --db / RLTOOL_DB choose another)")  # fmt: skip
        return
    mode = parsed.query.get("mode")
    if mode in ("ro", "rw"):
        raise StoreError(f"no database at '{shown}'; mode={mode} opens an existing file only")
    if not create:
        raise StoreError(f"no database at '{shown}' (nothing recorded there yet: 'rltool run' creates it; --db / "
                         "RLTOOL_DB choose another)")  # fmt: skip


def close_store(store: Store) -> None:
    """Dispose one opened store and forget it (a later open makes a new engine)."""
    store.dispose()
    if _OPEN.get(store.url) is store:
        del _OPEN[store.url]


def close_all() -> None:
    """Dispose every store opened in this process (tests, end of CLI)."""
    for store in _OPEN.values():
        store.dispose()
    _OPEN.clear()


def _display(url: str) -> str:
    try:
        return make_url(url).render_as_string(hide_password=True)
    except ArgumentError:
        return url
