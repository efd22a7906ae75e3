"""The same store code on a real PostgreSQL server (started for this test module on a private socket)."""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

from rltool.runner import RunSpec, execute
from rltool.store import read
from rltool.store.db import close_all, open_store

PG_BIN = Path("/usr/lib/postgresql/15/bin")


def _as_postgres(*cmd: str) -> subprocess.CompletedProcess:
    prefix = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
    return subprocess.run([*prefix, *cmd], capture_output=True, text=True, check=True)


@pytest.fixture(scope="module")
def pg_url():
    initdb = shutil.which("initdb") or str(PG_BIN / "initdb")
    pg_ctl = shutil.which("pg_ctl") or str(PG_BIN / "pg_ctl")
    if not Path(initdb).exists():
        pytest.fail("PostgreSQL server binaries are required for this test (Debian package postgresql)")
    base = Path(tempfile.mkdtemp(prefix="rltool-pg-"))
    os.chmod(base, 0o777)
    data, sock = base / "data", base / "sock"
    sock.mkdir()
    os.chmod(sock, 0o777)
    _as_postgres(initdb, "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8")
    port = str(20000 + os.getpid() % 20000)
    _as_postgres(
        pg_ctl,
        "-D",
        str(data),
        "-l",
        str(base / "server.log"),
        "-o",
        f"-k {sock} -p {port} -c listen_addresses=''",
        "-w",
        "start",
    )
    try:
        yield f"postgresql+psycopg://postgres@/postgres?host={sock}&port={port}"
    finally:
        close_all()
        _as_postgres(pg_ctl, "-D", str(data), "-m", "fast", "-w", "stop")
        shutil.rmtree(base, ignore_errors=True)


def test_runs_store_and_read_back_on_postgresql(pg_url: str, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("RLTOOL_ARTIFACTS", str(tmp_path / "artifacts"))
    store = open_store(pg_url)
    assert store.engine.dialect.name == "postgresql"
    spec = RunSpec(env="CartPole-v1", algo="ppo", steps=128, seed=1, name="pg",
                   overrides={"n_steps": "64", "batch_size": "32", "n_epochs": "1"})  # fmt: skip
    result = execute(store, spec)
    eps = read.episodes(store, read.resolve_run(store, "pg"))
    assert result.status == "completed" and len(eps) == result.episodes > 0
    assert eps["td_std"].notna().all() and (eps["td_n"] == eps["length"]).all()
    row = read.run(store, result.run_id)
    assert row["algo_params"]["n_steps"] == 64 and row["status"] == "completed"
    assert read.artifacts(store, result.run_id)["kind"].tolist() == ["checkpoint"]
    # rule firings (JSON arrays), switch outputs in `extra` and change events go through the same code
    facl = RunSpec(env="hallway", algo="facl-adaptive", episodes=6, seed=2, name="pg-facl",
                   env_base={"schedule": {"4": {"m": 0.5}}})  # fmt: skip
    result = execute(store, facl)
    assert result.status == "completed"
    rules = read.rule_firings(store, result.run_id)
    assert set(rules["episode"]) == set(range(1, 7)) and (rules["n_fired"] > 0).all()
    assert read.events(store, result.run_id, kind="change")["episode"].tolist() == [4]
    extra = read.episodes(store, result.run_id)["extra"]
    assert extra.map(lambda e: isinstance(e, dict) and "switch_output" in e).sum() == 10


def test_a_shared_server_database_takes_rltool_beside_other_tables_but_not_over_them(pg_url: str, tmp_path,
                                                                                      monkeypatch) -> None:
    """Unlike an SQLite file, a server database is often shared: another application's tables may stay beside
    rltool's, but a table of one of rltool's names (or another alembic_version) is refused before any write."""
    from sqlalchemy import create_engine, inspect, text

    from rltool.errors import StoreError

    monkeypatch.setenv("RLTOOL_ARTIFACTS", str(tmp_path / "artifacts"))
    admin = create_engine(pg_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text("CREATE DATABASE shared"))
        conn.execute(text("CREATE DATABASE clash"))
    admin.dispose()
    for name, table in (("shared", "users"), ("clash", "runs")):
        engine = create_engine(pg_url.replace("/postgres?", f"/{name}?"))
        with engine.begin() as conn:
            conn.execute(text(f"CREATE TABLE {table} (id integer primary key, who text)"))
        engine.dispose()
    store = open_store(pg_url.replace("/postgres?", "/shared?"))
    assert {"users", "runs", "episodes", "alembic_version"} <= set(inspect(store.engine).get_table_names())
    with pytest.raises(StoreError, match=r"holds tables of another application that rltool's would clash with "
                                         r"\(runs\); use another database or schema"):  # fmt: skip
        open_store(pg_url.replace("/postgres?", "/clash?"))
    engine = create_engine(pg_url.replace("/postgres?", "/clash?"))
    assert inspect(engine).get_table_names() == ["runs"]  # nothing written
    engine.dispose()
