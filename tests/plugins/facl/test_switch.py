"""The learning switch: its reward (Eq. 18), TD statistics, one update by hand, the threshold baseline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rltool.plugins.algos.facl.switch import LearningSwitch, SwitchConfig, ThresholdSwitch, td_stats
from rltool.plugins.algos.facl.trainer import Adaptive

CONFIG = SwitchConfig(mfs=2, mean_range=(-1.0, 1.0), std_range=(0.0, 2.0), a=1.0, d=1.0, gamma=0.5,
                      alpha=0.2, beta=0.1, sigma=0.1)  # fmt: skip


def test_td_stats_use_ddof_1() -> None:
    assert td_stats(np.array([1.0, 2.0, 3.0, 4.0])) == pytest.approx((2.5, math.sqrt(5 / 3)))
    assert td_stats(np.array([2.0])) == (2.0, 0.0)


def test_reward_eq18() -> None:
    sw = LearningSwitch(SwitchConfig(**{**CONFIG.__dict__, "a": 0.1, "d": 0.1}))
    assert sw.reward((0.1, 0.2)) == pytest.approx(math.exp(-1) + math.exp(-4))


def test_one_switch_update_by_hand() -> None:
    sw = LearningSwitch(CONFIG)
    s = (float(sw.fis.first_centres[0]), float(sw.fis.first_centres[1]))  # fires rule 1 only
    s_next = (float(sw.fis.last_centres[0]), float(sw.fis.last_centres[1]))  # fires rule 4 only
    assert math.isnan(sw.observe(s, train=True))  # nothing decided yet
    out = sw.decide(s, z=1.0, train=True)
    assert out == pytest.approx(0.1)  # greedy 0 + σ·z
    r = sw.observe(s_next, train=True)
    assert r == pytest.approx(math.exp(-(1 / 9)) + math.exp(-(16 / 9)))
    # Δ = R + γ·0 − 0; ζ1 += 0.2 Δ; ω1 += 0.1 Δ · 0.1
    assert sw.critic == pytest.approx([0.2 * r, 0, 0, 0])
    assert sw.actor == pytest.approx([0.01 * r, 0, 0, 0])
    assert sw.decide(s, z=5.0, train=False) == pytest.approx(0.01 * r)  # frozen: no noise


def test_adaptive_starts_off_and_follows_the_switch_output() -> None:
    sw = LearningSwitch(CONFIG)
    sw.actor[:] = 0.5  # every state says "learn"
    ctrl = Adaptive([sw], shared=True, train=False, seed=0)
    assert ctrl.plan() == ([False, False], [None, None])
    rewards = ctrl.feedback([np.array([0.0, 0.1]), np.array([5.0, 9.0])])
    assert ctrl.plan() == ([True, True], [0.5, 0.5])
    assert rewards == [None, None]


def test_threshold_margin() -> None:
    th = ThresholdSwitch(mean_threshold=0.1, std_threshold=1.0)
    assert th.decide((0.05, 0.5)) == pytest.approx(-0.5)
    assert th.decide((-0.3, 0.5)) == pytest.approx(2.0)
    assert th.decide((0.0, 1.5)) == pytest.approx(0.5)


def test_learning_cost_is_charged_only_to_a_decision_that_turned_learning_on() -> None:
    sw = LearningSwitch(SwitchConfig(**{**CONFIG.__dict__, "cost": 0.5}))
    s = (float(sw.fis.first_centres[0]), float(sw.fis.first_centres[1]))  # fires rule 1 only
    sw.observe(s, train=True)
    assert sw.decide(s, z=1.0, train=True) == pytest.approx(0.1)  # on
    # stats (0, 0): Eq. 18 gives 2; less the cost 0.5. Δ = 1.5 − 0; ζ1 = 0.2·1.5; ω1 = 0.1·1.5·0.1
    assert sw.observe((0.0, 0.0), train=True) == pytest.approx(1.5)
    assert sw.critic[0] == pytest.approx(0.3) and sw.actor[0] == pytest.approx(0.015)
    sw.decide(s, z=-1.0, train=True)  # greedy 0.015 − 0.1 < 0: off, no cost
    assert sw.observe((0.0, 0.0), train=True) == pytest.approx(2.0)


def test_switch_cost_is_one_for_all_or_one_per_agent() -> None:
    from types import SimpleNamespace

    from rltool.errors import ParamError
    from rltool.plugins.algos.facl.games import fuzzy_game
    from rltool.plugins.algos.facl.plugin import FACLAdaptive, FACLAdaptiveParams
    from rltool.plugins.algos.facl.policy import FACLPolicy
    from rltool.plugins.envs.territory import TerritoryParams

    game = fuzzy_game(TerritoryParams())
    policy = FACLPolicy(game.dynamics.agents, np.zeros((2, 3125)), np.zeros((2, 3125)))

    def costs(value: float | list[float] | None) -> list[float]:
        params = FACLAdaptiveParams(switch_cost=value)
        params.check()
        ctrl = FACLAdaptive().controller(SimpleNamespace(seed=1), params, game, policy)  # type: ignore[arg-type]
        return [sw.config.cost for sw in ctrl.switches]

    assert costs(None) == [0.55, 0.8]  # territory's default: invader, defender
    assert costs(0.3) == costs([0.3]) == [0.3, 0.3]
    assert costs([0.1, 0.2]) == [0.1, 0.2]
    for bad in ([0.1, 0.2, 0.3], [-0.1]):
        with pytest.raises(ParamError, match="switch_cost"):
            FACLAdaptiveParams(switch_cost=bad).check()
