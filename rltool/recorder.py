"""Episode recording: env-side returns/lengths joined with algorithm-side TD errors and rule firings.

The env side (a wrapper around every env an algorithm gets) sees rewards, ends, success and
scripted rules; the algorithm side reports TD errors and fuzzy-rule firings through the run
context.  An episode row is emitted when both sides have closed it, in either order, so an
algorithm that learns the last TD error of an episode only after the env reported its end
(SB3's rollouts) still gets honest statistics.
"""

from __future__ import annotations

import math
import time
import warnings
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from rltool.api import EVENT_CHANGE, INFO_CHANGE, INFO_RULES, INFO_SUCCESS, SINGLE_AGENT
from rltool.errors import PluginBroken
from rltool.stats import RuleCounter, StrengthError, TDAccumulator, TDStats
from rltool.store.writer import StoreWriter, as_list, dumps, short_repr


@dataclass
class Change:
    """A change of dynamics an env reported at a reset; stored as a ``change`` event once the episode that reset
    started has its number (the algorithm may close earlier episodes only after that reset)."""

    data: dict[str, Any]
    mode: str
    stored: bool = False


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
    #: The change reported at the reset that started this episode, if any (shared by a game's agents).
    change: Change | None = None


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
    #: The call that gave ``extra``, for messages.
    origin: str = "ctx.end_episode"

    def reported(self) -> bool:
        """Whether the algorithm reported anything of this episode (TD errors or rule firings)."""
        return bool(len(self.td) or self.td_stats is not None or self.rules.fired or self.rule_totals is not None)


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


#: Episodes the env may finish in one (mode, slot, agent) before the algorithm closes them (reports_td = True).
MAX_BACKLOG = 1000

