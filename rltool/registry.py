"""Plugin discovery through entry points: metadata first, import only when a plugin is used.

Groups: ``rltool.envs``, ``rltool.algos``, ``rltool.detectors``.  The entry-point name is the
plugin id.  A plugin that fails to import, or whose ``Params`` break the contract (:func:`rltool.api.check_params`),
is kept with its error and breaks nothing else; a name that two entry points register with different targets is
used by neither (which one won would depend on the order of ``sys.path``), nor is an env plugin's name that is also a
registered gymnasium id (a stored run's env would name two envs).  ``RLTOOL_DISABLE_PLUGINS=a,b`` skips named plugins;
``PACKAGE:NAME`` skips only that package's registration of a name.  Any registered gymnasium id works as an env
without a plugin.
"""

from __future__ import annotations

import difflib
import os
import re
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
    #: The whole traceback of an import error (None for a contract error).
    error_detail: str | None = None
    #: Where the error happened, for the plugin's author: ``file:line in function: source line`` of the innermost
    #: frame inside the plugin's own package (a syntax error's line; a Params field's), or None.
    error_where: str | None = None
    #: The other entry points registering this name with another target (then neither is used).
    clashes: list[PluginInfo] = field(default_factory=list, repr=False)
    #: An env plugin whose name is also a registered gymnasium id (then neither is used); set by :func:`get` and
    #: :func:`mark_gym_clashes`, which look the ids up (discovery imports no env library).
    gym_clash: bool = False

    def load(self) -> Any:
        """The plugin class or factory; raises :class:`PluginBroken` with the import or contract error, or when
        another entry point registers the same name."""
        if self.clashes:
            raise PluginBroken(self.clash_message())
        if self.gym_clash:
            raise PluginBroken(self.gym_clash_message())
        if self._obj is not None:
            return self._obj
        if self.error is not None:
            raise PluginBroken(self.broken_message())
        try:
            assert self.entry_point is not None
            obj = self.entry_point.load()
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not break the CLI
            self.error = f"{type(exc).__name__}: {exc}"
            self.error_detail = traceback.format_exc()
            self.error_where = where_raised(exc, self.value.split(":")[0].split(".")[0])
            raise PluginBroken(self.broken_message()) from None
        self._check_kind(obj)
        self._check_params(obj)
        self._check_methods(obj)
        self._obj = obj
        return obj

    def _contract_error(self, message: str, obj: Any = None) -> PluginBroken:
        """Mark the plugin broken by ``message`` (where: the definition of class ``obj``, when given and found)."""
        self.error = message
        self.error_where = _defined_at(obj) if obj is not None else None
        return PluginBroken(self.broken_message())

    def _check_kind(self, obj: Any) -> None:
        """An env or algo entry point must name a subclass of :class:`rltool.api.EnvPlugin` or
        :class:`rltool.api.AlgoPlugin`: rltool calls its ``Params``, ``make``/``train`` and the base's defaults."""
        from rltool import api

        base = {"env": api.EnvPlugin, "algo": api.AlgoPlugin}.get(self.kind)
        if base is None or (isinstance(obj, type) and issubclass(obj, base)):
            return  # detectors are checked where they are used
        what = _what_is(obj)
        if self.kind == "env" and _is_gym_env_class(obj):
            hint = "wrap it in an EnvPlugin subclass whose make() returns it"
        else:
            hint = f"point the entry point at a class deriving from rltool.api.{base.__name__}"
        raise self._contract_error(f"the entry point names {what}, not a subclass of rltool.api.{base.__name__}; "
                                   f"{hint}")  # fmt: skip

    def _check_methods(self, obj: Any) -> None:
        """An env plugin must override ``make``, an algo plugin ``train`` (the base's only raise
        NotImplementedError), and an algo's ``supports`` must be an :class:`rltool.api.Supports`."""
        from rltool import api

        if self.kind == "env" and obj.make is api.EnvPlugin.make:
            raise self._contract_error(f"{obj.__name__} does not implement make(params, *, seed=None, "
                                       "render_mode=None), which builds its env", obj)  # fmt: skip
        if self.kind == "algo":
            if obj.train is api.AlgoPlugin.train:
                raise self._contract_error(f"{obj.__name__} does not implement train(ctx, params)", obj)
            if not isinstance(obj.supports, api.Supports):
                raise self._contract_error(f"{obj.__name__}.supports is {_what_is(obj.supports)}, not an "
                                           "rltool.api.Supports", obj)  # fmt: skip

    def _check_params(self, obj: Any) -> None:
        """Mark the plugin broken when its ``Params`` class breaks the contract (a default of the wrong type or out
        of its range, an annotated attribute that is no field): every run would store or refuse it."""
        from rltool.api import Params, check_params
        from rltool.errors import ParamError

        params_cls = getattr(obj, "Params", None)
        if not (isinstance(params_cls, type) and issubclass(params_cls, Params)):
            if self.kind not in ("env", "algo"):
                return  # detectors take keyword arguments
            plain = isinstance(params_cls, type)
            hint = (f"derive it from rltool.api.Params (class {params_cls.__name__}(Params), with @dataclass)" if plain
                    else "set it to a dataclass deriving from rltool.api.Params (or leave it out: no parameters)")
            raise self._contract_error(f"{obj.__name__}.Params is {_what_is(params_cls)}, not a subclass of "
                                       f"rltool.api.Params; {hint}", obj)  # fmt: skip
        try:
            check_params(params_cls)
        except ParamError as exc:
            self.error, self.error_where = str(exc), getattr(exc, "where", None)
            raise PluginBroken(self.broken_message()) from None
        except Exception as exc:  # noqa: BLE001 - an annotation that does not resolve, a default that raises
            self.error = f"{type(exc).__name__} in {params_cls.__name__}: {exc}"
            self.error_detail = traceback.format_exc()
            self.error_where = where_raised(exc, self.value.split(":")[0].split(".")[0])
            raise PluginBroken(self.broken_message()) from None

    def broken_message(self) -> str:
        """One line naming the plugin, its package and the error."""
        return f"{self.kind} plugin '{self.name}' ({self.package} {self.version}) is broken: {self.error}"

    def gym_clash_message(self) -> str:
        """One line saying that this env plugin's name is also a gymnasium id, and what to do."""
        from importlib.metadata import version

        import gymnasium as gym

        target = gym.spec(self.name).entry_point
        return (f"env name '{self.name}' is both a gymnasium id (gymnasium {version('gymnasium')}: {target}) and an "
                f"env plugin of {self.package} {self.version} ({self.value}); rltool uses neither: rename the plugin's "
                f"entry point, or disable it (RLTOOL_DISABLE_PLUGINS={_norm(self.package)}:{self.name}) to run "
                "gymnasium's env")  # fmt: skip

    def registrations(self) -> list[PluginInfo]:
        """This entry point and those registering the same name with other targets, by package and target."""
        return sorted([self, *self.clashes], key=lambda i: (i.package.lower(), i.value))

    def clash_message(self) -> str:
        """One line naming every package that registers this name, and what to do."""
        regs = ", ".join(f"{i.package} {i.version} ({i.value})" for i in self.registrations())
        return (f"{self.kind} name '{self.name}' is registered by {len(self.clashes) + 1} entry points: {regs}; "
                "rltool uses none of them: uninstall one of the packages, rename its entry point, or disable one "
                f"registration (RLTOOL_DISABLE_PLUGINS={_norm(self.registrations()[0].package)}:{self.name})")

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
    """The entries of ``RLTOOL_DISABLE_PLUGINS`` as written: ``NAME`` (every registration of that name) or
    ``PACKAGE:NAME`` (that package's only, e.g. to use the other side of a clash)."""
    raw = os.environ.get("RLTOOL_DISABLE_PLUGINS", "")
    return {p.strip() for p in raw.split(",") if p.strip()}


