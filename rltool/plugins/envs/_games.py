"""Shared machinery of the differential games: schedules of changing dynamics, seeds, a PettingZoo env.

Each game module supplies plain-Python dynamics (``start``, ``step``, ``observe``) that work on float64 arrays
with scalar math only, so the same functions run in the reference env here and, compiled with numba, in the
fast FACL kernel. A step function returns one of :data:`RUNNING`, :data:`TERMINATED`, :data:`TRUNCATED`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from numba.extending import register_jitable
from pettingzoo import ParallelEnv

from rltool.api import INFO_CHANGE, INFO_RULES, INFO_SUCCESS, Budget, EnvPlugin, out_of_range, range_text
from rltool.errors import ParamError

RUNNING = 0
TERMINATED = 1
TRUNCATED = 2

#: Layout of the ``flags`` array a step function fills: success of agent 0/1 if the episode ended now,
#: then the strength of the game's scripted rule for agent 0/1 on this step.
FLAG_SUCCESS = 0
FLAG_RULE = 2
N_FLAGS = 4


# ---------------------------------------------------------------------------------------
# Schedules
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Schedule:
    """When the dynamics change: scripted ``{episode: {param: value}}`` or periodic random draws.

    Episodes are 1-based. A periodic schedule keeps the nominal values for the first ``every`` episodes and
    draws new values at episodes ``1 + k*every`` (k ≥ 1) from ``regimes[(k-1) % len(regimes)]``, each a
    ``{param: (lo, hi)}`` of uniform ranges, with a generator seeded by ``(seed, k)`` only (stateless).
    """

    scripted: tuple[tuple[int, tuple[tuple[str, float], ...]], ...] = ()
    every: int = 0
    seed: int = 0
    regimes: tuple[tuple[tuple[str, float, float], ...], ...] = ()

    def values_at(self, episode: int, nominal: Mapping[str, float]) -> dict[str, float]:
        """The changeable parameters in force during ``episode`` (1-based)."""
        values = dict(nominal)
        for start, changes in self.scripted:
            if start > episode:
                break
            values.update(changes)
        if self.every > 0 and self.regimes:
            k = (episode - 1) // self.every
            if k >= 1:
                rng = np.random.default_rng([self.seed, k])
                for name, lo, hi in self.regimes[(k - 1) % len(self.regimes)]:
                    values[name] = float(rng.uniform(lo, hi))
        return values

    def change_at(self, episode: int, nominal: Mapping[str, float]) -> dict[str, float]:
        """The parameters whose values differ in ``episode`` from the episode before (episode 0 = nominal)."""
        now = self.values_at(episode, nominal)
        before = self.values_at(episode - 1, nominal) if episode > 1 else dict(nominal)
        return {k: v for k, v in now.items() if before.get(k) != v}

    def change_episodes(self, last: int, nominal: Mapping[str, float]) -> list[int]:
        """Episodes in ``1..last`` at which some parameter takes a new value."""
        starts = {e for e, _ in self.scripted if e <= last}
        if self.every > 0 and self.regimes:
            starts.update(range(1 + self.every, last + 1, self.every))
        return sorted(e for e in starts if self.change_at(e, nominal))


def parse_schedule(
    raw: Mapping[str, Any], changeable: Mapping[str, tuple[float, float]], *, default_seed: int = 0
) -> Schedule:
    """Validate a ``schedule`` Param value against the game's changeable parameters.

    ``changeable`` maps each parameter that may change to its default random range.
    """
    if not raw:
        return Schedule()
    allowed = ", ".join(changeable)
    if "every" in raw:
        unknown = set(raw) - {"every", "seed", "ranges", "regimes"}
        if unknown:
            raise ParamError(
                f"schedule: unknown key(s) {sorted(unknown)}; periodic keys: every, seed, ranges, regimes"
            )
        every = raw["every"]
        if not isinstance(every, int) or isinstance(every, bool) or every < 1:
            raise ParamError(f"schedule.every={every!r}: expected an integer ≥ 1")
        if "ranges" in raw and "regimes" in raw:
            raise ParamError("schedule: give either 'ranges' or 'regimes', not both")
        if "regimes" in raw:
            regimes_raw = list(raw["regimes"]) if isinstance(raw["regimes"], list | tuple) else [raw["regimes"]]
            if not regimes_raw:
                raise ParamError("schedule.regimes is empty: give at least one {param: [lo, hi]} table to draw from")
        else:
            regimes_raw = [raw.get("ranges", {k: list(v) for k, v in changeable.items()})]
        regimes = tuple(_parse_ranges(r, changeable, allowed) for r in regimes_raw)
        seed = raw.get("seed", default_seed)
        if not isinstance(seed, int) or isinstance(seed, bool):
            raise ParamError(f"schedule.seed={seed!r}: expected an integer")
        return Schedule(every=every, seed=seed, regimes=regimes)
    scripted = []
    keys: dict[int, Any] = {}  # episode → the key that named it: two spellings of one episode are refused
    for key, changes in raw.items():
        try:
            episode = int(key)
        except (TypeError, ValueError):
            raise ParamError(
                f"schedule key {key!r}: expected a 1-based episode number (scripted) or 'every' (periodic)"
            ) from None
        if episode < 1:
            raise ParamError(f"schedule key {key!r}: episodes are numbered from 1")
        if episode in keys:
            raise ParamError(f"schedule keys {keys[episode]!r} and {key!r} both name episode {episode}; give each "
                             "episode once, with all its changes in one table")  # fmt: skip
        keys[episode] = key
        if not isinstance(changes, Mapping) or not changes:
            raise ParamError(
                f"schedule[{key}]={changes!r}: expected a table of new values, e.g. {{'m': 0.5}}"
            )
        items = []
        for name, value in changes.items():
            if name not in changeable:
                raise ParamError(f"schedule[{key}]: '{name}' cannot change; changeable: {allowed}")
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ParamError(f"schedule[{key}].{name}={value!r}: expected a number")
            items.append((name, float(value)))
        scripted.append((episode, tuple(items)))
    return Schedule(scripted=tuple(sorted(scripted)))


def _parse_ranges(
    raw: Any, changeable: Mapping[str, tuple[float, float]], allowed: str
) -> tuple[tuple[str, float, float], ...]:
    if not isinstance(raw, Mapping) or not raw:
        raise ParamError(f"schedule range table {raw!r}: expected {{param: [lo, hi]}}")
    out = []
    for name, bounds in raw.items():
        if name not in changeable:
            raise ParamError(f"schedule range '{name}' cannot change; changeable: {allowed}")
        try:
            lo, hi = (float(b) for b in bounds)
        except (TypeError, ValueError):
            raise ParamError(f"schedule range {name}={bounds!r}: expected [lo, hi]") from None
        if lo > hi:
            raise ParamError(f"schedule range {name}=[{lo}, {hi}]: lo must not exceed hi")
        out.append((name, lo, hi))
    return tuple(out)


# ---------------------------------------------------------------------------------------
# The games as data
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GameDynamics:
    """One game: its agents, spaces and plain-Python dynamics on float64 arrays.

    ``physics(values) -> np.ndarray`` packs the physical constants (after schedule changes) into the vector
    the other functions read; ``start(rng, phys) -> state``; ``step(state, actions, phys, rewards, flags)
    -> status`` advances ``state`` in place; ``observe(state, phys, obs)`` fills ``obs`` (2, obs_dim).
    """

    name: str
    agents: tuple[str, str]
    obs_low: tuple[float, ...]
    obs_high: tuple[float, ...]
    action_low: float
    action_high: float
    rule_name: str | None
    physics: Callable[[Mapping[str, float]], np.ndarray]
    start: Callable[[np.random.Generator, np.ndarray], np.ndarray]
    step: Callable[..., int]
    observe: Callable[[np.ndarray, np.ndarray, np.ndarray], None]

    @property
    def obs_dim(self) -> int:
        """Observation length per agent."""
        return len(self.obs_low)


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of 1-based ``episode`` of a run seeded ``seed``: the same in every engine."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


@register_jitable
def wrap_angle(theta: float) -> float:
    """``theta`` wrapped to [-π, π)."""
    return (theta + math.pi) % (2.0 * math.pi) - math.pi


class GameEnv(ParallelEnv):
    """A PettingZoo parallel env over a :class:`GameDynamics`, reporting changes, success and scripted rules.

    It counts its own episodes (1-based, one per ``reset``) to apply the schedule, so the values in force
    follow the episode number exactly as in the compiled FACL kernel.
    """

    metadata = {"render_modes": [], "is_parallelizable": True}

    def __init__(
        self,
        game: GameDynamics,
        nominal: Mapping[str, float],
        schedule: Schedule,
        *,
        seed: int | None = None,
    ) -> None:
        self.game = game
        self.metadata = {**GameEnv.metadata, "name": game.name}
        self.possible_agents = list(game.agents)
        self.agents: list[str] = []
        self.nominal = dict(nominal)
        self.schedule = schedule
        self.episode = 0
        self._rng = np.random.default_rng(seed)
        box = spaces.Box(np.array(game.obs_low), np.array(game.obs_high), dtype=np.float64)
        act = spaces.Box(game.action_low, game.action_high, shape=(1,), dtype=np.float64)
        self._obs_spaces = {a: box for a in game.agents}
        self._act_spaces = {a: act for a in game.agents}
        self._phys = game.physics(self.nominal)
        self._state = np.zeros(0)
        self._obs = np.zeros((2, game.obs_dim))
        self._rewards = np.zeros(2)
        self._flags = np.zeros(N_FLAGS)
        self._actions = np.zeros(2)

    def observation_space(self, agent: str) -> spaces.Box:
        """Observation space of ``agent``."""
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """Action space of ``agent`` (one continuous control)."""
        return self._act_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Start the next episode; its reset info carries the schedule change, if any."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.episode += 1
        values = self.schedule.values_at(self.episode, self.nominal)
        change = self.schedule.change_at(self.episode, self.nominal)
        self._phys = self.game.physics(values)
        self._state = self.game.start(self._rng, self._phys)
        self.agents = list(self.possible_agents)
        infos: dict[str, dict] = {a: {} for a in self.agents}
        if change:
            for a in self.agents:
                infos[a][INFO_CHANGE] = dict(change)
        return self._observations(), infos

    def step(self, actions: Mapping[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Advance one step with each agent's scalar control."""
        for i, a in enumerate(self.possible_agents):
            self._actions[i] = float(np.asarray(actions[a], dtype=np.float64).reshape(-1)[0])
        status = self.game.step(self._state, self._actions, self._phys, self._rewards, self._flags)
        obs = self._observations()
        done = status != RUNNING
        rewards, terms, truncs, infos = {}, {}, {}, {}
        for i, a in enumerate(self.possible_agents):
            rewards[a] = float(self._rewards[i])
            terms[a] = status == TERMINATED
            truncs[a] = status == TRUNCATED
            info: dict[str, Any] = {}
            strength = float(self._flags[FLAG_RULE + i])
            if self.game.rule_name is not None and strength > 0.0:
                info[INFO_RULES] = {self.game.rule_name: strength}
            if done:
                info[INFO_SUCCESS] = bool(self._flags[FLAG_SUCCESS + i] > 0.0)
            infos[a] = info
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def state(self) -> np.ndarray:
        """The full game state (a copy)."""
        return self._state.copy()

    @property
    def physics_vector(self) -> np.ndarray:
        """The physical constants in force this episode (a copy)."""
        return self._phys.copy()

    def _observations(self) -> dict[str, np.ndarray]:
        self.game.observe(self._state, self._phys, self._obs)
        return {a: self._obs[i].copy() for i, a in enumerate(self.possible_agents)}


