"""A third-party plugin package on the path: a name it registers that rltool registers too, plugins that do not load
(where it happened), and a Params default of the wrong type."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from rltool import registry
from rltool.errors import PluginBroken

ENTRY_POINTS = """\
[rltool.algos]
random = pluginapi_pkg.algo:Other

[rltool.envs]
apideep = pluginapi_pkg.deep:P
apisyn = pluginapi_pkg.syn:X
apiwrong = pluginapi_pkg.wrong:WrongPlugin
apiattr = pluginapi_pkg.wrong:Missing
"""

FILES = {
    "__init__.py": "",
    "algo.py": "from rltool.api import AlgoPlugin\n\n\nclass Other(AlgoPlugin):\n    description = 'not random'\n",
    "helpers.py": "import numpy as np\nTABLE = np.zeros(3)\nSCALE = TABLE[5]\n",
    "deep.py": "from pluginapi_pkg.helpers import SCALE\n\n\nclass P:\n    pass\n",
    "syn.py": "def f(:\n    pass\n",
    "wrong.py": (
        "from dataclasses import dataclass\n\nfrom rltool.api import EnvPlugin, Params, param\n\n\n@dataclass\n"
        "class WrongParams(Params):\n    n: int = param(0.5, 'an int with a float default')\n\n\n"
        "class WrongPlugin(EnvPlugin):\n    Params = WrongParams\n"
    ),
}


def _dist(root: Path, name: str, entry_points: str, files: dict[str, str] | None = None) -> None:
    """An installed distribution as pip leaves it: a dist-info folder (and its package) under ``root``."""
    info = root / f"{name}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name.replace('_', '-')}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(entry_points)
    for fname, text in (files or {}).items():
        (root / name).mkdir(exist_ok=True)
        (root / name / fname).write_text(text)


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("site")
    _dist(root, "pluginapi_pkg", ENTRY_POINTS, FILES)
    return root


def _rltool(site: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site), "COLUMNS": "300"}
    return subprocess.run([sys.executable, "-m", "rltool", *args], capture_output=True, text=True, env=env,
                          timeout=120)  # fmt: skip


def _clash() -> str:
    return ("algo name 'random' is registered by 2 entry points: pluginapi-pkg 0.1 (pluginapi_pkg.algo:Other), "
            f"rltool {version('rltool')} (rltool.plugins.algos.baselines:RandomPlugin); rltool uses none of them: "
            "uninstall one of the packages, rename its entry point, or disable one registration "
            "(RLTOOL_DISABLE_PLUGINS=pluginapi-pkg:random)")  # fmt: skip


def test_a_name_two_packages_register_is_listed_for_both_and_used_by_neither(site: Path, tmp_path: Path) -> None:
    listed = _rltool(site, "plugins", "--kind", "algo")
    assert listed.returncode == 0, listed.stderr
    rows = [ln.split("│")[1:6] for ln in listed.stdout.splitlines() if "│ random " in ln]
    assert [[c.strip() for c in r] for r in rows] == [["random", "algo", "pluginapi-pkg", "0.1", "clash"],
                                                      ["random", "algo", "rltool", version("rltool"), "clash"]]
    assert listed.stderr == f"note: {_clash()}\n"
    assert [r["status"] for r in json.loads(_rltool(site, "plugins", "--kind", "algo", "--json").stdout)
            if r["name"] == "random"] == ["clash", "clash"]  # fmt: skip

    checked = _rltool(site, "plugins", "--check", "--kind", "algo")
    assert checked.returncode == 1
    assert checked.stderr == f"error: {_clash()}\n"
    assert "│ ppo " in checked.stdout and "ok" in [ln for ln in checked.stdout.splitlines() if "│ ppo " in ln][0]

    for args in (["run", "CartPole-v1", "random", "--episodes", "1", "--db", str(tmp_path / "r.db")],
                 ["plugins", "show", "random"]):  # fmt: skip
        used = _rltool(site, *args)
        assert (used.returncode, used.stderr) == (2, f"error: {_clash()}\n"), used.stderr


def test_the_same_target_registered_twice_is_no_clash(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A package on the path twice (or re-exporting the built-in) names one class: it is used, once."""
    _dist(tmp_path, "pluginapi_again", "[rltool.algos]\nrandom = rltool.plugins.algos.baselines:RandomPlugin\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    info = registry.discover("algo")["random"]
    assert info.clashes == [] and info.load().__name__ == "RandomPlugin"
    assert [i.name for i in registry.discover_all()].count("random") == 1


def test_plugins_show_of_a_broken_plugin_says_where_in_its_package(site: Path) -> None:
    shown = _rltool(site, "plugins", "show", "apideep")
    assert shown.returncode == 2
    assert shown.stderr.splitlines() == [
        "error: env plugin 'apideep' (pluginapi-pkg 0.1) is broken: IndexError: index 5 is out of bounds for axis 0 "
        "with size 3",
        f"  at {site / 'pluginapi_pkg' / 'helpers.py'}:3 in <module>: SCALE = TABLE[5]",
        "  (rltool plugins show apideep --traceback for the whole traceback)",
    ]  # fmt: skip
    full = _rltool(site, "plugins", "show", "apideep", "--traceback")
    assert full.returncode == 2
    assert full.stderr.splitlines()[1] == "Traceback (most recent call last):"
    assert f'File "{site / "pluginapi_pkg" / "deep.py"}", line 1, in <module>' in full.stderr
    assert full.stderr.rstrip().endswith("IndexError: index 5 is out of bounds for axis 0 with size 3")

    syn = _rltool(site, "plugins", "show", "apisyn")
    assert syn.returncode == 2 and f"  at {site / 'pluginapi_pkg' / 'syn.py'}:1: def f(:" in syn.stderr.splitlines()
    attr = _rltool(site, "plugins", "show", "apiattr")
    assert attr.returncode == 2
    assert attr.stderr.splitlines()[1] == ("  entry point: apiattr = pluginapi_pkg.wrong:Missing (in pluginapi-pkg's "
                                           "entry points, group rltool.envs)")  # fmt: skip


def test_a_params_default_of_the_wrong_type_makes_the_plugin_broken(site: Path, tmp_path: Path) -> None:
    message = ("env plugin 'apiwrong' (pluginapi-pkg 0.1) is broken: WrongParams.n: the default 0.5 is not of its "
               "annotated type int")  # fmt: skip
    shown = _rltool(site, "plugins", "show", "apiwrong")
    assert shown.returncode == 2
    assert shown.stderr.splitlines() == [
        f"error: {message}",
        f"  at {site / 'pluginapi_pkg' / 'wrong.py'}:8: n: int = param(0.5, 'an int with a float default')",
    ]
    checked = _rltool(site, "plugins", "--check", "--kind", "env", "--json")
    assert checked.returncode == 1
    row = next(r for r in json.loads(checked.stdout) if r["name"] == "apiwrong")
    assert (row["status"], row["description"]) == ("broken", "WrongParams.n: the default 0.5 is not of its annotated "
                                                             "type int")  # fmt: skip
    run = _rltool(site, "run", "apiwrong", "ppo", "--episodes", "1", "--db", str(tmp_path / "w.db"))
    assert (run.returncode, run.stderr) == (2, f"error: {message}\n")


def test_a_broken_params_class_is_kept_on_the_plugin_info(site: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(site))
    info = registry.get("env", "apiwrong")
    with pytest.raises(PluginBroken, match=r"WrongParams.n: the default 0.5 is not of its annotated type int$"):
        info.load()
    assert info.error_where == f"{site / 'pluginapi_pkg' / 'wrong.py'}:8: n: int = param(0.5, 'an int with a float " \
                               "default')"  # fmt: skip