def _norm(package: str) -> str:
    """A distribution name as pip compares them (``My_Pkg`` is ``my-pkg``)."""
    return re.sub(r"[-_.]+", "-", package).lower()


def _entry_matches(entry: str, name: str, package: str) -> bool:
    """Whether a ``RLTOOL_DISABLE_PLUGINS`` entry (``NAME`` or ``PACKAGE:NAME``) names ``package``'s ``name``."""
    pkg, sep, bare = entry.partition(":")
    return (bare == name and _norm(pkg) == _norm(package)) if sep else entry == name


def is_disabled(name: str, package: str) -> bool:
    """Whether ``RLTOOL_DISABLE_PLUGINS`` skips ``package``'s registration of ``name``."""
    return any(_entry_matches(entry, name, package) for entry in disabled())


def _package_of(ep: EntryPoint) -> str:
    return ep.dist.metadata["Name"] if ep.dist is not None else "?"


def disabled_message(name: str, kind: str | None = None) -> str | None:
    """What to say of ``name`` when ``RLTOOL_DISABLE_PLUGINS`` hides an installed plugin of that name (of ``kind``,
    or of any kind), so that it is not reported as unknown; None when it hides none."""
    for k in [kind] if kind else list(GROUPS):
        if any(ep.name == name and is_disabled(ep.name, _package_of(ep)) for ep in entry_points(group=GROUPS[k])):
            return (f"{k} plugin '{name}' is installed but disabled by RLTOOL_DISABLE_PLUGINS="
                    f"{os.environ.get('RLTOOL_DISABLE_PLUGINS', '')} (take it out of that list to use it)")
    return None


