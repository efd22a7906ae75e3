"""The store seen from the command line: in-memory URLs, databases moved or copied with their artifacts folder."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from rltool.store import db as store_db

TINY_PPO = ["--steps", "64", "--seed", "0", "-q", "--set", "n_steps=64", "--set", "batch_size=32",
            "--set", "n_epochs=1"]  # fmt: skip


@pytest.mark.parametrize("url", ["sqlite://", "sqlite:///:memory:"])
def test_a_run_into_an_in_memory_database_is_refused_and_makes_no_folder(cli, tmp_path, monkeypatch, url) -> None:
    monkeypatch.chdir(tmp_path)
    before = sorted(tmp_path.iterdir())
    res = cli("run", "CartPole-v1", "random", "--episodes", "3", "--db", url)
    assert res.exit_code == 2
    assert res.output.strip() == (
        f"error: '{url}' is an in-memory database, discarded when this command ends: nothing would be kept; "
        "use a file path or a server URL with --db"
    )
    assert sorted(tmp_path.iterdir()) == before  # no rltool-artifacts/memory-... folder


def test_eval_and_rm_of_a_database_copied_with_its_folder_use_the_copys_files(cli, tmp_path) -> None:
    """eval of the copy works with the original folder gone; rm in the copy leaves the original's checkpoint."""
    db = tmp_path / "a.db"
    assert cli("run", "CartPole-v1", "ppo", *TINY_PPO, "--db", str(db)).exit_code == 0
    original = tmp_path / "a-artifacts" / "run-1" / "final.zip"
    assert original.is_file()
    store_db.close_all()
    (tmp_path / "copy").mkdir()
    shutil.copy(db, tmp_path / "copy" / "a.db")
    shutil.copytree(tmp_path / "a-artifacts", tmp_path / "copy" / "a-artifacts")
    copy = str(tmp_path / "copy" / "a.db")

    shutil.move(tmp_path / "a-artifacts", tmp_path / "away")
    res = cli("eval", "1", "-e", "1", "--db", copy)
    assert res.exit_code == 0, res.output
    shutil.move(tmp_path / "away", tmp_path / "a-artifacts")

    res = cli("rm", "1", "--yes", "--db", copy)
    assert res.exit_code == 0, res.output
    assert not (tmp_path / "copy" / "a-artifacts" / "run-1").exists()
    assert original.is_file()
    res = cli("eval", "1", "-e", "1", "--db", str(db))
    assert res.exit_code == 0, res.output
    assert Path(original).is_file()


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("postgresql+psycopg://nobody@127.0.0.1:1/db",
         "error: cannot open database 'postgresql+psycopg://nobody@127.0.0.1:1/db': connection failed: "
         "connection to server at \"127.0.0.1\", port 1 failed: Connection refused Is the server running"),
        ("mysql://nobody@127.0.0.1:1/db",
         "error: cannot use database URL 'mysql://nobody@127.0.0.1:1/db': No module named 'MySQLdb'; "
         "install a MySQL driver, e.g. pip install mysqlclient"),
    ],
)  # fmt: skip
def test_a_server_database_that_cannot_be_used_is_one_line_with_what_to_do(cli, url, message) -> None:
    """psycopg's message puts its hint on a second, tab-indented line; a missing driver says what to install."""
    res = cli("runs", "--db", url)
    assert res.exit_code == 2
    assert res.output.count("\n") == 1 and "\t" not in res.output
    assert res.output.startswith(message)


def test_times_are_shown_as_utc_and_written_with_their_offset(cli) -> None:
    """The store keeps naive UTC: JSON says +00:00 (so a reader in another zone gets the right instant), tables UTC."""
    import json
    from datetime import UTC, datetime, timedelta

    assert cli("run", "CartPole-v1", "random", "--episodes", "1", "-q").exit_code == 0
    (listed,) = json.loads(cli("runs", "--json").output)
    shown = json.loads(cli("show", "1", "--json").output)
    (exported,) = json.loads(cli("export", "runs", "--format", "json").output)
    for record in (listed, shown, exported):
        created = datetime.fromisoformat(record["created_at"])
        assert record["created_at"].endswith("+00:00") and created.utcoffset() == timedelta(0)
        assert abs(datetime.now(UTC) - created) < timedelta(minutes=5)
    assert "created (UTC)" in cli("runs").output
    assert " UTC  host " in cli("show", "1").output
