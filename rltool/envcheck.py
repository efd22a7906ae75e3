"""Executable env contract: same seed → same rollout, actions inside the spaces, info keys well-formed."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from rltool.api import INFO_CHANGE, INFO_RULES, EnvPlugin
from rltool.errors import PluginBroken
from rltool.stats import RuleCounter, StrengthError, typed_repr


def _rollout(plugin: EnvPlugin, seed: int, steps: int) -> list[Any]:
    from rltool.context import is_parallel_env

    env = plugin.make(plugin.Params(), seed=seed)
    trace: list[Any] = []
    try:
        if is_parallel_env(env):
            obs, infos = env.reset(seed=seed)
            spaces = {a: env.action_space(a) for a in env.possible_agents}
            for i, a in enumerate(env.possible_agents):
                spaces[a].seed(seed + i)
            trace.append({a: np.asarray(o).copy() for a, o in obs.items()})
            _check_infos(infos.values(), reset=True)
            for _ in range(steps):
                if not env.agents:
                    obs, infos = env.reset(seed=seed + 1)
                    continue
                actions = {a: spaces[a].sample() for a in env.agents}
                obs, rewards, terms, truncs, infos = env.step(actions)
                trace.append((sorted(rewards.items()), {a: np.asarray(o).copy() for a, o in obs.items()}))
                _check_infos(infos.values(), reset=False)
        else:
            obs, info = env.reset(seed=seed)
            env.action_space.seed(seed)
            trace.append(np.asarray(obs).copy())
            _check_infos([info], reset=True)
            for _ in range(steps):
                obs, reward, term, trunc, info = env.step(env.action_space.sample())
                if not env.observation_space.contains(obs):
                    raise PluginBroken(f"{type(plugin).__name__}: observation outside observation_space")
                trace.append((float(reward), np.asarray(obs).copy()))
                _check_infos([info], reset=False)
                if term or trunc:
                    obs, info = env.reset(seed=seed + 1)
    finally:
        env.close()
    return trace


def _check_infos(infos: Any, *, reset: bool) -> None:
    """Rules a dict of rule name → strength as a run takes them (finite, ≥ 0), a change a dict in a reset info only:
    else one :class:`PluginBroken` line."""
    for info in infos:
        rules = info.get(INFO_RULES)
        if rules is not None:
            if not isinstance(rules, Mapping) or not all(isinstance(k, str) for k in rules):
                raise PluginBroken(f"info['{INFO_RULES}'] must be a dict of rule name → strength, got "
                                   f"{typed_repr(rules)}")  # fmt: skip
            try:
                RuleCounter().add_step(list(rules), list(rules.values()))
            except StrengthError as exc:
                raise PluginBroken(f"info['{INFO_RULES}']: {exc}") from None
        change = info.get(INFO_CHANGE)
        if change is not None and not (reset and isinstance(change, dict)):
            raise PluginBroken(f"info['{INFO_CHANGE}'] must be a dict in the reset info, got {change!r}")


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.shape == b.shape and bool(np.array_equal(a, b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return isinstance(b, list | tuple) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def check_env_rollout(plugin: EnvPlugin, *, seed: int = 0, steps: int = 50) -> None:
    """Raise :class:`PluginBroken` unless two rollouts with the same seed and actions are identical."""
    first = _rollout(plugin, seed, steps)
    second = _rollout(plugin, seed, steps)
    if not _same(first, second):
        raise PluginBroken(f"{type(plugin).__name__}: the same seed gave two different rollouts")
