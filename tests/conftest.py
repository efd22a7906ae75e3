"""Shared fixtures: every test gets its own database file under tmp_path."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from rltool.store import db as store_db


@pytest.fixture(autouse=True)
def _isolated_db(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RLTOOL_DB", str(tmp_path / "rltool.db"))
    monkeypatch.delenv("RLTOOL_DISABLE_PLUGINS", raising=False)
    monkeypatch.delenv("RLTOOL_ARTIFACTS", raising=False)
    yield
    store_db.close_all()


@pytest.fixture
def db_path(tmp_path: Path) -> Path:
    """The test's database file."""
    return tmp_path / "rltool.db"


@pytest.fixture
def store(db_path: Path):
    """An open, migrated store on the test's database file."""
    return store_db.open_store(str(db_path))


@pytest.fixture
def cli():
    """Invoke the rltool CLI in-process: ``cli("run", "CartPole-v1", "ppo", ...)`` → result."""
    from rltool.cli.main import app

    runner = CliRunner()

    def invoke(*args: str):
        return runner.invoke(app, list(args), catch_exceptions=False)

    return invoke


@pytest.fixture
def plugin_site():
    """``plugin_site(root, dist, version, entry_points, modules)`` writes an installed plugin distribution
    (:func:`write_plugin_site`) and returns ``root``, for a test to put on ``sys.path`` or ``PYTHONPATH``."""
    return write_plugin_site


def write_plugin_site(root: Path, dist: str, version: str, entry_points: str, modules: dict[str, str]) -> Path:
    """An installed distribution as importlib.metadata finds one on sys.path: ``<dist>-<version>.dist-info``
    (METADATA, entry_points.txt) and the package's files (``modules``: relative path → source) under ``root``."""
    info = root / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True, exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(entry_points)
    for rel, source in modules.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(source)
    return root
