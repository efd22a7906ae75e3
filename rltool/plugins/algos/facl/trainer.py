"""The FACL episode loop shared by the three plugins: engines, learning controllers, reporting, snapshots.

Per episode it asks the controller which agents learn, plays the episode (compiled kernel or reference
env), reports it (TD, rules, learning, switch output and reward), and feeds the TD statistics back to the
controller. Both engines draw the same randomness: the start state from ``episode_seed(seed, episode)``
and the exploration noise from ``noise_for(seed, episode)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from rltool.api import EVENT_CHANGE, EVENT_SWITCH
from rltool.errors import ParamError
from rltool.plugins.algos.facl import kernels
from rltool.plugins.algos.facl.facl import EpisodeOutcome, FACLAgent, Hyper, play_episode
from rltool.plugins.algos.facl.fis import FIS
from rltool.plugins.algos.facl.games import FuzzyGame
from rltool.plugins.algos.facl.policy import FINAL_KIND, SNAPSHOT_KIND, FACLPolicy
from rltool.plugins.algos.facl.switch import LearningSwitch, ThresholdSwitch, td_stats
from rltool.plugins.envs._games import TERMINATED
from rltool.stats import TDStats

TRAIN_STREAM, EVAL_STREAM = 0, 1


def episode_seed(seed: int, episode: int, stream: int = TRAIN_STREAM) -> int:
    """Reset seed of 1-based ``episode`` (start state draws), the same in both engines."""
    return int(np.random.SeedSequence([seed, stream, episode]).generate_state(1)[0])


def noise_for(seed: int, episode: int, max_steps: int, stream: int = TRAIN_STREAM) -> np.ndarray:
    """Standard normal exploration noise of one episode, shape (max_steps, 2)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, stream, episode, 1]))
    return rng.standard_normal((max_steps, 2))


# ---------------------------------------------------------------------------------------
# Learning controllers
# ---------------------------------------------------------------------------------------
class Controller(Protocol):
    """Decides, per agent, whether the next episode learns; learns from each episode's TD."""

    def plan(self) -> tuple[list[bool], list[float | None]]:
        """Learning flags and switch outputs for the next episode."""

    def feedback(self, td: list[np.ndarray]) -> list[float | None]:
        """Take the episode's TD arrays per agent; return the switch reward per agent (None if none)."""


class Fixed:
    """Learning always on or always off."""

    def __init__(self, on: bool) -> None:
        self.on = on

    def plan(self) -> tuple[list[bool], list[float | None]]:
        """The same flags every episode."""
        return [self.on, self.on], [None, None]

    def feedback(self, td: list[np.ndarray]) -> list[float | None]:
        """Nothing to learn."""
        return [None, None]


class Frozen:
    """Another controller with some agents never learning (a fixed opponent); their switches still run."""

    def __init__(self, inner: Controller, frozen: list[bool]) -> None:
        self.inner = inner
        self.frozen = frozen

    def plan(self) -> tuple[list[bool], list[float | None]]:
        """The inner controller's flags, off for the frozen agents."""
        flags, outputs = self.inner.plan()
        return [f and not z for f, z in zip(flags, self.frozen, strict=True)], outputs

    def feedback(self, td: list[np.ndarray]) -> list[float | None]:
        """What the inner controller makes of the episode."""
        return self.inner.feedback(td)


def frozen_mask(names: list[str], agents: tuple[str, ...]) -> list[bool]:
    """Per agent, whether ``names`` freezes it; an unknown name is a usage error naming the agents."""
    unknown = sorted(set(names) - set(agents))
    if unknown:
        raise ParamError(f"frozen={names}: no agent {', '.join(unknown)} in this game; its agents are "
                         f"{', '.join(agents)}")  # fmt: skip
    return [a in names for a in agents]


class Adaptive:
    """One learning switch per agent (``own``) or one driven by the first agent's TD for both (``first``)."""

    def __init__(self, switches: list[LearningSwitch], *, shared: bool, train: bool, seed: int) -> None:
        self.switches = switches
        self.shared = shared
        self.train = train
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
        self.outputs: list[float | None] = [None, None]
        self.flags = [False, False]

    def plan(self) -> tuple[list[bool], list[float | None]]:
        """Off for the first episode, then what the switches decided."""
        return list(self.flags), list(self.outputs)

    def feedback(self, td: list[np.ndarray]) -> list[float | None]:
        """Reward the decisions that led to this episode, then decide the next one."""
        rewards: list[float | None] = []
        for k, sw in enumerate(self.switches):
            stats = td_stats(td[0 if self.shared else k])
            r = sw.observe(stats, train=self.train)
            z = float(self.rng.standard_normal()) if self.train else 0.0
            out = float(sw.decide(stats, z, train=self.train))
            rewards.append(None if math.isnan(r) else r)
            self.outputs[k] = out
            self.flags[k] = bool(out > 0.0)
        if self.shared:
            rewards = [rewards[0], rewards[0]]
            self.outputs[1] = self.outputs[0]
            self.flags[1] = self.flags[0]
        return rewards