#: The one recorded agent of a team-reward env (``EnvPlugin.team_reward``): a game is one ``team`` episode.
TEAM_AGENT = "team"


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
        #: Changes whose episode has no number yet (drain stores them at the next one).
        self._changes: list[Change] = []
        #: The run's env and algorithm names, for messages (the run context sets it).
        self.plugin_names: Callable[[], tuple[str, str]] = lambda: ("the env", "the algorithm")
        #: Tells the user something about the run (the run context sets its ``note``).
        self.note: Callable[[str], None] = lambda text: warnings.warn(text, stacklevel=3)
        #: Called when a recorded env is reset, before it resets (the run context notes training episodes begun
        #: past the step budget).
        self.episode_begins: Callable[[], None] = lambda: None
        self.max_backlog = MAX_BACKLOG
        #: (mode, agent, episode) of the episodes whose TD errors held a NaN or infinity (their statistics are NULL).
        self.nonfinite_td: list[tuple[str, str, int]] = []
        self._step_change_noted = False
        #: Agent names the recorded envs have (``team`` alone for a team-reward env), and a team env's own agents.
        self.agents: set[Any] = set()
        self.team_members: list[Any] = []
        #: Episodes the env finished and the algorithm closed, per (mode, slot, agent), since the last drain.
        self._env_finished: dict[tuple[str, int, str], int] = {}
        self._algo_closed: dict[tuple[str, int, str], int] = {}
        #: True when the user stopped the run (Ctrl-C): the episodes it cut short are no unmatched closes (the run
        #: context sets it; it reads the request without marking it seen).
        self.stopped: Callable[[], bool] = lambda: False
        #: True once the recorder refused a close (the run fails; what it leaves unmatched is not noted as well).
        self._refused = False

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

    def finished(self, mode: str | None = None, agent: str | None = None) -> int:
        """Games the env finished in ``mode`` (of ``agent``; default the largest count), stored or still waiting
        for the algorithm's side."""
        m = mode or self.mode
        counts = {a: n for (mm, a), n in self.counters.items() if mm == m}
        for (mm, _slot, a), q in self._env_done.items():
            if mm == m and q:
                counts[a] = counts.get(a, 0) + len(q)
        if agent is not None:
            return counts.get(agent, 0)
        return max(counts.values(), default=0)

    def where(self, agent: str, slot: int, step: int) -> str:
        """``step S of episode E`` (``the reset of episode E`` for step 0), with the agent and env copy where they
        tell apart, for messages."""
        text = f"{f'step {step}' if step else 'the reset'} of episode {self.finished(agent=agent) + 1}"
        if agent != SINGLE_AGENT:
            text += f" of agent '{agent}'"
        return text + (f" in env copy {slot}" if slot else "")

    def steps_done(self, mode: str | None = None) -> int:
        """Env steps taken in ``mode``."""
        return self.steps.get(mode or self.mode, 0)

    def add_steps(self, n: int) -> None:
        """Count ``n`` env steps in the current mode."""
        self.steps[self.mode] = self.steps.get(self.mode, 0) + n

    # -- agents -------------------------------------------------------------------------------------
    def register_agents(self, names: Sequence[Any], *, team_members: Sequence[Any] = ()) -> None:
        """The agent names a recorded env has (what ctx.td, ctx.rules and ctx.end_episode may name)."""
        self.agents.update(names)
        self.team_members.extend(a for a in team_members if a not in self.team_members)

    def unknown_agent(self, agent: Any, call: str) -> None:
        """Raise :class:`PluginBroken` for ``call`` naming an agent no recorded env has (its reports would wait for an
        episode that never ends, or be lost), listing the valid names."""
        env = self.plugin_names()[0]
        head = f"{call}(agent={agent!r})"
        if not self.agents:
            raise PluginBroken(f"{head}: no recorded env was made yet (ctx.make_env()): TD errors and rule firings "
                               "belong to a recorded env's episodes (one played elsewhere is given whole to "
                               "ctx.record_episode)")  # fmt: skip
        valid = ", ".join(sorted(str(a) for a in self.agents))
        if agent in self.team_members:
            raise PluginBroken(f"{head}: {env} gives its agents one team reward (team_reward = True), so a game is "
                               f"one episode of the agent '{TEAM_AGENT}' (valid: {valid})")  # fmt: skip
        raise PluginBroken(f"{head}: {env} has no agent {agent!r} (valid: {valid})")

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
        envq = self._env_done.get(key)
        if not envq:  # closed before the env finished the episode: fine once, with what it reported of it
            self._check_early_close(key)
        side = self._algo_open.pop(key, None) or AlgoSide()
        self._algo_closed[key] = self._algo_closed.get(key, 0) + 1
        side.learning = learning
        side.extra.update(extra)
        if envq:
            self._emit(agent, envq.popleft(), side)
        else:
            if side.extra:  # refuse what cannot be stored now, at the call, not when the env ends the episode
                dumps(side.extra, what=f"{side.origin} extra")
            self._algo_done.setdefault(key, deque()).append(side)

    def _check_early_close(self, key: tuple[str, int, str]) -> None:
        """A close ahead of the env's end is fine once, after TD errors; a second one, or one with nothing reported
        since the previous close, closes one episode twice: :class:`PluginBroken` at that call."""
        mode, slot, agent = key
        closed, finished = self._algo_closed.get(key, 0), self._env_finished.get(key, 0)
        whose = (f" of agent '{agent}'" if agent != SINGLE_AGENT else "") + (f" in env copy {slot}" if slot else "")
        what = f"{mode} episode {closed + 1}{whose}"
        algo = self.plugin_names()[1]
        why = ("a second close of one episode gives each later one the TD errors of the one before; call it once per "
               "episode")  # fmt: skip
        if self._algo_done.get(key):
            self._refused = True
            raise PluginBroken(f"{algo} called ctx.end_episode() for {what} while the env has not finished episode "
                               f"{finished + 1}, closed already: {why}")  # fmt: skip
        side = self._algo_open.get(key)
        if side is None or not side.reported():
            since = "since the previous call" if closed else "before it"
            self._refused = True
            raise PluginBroken(f"{algo} called ctx.end_episode() for {what} before the env finished it, with no "
                               f"ctx.td {since}: {why}")  # fmt: skip

    # -- env side ---------------------------------------------------------------------------------
    def env_end(self, agent: str, slot: int, env_side: EnvSide) -> None:
        """The env ended (slot, agent)'s episode."""
        env_side.wall_s = time.perf_counter() - env_side.started
        env_side.step = self.steps_done()
        key = (self.mode, slot, agent)
        if not self.wait_for_algo:
            self._emit(agent, env_side, self._algo_open.pop(key, None) or AlgoSide())
            return
        self._env_finished[key] = self._env_finished.get(key, 0) + 1
        algoq = self._algo_done.get(key)
        if algoq:
            self._emit(agent, env_side, algoq.popleft())
            return
        envq = self._env_done.setdefault(key, deque())
        envq.append(env_side)
        if len(envq) > self.max_backlog:  # kept: drain stores them when the run ends on this error
            self._refused = True
            algo = self.plugin_names()[1]
            raise PluginBroken(
                f"{algo} declares reports_td = True but has not closed any of the last {len(envq)} episodes the env "
                f"finished{f' in env copy {slot}' if slot else ''}: it must call ctx.end_episode() once per episode "
                f"(at most {self.max_backlog} may wait for it)"
            )

    def direct(self, agent: str, env_side: EnvSide, algo_side: AlgoSide) -> None:
        """An episode recorded in one call (simulated outside a recorded env)."""
        env_side.step = self.steps_done()
        self._emit(agent, env_side, algo_side)

    def event(
        self, kind: str, data: Mapping[str, Any], *, agent: str | None = None, episode: int | None = None
    ) -> None:
        """Queue an event at ``episode`` (default: the episode being played / about to start, counting the games the
        env finished whose rows still wait for the algorithm's side)."""
        text = dumps(dict(data), what=f"ctx.event({kind!r}) data")
        ep = episode if episode is not None else self.finished() + 1
        self.writer.add("events", (self.run_id, self.mode, ep, agent, kind, text))

    def change_started(self, change: Any, where: str) -> Change:
        """A reset reported a change: checked now, stored with the number of the episode it started."""
        if not isinstance(change, Mapping):
            raise ValueError(
                f"{self.plugin_names()[0]}: info['{INFO_CHANGE}'] must be a dict of the params that changed to their "
                f"new values (e.g. {{'slip': 0.6}}), got {type(change).__name__} {short_repr(change)} at {where}"
            )
        data = dict(change)
        dumps(data, what=f"info['{INFO_CHANGE}']")
        pending = Change(data, self.mode)
        self._changes.append(pending)
        return pending

    def _store_change(self, change: Change, episode: int) -> None:
        change.stored = True
        self._changes = [c for c in self._changes if c is not change]
        self.writer.add("events", (self.run_id, change.mode, episode, None, EVENT_CHANGE, dumps(change.data)))

    def step_info_change(self, where: str) -> None:
        """A change put in a step info: not stored (it belongs to a reset); the user is told once per run."""
        if self._step_change_noted:
            return
        self._step_change_noted = True
        self.note(
            f"{self.plugin_names()[0]} put info['{INFO_CHANGE}'] in a step info ({where}): a change is read from "
            "the reset info only, as the change of the episode that starts, so it and any later one in a step info "
            "are not stored"
        )

    # -- emission ---------------------------------------------------------------------------------
    def _emit(self, agent: str, env: EnvSide, algo: AlgoSide) -> None:
        extra = dumps(algo.extra, what=f"{algo.origin} extra") if algo.extra else None
        td = algo.td_stats if algo.td_stats is not None else algo.td.stats()
        rules = env.rules
        if algo.rules.fired:
            rules.merge(algo.rules)
        totals = algo.rule_totals
        if rules.fired:
            ids, counts, sums = (list(c) for c in zip(*rules.rows(), strict=True))
            if totals is not None:  # per-step rules and whole-episode totals in one row
                ids, counts, sums = ids + as_list(totals[0]), counts + as_list(totals[1]), sums + as_list(totals[2])
            totals = (ids, counts, sums)
        self.write(agent, env.step, env.ret, env.length, td, algo.learning, env.success, env.terminated, env.wall_s,
                   extra, totals, env.change)  # fmt: skip

    def write(
        self,
        agent: str,
        step: int,
        ret: float,
        length: int,
        td: TDStats,
        learning: bool | None,
        success: bool | None,
        terminated: bool | None,
        wall_s: float | None,
        extra: str | None,
        rules: tuple[Sequence[Any], Sequence[int], Sequence[float]] | None,
        change: Change | None = None,
    ) -> None:
        """Number one finished episode of ``agent`` and queue its row (and its rule totals, ``extra`` as JSON text).

        The one place episode rows are made; ``ctx.record_episode`` calls it directly, without the two sides'
        accumulators, since an algorithm that simulates its own episodes may report thousands a second.
        """
        key = (self.mode, agent)
        ep = self.counters.get(key, 0) + 1
        self.counters[key] = ep
        if td.n and not (math.isfinite(td.mean) and math.isfinite(td.min) and math.isfinite(td.max)):  # type: ignore[arg-type]
            self.nonfinite_td.append((self.mode, agent, ep))  # stored empty (NULL): said at the run's end
        if change is not None and not change.stored:
            self._store_change(change, ep)
        head = (self.run_id, self.mode, agent, ep)
        self.writer.add_episode(
            (*head, int(step), float(ret), int(length), td.n, td.mean, td.std, td.min, td.max, td.abs_mean,
             _bool(learning), _bool(success), _bool(terminated), wall_s, extra),
            head, rules,
        )  # fmt: skip
        if self.on_episode is not None:
            self.on_episode(EpisodeSummary(self.mode, agent, ep, float(ret), int(length), td, success, step))

    def drain(self) -> None:
        """Emit every half-closed episode (end of run or mode, crash, Ctrl-C): nothing the env finished is lost (a
        failure of the writer, e.g. a row the database refused, is left for its close to raise). Closes that do not
        match the env's episodes are noted (:meth:`_note_unmatched`)."""
        unmatched = self._note_unmatched()
        with self.writer.held_failures():
            for key, envq in list(self._env_done.items()):
                mode, slot, agent = key
                saved, self.mode = self.mode, mode
                # one episode left open gets what was reported since the last close; of several, none can be told
                side = None if key in unmatched else self._algo_open.pop(key, None)
                while envq:
                    self._emit(agent, envq.popleft(), side or AlgoSide())
                    side = None
                self.mode = saved
            for change in list(self._changes):  # its episode never ended: stored at the number it would have had
                self._store_change(change, self.finished(change.mode) + 1)
        self._env_done.clear()
        self._algo_done.clear()
        self._algo_open.clear()
        self._env_finished.clear()
        self._algo_closed.clear()

    def _note_unmatched(self) -> set[tuple[str, int, str]]:
        """Note, once per mode, closes that did not match the env's episodes (each close takes the oldest episode not
        yet closed, so TD errors went to other episodes); return the keys whose unclosed episodes get no TD then."""
        # One episode left unclosed (a run that stopped right after the env's end) keeps what was reported since the
        # last close, unnoted; several cannot be told apart. Unnoted too: a key the algorithm reported nothing of (an
        # evaluation without TD), a run the user stopped, a run that already fails on a refused close.
        if self._refused or self.stopped():
            return set()
        fewer: dict[str, list[tuple[str, int, str]]] = {}
        more: dict[str, list[tuple[str, int, str]]] = {}
        for key, envq in self._env_done.items():
            side = self._algo_open.get(key)
            if len(envq) > 1 and (self._algo_closed.get(key, 0) or (side is not None and side.reported())):
                fewer.setdefault(key[0], []).append(key)
        for key, algoq in self._algo_done.items():
            if algoq:
                more.setdefault(key[0], []).append(key)
        algo = self.plugin_names()[1]
        for mode, keys in fewer.items():
            closed, finished, agents = self._counts(keys)
            waiting = sum(len(self._env_done[k]) for k in keys)
            lost = sum(len(side.td) for k in keys if (side := self._algo_open.get(k)) is not None)
            text = (f"{algo} closed {closed} of the {finished} {mode} episodes the env finished{agents}: it must call "
                    "ctx.end_episode() once per episode")  # fmt: skip
            if closed:
                text += (f" (each call closed the oldest episode still open, so the TD statistics of the {closed} it "
                         "closed may hold other episodes' TD errors)")  # fmt: skip
            text += f"; the {waiting} it did not close are stored without TD statistics"
            if lost:
                text += (f", and the {lost} TD error{'s' if lost > 1 else ''} reported "
                         f"{'since its last close' if closed else 'for them'} are not stored")  # fmt: skip
            self.note(text)
        for mode, keys in more.items():
            closed, finished, agents = self._counts(keys)
            self.note(f"{algo} closed {closed} {mode} episode{'s' if closed > 1 else ''}{agents} but the env finished "
                      f"{finished}: it must call ctx.end_episode() once per episode (each call closes the oldest "
                      "episode not yet closed, so after an extra call every episode's TD statistics hold the TD errors "
                      "reported for the one before)")  # fmt: skip
        return {k for keys in fewer.values() for k in keys}

    def _counts(self, keys: Sequence[tuple[str, int, str]]) -> tuple[int, int, str]:
        """Closes and env ends of ``keys`` together, and `` (agent a)`` / `` (agents a, b)`` for a message."""
        closed = sum(self._algo_closed.get(k, 0) for k in keys)
        finished = sum(self._env_finished.get(k, 0) for k in keys)
        names = sorted({str(k[2]) for k in keys if k[2] != SINGLE_AGENT})
        agents = f" (agent{'s' if len(names) > 1 else ''} {', '.join(names)})" if names else ""
        return closed, finished, agents


