"""Every fuzzy experiment config parses and validates (plugins, parameters, schedules) without running."""

from __future__ import annotations

from pathlib import Path

import pytest

from rltool import runner
from rltool.cli.run import config_to_overrides, load_config

CONFIGS = sorted((Path(__file__).resolve().parents[3] / "experiments" / "fuzzy").glob("*.toml"))


def test_there_is_a_config_per_stage_and_game() -> None:
    names = {p.stem for p in CONFIGS}
    stages = ("pretrain", "switch", "test-adaptive", "test-never", "test-threshold", "test-always")
    demo = {"demo-pretrain", "demo-switch", "demo"}
    assert {f"{g}-{s}" for g in ("hallway", "ball", "territory") for s in stages} | demo == names


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
def test_config_resolves(path: Path) -> None:
    cfg = load_config(str(path))
    spec = runner.RunSpec(env=cfg["env"], algo=cfg["algo"], overrides=config_to_overrides(cfg),
                          episodes=cfg["episodes"], seed=cfg["seed"])  # fmt: skip
    res = runner.resolve(spec)
    assert res.budget.episodes == cfg["episodes"]
    schedule = res.env_params.parsed_schedule()  # type: ignore[attr-defined]
    if "test" in path.stem or path.stem == "demo":
        assert schedule.scripted and not schedule.every
    elif "switch" in path.stem:
        assert schedule.every in (500, 1000)
    else:
        assert not schedule.scripted and not schedule.every  # pre-training: the nominal dynamics


def test_hallway_adaptation_learns_with_the_small_noise_pretraining_does_not() -> None:
    sigma = {p.stem: load_config(str(p)).get("params", {}).get("algo", {}).get("sigma") for p in CONFIGS}
    assert {s: sigma[f"hallway-{s}"] for s in ("switch", "test-adaptive", "test-threshold")} == {
        "switch": 0.1, "test-adaptive": 0.1, "test-threshold": 0.1,
    }
    assert sigma["hallway-pretrain"] is None  # the game's default, 1.0
    beta = {p.stem: load_config(str(p)).get("params", {}).get("algo", {}).get("beta") for p in CONFIGS}
    assert {s: beta[f"hallway-{s}"] for s in ("switch", "test-adaptive", "test-threshold", "test-always")} == {
        "switch": 0.1, "test-adaptive": 0.1, "test-threshold": 0.1, "test-always": 0.1,
    }
    assert beta["hallway-pretrain"] is None  # the game's default, 0.3