class Threshold:
    """The threshold baseline, one per agent on its own TD (or the first agent's for both)."""

    def __init__(self, switch: ThresholdSwitch, *, shared: bool) -> None:
        self.switch = switch
        self.shared = shared
        self.outputs: list[float | None] = [None, None]
        self.flags = [False, False]

    def plan(self) -> tuple[list[bool], list[float | None]]:
        """Off for the first episode, then on where the last episode exceeded a threshold."""
        return list(self.flags), list(self.outputs)

    def feedback(self, td: list[np.ndarray]) -> list[float | None]:
        """Compare this episode's TD statistics with the thresholds."""
        for k in range(2):
            margin = float(self.switch.decide(td_stats(td[0 if self.shared else k])))
            self.outputs[k] = margin
            self.flags[k] = bool(margin > 0.0)
        return [None, None]


# ---------------------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------------------
@dataclass
class Setup:
    """Everything the loop needs, resolved from the plugin's Params and the game."""

    game: FuzzyGame
    fis: FIS
    hyper: Hyper
    engine: str
    max_steps: int
    snapshots: bool = True
    account: bool = True
    summarize: bool = True  # TD statistics per episode; False only for the logging-off benchmark


class Loop:
    """Plays episodes with two FACL agents and reports them to the run context."""

    def __init__(self, ctx: Any, setup: Setup, policy: FACLPolicy, controller: Controller) -> None:
        self.ctx = ctx
        self.setup = setup
        self.policy = policy
        self.controller = controller
        self.names = list(setup.game.dynamics.agents)
        s = setup.fis
        self._fis_arrays = np.vstack([s.first_centres, s.widths, s.counts.astype(np.float64)])
        h = setup.hyper
        self._hyper = np.array(
            [h.alpha, h.beta, h.sigma, h.gamma, h.action_low, h.action_high, 1.0 if h.clip_actor else 0.0]
        )
        self._n_fired = np.zeros((2, s.n_rules), dtype=np.int64)
        self._strength = np.zeros((2, s.n_rules))
        self._td = np.zeros((setup.max_steps, 2))
        # per-episode summaries filled by kernels.summarize: TD statistics, fired rules (0-based)
        self._stats = np.zeros((2, 6))
        self._ids = np.zeros((2, s.n_rules), dtype=np.int64)
        self._counts = np.zeros((2, s.n_rules), dtype=np.int64)
        self._sums = np.zeros((2, s.n_rules))
        self._n_ids = np.zeros(2, dtype=np.int64)
        self._env = None
        self._env_rules = np.zeros((2, 2))
        self.account = setup.account

    # -- one episode per engine -----------------------------------------------------------------------
    def _compiled(
        self, episode: int, stream: int, learning: list[bool], explore: list[bool]
    ) -> EpisodeOutcome:
        game = self.setup.game
        dyn = game.dynamics
        change = game.schedule.change_at(episode, game.nominal)
        if change:
            self._on_change(change, report=True)
        phys = dyn.physics(game.schedule.values_at(episode, game.nominal))
        state = dyn.start(np.random.default_rng(episode_seed(self.ctx.seed, episode, stream)), phys)
        noise = noise_for(self.ctx.seed, episode, self.setup.max_steps, stream)
        env_rules = np.zeros((2, 2))
        returns = np.zeros(2)
        length, status, ok0, ok1 = kernels.run_episode(
            game.game_id, state, phys, noise, np.array(learning), np.array(explore), self.policy.actor,
            self.policy.critic, self._fis_arrays, self.setup.fis.strides, self._hyper, self.account, self._td,
            self._n_fired, self._strength, env_rules, returns, self.setup.summarize, self._stats, self._ids,
            self._counts, self._sums, self._n_ids,
        )  # fmt: skip
        self._env_rules = env_rules
        td = [self._td[:length, a] for a in range(2)]  # views: read by the controller before the next episode
        return EpisodeOutcome(td, returns.tolist(), int(length), [bool(ok0), bool(ok1)],
                              status == TERMINATED, change)  # fmt: skip

    def _python(self, episode: int, stream: int, learning: list[bool], explore: list[bool]) -> EpisodeOutcome:
        if self._env is None:
            self._env = self.ctx.make_env(slot=0)
        # the agents work on views of the policy arrays, so learning lands in the policy
        agents = [
            FACLAgent(self.setup.fis, self.setup.hyper, self.policy.actor[a], self.policy.critic[a])
            for a in range(2)
        ]
        noise = noise_for(self.ctx.seed, episode, self.setup.max_steps, stream)
        return play_episode(
            self._env, agents, learning, noise, seed=episode_seed(self.ctx.seed, episode, stream),
            ctx=self.ctx, on_reset=lambda change: self._on_change(change, report=False), explore=explore,
            report_rules=self.account,
        )  # fmt: skip

    # -- reporting -------------------------------------------------------------------------------------
    def _on_change(self, change: dict[str, float], *, report: bool) -> None:
        if report:
            self.ctx.event(EVENT_CHANGE, change)
        if self.setup.snapshots and self.ctx.mode == "train":
            episode = self.ctx.episodes_done + 1
            path = self.ctx.artifact_path(f"consequents-ep{episode:06d}.npz")
            self.policy.save(path)
            self.ctx.save_artifact(SNAPSHOT_KIND, path)

    def _report(self, out: EpisodeOutcome, learning: list[bool], outputs: list[float | None],
                rewards: list[float | None], engine: str) -> None:  # fmt: skip
        # Few numpy calls per episode: right after the compiled loop each costs microseconds.
        rule_name = self.setup.game.dynamics.rule_name
        stats = self._stats.tolist() if self.setup.summarize else None
        n_ids, env_rules = self._n_ids.tolist(), self._env_rules.tolist()
        for a, name in enumerate(self.names):
            extra: dict[str, Any] = {}
            if outputs[a] is not None:
                extra["switch_output"] = float(outputs[a])  # type: ignore[arg-type]
            if rewards[a] is not None:
                extra["switch_reward"] = float(rewards[a])  # type: ignore[arg-type]
            if engine == "python":
                self.ctx.end_episode(agent=name, learning=bool(learning[a]), **extra)
                continue
            rules = None
            if self.account:
                # fresh copies (the kernel reuses its buffers next episode); the writer thread encodes them
                k = n_ids[a]
                fired, strength = env_rules[a]
                if rule_name is not None and fired > 0:  # the game's scripted rule fired too: lists, to extend
                    ids, n, s = self._ids[a, :k].tolist(), self._counts[a, :k].tolist(), self._sums[a, :k].tolist()
                    ids.append(rule_name)
                    n.append(int(fired))
                    s.append(strength)
                    rules = (ids, n, s)
                else:
                    rules = (self._ids[a, :k].copy(), self._counts[a, :k].copy(), self._sums[a, :k].copy())
            self.ctx.record_episode(
                agent=name, ret=out.returns[a], length=out.length, success=out.success[a],
                terminated=out.terminated, learning=bool(learning[a]), count_steps=a == 0, rules=rules,
                td=None if stats is None else td_summary(stats[a]), **extra,
            )  # fmt: skip

    # -- driving ---------------------------------------------------------------------------------------
    def run(self, *, episodes: int | None = None, stream: int = TRAIN_STREAM, evaluate: bool = False,
            explore: bool = False) -> None:  # fmt: skip
        """Play until the budget is spent (training) or ``episodes`` episodes (evaluation, no learning).

        In evaluation ``explore`` plays the exploration noise (stochastic) without learning.
        """
        episode = 0
        previous = [False, False]
        # In an evaluation mode should_stop() is Ctrl-C only (the budget is the training's).
        while not (self.ctx.should_stop() or (episodes is not None and episode >= episodes)):
            episode += 1
            if evaluate:
                learning, outputs, noisy = [False, False], [None, None], [explore, explore]
            else:
                learning, outputs = self.controller.plan()
                noisy = learning
                if not isinstance(self.controller, Fixed):
                    switch_events(self.ctx, self.names, previous, learning)
                previous = learning
            if self.setup.engine == "python":
                out = self._python(episode, stream, learning, noisy)
            else:
                out = self._compiled(episode, stream, learning, noisy)
            rewards = [None, None] if evaluate else self.controller.feedback(out.td)
            self._report(out, learning, outputs, rewards, self.setup.engine)
        self.finish(evaluate)

    def finish(self, evaluate: bool) -> None:
        """Save the final consequents (training only) and close the env.

        The file is registered twice: as the FACL kind ``init_from`` reads, and as the run's ``final``
        checkpoint, which ``rltool eval`` replays like any other algorithm's."""
        if not evaluate:
            path = self.ctx.artifact_path("final.npz")
            self.policy.save(path)
            self.ctx.save_artifact(FINAL_KIND, path)
            self.ctx.save_artifact("checkpoint", path)
        if self._env is not None:
            self._env.close()
            self._env = None


def td_summary(row: list[float]) -> TDStats:
    """TDStats of one agent's row of the kernel's summary: (n, mean, std, min, max, mean |Δ|)."""
    n, mean, std, lo, hi, abs_mean = row
    if n == 0:
        return TDStats()
    return TDStats(n=int(n), mean=mean, std=std if n > 1 else None, min=lo, max=hi, abs_mean=abs_mean)


def switch_events(ctx: Any, names: list[str], before: list[bool], after: list[bool]) -> None:
    """Report a switch event for every agent whose learning flag changed (learning starts off)."""
    for a, name in enumerate(names):
        if before[a] != after[a]:
            ctx.event(EVENT_SWITCH, {"learning": after[a]}, agent=name)
