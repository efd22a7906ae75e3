"""A plugin that raises: the run is stored as failed with its traceback, its episodes kept, exit 1."""

from __future__ import annotations

from importlib.metadata import EntryPoint

import pytest

from rltool import registry
from rltool.store import read
from rltool.store.db import open_store

PLUGIN = '''
from rltool.api import AlgoPlugin, Budget, Supports


class Raising(AlgoPlugin):
    """Plays three episodes, then fails."""

    supports = Supports(action_spaces=("Discrete",))
    default_budget = Budget(episodes=10)

    def train(self, ctx, params):
        env = ctx.make_env()
        for k in range(3):
            env.reset(seed=k)
            done = False
            while not done:
                _, _, term, trunc, _ = env.step(0)
                done = term or trunc
        raise ValueError("the critic diverged")
'''


def test_a_raising_plugin_is_stored_as_failed(cli, db_path, tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "raising_plugin.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    real = registry.entry_points
    extra = EntryPoint("raising", "raising_plugin:Raising", "rltool.algos")
    monkeypatch.setattr(
        registry, "entry_points", lambda group: list(real(group=group)) + ([extra] if group == extra.group else [])
    )
    res = cli("run", "CartPole-v1", "raising", "--seed", "0", "-q")
    assert res.exit_code == 1
    assert "failed: ValueError: the critic diverged" in res.output and "Traceback" not in res.output
    store = open_store(str(db_path))
    row = read.run(store, read.resolve_run(store, "latest"))
    assert row["status"] == "failed" and row["n_episodes"] == 3
    assert "Traceback" in row["error"] and 'raise ValueError("the critic diverged")' in row["error"]
    assert len(read.episodes(store, int(row["id"]))) == 3
