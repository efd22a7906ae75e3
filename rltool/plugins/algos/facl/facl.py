"""Fuzzy actor-critic learning (FACL), plain-Python reference: one agent's actor and critic on one FIS.

u = Σ φ ω; the played action u' = clip(u + σ z) while learning (z ~ N(0, 1)), u otherwise; V = Σ φ ζ;
Δ = r + γ V(s') − V(s) with V(s') from the not-yet-updated critic and V(s') = 0 on termination;
ζ += α Δ φ (Eq. 15); ω += β Δ φ (u' − u) (Eq. 14), ω clipped to the action bounds when asked.
With learning off there is no noise and no update, but Δ is still computed (and reported).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rltool.plugins.algos.facl.fis import FIS, weighted_sum


@dataclass(frozen=True)
class Hyper:
    """Learning rates, exploration and discount of the low-level FACL, and the action bounds."""

    alpha: float
    beta: float
    sigma: float
    gamma: float
    action_low: float
    action_high: float
    clip_actor: bool = True


@dataclass
class Decision:
    """One step's choice: the fired rules, the greedy and the played action, and V(s)."""

    idx: np.ndarray
    phi: np.ndarray
    greedy: float
    action: float
    value: float


class FACLAgent:
    """Actor and critic FIS sharing antecedents; consequents start at 0 (given arrays: updated in place)."""

    def __init__(
        self, fis: FIS, hyper: Hyper, actor: np.ndarray | None = None, critic: np.ndarray | None = None
    ) -> None:
        self.fis = fis
        self.hyper = hyper
        self.actor = np.zeros(fis.n_rules) if actor is None else np.asarray(actor, dtype=np.float64)
        self.critic = np.zeros(fis.n_rules) if critic is None else np.asarray(critic, dtype=np.float64)

    def decide(self, obs: Sequence[float], z: float, explore: bool) -> Decision:
        """Fire the rules at ``obs`` and choose the action (noise ``σ z`` only when exploring)."""
        idx, phi = self.fis.fire(obs)
        greedy = weighted_sum(self.actor, idx, phi)
        value = weighted_sum(self.critic, idx, phi)
        h = self.hyper
        explored = greedy + h.sigma * z if explore else greedy
        action = min(max(explored, h.action_low), h.action_high)
        return Decision(idx, phi, greedy, action, value)

    def value(self, obs: Sequence[float]) -> float:
        """V(obs) from the current critic."""
        return self.fis.output(self.critic, obs)

    def td_error(self, decision: Decision, reward: float, next_value: float, terminated: bool) -> float:
        """Δ = r + γ V(s') − V(s), with V(s') = 0 when the episode terminated (not when truncated)."""
        target = 0.0 if terminated else self.hyper.gamma * next_value
        return reward + target - decision.value

    def update(self, decision: Decision, delta: float) -> None:
        """Critic and actor updates on the fired rules only."""
        h = self.hyper
        explore = decision.action - decision.greedy
        for j in range(len(decision.idx)):
            rule = decision.idx[j]
            self.critic[rule] += h.alpha * delta * decision.phi[j]
            self.actor[rule] += h.beta * delta * decision.phi[j] * explore
            if h.clip_actor:
                self.actor[rule] = min(max(self.actor[rule], h.action_low), h.action_high)


@dataclass
class EpisodeOutcome:
    """What one played episode gives the learning switch and the report."""

    td: list[np.ndarray]
    returns: list[float]
    length: int
    success: list[bool]
    terminated: bool
    change: dict[str, float] = field(default_factory=dict)


def play_episode(
    env: Any,
    agents: Sequence[FACLAgent],
    learning: Sequence[bool],
    noise: np.ndarray,
    *,
    seed: int,
    ctx: Any = None,
    on_reset: Any = None,
    explore: Sequence[bool] | None = None,
    report_rules: bool = True,
) -> EpisodeOutcome:
    """Play one episode of a two-agent parallel env, learning step by step; report Δ and rules to ``ctx``.

    ``noise`` has shape (max_steps, n_agents) of standard normals, played where ``explore`` (default: where
    learning); ``on_reset(change)`` runs after a reset that reports a change of the dynamics.
    """
    explore = learning if explore is None else explore
    names = list(env.possible_agents)
    obs, infos = env.reset(seed=seed)
    change: dict[str, float] = {}
    for info in infos.values():
        change.update(info.get("rltool.change", {}) if isinstance(info, Mapping) else {})
    if change and on_reset is not None:
        on_reset(change)
    td: list[list[float]] = [[] for _ in names]
    returns = [0.0 for _ in names]
    success = [False for _ in names]
    pairs = list(zip(names, agents, strict=True))
    t = 0
    terminated = False
    while True:
        decisions = [ag.decide(obs[n], float(noise[t, i]), explore[i]) for i, (n, ag) in enumerate(pairs)]
        if ctx is not None and report_rules:
            for n, d in zip(names, decisions, strict=True):
                ctx.rules([int(r) + 1 for r in d.idx], [float(p) for p in d.phi], agent=n)
        actions = {n: np.array([d.action]) for n, d in zip(names, decisions, strict=True)}
        obs, rewards, terms, truncs, infos = env.step(actions)
        terminated = any(terms[n] for n in names)
        done = terminated or any(truncs[n] for n in names)
        for i, (n, ag, d) in enumerate(zip(names, agents, decisions, strict=True)):
            next_value = 0.0 if terminated else ag.value(obs[n])
            delta = ag.td_error(d, float(rewards[n]), next_value, terminated)
            if learning[i]:
                ag.update(d, delta)
            td[i].append(delta)
            returns[i] += float(rewards[n])
            if ctx is not None:
                ctx.td(delta, agent=n)
        t += 1
        if done:
            for i, n in enumerate(names):
                success[i] = bool(infos[n].get("is_success", False))
            break
    return EpisodeOutcome([np.array(x) for x in td], returns, t, success, terminated, change)
