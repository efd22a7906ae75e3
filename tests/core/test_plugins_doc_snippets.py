"""The Python snippets of docs/PLUGINS.md, pasted together into one module, are a working plugin package: the
gridworld env, its Q-learning and the example detector pass rltool's checks and run."""

from __future__ import annotations

import importlib
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rltool import api
from rltool.analysis.changepoints import make_detector
from rltool.cli.main import app
from rltool.errors import UsageError

DOC = Path(__file__).resolve().parents[2] / "docs" / "PLUGINS.md"
ENTRY_POINTS = ("[rltool.envs]\ndocgrid = docsnippets:GridWorldPlugin\n[rltool.algos]\ndocq = docsnippets:QLearning\n"
                "[rltool.detectors]\ndoc-split = docsnippets:MeanSplit\n")  # fmt: skip


def snippets() -> list[str]:
    """The ```python blocks of PLUGINS.md, in order."""
    return re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)


@pytest.fixture
def module(tmp_path: Path, plugin_site):  # noqa: ANN001, ANN201
    root = plugin_site(tmp_path / "site", "docsnippets", "0.1", ENTRY_POINTS,
                       {"docsnippets.py": "\n\n".join(snippets())})  # fmt: skip
    sys.path.insert(0, str(root))
    importlib.invalidate_caches()
    yield importlib.import_module("docsnippets")
    sys.path.remove(str(root))
    sys.modules.pop("docsnippets", None)


def test_the_snippets_are_the_gridworld_plugin_and_a_detector(module) -> None:  # noqa: ANN001
    assert len(snippets()) == 4  # Params; env; algorithm; detector
    assert module.GridWorldParams.field_names() == ["size", "max_steps", "slip"]  # as the package declares them
    api.check_params(module.GridWorldParams)
    api.check_env(module.GridWorldPlugin())
    api.check_params(module.QLearningParams)
    api.check_algo(module.QLearning())
    env = module.GridWorldPlugin().make(module.GridWorldParams(size=3, max_steps=7))
    assert (env.size, env.max_steps, env.observation_space.n) == (3, 7, 9)
    det = make_detector("doc-split", penalty=5.0, options={"min_size": "3"})
    assert det.fit([0.0] * 12 + [4.0] * 8).predict() == [12]  # 0-based: the first index of the new segment
    # in noise units: a TD std of about 0.01 that doubles is found at the penalty a return's step is found at
    rng = np.random.default_rng(0)
    small = np.r_[rng.normal(0.01, 0.001, 60), rng.normal(0.02, 0.001, 40)]
    for scale in (1.0, 1e4):
        assert make_detector("doc-split", penalty=50.0, options={"min_size": "20"}).fit(small * scale).predict() == [60]
    with pytest.raises(UsageError) as refused:
        make_detector("doc-split", n_changes=1)
    assert str(refused.value).startswith("detector 'doc-split' takes no number of changes")


def test_the_pasted_plugin_runs(module, tmp_path: Path) -> None:  # noqa: ANN001
    db = tmp_path / "doc.db"
    res = CliRunner().invoke(app, ["run", "docgrid", "docq", "--episodes", "30", "--set", "size=4",
                                   "--set", "max_steps=20", "--seed", "0", "-q", "--db", str(db)])  # fmt: skip
    assert res.exit_code == 0, res.output
    from rltool.store import read
    from rltool.store.db import open_store

    eps = read.episodes(open_store(str(db)), 1, mode="train")
    assert len(eps) == 30 and (eps["td_n"] == eps["length"]).all() and eps["length"].max() <= 20
    shown = CliRunner().invoke(app, ["analyze", "1", "--detector", "doc-split", "--series", "length",
                                     "--detector-opt", "min_size=5", "--db", str(db)])  # fmt: skip
    assert shown.exit_code == 0, shown.output
    assert "changes in length by doc-split (offline; penalty 10" in shown.output


def test_the_snippets_match_the_contrib_package(module, monkeypatch: pytest.MonkeyPatch) -> None:  # noqa: ANN001
    monkeypatch.syspath_prepend(str(DOC.parents[1] / "plugins_contrib" / "rltool-gridworld"))
    contrib = importlib.import_module("rltool_gridworld.env")
    qlearning = importlib.import_module("rltool_gridworld.qlearning")
    assert module.GridWorldParams().to_dict() == contrib.GridWorldParams().to_dict()
    assert module.QLearningParams().to_dict() == qlearning.QLearningParams().to_dict()
    params = {"size": 4, "max_steps": 30, "slip": 0.3}
    ours, theirs = (m.GridWorldPlugin().make(m.GridWorldParams(**params)) for m in (module, contrib))
    actions = [k * 7 % 4 for k in range(40)]
    rollouts = []
    for env in (ours, theirs):
        steps = [env.reset(seed=3)]
        for a in actions:
            obs, r, term, trunc, info = env.step(a)
            steps.append((obs, r, term, trunc, info))
            if term or trunc:
                break
        rollouts.append(steps)
    assert rollouts[0] == rollouts[1] and len(rollouts[0]) > 10
