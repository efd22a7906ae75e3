"""Artifact paths: kept relative to the database's own folder, found again after a move, never deleted for a copy."""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

import pytest

from rltool.errors import StoreError
from rltool.store import db as store_db
from rltool.store import read
from rltool.store.db import Store, open_store
from rltool.store.runs import add_artifact, create_run, delete_run


def _run_with_checkpoint(store: Store) -> tuple[int, Path]:
    """A run row with one registered file, written where a run's context writes it."""
    run_id = create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                        versions={}, tags=[])  # fmt: skip
    path = store.artifacts_root / f"run-{run_id}" / "final.zip"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"weights")
    add_artifact(store, run_id, kind="checkpoint", path=str(path))
    return run_id, path


def _stored_paths(db: Path) -> list[str]:
    with sqlite3.connect(db) as conn:
        return [p for (p,) in conn.execute("SELECT path FROM artifacts")]


def _copy(src: Path, dest_dir: Path) -> Path:
    """The database file and its artifacts folder copied into ``dest_dir``."""
    dest_dir.mkdir()
    store_db.close_all()  # WAL checkpointed into the file
    shutil.copy(src, dest_dir / src.name)
    shutil.copytree(src.with_name(src.stem + "-artifacts"), dest_dir / (src.stem + "-artifacts"))
    return dest_dir / src.name


def test_a_path_in_the_databases_own_folder_is_kept_relative_and_read_absolute(tmp_path) -> None:
    store = open_store(str(tmp_path / "a.db"))
    run_id, path = _run_with_checkpoint(store)
    assert _stored_paths(tmp_path / "a.db") == [f"run-{run_id}/final.zip"]
    assert read.artifacts(store, run_id)["path"].tolist() == [str(path)]
    assert read.verified_file(read.artifacts(store, run_id).iloc[0]) == str(path)


def test_a_database_moved_with_its_folder_finds_its_files(tmp_path) -> None:
    store = open_store(str(tmp_path / "a.db"))
    run_id, _ = _run_with_checkpoint(store)
    moved = _copy(tmp_path / "a.db", tmp_path / "moved")
    shutil.rmtree(tmp_path / "a-artifacts")
    (found,) = read.artifacts(open_store(str(moved)), run_id)["path"]
    assert found == str(tmp_path / "moved" / "a-artifacts" / f"run-{run_id}" / "final.zip")
    assert Path(found).read_bytes() == b"weights"


def test_rm_in_a_copy_deletes_only_the_copys_files(tmp_path) -> None:
    store = open_store(str(tmp_path / "a.db"))
    run_id, original = _run_with_checkpoint(store)
    copy = _copy(tmp_path / "a.db", tmp_path / "copy")
    removed = delete_run(open_store(str(copy)), run_id)
    assert removed["files"] == 1
    assert original.read_bytes() == b"weights"
    assert not (tmp_path / "copy" / "a-artifacts" / f"run-{run_id}").exists()


def test_rows_with_absolute_paths_still_resolve_and_a_copy_never_deletes_the_originals_files(tmp_path) -> None:
    """Rows written before paths were relative hold the absolute path of the original folder."""
    store = open_store(str(tmp_path / "a.db"))
    run_id, original = _run_with_checkpoint(store)
    with store.engine.begin() as conn:
        conn.exec_driver_sql("UPDATE artifacts SET path = ?", (str(original),))
    assert read.artifacts(store, run_id)["path"].tolist() == [str(original)]
    copy = _copy(tmp_path / "a.db", tmp_path / "copy")
    own = tmp_path / "copy" / "a-artifacts" / f"run-{run_id}" / "final.zip"
    copied = open_store(str(copy))
    assert read.artifacts(copied, run_id)["path"].tolist() == [str(own)]  # its own copy of the file first
    own.unlink()
    assert read.artifacts(copied, run_id)["path"].tolist() == [str(original)]  # else the path as stored
    assert delete_run(copied, run_id)["files"] == 0
    assert original.read_bytes() == b"weights"


def test_a_shared_artifacts_directory_keeps_absolute_paths(tmp_path, monkeypatch) -> None:
    """Under $RLTOOL_ARTIFACTS the files do not move with the database, so their absolute path is the reference."""
    monkeypatch.setenv("RLTOOL_ARTIFACTS", str(tmp_path / "shared"))
    store = open_store(str(tmp_path / "a.db"))
    run_id, path = _run_with_checkpoint(store)
    assert path.is_relative_to(tmp_path / "shared")
    assert _stored_paths(tmp_path / "a.db") == [str(path)]
    assert read.artifacts(store, run_id)["path"].tolist() == [str(path)]