# ---------------------------------------------------------------------------------------------
# Env wrappers
# ---------------------------------------------------------------------------------------------
def _finite(reward: Any, recorder: EpisodeRecorder, agent: str, slot: int, step: int) -> float:
    """The reward as a float; NaN or infinite is a ValueError at the step that gave it (the row's return, NOT NULL
    in the store, would be lost, and every mean over it)."""
    r = float(reward)
    if not math.isfinite(r):
        raise ValueError(
            f"{recorder.plugin_names()[0]} returned a reward of {r} at {recorder.where(agent, slot, step)}: rewards "
            "must be finite numbers, so this episode cannot be stored (the episodes before it are)"
        )
    return r


def _add_rules(side: EnvSide, info: Mapping[str, Any], recorder: EpisodeRecorder, agent: str, slot: int) -> None:
    """Scripted rules of one step info into ``side``; a value that is not a dict of rule → strength is a ValueError
    naming the key and the step."""
    rules = info.get(INFO_RULES)
    if rules:
        try:
            if not isinstance(rules, Mapping):
                raise TypeError
            side.rules.add_step(list(rules.keys()), list(rules.values()))
        except StrengthError as exc:
            raise PluginBroken(f"{recorder.plugin_names()[0]}: info['{INFO_RULES}'] at "
                               f"{recorder.where(agent, slot, side.length)}: {exc}") from None  # fmt: skip
        except (TypeError, ValueError):
            raise ValueError(
                f"{recorder.plugin_names()[0]}: info['{INFO_RULES}'] must be a dict of rule name → strength (a number, "
                f"e.g. {{'wall_hit': 1.0}}), got {type(rules).__name__} {short_repr(rules)} at "
                f"{recorder.where(agent, slot, side.length)}"
            ) from None
    if INFO_CHANGE in info:
        recorder.step_info_change(recorder.where(agent, slot, side.length))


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
        recorder.register_agents([agent])
        self._current: EnvSide | None = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        """Reset; a reported change of dynamics becomes a change event."""
        self._recorder.episode_begins()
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
        self._current = EnvSide()
        if change or (change is not None and not isinstance(change, Mapping)):
            self._current.change = self._recorder.change_started(
                change, self._recorder.where(self._agent, self._slot, 0)
            )

    def _on_step(self, reward: float, terminated: bool, truncated: bool, info: Mapping[str, Any]) -> None:
        cur = self._current
        if cur is None:
            cur = self._current = EnvSide()
        rec = self._recorder
        cur.ret += _finite(reward, rec, self._agent, self._slot, cur.length + 1)
        cur.length += 1
        rec.add_steps(1)
        if INFO_RULES in info or INFO_CHANGE in info:
            _add_rules(cur, info, rec, self._agent, self._slot)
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
        agents = list(env.possible_agents)
        recorder.register_agents([TEAM_AGENT] if team else agents, team_members=agents if team else ())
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
        self.recorder.episode_begins()
        self.recorder.stop_if_evaluating()
        obs, infos = self.env.reset(seed=seed, options=options)
        pending = None
        for agent, info in infos.items():
            change = info.get(INFO_CHANGE)
            if change or (change is not None and not isinstance(change, Mapping)):
                pending = self.recorder.change_started(change, self.recorder.where(str(agent), self.slot, 0))
                break
        names = [TEAM_AGENT] if self.team else list(self.env.agents)
        self.sides = {a: EnvSide(change=pending) for a in names}
        self.agent_returns = dict.fromkeys(self.env.agents, 0.0) if self.team else {}
        return obs, infos

    def step(self, actions: dict) -> tuple[dict, dict, dict, dict, dict]:
        """Step the game and account rewards, ends, success and scripted rules."""
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        rec = self.recorder
        rec.add_steps(len(actions) if rec.agent_steps else 1)
        if self.team:
            side = self.sides.get(TEAM_AGENT)
            if side is not None:
                for agent, reward in rewards.items():
                    r = _finite(reward, rec, TEAM_AGENT, self.slot, side.length + 1)
                    self.agent_returns[agent] = self.agent_returns.get(agent, 0.0) + r
                side.ret += float(np.mean(list(rewards.values()))) if rewards else 0.0
                side.length += 1
                for info in infos.values():
                    if INFO_RULES in info or INFO_CHANGE in info:
                        _add_rules(side, info, rec, TEAM_AGENT, self.slot)
                        if info.get(INFO_RULES):
                            break
                if not self.env.agents or all(terms.get(a, False) or truncs.get(a, False) for a in rewards):
                    info = next(iter(infos.values()), {})
                    side.success = _success(info)
                    side.terminated = any(terms.values())
                    del self.sides[TEAM_AGENT]
                    self.recorder.env_end(TEAM_AGENT, self.slot, side)
                    self._agent_rows(side)
            return obs, rewards, terms, truncs, infos
        for agent, reward in rewards.items():
            side = self.sides.get(agent)
            if side is None:
                continue
            side.ret += _finite(reward, rec, agent, self.slot, side.length + 1)
            side.length += 1
            info = infos.get(agent, {})
            if INFO_RULES in info or INFO_CHANGE in info:
                _add_rules(side, info, rec, agent, self.slot)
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