def disabled_unknown() -> list[tuple[str, str]]:
    """The entries of ``RLTOOL_DISABLE_PLUGINS`` that match no installed plugin, each with a did-you-mean hint."""
    installed = [(ep.name, _package_of(ep)) for group in GROUPS.values() for ep in entry_points(group=group)]
    spelled = {name for name, _ in installed} | {f"{_norm(pkg)}:{name}" for name, pkg in installed}
    unknown = [e for e in disabled() if not any(_entry_matches(e, name, pkg) for name, pkg in installed)]
    return [(entry, f"; did you mean '{close[0]}'?" if (close := difflib.get_close_matches(entry, spelled, n=1))
             else "") for entry in sorted(unknown)]  # fmt: skip


def discover(kind: str) -> dict[str, PluginInfo]:
    """All plugins of ``kind`` ('env', 'algo', 'detector') from entry-point metadata only."""
    group = GROUPS[kind]
    found: dict[str, PluginInfo] = {}
    for ep in entry_points(group=group):
        package = _package_of(ep)
        if is_disabled(ep.name, package):
            continue
        info = PluginInfo(
            name=ep.name,
            kind=kind,
            value=ep.value,
            package=package,
            version=ep.dist.version if ep.dist is not None else "?",
            entry_point=ep,
        )
        first = found.setdefault(ep.name, info)
        if first is not info and info.value not in {i.value for i in first.registrations()}:
            first.clashes.append(info)  # the same target twice (a package on the path twice) is no clash
    for first in found.values():
        for other in first.clashes:  # each registration knows the others, so that any row can say so
            other.clashes = [i for i in first.registrations() if i is not other]
    return dict(sorted(found.items()))


def discover_all() -> list[PluginInfo]:
    """Every registration of every kind, sorted by kind then name: a name two entry points register is listed
    once per entry point (each with its ``clashes``)."""
    return [reg for kind in GROUPS for info in discover(kind).values() for reg in info.registrations()]