def test_rows_written_without_rltool_artifacts_are_found_in_the_own_folder_with_it_set(tmp_path, monkeypatch) -> None:
    """Relative rows name the database's own folder whatever $RLTOOL_ARTIFACTS says; absolute rows under a shared
    root keep working once it is unset; rm deletes the own folder's files with the variable set."""
    store = open_store(str(tmp_path / "a.db"))
    own_id, own = _run_with_checkpoint(store)
    store_db.close_all()
    monkeypatch.setenv("RLTOOL_ARTIFACTS", str(tmp_path / "shared"))
    store = open_store(str(tmp_path / "a.db"))
    assert read.artifacts(store, own_id)["path"].tolist() == [str(own)]
    shared_id, shared = _run_with_checkpoint(store)
    assert shared.is_relative_to(tmp_path / "shared")
    store_db.close_all()
    monkeypatch.delenv("RLTOOL_ARTIFACTS")
    store = open_store(str(tmp_path / "a.db"))
    assert read.artifacts(store, shared_id)["path"].tolist() == [str(shared)]
    store_db.close_all()
    monkeypatch.setenv("RLTOOL_ARTIFACTS", str(tmp_path / "shared"))
    removed = delete_run(open_store(str(tmp_path / "a.db")), own_id)
    assert (removed["files"], removed["left"]) == (1, [])
    assert not own.exists() and not own.parent.exists()


def test_a_database_opened_through_a_link_keeps_its_files_beside_the_linked_file(tmp_path) -> None:
    """The own folder is the real file's (eval through the link finds what was stored through the file); rows
    stored through a link before links were resolved, with their files beside the link, are still found."""
    store = open_store(str(tmp_path / "a.db"))
    run_id, path = _run_with_checkpoint(store)
    (tmp_path / "lk").mkdir()
    (tmp_path / "lk" / "link.db").symlink_to(tmp_path / "a.db")
    linked = open_store(str(tmp_path / "lk" / "link.db"))
    assert linked.artifacts_root == tmp_path / "a-artifacts"
    assert read.artifacts(linked, run_id)["path"].tolist() == [str(path)]
    new_id, new = _run_with_checkpoint(linked)
    assert new == tmp_path / "a-artifacts" / f"run-{new_id}" / "final.zip"
    assert _stored_paths(tmp_path / "a.db")[-1] == f"run-{new_id}/final.zip"
    old = tmp_path / "lk" / "link-artifacts" / f"run-{new_id}" / "final.zip"  # where it was written before
    old.parent.mkdir(parents=True)
    shutil.move(new, old)
    assert read.artifacts(linked, new_id)["path"].tolist() == [str(old)]
    assert delete_run(linked, new_id)["files"] == 1
    assert not old.parent.exists()


def test_rm_names_the_files_it_leaves_outside_the_stores_folders(tmp_path, monkeypatch) -> None:
    """Under $RLTOOL_ARTIFACTS a moved database gets a new subfolder: the old one's files are another copy's to
    keep, so rm leaves them (and says so, through ``left``)."""
    monkeypatch.setenv("RLTOOL_ARTIFACTS", str(tmp_path / "shared"))
    store = open_store(str(tmp_path / "s2.db"))
    run_id, path = _run_with_checkpoint(store)
    store_db.close_all()
    (tmp_path / "moved").mkdir()
    shutil.move(tmp_path / "s2.db", tmp_path / "moved" / "s2.db")
    removed = delete_run(open_store(str(tmp_path / "moved" / "s2.db")), run_id)
    assert (removed["files"], removed["left"]) == (0, [str(path)])
    assert path.read_bytes() == b"weights"


@pytest.mark.parametrize(
    "url", ["sqlite://", ":memory:", "sqlite:///:memory:", "sqlite:///file::memory:?cache=shared&uri=true",
            pytest.param("sqlite:///file:mem1?mode=memory&cache=shared&uri=true", marks=pytest.mark.filterwarnings(
                "ignore:Selection of the SingletonThreadPool"))],
)  # fmt: skip
def test_in_memory_databases_are_seen_as_such_and_make_no_file(tmp_path, monkeypatch, url) -> None:
    monkeypatch.chdir(tmp_path)
    store = open_store(url)
    assert store.is_memory and not store.owns_artifacts_folder and store.own_folders == []
    with pytest.raises(StoreError, match="is an in-memory database"):
        store.require_writable("x")
    assert list(tmp_path.iterdir()) == []