# ---------------------------------------------------------------------------------------
# Params of a game with a schedule
# ---------------------------------------------------------------------------------------
class ScheduledParams:
    """Mixin for a game's Params: the changeable parameters, their nominal values and the parsed schedule.

    The dataclass mixing it in (listed before ``Params`` in its bases, so that :meth:`check` runs both)
    declares the changeable parameters as fields and a ``schedule`` dict field.
    """

    #: Changeable parameter → default (lo, hi) of its periodic random draws.
    CHANGEABLE: dict[str, tuple[float, float]] = {}
    #: For games whose periodic schedule alternates between regimes by default.
    DEFAULT_REGIMES: tuple[dict[str, tuple[float, float]], ...] = ()

    def nominal(self) -> dict[str, float]:
        """The changeable parameters' values before any schedule change."""
        return {name: float(getattr(self, name)) for name in self.CHANGEABLE}

    def parsed_schedule(self) -> Schedule:
        """The validated schedule (raises ParamError naming the bad entry)."""
        raw = dict(getattr(self, "schedule"))  # noqa: B009 - the field lives on the dataclass
        if "every" in raw and "ranges" not in raw and "regimes" not in raw and self.DEFAULT_REGIMES:
            raw["regimes"] = [dict(r) for r in self.DEFAULT_REGIMES]
        return parse_schedule(raw, self.CHANGEABLE)

    def check_schedule(self) -> None:
        """Validate the schedule; its values must lie in the changed field's declared range, as a --set would."""
        sched = self.parsed_schedule()
        user_ranges = any(k in getattr(self, "schedule") for k in ("ranges", "regimes"))  # noqa: B009
        fields = {f.name: f.metadata for f in dataclasses.fields(self)}  # type: ignore[arg-type]
        values = [(f"schedule[{ep}].{name}", name, v) for ep, items in sched.scripted for name, v in items]
        if user_ranges:
            values += [(f"schedule range {name}", name, b) for regime in sched.regimes for name, *bs in regime
                       for b in bs]  # fmt: skip
        for where, name, value in values:
            rng = fields.get(name, {}).get("range") or (None, None)
            open_lo = bool(fields.get(name, {}).get("exclusive_lo", False))
            if out_of_range(value, rng, exclusive_lo=open_lo):
                valid = range_text(rng, exclusive_lo=open_lo)
                raise ParamError(f"{self.value_text(where, value)} is out of range; {name} must be {valid}")

    def check(self) -> None:
        """Ranges and choices of the fields (``Params.check``, next in the MRO), at least one step per
        episode, then the schedule."""
        super().check()  # type: ignore[misc]
        duration, dt = getattr(self, "duration", None), getattr(self, "dt", None)
        if duration is not None and dt and round(duration / dt) < 1:
            raise ParamError(f"duration={duration} with dt={dt} leaves no step per episode; duration must be ≥ dt")
        self.check_schedule()


