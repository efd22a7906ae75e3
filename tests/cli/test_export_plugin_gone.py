"""``export TABLE RUN`` for a plugin table whose run's algo plugin is not installed (or is disabled) says that, with
the plugin package the run was made with, as ``eval`` does, instead of "unknown table"."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rltool.cli.main import app

PLUGIN = '''
import pandas as pd

from rltool.plugins.algos.baselines import RandomPlugin


class Tabled(RandomPlugin):
    description = "random actions, with a table"
    tables = {"qtable": "two fixed cells"}

    def table(self, name, run, artifacts, options):
        return pd.DataFrame({"cell": [0, 1], "value": [1.5, 2.5]})
'''
ENTRY_POINTS = "[rltool.algos]\ntabwalk = tabpkg:Tabled\ntabwalk-b = tabpkg:Tabled\n"
OWN = "runs, episodes, summary, compare, compare-seeds, compare-pairs, changes, rules, metrics, events"


@pytest.fixture
def site(tmp_path: Path, plugin_site) -> Path:  # noqa: ANN001
    root = plugin_site(tmp_path / "site", "tabpkg", "0.3", ENTRY_POINTS, {"tabpkg/__init__.py": PLUGIN})
    sys.path.insert(0, str(root))
    yield root
    if str(root) in sys.path:
        sys.path.remove(str(root))
    sys.modules.pop("tabpkg", None)
    importlib.invalidate_caches()


def _invoke(db: Path, *args: str, env: dict[str, str] | None = None):  # noqa: ANN202
    return CliRunner().invoke(app, [*args, "--db", str(db)], env={"COLUMNS": "400", **(env or {})})


def _line(res) -> str:  # noqa: ANN001
    return " ".join(res.output.split())


def test_export_of_a_table_whose_plugin_is_disabled_or_gone(site: Path, tmp_path: Path) -> None:
    db = tmp_path / "t.db"
    assert _invoke(db, "run", "CartPole-v1", "tabwalk", "--episodes", "2", "-q").exit_code == 0
    assert _invoke(db, "run", "CartPole-v1", "random", "--episodes", "2", "-q").exit_code == 0
    res = _invoke(db, "export", "qtable", "1")
    assert (res.exit_code, res.output) == (0, "run_id,cell,value\n1,0,1.5\n1,1,2.5\n")
    # disabled, while tabwalk-b still offers the table; then both disabled, so no installed plugin offers it
    for hidden in ("tabwalk", "tabwalk,tabwalk-b"):
        res = _invoke(db, "export", "qtable", "1", env={"RLTOOL_DISABLE_PLUGINS": hidden})
        assert (res.exit_code, _line(res)) == (2, f"error: run 1's algo plugin 'tabwalk' is installed but disabled by "
                                                  f"RLTOOL_DISABLE_PLUGINS={hidden} (take it out of that list to use "
                                                  "it)")  # fmt: skip
    sys.path.remove(str(site))  # the package uninstalled
    importlib.invalidate_caches()
    gone = (f"error: run 1's algo plugin 'tabwalk' is not installed here; it was made with tabpkg 0.3: install its "
            f"package to export its qtable table (rltool's own tables need no plugin: {OWN})")  # fmt: skip
    for args in (["1"], ["2", "1"]):
        res = _invoke(db, "export", "qtable", *args)
        assert (res.exit_code, _line(res)) == (2, gone)
    res = _invoke(db, "export", "episodes", "1")  # reading the run needs no plugin
    assert res.exit_code == 0 and len(res.output.splitlines()) == 3
    res = _invoke(db, "export", "qtable", "2")  # random is installed and has no such table
    assert (res.exit_code, _line(res)) == (2, f"error: unknown table 'qtable' (valid: {OWN}, consequents)")
    res = _invoke(db, "export", "chnages", "1")  # a typo of rltool's own table is still said as one
    assert (res.exit_code, _line(res)) == (2, f"error: unknown table 'chnages'; did you mean 'changes'? (valid: {OWN}, "
                                              "consequents)")  # fmt: skip
