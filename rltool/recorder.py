"""Episode recording: env-side returns/lengths joined with algorithm-side TD errors and rule firings.

The env side (a wrapper around every env an algorithm gets) sees rewards, ends, success and
scripted rules; the algorithm side reports TD errors and fuzzy-rule firings through the run
context.  An episode row is emitted when both sides have closed it, in either order, so an
algorithm that learns the last TD error of an episode only after the env reported its end
(SB3's rollouts) still gets honest statistics.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from rltool.api import EVENT_CHANGE, INFO_CHANGE, INFO_RULES, INFO_SUCCESS, SINGLE_AGENT
from rltool.stats import RuleCounter, TDAccumulator, TDStats
from rltool.store.writer import StoreWriter, as_list, dumps


@dataclass
class EnvSide:
    """What the env wrapper saw of one agent's episode."""

    ret: float = 0.0
    length: int = 0
    success: bool | None = None
    terminated: bool | None = None
    started: float = field(default_factory=time.perf_counter)
    wall_s: float | None = None
    rules: RuleCounter = field(default_factory=RuleCounter)
    step: int = 0


@dataclass
class AlgoSide:
    """What the algorithm reported of one agent's episode."""

    td: TDAccumulator = field(default_factory=TDAccumulator)
    rules: RuleCounter = field(default_factory=RuleCounter)
    learning: bool | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    #: Whole-episode rule totals ``(ids, n_fired, strength_sum)`` written as they are (fast path).
    rule_totals: tuple[Sequence[Any], Sequence[int], Sequence[float]] | None = None
    #: TD statistics computed by the algorithm itself (e.g. inside a compiled kernel).
    td_stats: TDStats | None = None


@dataclass(frozen=True)
class EpisodeSummary:
    """What a progress display needs of a finished episode."""

    mode: str
    agent: str
    episode: int
    ret: float
    length: int
    td: TDStats
    success: bool | None
    step: int = 0


