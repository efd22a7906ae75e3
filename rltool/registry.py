"""Plugin discovery through entry points: metadata first, import only when a plugin is used.

Groups: ``rltool.envs``, ``rltool.algos``, ``rltool.detectors``.  The entry-point name is the
plugin id.  A plugin that fails to import is kept with its error and breaks nothing else;
``RLTOOL_DISABLE_PLUGINS=a,b`` skips named plugins.  Any registered gymnasium id works as an
env without a plugin.
"""

from __future__ import annotations

import difflib
import os
import traceback
from dataclasses import dataclass, field
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from rltool.errors import PluginBroken, PluginNotFound

GROUPS = {"env": "rltool.envs", "algo": "rltool.algos", "detector": "rltool.detectors"}


@dataclass
class PluginInfo:
    """One discovered plugin; ``load()`` imports it on first use and remembers a failure."""

    name: str
    kind: str
    value: str
    package: str
    version: str
    entry_point: EntryPoint | None = None
    _obj: Any = field(default=None, repr=False)
    error: str | None = None
    error_detail: str | None = None

    def load(self) -> Any:
        """The plugin class or factory; raises :class:`PluginBroken` with the import error."""
        if self._obj is not None:
            return self._obj
        if self.error is not None:
            raise PluginBroken(self.broken_message())
        try:
            assert self.entry_point is not None
            self._obj = self.entry_point.load()
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not break the CLI
            self.error = f"{type(exc).__name__}: {exc}"
            self.error_detail = traceback.format_exc()
            raise PluginBroken(self.broken_message()) from None
        return self._obj

    def broken_message(self) -> str:
        """One line naming the plugin, its package and the error."""
        return f"{self.kind} plugin '{self.name}' ({self.package} {self.version}) is broken: {self.error}"

    def instance(self) -> Any:
        """A fresh instance of the plugin class (or the factory's product)."""
        obj = self.load()
        return obj() if callable(obj) else obj

    def description(self) -> str:
        """The plugin's description, or its docstring's first paragraph on one line (a first line alone could stop
        mid-sentence); imports the plugin."""
        obj = self.load()
        text = getattr(obj, "description", "") or (obj.__doc__ or "")
        first = text.strip().split("\n\n")[0]
        return " ".join(line.strip() for line in first.splitlines())


def disabled() -> set[str]:
    """Plugin names listed in ``RLTOOL_DISABLE_PLUGINS``."""
    raw = os.environ.get("RLTOOL_DISABLE_PLUGINS", "")
    return {p.strip() for p in raw.split(",") if p.strip()}


def discover(kind: str) -> dict[str, PluginInfo]:
    """All plugins of ``kind`` ('env', 'algo', 'detector') from entry-point metadata only."""
    group = GROUPS[kind]
    skip = disabled()
    found: dict[str, PluginInfo] = {}
    for ep in entry_points(group=group):
        if ep.name in skip:
            continue
        dist = ep.dist
        found[ep.name] = PluginInfo(
            name=ep.name,
            kind=kind,
            value=ep.value,
            package=dist.metadata["Name"] if dist is not None else "?",
            version=dist.version if dist is not None else "?",
            entry_point=ep,
        )
    return dict(sorted(found.items()))


def discover_all() -> list[PluginInfo]:
    """Every plugin of every kind, sorted by kind then name."""
    return [info for kind in GROUPS for info in discover(kind).values()]


def _gym_ids() -> list[str]:
    import gymnasium as gym

    return list(gym.envs.registry.keys())


def get(kind: str, name: str) -> PluginInfo:
    """The plugin ``name`` of ``kind``; raises :class:`PluginNotFound` with the closest match."""
    plugins = discover(kind)
    if name in plugins:
        return plugins[name]
    if kind == "env":
        ids = _gym_ids()
        if name in ids:
            return gym_plugin_info(name)
        candidates = list(plugins) + ids
    else:
        candidates = list(plugins)
    raise PluginNotFound(not_found_message(kind, name, candidates))


def not_found_message(kind: str, name: str, candidates: list[str]) -> str:
    """'unknown env X; did you mean Y?' with the valid names when there are few."""
    close = difflib.get_close_matches(name, candidates, n=1, cutoff=0.6)
    if not close:
        lowered = {c.lower(): c for c in candidates}
        close = difflib.get_close_matches(name.lower(), list(lowered), n=1, cutoff=0.6)
        close = [lowered[c] for c in close]
    msg = f"unknown {kind} '{name}'"
    if close:
        msg += f"; did you mean '{close[0]}'?"
    if kind == "env":
        msg += " (rltool env plugins, or any registered gymnasium id; see 'rltool plugins')"
    else:
        msg += f" (valid: {', '.join(candidates)})"
    return msg


def gym_ids() -> list[str]:
    """Every registered gymnasium environment id (the names a plain gymnasium env is run by)."""
    return list(_gym_ids())


def gym_plugin_info(env_id: str) -> PluginInfo:
    """A PluginInfo for a plain gymnasium id, served by :class:`rltool.gym_env.GymEnv`."""
    from importlib.metadata import version

    from rltool.gym_env import GymEnv

    info = PluginInfo(name=env_id, kind="env", value="gymnasium", package="gymnasium", version=version("gymnasium"))
    info._obj = lambda: GymEnv(env_id)

    def description() -> str:
        import gymnasium as gym

        return f"gymnasium environment {env_id} ({gym.spec(env_id).entry_point})"

    info.description = description  # type: ignore[method-assign]
    return info
