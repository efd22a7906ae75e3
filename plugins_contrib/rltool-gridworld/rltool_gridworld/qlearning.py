"""Tabular Q-learning with ε-greedy exploration; reports every TD error to rltool."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rltool.api import EVAL_SEED_OFFSET, AlgoPlugin, Budget, Params, RunContext, Supports, episode_seed, param


@dataclass
class QLearningParams(Params):
    """Step size, discount and exploration of tabular Q-learning."""

    alpha: float = param(0.5, "step size", range=(0.0, 1.0))
    gamma: float = param(0.95, "discount factor", range=(0.0, 1.0))
    epsilon: float = param(0.1, "probability of a random action", range=(0.0, 1.0))


class QTable:
    """The policy of a Q-table, with the ``predict`` signature rltool's evaluation uses: greedy, or (stochastic) the
    ε-greedy policy it was trained with."""

    def __init__(self, q: np.ndarray, epsilon: float = 0.0, seed: int = 0) -> None:
        self.q, self.epsilon = q, epsilon
        self.rng = np.random.default_rng(seed)

    def predict(self, obs: int, deterministic: bool = True) -> tuple[int, None]:
        """The greedy action; with ``deterministic=False`` a random one with probability ε."""
        if not deterministic and self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.q.shape[1])), None
        return int(np.argmax(self.q[int(obs)])), None


class QLearning(AlgoPlugin):
    """Tabular Q-learning (discrete observations and actions)."""

    Params = QLearningParams
    description = "tabular Q-learning with epsilon-greedy exploration; TD error per step"
    supports = Supports(action_spaces=("Discrete",))
    reports_td = True
    default_budget = Budget(episodes=200)

    def train(self, ctx: RunContext, params: Params) -> QTable:
        """Learn until the budget is spent; δ = r + γ max Q(s') (1 − terminated) − Q(s, a)."""
        assert isinstance(params, QLearningParams)
        env = ctx.make_env()
        rng = np.random.default_rng(ctx.seed)
        q = np.zeros((env.observation_space.n, env.action_space.n))
        k = 0
        while not ctx.should_stop():
            s, _ = env.reset(seed=episode_seed(ctx.seed, k))
            done = False
            while not done:
                a = int(rng.integers(q.shape[1])) if rng.random() < params.epsilon else int(np.argmax(q[s]))
                s2, r, terminated, truncated, _ = env.step(a)
                delta = r + params.gamma * np.max(q[s2]) * (not terminated) - q[s, a]
                q[s, a] += params.alpha * delta
                ctx.td(float(delta))
                s, done = s2, terminated or truncated
            ctx.end_episode()
            k += 1
        return QTable(q, params.epsilon, seed=ctx.seed + 1)

    def evaluate(self, ctx: RunContext, params: Params, policy: Any, *, episodes: int, deterministic: bool) -> None:
        """Greedy episodes, or ε-greedy ones (``deterministic=False``); TD errors of the learnt table along the way."""
        assert isinstance(params, QLearningParams)
        env = ctx.make_env()
        q = policy.q
        for k in range(episodes):
            s, _ = env.reset(seed=ctx.seed + EVAL_SEED_OFFSET + k)
            done = False
            while not done:
                a, _ = policy.predict(s, deterministic=deterministic)
                s2, r, terminated, truncated, _ = env.step(a)
                ctx.td(float(r + params.gamma * np.max(q[s2]) * (not terminated) - q[s, a]))
                s, done = s2, terminated or truncated
            ctx.end_episode()
