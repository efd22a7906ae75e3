"""Baseline algorithms: a uniform random policy (the reference row of every results table)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rltool.api import EVAL_SEED_OFFSET, AlgoPlugin, Budget, Params, RunContext, Supports, episode_seed
from rltool.context import is_parallel_env


@dataclass
class RandomParams(Params):
    """The random policy has no parameters."""


class RandomPolicy:
    """Samples each agent's action uniformly from its action space."""

    def __init__(self, env: Any, seed: int) -> None:
        self.env = env
        self.parallel = is_parallel_env(env)
        if self.parallel:
            for i, agent in enumerate(env.possible_agents):
                env.action_space(agent).seed(seed + i)
        else:
            env.action_space.seed(seed)

    def act(self) -> Any:
        """One action (a dict of actions for a multi-agent env)."""
        if self.parallel:
            return {a: self.env.action_space(a).sample() for a in self.env.agents}
        return self.env.action_space.sample()


class RandomPlugin(AlgoPlugin):
    """Uniform random actions; no learning, no TD errors."""

    Params = RandomParams
    description = "uniform random policy (baseline; no learning)"
    supports = Supports(action_spaces=("Discrete", "Box", "MultiDiscrete", "MultiBinary"), multi_agent=True)
    reports_td = False
    default_budget = Budget(episodes=100)

    def _play(self, ctx: RunContext, episodes: int | None, *, evaluation: bool) -> None:
        """Training games are seeded apart per run seed (:func:`episode_seed`); evaluation game k from run seed +
        1,000,000 + k, so runs of neighbouring seeds share their evaluation games (common random numbers)."""
        env = ctx.make_env(slot=0)
        policy = RandomPolicy(env, ctx.seed + EVAL_SEED_OFFSET if evaluation else episode_seed(ctx.seed, 1 << 40))
        k = 0
        while (episodes is None and not ctx.should_stop()) or (episodes is not None and k < episodes):
            if ctx.should_stop() and episodes is None:
                break
            out = env.reset(seed=ctx.seed + EVAL_SEED_OFFSET + k if evaluation else episode_seed(ctx.seed, k))
            del out
            done = False
            while not done:
                _, _, term, trunc, _ = env.step(policy.act())
                if policy.parallel:
                    done = not env.agents
                else:
                    done = bool(term or trunc)
                if episodes is None and ctx.should_stop() and ctx.budget.steps is not None:
                    break
            k += 1

    def train(self, ctx: RunContext, params: Params) -> Any:
        """Play random episodes until the budget is spent."""
        self._play(ctx, None, evaluation=False)
        return None

    def run_notes(self, params: Params, eval_modes: set[str]) -> list[str]:
        """A uniform random policy has no deterministic form: say so when a deterministic evaluation is asked."""
        if "deterministic" in eval_modes:
            return ["random has no deterministic policy: its deterministic evaluation plays uniform random actions, "
                    "as a stochastic one does"]
        return []

    def evaluate(self, ctx: RunContext, params: Params, policy: Any, *, episodes: int, deterministic: bool) -> None:
        """Play ``episodes`` random episodes (``deterministic`` changes nothing: see :meth:`run_notes`)."""
        self._play(ctx, episodes, evaluation=True)