class EpisodeRecorder:
    """Numbers episodes per (mode, agent), joins both sides and writes rows through the writer."""

    def __init__(
        self,
        writer: StoreWriter,
        run_id: int,
        *,
        wait_for_algo: bool,
        on_episode: Callable[[EpisodeSummary], None] | None = None,
    ) -> None:
        self.writer = writer
        self.run_id = run_id
        self.wait_for_algo = wait_for_algo
        self.on_episode = on_episode
        self.mode = "train"
        self.counters: dict[tuple[str, str], int] = {}
        self.steps: dict[str, int] = {}
        #: False: a step of a multi-agent env counts once; True: once per acting agent (agent-steps).
        self.agent_steps = False
        #: True once the user asked to stop (the runner sets it): an evaluation then ends at its next reset.
        self.stop_requested: Callable[[], bool] = lambda: False
        self._env_done: dict[tuple[str, int, str], deque[EnvSide]] = {}
        self._algo_done: dict[tuple[str, int, str], deque[AlgoSide]] = {}
        self._algo_open: dict[tuple[str, int, str], AlgoSide] = {}

    def stop_if_evaluating(self) -> None:
        """Ctrl-C during an evaluation: stop before the next episode, whatever loop the plugin runs.

        Training loops check ``ctx.should_stop()`` themselves; an evaluation loop that plays its N games
        regardless is stopped here, at the reset that would start the next one.
        """
        if self.mode != "train" and self.stop_requested():
            raise KeyboardInterrupt

    # -- counters ---------------------------------------------------------------------------------
    def episodes_done(self, mode: str | None = None) -> int:
        """Games finished in ``mode``: the largest per-agent episode count."""
        m = mode or self.mode
        return max((n for (mm, _a), n in self.counters.items() if mm == m), default=0)

    def steps_done(self, mode: str | None = None) -> int:
        """Env steps taken in ``mode``."""
        return self.steps.get(mode or self.mode, 0)

    def add_steps(self, n: int) -> None:
        """Count ``n`` env steps in the current mode."""
        self.steps[self.mode] = self.steps.get(self.mode, 0) + n

    # -- algorithm side ---------------------------------------------------------------------------
    def algo_open(self, agent: str, slot: int) -> AlgoSide:
        """The algorithm-side accumulator of the current episode of (slot, agent)."""
        key = (self.mode, slot, agent)
        side = self._algo_open.get(key)
        if side is None:
            side = self._algo_open[key] = AlgoSide()
        return side

    def algo_end(self, agent: str, slot: int, learning: bool | None, extra: Mapping[str, Any]) -> None:
        """The algorithm closed its side of (slot, agent)'s current episode."""
        key = (self.mode, slot, agent)
        side = self._algo_open.pop(key, None) or AlgoSide()
        side.learning = learning
        side.extra.update(extra)
        envq = self._env_done.get(key)
        if envq:
            self._emit(agent, envq.popleft(), side)
        else:
            self._algo_done.setdefault(key, deque()).append(side)

    # -- env side ---------------------------------------------------------------------------------
    def env_end(self, agent: str, slot: int, env_side: EnvSide) -> None:
        """The env ended (slot, agent)'s episode."""
        env_side.wall_s = time.perf_counter() - env_side.started
        env_side.step = self.steps_done()
        key = (self.mode, slot, agent)
        if not self.wait_for_algo:
            self._emit(agent, env_side, self._algo_open.pop(key, None) or AlgoSide())
            return
        algoq = self._algo_done.get(key)
        if algoq:
            self._emit(agent, env_side, algoq.popleft())
        else:
            self._env_done.setdefault(key, deque()).append(env_side)

    def direct(self, agent: str, env_side: EnvSide, algo_side: AlgoSide) -> None:
        """An episode recorded in one call (simulated outside a recorded env)."""
        env_side.step = self.steps_done()
        self._emit(agent, env_side, algo_side)

    def event(
        self, kind: str, data: Mapping[str, Any], *, agent: str | None = None, episode: int | None = None
    ) -> None:
        """Queue an event at ``episode`` (default: the episode being played / about to start)."""
        ep = episode if episode is not None else self.episodes_done() + 1
        self.writer.add("events", (self.run_id, self.mode, ep, agent, kind, dumps(dict(data))))

    # -- emission ---------------------------------------------------------------------------------
    def _emit(self, agent: str, env: EnvSide, algo: AlgoSide) -> None:
        key = (self.mode, agent)
        ep = self.counters.get(key, 0) + 1
        self.counters[key] = ep
        td = algo.td_stats if algo.td_stats is not None else algo.td.stats()
        extra = algo.extra or None
        self.writer.add(
            "episodes",
            (
                self.run_id, self.mode, agent, ep, int(env.step), float(env.ret), int(env.length), td.n, td.mean,
                td.std, td.min, td.max, td.abs_mean, _bool(algo.learning), _bool(env.success),
                _bool(env.terminated), env.wall_s, dumps(extra),
            ),
        )  # fmt: skip
        rules = env.rules
        if algo.rules.fired:
            rules.merge(algo.rules)
        totals = algo.rule_totals
        if rules.fired:
            ids, counts, sums = (list(c) for c in zip(*rules.rows(), strict=True))
            if totals is not None:  # per-step rules and whole-episode totals in one row
                ids, counts, sums = ids + as_list(totals[0]), counts + as_list(totals[1]), sums + as_list(totals[2])
            totals = (ids, counts, sums)
        if totals is not None:
            self.writer.add_rules((self.run_id, self.mode, agent, ep), *totals)
        if self.on_episode is not None:
            self.on_episode(
                EpisodeSummary(self.mode, agent, ep, float(env.ret), int(env.length), td, env.success, env.step)
            )

    def drain(self) -> None:
        """Emit every half-closed episode (end of run, crash, Ctrl-C): nothing the env finished is lost."""
        for key, envq in list(self._env_done.items()):
            mode, slot, agent = key
            saved, self.mode = self.mode, mode
            while envq:
                side = self._algo_open.pop(key, None) or AlgoSide()
                self._emit(agent, envq.popleft(), side)
            self.mode = saved
        self._env_done.clear()
        self._algo_done.clear()
        self._algo_open.clear()


# ---------------------------------------------------------------------------------------------
# Env wrappers
# ---------------------------------------------------------------------------------------------
def _bool(value: Any) -> bool | None:
    """Plain bool or None (numpy booleans would be stored as blobs by the SQLite driver)."""
    return None if value is None else bool(value)


def _success(info: Mapping[str, Any]) -> bool | None:
    value = info.get(INFO_SUCCESS)
    return None if value is None else bool(value)


