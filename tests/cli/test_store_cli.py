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


@pytest.mark.parametrize(
    ("given", "shown"),
    [(":memory:", "sqlite:///:memory:"), *[(u, u) for u in ("sqlite:///file::memory:?cache=shared&uri=true",
                                                           "sqlite:///file::memory:?uri=true")]],
)  # fmt: skip
def test_memory_given_as_a_path_or_a_file_uri_is_in_memory_too(cli, tmp_path, monkeypatch, given, shown) -> None:
    """Not a file called ':memory:' (or 'file::memory:') in the working directory, with its artifacts folder."""
    monkeypatch.chdir(tmp_path)
    res = cli("run", "CartPole-v1", "random", "--episodes", "3", "--db", given)
    assert res.exit_code == 2
    assert res.output.startswith(f"error: '{shown}' is an in-memory database, discarded when this command ends")
    for args in (["tag", "1", "--add", "x"], ["rm", "1", "-y"]):  # commands on stored runs: there are none
        res = cli(*args, "--db", given)
        assert res.exit_code == 2
        assert res.output.startswith(f"error: '{shown}' is an in-memory database: it holds no runs")
    assert list(tmp_path.iterdir()) == []


def test_a_database_written_without_rltool_artifacts_is_read_with_it_set_and_through_a_link(
    cli, tmp_path, monkeypatch
) -> None:
    """Its rows are relative to its own a-artifacts/, found whatever $RLTOOL_ARTIFACTS says, and beside the
    linked file, not the link."""
    db = tmp_path / "a.db"
    assert cli("run", "CartPole-v1", "ppo", *TINY_PPO, "--db", str(db)).exit_code == 0
    (tmp_path / "lk").mkdir()
    (tmp_path / "lk" / "link.db").symlink_to(db)
    res = cli("eval", "1", "-e", "1", "--db", str(tmp_path / "lk" / "link.db"))
    assert res.exit_code == 0, res.output
    store_db.close_all()
    monkeypatch.setenv("RLTOOL_ARTIFACTS", str(tmp_path / "shared"))
    res = cli("eval", "1", "-e", "1", "--db", f"sqlite:///{db}")
    assert res.exit_code == 0, res.output
    assert not (tmp_path / "lk" / "link-artifacts").exists()


def test_rm_says_which_files_it_left_outside_the_stores_folder(cli, tmp_path, monkeypatch) -> None:
    """$RLTOOL_ARTIFACTS and a moved database: the files of the old subfolder stay (another copy may use them)."""
    monkeypatch.setenv("RLTOOL_ARTIFACTS", str(tmp_path / "shared"))
    assert cli("run", "CartPole-v1", "ppo", *TINY_PPO, "--db", str(tmp_path / "s2.db")).exit_code == 0
    (left,) = (tmp_path / "shared").glob("s2-*/run-1/final.zip")
    store_db.close_all()
    (tmp_path / "moved").mkdir()
    shutil.move(tmp_path / "s2.db", tmp_path / "moved" / "s2.db")
    res = cli("rm", "1", "--yes", "--db", str(tmp_path / "moved" / "s2.db"))
    assert res.exit_code == 0, res.output
    assert res.output.splitlines()[1] == (f"left 1 file outside this store's artifacts folder (another copy of the "
                                          f"database may use them): {left}")  # fmt: skip
    assert left.is_file()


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
