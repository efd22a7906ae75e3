"""A third-party plugin package, installed with pip, is listed and runnable like a built-in."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "plugins_contrib" / "rltool-gridworld"


def _rltool(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    code = "from rltool.cli.main import main; main()"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env)


@pytest.fixture(scope="module")
def installed() -> None:
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "-e", str(PKG)],
        check=True,
    )


def test_installed_plugin_is_listed_from_metadata(installed: None) -> None:
    res = _rltool("plugins", "--json")
    rows = {r["name"]: r for r in json.loads(res.stdout)}
    assert rows["gridworld"]["kind"] == "env" and rows["gridworld"]["package"] == "rltool-gridworld"
    assert rows["q-learning"]["kind"] == "algo" and rows["q-learning"]["version"] == "0.1.0"


def test_installed_plugin_runs_and_stores_td_statistics(installed: None, tmp_path: Path) -> None:
    db = tmp_path / "g.db"
    res = _rltool("run", "gridworld", "q-learning", "--episodes", "60", "--seed", "0", "--json", "--db", str(db),
                  "--set", "size=4", "--set", "epsilon=0.5", "--eval-episodes", "5", "--eval-mode", "both")  # fmt: skip
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["n_episodes"] == 60
    # a learnt greedy policy takes the shortest path: 6 moves on a 4x4 grid, return 5*(-1) + 10
    assert summary["eval_deterministic"]["mean_return"] == 5.0
    # the stochastic mode plays the ε-greedy policy: random moves (and wall hits) cost steps
    assert summary["eval_stochastic"]["mean_return"] < 5.0
    from rltool.store import read
    from rltool.store.db import open_store

    store = open_store(str(db))
    eps = read.episodes(store, summary["id"], mode="train")
    assert (eps["td_n"] == eps["length"]).all() and eps["td_std"].notna().all()
    rules = read.rule_firings(store, summary["id"])
    assert set(rules["rule"]) == {"wall_hit"} and (rules["n_fired"] > 0).all()


def test_a_plugin_that_raises_on_import_is_listed_broken_and_others_still_run(tmp_path: Path) -> None:
    pkg = tmp_path / "brokenpkg"
    (pkg / "rltool_broken").mkdir(parents=True)
    (pkg / "rltool_broken" / "__init__.py").write_text("raise RuntimeError('this plugin is broken on purpose')\n")
    dist = tmp_path / "site" / "rltool_broken-0.0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: rltool-broken\nVersion: 0.0.1\n")
    (dist / "entry_points.txt").write_text("[rltool.algos]\nbroken = rltool_broken:Algo\n")
    env = {**__import__("os").environ, "PYTHONPATH": f"{tmp_path / 'site'}:{pkg}"}
    res = _rltool("plugins", "--check", "--json", env=env)
    rows = {r["name"]: r for r in json.loads(res.stdout)}
    assert rows["broken"]["status"] == "broken" and "broken on purpose" in rows["broken"]["description"]
    assert rows["ppo"]["status"] == "ok"
    res = _rltool("run", "CartPole-v1", "random", "--episodes", "2", "-q", "--db", str(tmp_path / "b.db"), env=env)
    assert res.returncode == 0, res.stderr
    res = _rltool("run", "CartPole-v1", "broken", "--episodes", "2", "-q", "--db", str(tmp_path / "b.db"), env=env)
    assert res.returncode == 2 and "algo plugin 'broken' (rltool-broken 0.0.1) is broken" in res.stderr
