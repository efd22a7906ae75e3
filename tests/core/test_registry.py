"""Plugin discovery: metadata only, broken plugins kept apart, disabling, did-you-mean."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import EntryPoint

import pytest

from rltool import registry
from rltool.errors import PluginBroken, PluginNotFound


def test_builtins_are_registered_through_entry_points() -> None:
    algos = registry.discover("algo")
    assert {"ppo", "a2c", "dqn", "sac", "td3", "ddpg"} <= set(algos)
    assert algos["ppo"].package == "rltool" and algos["ppo"].value == "rltool.plugins.algos.sb3:PPOPlugin"


def test_listing_plugins_imports_no_plugin_module() -> None:
    code = (
        "import sys; from rltool import registry; registry.discover_all();"
        "bad=[m for m in sys.modules if m.startswith('rltool.plugins.') or m in ('torch','stable_baselines3')];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


def test_cli_help_and_plugins_import_no_plugin_module() -> None:
    code = (
        "import sys; from rltool.cli.main import app; from typer.testing import CliRunner;"
        "r=CliRunner().invoke(app, ['plugins']); assert r.exit_code == 0, r.output;"
        "r=CliRunner().invoke(app, ['--help']); assert r.exit_code == 0;"
        "bad=[m for m in sys.modules if m.startswith('rltool.plugins.') or m.split('.')[0] in "
        "('torch','stable_baselines3','gymnasium','pandas','sqlalchemy')];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def _fake(monkeypatch: pytest.MonkeyPatch, eps: list[EntryPoint]) -> None:
    real = registry.entry_points

    def fake(group: str):  # noqa: ANN202
        return [e for e in eps if e.group == group] + list(real(group=group))

    monkeypatch.setattr(registry, "entry_points", fake)


def test_a_broken_plugin_is_kept_with_its_error(monkeypatch: pytest.MonkeyPatch) -> None:
    _fake(monkeypatch, [EntryPoint("boom", "rltool_no_such_module:Algo", "rltool.algos")])
    info = registry.discover("algo")["boom"]
    with pytest.raises(PluginBroken, match="algo plugin 'boom'.*ModuleNotFoundError.*rltool_no_such_module"):
        info.load()
    assert "ModuleNotFoundError" in (info.error or "")
    assert registry.get("algo", "ppo").load().__name__ == "PPOPlugin"


def test_disabled_plugins_are_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RLTOOL_DISABLE_PLUGINS", "dqn, a2c")
    names = set(registry.discover("algo"))
    assert "dqn" not in names and "a2c" not in names and "ppo" in names


def test_unknown_names_suggest_the_closest() -> None:
    with pytest.raises(PluginNotFound, match="unknown env 'CartPoel-v1'; did you mean 'CartPole-v1'"):
        registry.get("env", "CartPoel-v1")
    with pytest.raises(PluginNotFound, match="unknown algo 'ppp'; did you mean 'ppo'"):
        registry.get("algo", "ppp")


def test_any_gymnasium_id_is_an_env() -> None:
    plugin = registry.get("env", "Pendulum-v1").instance()
    env = plugin.make(plugin.Params(), seed=0)
    assert env.spec.id == "Pendulum-v1"


def test_plugins_show_lists_a_detectors_keyword_parameters(cli) -> None:  # noqa: ANN001
    import json

    shown = json.loads(cli("plugins", "show", "pelt", "--json").output)
    params = {p["name"]: (p["default"], p["doc"]) for p in shown["params"]}
    assert params["penalty"] == (None, "set with --penalty") and params["n_changes"][1] == "set with --n-changes"
    assert params["min_size"][0] == 5 and params["max_points"][0] == 2000
    assert "parameters: none" in cli("plugins", "show", "random").output