def where_raised(exc: BaseException, package: str) -> str | None:
    """``file:line in function: source`` of the innermost traceback frame in ``package`` (the plugin's top-level
    module), or the offending line of a syntax error; None when the error arose outside it (a wrong entry point)."""
    if isinstance(exc, SyntaxError) and exc.filename:
        return f"{exc.filename}:{exc.lineno}: {(exc.text or '').strip()}"
    where = None
    tb = exc.__traceback__.tb_next if exc.__traceback__ is not None else None  # the first frame is the caller's
    while tb is not None:
        module = str(tb.tb_frame.f_globals.get("__name__", ""))
        if module == package or module.startswith(package + "."):
            where = tb
        tb = tb.tb_next
    if where is None:
        return None
    frame = traceback.extract_tb(where, limit=1)[0]
    return f"{frame.filename}:{frame.lineno} in {frame.name}: {(frame.line or '').strip()}"


def mark_gym_clashes(infos: list[PluginInfo], ids: set[str]) -> None:
    """Mark the env plugins whose name is one of the gymnasium ``ids`` (used by neither, as a clash is)."""
    for info in infos:
        if info.kind == "env" and info.name in ids:
            info.gym_clash = True


def _defined_at(obj: Any) -> str | None:
    """``file:line: class X(...):`` where class ``obj`` is defined, or None (no source, not a class)."""
    import inspect

    try:
        lines, start = inspect.getsourcelines(obj)
        path = inspect.getsourcefile(obj)
    except (OSError, TypeError):
        return None
    return f"{path}:{start}: {lines[0].strip()}" if lines else None


def _what_is(obj: Any) -> str:
    """How an error names what a plugin gave: ``None``, ``the class X``, ``the function f``, ``a str``."""
    import inspect

    if obj is None:
        return "None"
    if isinstance(obj, type):
        return f"the class {obj.__module__}.{obj.__qualname__}"
    if inspect.isfunction(obj) or inspect.isbuiltin(obj):
        return f"the function {obj.__module__}.{obj.__qualname__}"
    return f"a {type(obj).__name__}"


def _is_gym_env_class(obj: Any) -> bool:
    """Whether ``obj`` is a gymnasium Env or PettingZoo ParallelEnv class (imports neither unless loaded)."""
    import sys

    bases = [getattr(sys.modules.get(m), n, None) for m, n in (("gymnasium", "Env"), ("pettingzoo", "ParallelEnv"))]
    return isinstance(obj, type) and any(isinstance(b, type) and issubclass(obj, b) for b in bases)


def _gym_ids() -> list[str]:
    import gymnasium as gym

    return list(gym.envs.registry.keys())


def get(kind: str, name: str) -> PluginInfo:
    """The plugin ``name`` of ``kind``; raises :class:`PluginNotFound` with the closest match."""
    plugins = discover(kind)
    if name in plugins:
        info = plugins[name]
        if kind == "env" and not info.clashes:
            mark_gym_clashes([info], set(_gym_ids()))
        return info
    ids = _gym_ids() if kind == "env" else []
    if name in ids:  # a plugin of that name disabled, or none: gymnasium's env
        return gym_plugin_info(name)
    hidden = disabled_message(name, kind)
    if hidden:
        raise PluginNotFound(hidden, kind)
    if kind == "env":
        candidates = list(plugins) + ids
    else:
        candidates = list(plugins)
    raise PluginNotFound(not_found_message(kind, name, candidates), kind)


#: Packages that register well-known gymnasium id namespaces, for the message when none of their ids is registered.
NAMESPACE_PACKAGES = {"ALE": "ale-py", "MiniGrid": "minigrid", "BabyAI": "minigrid", "MetaWorld": "metaworld"}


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
        namespace = name.partition("/")[0] if "/" in name else ""
        if namespace and not any(c.startswith(namespace + "/") for c in candidates):
            provider = NAMESPACE_PACKAGES.get(namespace)
            msg += (f"; no gymnasium id under '{namespace}/' is registered here: they are registered when the package "
                    f"that provides them{f' ({provider})' if provider else ''} is imported, so install it and run "
                    "them through an env plugin that imports it (docs/PLUGINS.md)")  # fmt: skip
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
