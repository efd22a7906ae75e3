"""One FACL update by hand on a 2-input FIS, and the learning-off semantics."""

from __future__ import annotations

import numpy as np
import pytest

from rltool.plugins.algos.facl.facl import FACLAgent, Hyper
from rltool.plugins.algos.facl.fis import FIS

# 3 MFs over [0, 4] per input: half-width 1, centres 1, 2, 3.
HYPER = Hyper(alpha=0.1, beta=0.2, sigma=0.5, gamma=0.9, action_low=-3.0, action_high=3.0)
S, S_NEXT = [1.5, 2.25], [3.0, 0.0]


def agent() -> FACLAgent:
    fis = FIS([0.0, 0.0], [4.0, 4.0], [3, 3])
    ag = FACLAgent(fis, HYPER)
    ag.actor[[1, 2, 4, 5]] = [1.0, -1.0, 0.5, 2.0]
    ag.critic[[1, 2, 4, 5]] = [2.0, 0.0, -2.0, 4.0]
    ag.critic[6] = 3.0  # the only rule firing at S_NEXT (x0 at the last centre, x1 clamped to the first)
    return ag


def test_one_update_by_hand() -> None:
    ag = agent()
    d = ag.decide(S, z=0.8, explore=True)
    # φ: rules 2, 3, 5, 6 (1-based) with 0.5·0.75, 0.5·0.25, 0.5·0.75, 0.5·0.25
    assert list(d.idx + 1) == [2, 3, 5, 6]
    assert list(d.phi) == pytest.approx([0.375, 0.125, 0.375, 0.125])
    assert d.greedy == pytest.approx(0.6875)  # 0.375 − 0.125 + 0.1875 + 0.25
    assert d.action == pytest.approx(1.0875)  # u + σ z = 0.6875 + 0.4
    assert d.value == pytest.approx(0.5)  # 0.75 + 0 − 0.75 + 0.5
    delta = ag.td_error(d, reward=1.0, next_value=ag.value(S_NEXT), terminated=False)
    assert delta == pytest.approx(3.2)  # 1 + 0.9·3 − 0.5
    ag.update(d, delta)
    # ζ += 0.1·3.2·φ ; ω += 0.2·3.2·φ·0.4
    assert ag.critic[[1, 2, 4, 5]] == pytest.approx([2.12, 0.04, -1.88, 4.04])
    assert ag.actor[[1, 2, 4, 5]] == pytest.approx([1.096, -0.968, 0.596, 2.032])
    assert ag.critic[6] == 3.0 and ag.actor[0] == 0.0


def test_termination_zeroes_the_next_value_but_truncation_does_not() -> None:
    ag = agent()
    d = ag.decide(S, z=0.0, explore=False)
    assert ag.td_error(d, 1.0, next_value=3.0, terminated=True) == pytest.approx(0.5)
    assert ag.td_error(d, 1.0, next_value=3.0, terminated=False) == pytest.approx(3.2)


def test_learning_off_plays_greedy_and_changes_nothing() -> None:
    ag = agent()
    before = (ag.actor.copy(), ag.critic.copy())
    d = ag.decide(S, z=0.8, explore=False)
    assert d.action == d.greedy == pytest.approx(0.6875)
    assert ag.td_error(d, 1.0, ag.value(S_NEXT), False) == pytest.approx(3.2)
    np.testing.assert_array_equal(ag.actor, before[0])
    np.testing.assert_array_equal(ag.critic, before[1])


def test_played_action_and_actor_consequents_are_clipped_to_the_bounds() -> None:
    ag = agent()
    ag.actor[[1, 2, 4, 5]] = 2.9
    d = ag.decide(S, z=10.0, explore=True)
    assert d.action == 3.0
    ag.update(d, 100.0)
    assert ag.actor.max() == 3.0


def test_plugins_pass_the_contract_checks() -> None:
    from rltool.api import check_algo
    from rltool.plugins.algos.facl.plugin import FACL, FACLAdaptive, FACLThreshold

    for plugin in (FACL(), FACLAdaptive(), FACLThreshold()):
        check_algo(plugin)
        assert plugin.reports_td and plugin.supports.multi_agent and not plugin.supports.single_agent
    assert FACLAdaptive.Params().learning == "switch" and FACLThreshold.Params().learning == "threshold"


def test_consequents_round_trip_and_rule_table(tmp_path) -> None:  # noqa: ANN001
    from rltool.plugins.algos.facl.policy import FACLPolicy, load_consequents

    actor = np.arange(10.0).reshape(2, 5)
    policy = FACLPolicy(("a", "b"), actor, -actor, np.ones((1, 4)), np.zeros((1, 4)))
    policy.save(str(tmp_path / "p.npz"))
    back = load_consequents(str(tmp_path / "p.npz"))
    assert back.agents == ("a", "b")
    np.testing.assert_array_equal(back.critic, -actor)
    assert back.switch_actor is not None and back.switch_actor.shape == (1, 4)
    assert back.rule_table(1, [1, 5]) == [(1, 5.0, -5.0), (5, 9.0, -9.0)]
