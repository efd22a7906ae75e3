"""The compiled kernel and the plain-Python reference give the same trajectories for the same seed."""

from __future__ import annotations

import numpy as np
import pytest

from rltool import runner
from rltool.plugins.algos.facl import kernels
from rltool.plugins.algos.facl.facl import FACLAgent, Hyper, play_episode
from rltool.plugins.algos.facl.fis import FIS
from rltool.plugins.algos.facl.games import fuzzy_game
from rltool.plugins.envs.ball_balance import BallBalance
from rltool.plugins.envs.hallway import Hallway
from rltool.plugins.envs.territory import Territory
from rltool.stats import RuleCounter, TDStats
from rltool.store import read

EPISODE_COLUMNS = ["agent", "episode", "return", "length", "td_n", "td_min", "td_max", "success", "terminated",
                   "learning"]  # fmt: skip
# The kernel sums the TD errors in step order, numpy pairwise: equal to rounding, not bit for bit.
TD_SUMS = ["td_mean", "td_std", "td_abs_mean"]
# It sums a rule's strengths over each stay in one grid cell before adding them to the episode's total.
RULE_KEYS = ["agent", "episode", "rule", "n_fired"]


class RuleCollector:
    """The two calls play_episode makes on a run context, kept per agent as the recorder would count them."""

    def __init__(self) -> None:
        self.counters: dict[str, RuleCounter] = {}

    def rules(self, ids: list[int], strengths: list[float], *, agent: str) -> None:
        self.counters.setdefault(agent, RuleCounter()).add_step(ids, strengths)

    def td(self, delta: float, *, agent: str) -> None:
        pass


@pytest.mark.parametrize("plugin_cls", [Hallway, BallBalance, Territory])
def test_kernel_equals_reference_step_for_step(plugin_cls: type) -> None:
    params = plugin_cls.Params()
    game = fuzzy_game(params)
    d = game.defaults
    fis = FIS(d.lows, d.highs, d.mf_counts)
    dyn = game.dynamics
    h = Hyper(d.alpha, d.beta, d.sigma, d.gamma, dyn.action_low, dyn.action_high)
    rng = np.random.default_rng(5)
    actor = rng.uniform(dyn.action_low, dyn.action_high, (2, fis.n_rules)) / 2
    critic = rng.uniform(-1, 1, (2, fis.n_rules))
    ref_actor, ref_critic, initial = actor.copy(), critic.copy(), actor.copy()
    env = plugin_cls().make(params)
    fis_arrays = np.vstack([fis.first_centres, fis.widths, fis.counts.astype(np.float64)])
    hyper = np.array([h.alpha, h.beta, h.sigma, h.gamma, h.action_low, h.action_high, 1.0])
    max_steps = int(round(params.duration / params.dt))
    for episode, learning in enumerate([[True, True], [False, True], [True, False]]):
        noise = rng.standard_normal((max_steps, 2))
        agents = [FACLAgent(fis, h, ref_actor[a], ref_critic[a]) for a in range(2)]
        collector = RuleCollector()
        ref = play_episode(env, agents, learning, noise, seed=episode, ctx=collector)
        phys = dyn.physics(game.nominal)
        state = dyn.start(np.random.default_rng(episode), phys)
        td = np.zeros((max_steps, 2))
        n_fired = np.zeros((2, fis.n_rules), dtype=np.int64)
        returns = np.zeros(2)
        stats, n_ids = np.zeros((2, 6)), np.zeros(2, dtype=np.int64)
        ids, counts = np.zeros((2, fis.n_rules), dtype=np.int64), np.zeros((2, fis.n_rules), dtype=np.int64)
        sums = np.zeros((2, fis.n_rules))
        length, _, ok0, ok1 = kernels.run_episode(
            game.game_id, state, phys, noise, np.array(learning), np.array(learning), actor, critic,
            fis_arrays,
            fis.strides, hyper, True, td, n_fired, np.zeros((2, fis.n_rules)), np.zeros((2, 2)), returns,
            True, stats, ids, counts, sums, n_ids,
        )  # fmt: skip
        assert length == ref.length
        assert [ok0, ok1] == ref.success
        assert list(returns) == ref.returns
        for a in range(2):
            np.testing.assert_array_equal(td[:length, a], ref.td[a])
            # the episode's summary, made inside the same call: TD statistics, fired rules, counters reset
            want = TDStats.of(ref.td[a])
            np.testing.assert_allclose(stats[a], [want.n, want.mean, want.std, want.min, want.max, want.abs_mean])
            k = n_ids[a]
            assert 0 < k and np.all(np.diff(ids[a, :k]) > 0)
            assert length <= counts[a, :k].sum() <= length * 2**fis.n_inputs
            assert not n_fired[a].any()
            # every rule's steps fired and strength sum, as the reference reports them step by step
            fired = collector.counters[env.possible_agents[a]].fired
            want_ids = sorted(int(r) for r in fired)
            assert ids[a, :k].tolist() == want_ids
            assert counts[a, :k].tolist() == [fired[str(r)][0] for r in want_ids]
            np.testing.assert_allclose(sums[a, :k], [fired[str(r)][1] for r in want_ids], rtol=1e-12)
        np.testing.assert_array_equal(actor, ref_actor)
        np.testing.assert_array_equal(critic, ref_critic)
    assert not np.array_equal(actor, initial)  # it did learn


def test_both_engines_store_the_same_run(store) -> None:  # noqa: ANN001
    rows = {}
    for engine in ("compiled", "python"):
        spec = runner.RunSpec(env="hallway", algo="facl", episodes=8, seed=3, overrides={"engine": engine})
        run_id = runner.execute(store, spec).run_id
        eps = read.episodes(store, run_id)
        rules = (
            read.rule_firings(store, run_id).sort_values(["agent", "episode", "rule"]).reset_index(drop=True)
        )
        rows[engine] = (eps[EPISODE_COLUMNS], rules[RULE_KEYS], eps[TD_SUMS].to_numpy(),
                        rules["strength_sum"].to_numpy())  # fmt: skip
    assert len(rows["compiled"][0]) == 16
    assert rows["compiled"][0].equals(rows["python"][0])
    np.testing.assert_allclose(rows["compiled"][2], rows["python"][2], rtol=1e-12, atol=1e-15)
    assert rows["compiled"][1].equals(rows["python"][1])
    np.testing.assert_allclose(rows["compiled"][3], rows["python"][3], rtol=1e-12, atol=1e-15)
    assert len(rows["compiled"][1]) > 16 and rows["compiled"][1]["n_fired"].min() >= 1


def test_a_nan_observation_is_an_error_in_both_engines_not_a_wild_rule_index() -> None:
    """floor(NaN) cast to an integer indexed outside the consequent arrays in the compiled engine (a segfault)."""
    from rltool.plugins.algos.facl import fis as fis_mod

    f = FIS([-3.0, -4.0], [3.0, 4.0], [15, 15])
    idx, phi = np.zeros(4, dtype=np.int64), np.zeros(4)
    with pytest.raises(ValueError, match="an observation is NaN"):
        kernels._fire(np.array([0.1, np.nan]), f.first_centres, f.widths, f.counts, f.strides, idx, phi)
    with pytest.raises(ValueError, match="an observation is NaN"):
        fis_mod.locate(float("nan"), -2.625, 0.375, 15)  # the first input's first centre and half-width
    kernels._fire(np.array([0.1, -0.1]), f.first_centres, f.widths, f.counts, f.strides, idx, phi)
    assert (idx + 1).tolist() == [112, 113, 127, 128]  # the ball game's test vector, unchanged