class RecordedEnv(gym.Wrapper):
    """Wraps a ``gymnasium.Env``: every episode's return, length, success and scripted rules."""

    def __init__(self, env: Any, recorder: EpisodeRecorder, slot: int, agent: str = SINGLE_AGENT) -> None:
        super().__init__(env)
        self._recorder = recorder
        self._slot = slot
        self._agent = agent
        self._current: EnvSide | None = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        """Reset; a reported change of dynamics becomes a change event."""
        self._recorder.stop_if_evaluating()
        obs, info = self.env.reset(**kwargs)
        self._on_reset(info)
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        """Step and account the reward."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._on_step(reward, terminated, truncated, info)
        return obs, reward, terminated, truncated, info

    def _on_reset(self, info: Mapping[str, Any]) -> None:
        change = info.get(INFO_CHANGE)
        if change:
            self._recorder.event(EVENT_CHANGE, change)
        self._current = EnvSide()

    def _on_step(self, reward: float, terminated: bool, truncated: bool, info: Mapping[str, Any]) -> None:
        cur = self._current
        if cur is None:
            cur = self._current = EnvSide()
        cur.ret += float(reward)
        cur.length += 1
        self._recorder.add_steps(1)
        rules = info.get(INFO_RULES)
        if rules:
            cur.rules.add_step(list(rules.keys()), list(rules.values()))
        if terminated or truncated:
            cur.success = _success(info)
            cur.terminated = bool(terminated)
            self._current = None
            self._recorder.env_end(self._agent, self._slot, cur)


class RecordedParallelEnv:
    """Wraps a ``pettingzoo.ParallelEnv``: per-agent episodes, or one ``team`` row per game."""

    def __init__(self, env: Any, recorder: EpisodeRecorder, slot: int, *, team: bool = False) -> None:
        self.env = env
        self.recorder = recorder
        self.slot = slot
        self.team = team
        self.sides: dict[str, EnvSide] = {}
        #: Team mode: each agent's own return this game (rows for them only if they differ).
        self.agent_returns: dict[str, float] = {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    @property
    def render_mode(self) -> str | None:
        """The env's render mode (None when it has none), which vectorised wrappers ask for."""
        return getattr(self.env, "render_mode", None)

    @property
    def unwrapped(self) -> Any:
        """The innermost env."""
        return getattr(self.env, "unwrapped", self.env)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Reset the game; a change reported in any agent's info becomes one change event."""
        self.recorder.stop_if_evaluating()
        obs, infos = self.env.reset(seed=seed, options=options)
        for info in infos.values():
            change = info.get(INFO_CHANGE)
            if change:
                self.recorder.event(EVENT_CHANGE, change)
                break
        names = ["team"] if self.team else list(self.env.agents)
        self.sides = {a: EnvSide() for a in names}
        self.agent_returns = dict.fromkeys(self.env.agents, 0.0) if self.team else {}
        return obs, infos

    def step(self, actions: dict) -> tuple[dict, dict, dict, dict, dict]:
        """Step the game and account rewards, ends, success and scripted rules."""
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        self.recorder.add_steps(len(actions) if self.recorder.agent_steps else 1)
        if self.team:
            side = self.sides.get("team")
            if side is not None:
                side.ret += float(np.mean(list(rewards.values()))) if rewards else 0.0
                side.length += 1
                for agent, reward in rewards.items():
                    self.agent_returns[agent] = self.agent_returns.get(agent, 0.0) + float(reward)
                for info in infos.values():
                    rules = info.get(INFO_RULES)
                    if rules:
                        side.rules.add_step(list(rules.keys()), list(rules.values()))
                        break
                if not self.env.agents or all(terms.get(a, False) or truncs.get(a, False) for a in rewards):
                    info = next(iter(infos.values()), {})
                    side.success = _success(info)
                    side.terminated = any(terms.values())
                    del self.sides["team"]
                    self.recorder.env_end("team", self.slot, side)
                    self._agent_rows(side)
            return obs, rewards, terms, truncs, infos
        for agent, reward in rewards.items():
            side = self.sides.get(agent)
            if side is None:
                continue
            side.ret += float(reward)
            side.length += 1
            info = infos.get(agent, {})
            rules = info.get(INFO_RULES)
            if rules:
                side.rules.add_step(list(rules.keys()), list(rules.values()))
            if terms.get(agent, False) or truncs.get(agent, False):
                side.success = _success(info)
                side.terminated = bool(terms.get(agent, False))
                del self.sides[agent]
                self.recorder.env_end(agent, self.slot, side)
        return obs, rewards, terms, truncs, infos

    def _agent_rows(self, team: EnvSide) -> None:
        """Per-agent rows beside the team row, only for a game whose agents' returns differ."""
        returns = self.agent_returns
        if len(returns) < 2 or max(returns.values()) - min(returns.values()) <= 1e-9 * (1 + abs(team.ret)):
            return
        for agent, ret in returns.items():
            side = EnvSide(ret=ret, length=team.length, success=team.success, terminated=team.terminated)
            side.wall_s = team.wall_s
            self.recorder.direct(agent, side, AlgoSide())

    def close(self) -> None:
        """Close the inner env."""
        self.env.close()
