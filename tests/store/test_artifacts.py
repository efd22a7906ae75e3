"""Artifact paths: kept relative to the database's own folder, found again after a move, never deleted for a copy."""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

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