class GamePlugin(EnvPlugin):
    """Base of the game plugins: a :class:`GameEnv` from the game's dynamics and the params' schedule."""

    multi_agent = True

    @staticmethod
    def dynamics(params: Any) -> GameDynamics:
        """The game's dynamics for ``params`` (set by each game)."""
        raise NotImplementedError

    def make(self, params: Any, *, seed: int | None = None, render_mode: str | None = None) -> GameEnv:
        """A two-agent PettingZoo parallel env with the params' nominal values and schedule."""
        return GameEnv(self.dynamics(params), params.nominal(), params.parsed_schedule(), seed=seed)

    def run_notes(self, params: Any, budget: Budget) -> list[str]:
        """Scheduled changes the episode budget never reaches: valid, but the run will not have them."""
        last = budget.episodes
        if last is None:
            return []
        sched = params.parsed_schedule()
        notes = []
        late = [e for e, _ in sched.scripted if e > last]
        if late:
            at = f"change at episode {late[0]} lies" if len(late) == 1 else \
                f"changes at episodes {', '.join(map(str, late))} lie"
            notes.append(f"schedule {at} beyond the budget of {last} episodes: "
                         f"{'it' if len(late) == 1 else 'they'} will not happen")  # fmt: skip
        if sched.every and sched.regimes and 1 + sched.every > last:
            notes.append(f"schedule changes every {sched.every} episodes, first at episode {1 + sched.every}, "
                         f"beyond the budget of {last} episodes: none will happen")  # fmt: skip
        return notes
