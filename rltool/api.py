"""The plugin contract: the one module a plugin author reads.

An *env plugin* turns typed ``Params`` into a ``gymnasium.Env`` (one agent) or a
``pettingzoo.ParallelEnv`` (several agents).  An *algo plugin* trains on environments it
gets from a :class:`RunContext` and reports TD errors, rule firings, metrics and events
through it.  Episodes (returns, lengths, success) are recorded by rltool around the
environment, so a plugin never writes to the store itself.

Environments talk to rltool through their ``info`` dicts (this crosses process
boundaries and needs no import of rltool):

* ``info[INFO_CHANGE] = {"m": 0.5}`` in the *reset* info: the dynamics changed for the
  episode that starts now (ground truth for change-point analysis).
* ``info[INFO_RULES] = {"wall_hit": 1.0}`` in a step info: scripted rules that fired on
  this step, with their strengths.
* ``info[INFO_SUCCESS] = True`` in the final step info: the episode was a success.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import numbers
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, Protocol, runtime_checkable

from rltool.errors import ParamError

INFO_CHANGE = "rltool.change"
INFO_RULES = "rltool.rules"
INFO_SUCCESS = "is_success"

#: Event kinds the analysis layer understands.
EVENT_CHANGE = "change"  # data: the env parameters that took new values
EVENT_SWITCH = "switch"  # data: {"learning": bool, ...}
EVENT_CHECKPOINT = "checkpoint"
EVENT_STEP_UNIT = "step_unit"  # data: {"unit": "agent-steps"}: the run counts a step once per acting agent
EVENT_RESOLVED = "resolved"  # data: what params given as "auto" became when the model was built (shown by rltool show)
EVENT_LOADED = "loaded"  # data: {"param", "ref", "path", "sha256"}: a file a run started from (init_from, --from)

#: The agent name used for single-agent (gymnasium) environments.
SINGLE_AGENT = "agent"

Mode = Literal["train", "deterministic", "stochastic"]


# ---------------------------------------------------------------------------------------
# Params
# ---------------------------------------------------------------------------------------
def range_text(rng: Sequence[Any], *, exclusive_lo: bool = False) -> str:
    """A (lo, hi) range as people write it: ``≥ 0``, ``≤ 1`` or ``in [0, 1]``; with ``exclusive_lo`` the lower
    bound itself is outside it: ``> 0``, ``in (0, 1]``."""
    lo, hi = rng
    if exclusive_lo and lo is not None:
        return f"> {lo}" if hi is None else f"in ({lo}, {hi}]"
    return f"≥ {lo}" if hi is None else f"≤ {hi}" if lo is None else f"in [{lo}, {hi}]"


def out_of_range(value: Any, rng: Sequence[Any], *, exclusive_lo: bool = False) -> bool:
    """Whether ``value`` lies outside the (lo, hi) range (``exclusive_lo``: lo itself is outside too)."""
    lo, hi = rng
    below = lo is not None and (value <= lo if exclusive_lo else value < lo)
    return below or (hi is not None and value > hi)


@dataclass
class Params:
    """Base of every plugin's parameters: a dataclass whose fields are typed and defaulted.

    Document a field with ``field(default=..., metadata={"doc": "...", "range": (lo, hi)})``
    or ``metadata={"choices": (...)}``; both are checked by :meth:`from_dict`. The range is inclusive;
    ``"exclusive_lo": True`` leaves lo itself out (a value that divides: ``> 0``).
    """

    @classmethod
    def describe(cls) -> list[dict[str, Any]]:
        """One dict per field: name, type, default, doc (for ``rltool plugins show``)."""
        hints = typing.get_type_hints(cls)
        out = []
        for f in dataclasses.fields(cls):
            out.append(
                {
                    "name": f.name,
                    "type": _type_name(hints.get(f.name, Any)),
                    "default": _default_of(f),
                    "doc": f.metadata.get("doc", ""),
                    "choices": f.metadata.get("choices"),
                    "range": f.metadata.get("range"),
                    "exclusive_lo": bool(f.metadata.get("exclusive_lo", False)),
                }
            )
        return out

    @classmethod
    def field_names(cls) -> list[str]:
        """Names of all fields, in declaration order."""
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def inherit(cls, base: Mapping[str, Any], given: Mapping[str, Any]) -> dict[str, Any]:
        """The values of a parent run's stored params ``base`` that a ``--from`` stage keeps when its own settings
        give ``given``: all of them by default; a class whose stored values derive from another param
        (cartpole-body's masses from ``body``) leaves out those that a given param derives anew."""
        return dict(base)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, owner: str = "") -> Params:
        """Build from user values (strings from ``--set`` or typed values from TOML/JSON).

        Raises :class:`ParamError` naming the field, the value and what is allowed.
        """
        names = cls.field_names()
        hints = typing.get_type_hints(cls)
        kwargs: dict[str, Any] = {}
        for key, raw in values.items():
            if key not in names:
                close = difflib.get_close_matches(key, names, n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                raise ParamError(
                    f"unknown parameter '{key}'{' for ' + owner if owner else ''}{hint} "
                    f"(valid keys: {', '.join(names) or 'none'})"
                )
            kwargs[key] = coerce(raw, hints.get(key, Any), key=key, owner=owner)
        obj = cls(**kwargs)
        if owner:
            object.__setattr__(obj, "_owner", owner)
        obj.check()
        return obj

    def check(self) -> None:
        """Check ranges and choices declared in field metadata; subclasses may add checks."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            choices = f.metadata.get("choices")
            if choices is not None and value not in choices:
                close = difflib.get_close_matches(str(value).lower(), [str(c) for c in choices], n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                raise ParamError(
                    f"{self.value_text(f.name, value)} is not allowed; choose one of {', '.join(map(str, choices))}"
                    f"{hint}"
                )
            rng = f.metadata.get("range")
            if rng is not None and value is not None:
                open_lo = bool(f.metadata.get("exclusive_lo", False))
                if out_of_range(value, rng, exclusive_lo=open_lo):
                    raise ParamError(f"{self.value_text(f.name, value)} is out of range; it must be "
                                     f"{range_text(rng, exclusive_lo=open_lo)}")

    def value_text(self, name: str, value: Any) -> str:
        """``name=value`` for an error message, with `` for PLUGIN`` when :meth:`from_dict` was told the plugin (the
        way a type error names it)."""
        owner = getattr(self, "_owner", "")
        return f"{name}={value!r}" + (f" for {owner}" if owner else "")

    def to_dict(self) -> dict[str, Any]:
        """Every field (defaults included) as JSON-ready values."""
        return {f.name: _jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}


def coerce(raw: Any, tp: Any, *, key: str, owner: str = "") -> Any:
    """Convert ``raw`` to type ``tp``; strings are parsed (``--set`` values arrive as text)."""
    where = f" for {owner}" if owner else ""

    def fail(expected: str) -> ParamError:
        return ParamError(f"{key}={raw!r}{where}: expected {expected}")

    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return _parse_literal(raw) if isinstance(raw, str) else raw
    if origin in (typing.Union, types.UnionType):
        if raw is None or (isinstance(raw, str) and raw.lower() in ("none", "null")):
            if type(None) in args:
                return None
        errors = []
        rank = {bool: 0, int: 1, float: 2, str: 9}
        for a in sorted(args, key=lambda a: rank.get(a, 5)):
            if a is type(None):
                continue
            try:
                return coerce(raw, a, key=key, owner=owner)
            except ParamError as exc:
                errors.append(exc)
        raise fail(" or ".join(_type_name(a) for a in args))
    if origin is Literal:
        for a in args:
            if raw == a or (isinstance(raw, str) and str(a) == raw):
                return a
        if isinstance(raw, str):  # 'Always' for 'always': one case-blind match is what was meant
            same = [a for a in args if str(a).lower() == raw.lower()]
            if len(same) == 1:
                return same[0]
            close = difflib.get_close_matches(raw, [str(a) for a in args], n=1)
            if close:
                raise fail(f"one of {', '.join(map(str, args))}; did you mean '{close[0]}'?")
        raise fail("one of " + ", ".join(map(str, args)))
    if tp is bool:
        if isinstance(raw, bool):
            return raw
        if isinstance(raw, str) and raw.lower() in ("true", "1", "yes", "on"):
            return True
        if isinstance(raw, str) and raw.lower() in ("false", "0", "no", "off"):
            return False
        raise fail("a boolean (true/false)")
    if tp is int:
        if isinstance(raw, bool):
            raise fail("an integer")
        if isinstance(raw, int):
            return raw
        if isinstance(raw, float) and raw.is_integer():
            return int(raw)
        if isinstance(raw, str):
            try:
                value = float(raw.replace("_", ""))
            except ValueError:
                raise fail("an integer") from None
            if value.is_integer():
                return int(value)
        raise fail("an integer")
    if tp is float:
        if isinstance(raw, bool):
            raise fail("a number")
        if isinstance(raw, int | float):
            value = float(raw)
        elif isinstance(raw, str):
            try:
                value = float(raw)
            except ValueError:
                raise fail("a number (e.g. 3e-4)") from None
        else:
            raise fail("a number")
        if not math.isfinite(value):
            raise fail("a finite number")
        return value
    if tp is str:
        return str(raw)
    if origin in (dict, Mapping) or tp is dict:
        if isinstance(raw, Mapping):
            return dict(raw)
        if isinstance(raw, str):
            try:
                value = json.loads(raw)
            except json.JSONDecodeError:
                raise fail("a JSON object, e.g. '{\"a\": 1}'") from None
            if isinstance(value, dict):
                return value
        raise fail("a JSON object")
    if origin in (list, tuple, Sequence) or tp in (list, tuple):
        if isinstance(raw, str):
            try:
                parsed = json.loads(raw)
            except json.JSONDecodeError:
                parsed = [p.strip() for p in raw.split(",") if p.strip()]
            raw = [raw.strip()] if isinstance(parsed, int | float | str | bool) else parsed  # `3`: a list of one
        if isinstance(raw, list | tuple):
            inner = args[0] if args else Any
            items = [coerce(x, inner, key=key, owner=owner) for x in raw]
            return tuple(items) if origin is tuple or tp is tuple else items
        raise fail("a list")
    return raw


def _parse_literal(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _type_name(tp: Any) -> str:
    if tp is Any:
        return "any"
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if tp is type(None):
        return "None"
    return getattr(tp, "__name__", str(tp))


def _default_of(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return _jsonable(f.default)
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return _jsonable(f.default_factory())  # type: ignore[misc]
    return None


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if hasattr(value, "item") and callable(value.item):  # numpy scalar
        return value.item()
    return value


#: The keywords :func:`param` takes besides the default and the doc (what :meth:`Params.check` enforces).
PARAM_KEYWORDS = ("range", "choices", "exclusive_lo")


def param(default: Any, doc: str, **metadata: Any) -> Any:
    """Shorthand for a documented dataclass field: ``lr: float = param(3e-4, "learning rate", range=(0.0, 1.0))``.

    Raises TypeError for a keyword other than ``range``, ``choices`` and ``exclusive_lo`` (a misspelt ``rnage``
    would otherwise drop the check it meant)."""
    for key in metadata:
        if key not in PARAM_KEYWORDS:
            close = difflib.get_close_matches(key, PARAM_KEYWORDS, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise TypeError(f"param() got an unknown keyword '{key}'{hint} (valid: {', '.join(PARAM_KEYWORDS)})")
    meta = {"doc": doc, **metadata}
    if isinstance(default, list | dict | set):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class NoParams(Params):
    """Params of a plugin that has none."""


# ---------------------------------------------------------------------------------------
# Records and budget
# ---------------------------------------------------------------------------------------
#: A final evaluation's game k is played from env seed ``run seed + EVAL_SEED_OFFSET + k``: every algorithm run with
#: one seed plays the same evaluation games (common random numbers), apart from its training games. A periodic
#: evaluation that picks a best checkpoint plays a block of its own (the SB3 plugins: ``EVAL_SEED_OFFSET + 500_000``),
#: so a best checkpoint is not scored on the games that picked it.
EVAL_SEED_OFFSET = 1_000_000


def episode_seed(run_seed: int, k: int) -> int:
    """The reset seed of training episode ``k`` of a run seeded ``run_seed``: mixed (numpy's SeedSequence), so
    runs of neighbouring seeds play independent games, where ``run_seed + k`` would replay one another's shifted by
    one.  (A final evaluation's game k is ``run_seed + EVAL_SEED_OFFSET + k`` on purpose: common random numbers.)"""
    import numpy as np

    return int(np.random.SeedSequence([abs(int(run_seed)), int(k)]).generate_state(1)[0])


def copy_seed(run_seed: int, slot: int) -> int:
    """The seed of env copy ``slot`` of a run seeded ``run_seed``: the run seed itself for copy 0 (a one-copy run is
    seeded as before), mixed (numpy's SeedSequence) for the others, where ``run_seed + slot`` would make copy c of seed
    s replay copy 0 of seed s + c, so that neighbouring seeds' training games would not be independent."""
    if slot == 0:
        return int(run_seed)
    import numpy as np

    return int(np.random.SeedSequence([abs(int(run_seed)), int(slot), 0x636F7079]).generate_state(1)[0])


@dataclass(frozen=True)
class Budget:
    """How long to train: a number of episodes, of environment steps, or both (first reached)."""

    episodes: int | None = None
    steps: int | None = None


@dataclass(frozen=True)
class Supports:
    """What an algorithm can train on, so that bad pairings fail before anything runs."""

    action_spaces: tuple[str, ...] = ("Discrete", "Box")
    single_agent: bool = True
    multi_agent: bool = False
    pixels: bool = True


# ---------------------------------------------------------------------------------------
# The run context (implemented by rltool; plugins only call it)
# ---------------------------------------------------------------------------------------
@runtime_checkable
class RunContext(Protocol):
    """What an algorithm sees of the run: its envs, budget, seed and the reporting calls."""

    run_id: int
    seed: int
    budget: Budget
    mode: Mode
    env_params: Params
    #: The folder of this run's artifact files (:meth:`artifact_path` names a file in it).
    artifacts_dir: str
    #: In a ``--from`` stage, where it starts: ``parent_id``, ``stage`` (1 for the first child), ``kind``
    #: ("surgical": only ``surgical_params`` changed, keep the optimiser state; "rebuild": keep the weights; "fresh":
    #: the parent kept no final checkpoint), ``changed`` (``{"env"|"algo": {param: [old, new]}}``) and
    #: ``checkpoint`` (the parent's verified checkpoint file to load, or None: its ``final`` one unless
    #: ``--checkpoint`` chose another; ``checkpoint_name`` says which, ``final``, ``best`` or ``step-N``); None in a
    #: run that is no ``--from`` stage (and in an ``rltool eval``, which loads its checkpoint itself).
    lineage: dict[str, Any] | None
    #: The run a ``--from`` stage continues from, or the run an ``rltool eval`` plays; None otherwise.
    parent_id: int | None

    def make_env(self, *, slot: int = 0) -> Any:
        """A new recorded env instance (gymnasium.Env or pettingzoo.ParallelEnv); ``slot`` tells copies apart."""

    def make_raw_env(self) -> Any:
        """An unrecorded env instance: for probing spaces, or for games that must not be stored (a learner's own
        periodic evaluation that logs its score as a metric)."""

    def td(self, deltas: Iterable[float] | float, *, agent: str = SINGLE_AGENT, slot: int = 0) -> None:
        """Report TD errors (a number or an array of numbers) of the current episode of ``agent`` in env copy ``slot``.

        ``agent`` is one of the env's agents: ``"agent"`` (the default) for a gymnasium env, ``"team"`` for a
        ``team_reward`` env (a game is one team episode); another name stops the run at the first call (in
        :meth:`rules`, :meth:`rule_totals` and :meth:`end_episode` too).
        """

    def rules(
        self,
        ids: Sequence[int | str],
        strengths: Sequence[float],
        *,
        agent: str = SINGLE_AGENT,
        slot: int = 0,
    ) -> None:
        """Report one step's fired rules (fuzzy rule indices or scripted rule names) and strengths, as many of each.

        A strength is a finite number ≥ 0 (0: the rule did not fire, not stored); a negative, NaN or infinite one stops
        the run, naming the rule and the value.
        """

    def end_episode(
        self, *, agent: str = SINGLE_AGENT, slot: int = 0, learning: bool | None = None, **extra: Any
    ) -> None:
        """Close the algorithm's side of the current episode: TD, rules, ``learning`` and ``extra`` are attached.

        Only allowed when the algorithm declares ``reports_td = True`` (then once per episode: a backlog of 1,000
        episodes the env ended and the algorithm did not close fails the run); the row is written when both
        the env has ended the episode and the algorithm has closed it, in either order. ``learning``
        is the episode's learning-switch state (None: the algorithm has no switch).

        Each call closes the oldest episode not yet closed. A call that comes before the env finished that episode
        stops the run when nothing was reported since the previous call, or when that call came early too: it would
        close one episode twice.
        Closes that still do not match the env's episodes when a mode ends are noted; several episodes left unclosed
        are then stored without TD statistics (the TD errors reported since the last close cannot be told apart).
        """

    def rule_totals(
        self,
        ids: Sequence[int | str],
        n_fired: Sequence[int],
        strength_sum: Sequence[float],
        *,
        agent: str = SINGLE_AGENT,
        slot: int = 0,
    ) -> None:
        """Report a whole episode's rule firings at once (steps fired, strength sum per rule; as many of each)."""

    def record_episode(
        self,
        *,
        agent: str = SINGLE_AGENT,
        ret: float,
        length: int,
        success: bool | None = None,
        terminated: bool | None = None,
        learning: bool | None = None,
        td: Any = None,
        rules: tuple[Sequence[int | str], Sequence[int], Sequence[float]] | None = None,
        wall_s: float | None = None,
        count_steps: bool = True,
        **extra: Any,
    ) -> None:
        """Record an episode played outside a recorded env (e.g. a compiled simulation kernel).

        ``td`` is the episode's array of TD errors (or a precomputed :class:`rltool.stats.TDStats`);
        ``rules`` is ``(ids, n_fired, strength_sum)`` (lists or numpy arrays); ``wall_s`` the episode's seconds.
        ``count_steps`` adds ``length`` to the run's steps: pass False for all but one agent of a game, so that a game
        step counts once. Episode numbers are 1-based and counted per (mode, agent).
        """

    def metric(self, key: str, value: float, step: int) -> None:
        """A scalar per update (namespaced keys, as SB3 logs them: ``train/value_loss``); ``value`` a number (NaN or
        infinite is left out and noted), ``step`` an integer; anything else stops the run."""

    def event(self, kind: str, data: Mapping[str, Any], *, agent: str | None = None) -> None:
        """An event at the current episode (``switch``, ``checkpoint``, ...)."""

    def note(self, text: str) -> None:
        """Tell the user something the run did that they would not expect (a budget spent before the first
        update); ``rltool run`` prints it as ``note: ...`` on stderr, also with ``--quiet``."""

    def save_artifact(self, kind: str, path: str, *, step: int | None = None) -> None:
        """Register a file written under :attr:`artifacts_dir` (checkpoint, snapshot) with its sha256, at ``step``
        (default: :attr:`steps_done`) and the current episode."""

    def artifact_path(self, name: str) -> str:
        """Where to write an artifact file called ``name`` for this run."""

    def parent_artifact(self, kind: str) -> str | None:
        """For a ``--from`` run: the path of the parent run's newest artifact of ``kind`` (its sha256 checked),
        or None when there is no parent or it kept no such file."""

    def should_stop(self) -> bool:
        """True when the budget is spent or the user asked to stop (Ctrl-C): return soon. In an evaluation mode
        (``ctx.mode`` deterministic/stochastic) only Ctrl-C counts: evaluation loops check it per episode."""

    @property
    def episodes_done(self) -> int:
        """Training episodes finished so far (all agents count once per game)."""

    @property
    def steps_done(self) -> int:
        """Training environment steps taken so far (agent-steps after :meth:`count_agent_steps`)."""

    def count_agent_steps(self) -> None:
        """Count a multi-agent env's step once per acting agent from now on, for algorithms whose step
        budget is in agent-steps (shared-policy SB3), so that budget, progress and ``n_steps`` agree."""


# ---------------------------------------------------------------------------------------
# Plugins
# ---------------------------------------------------------------------------------------
class EnvPlugin:
    """Base of env plugins: set ``Params`` and ``description``, implement :meth:`make`."""

    Params: ClassVar[type[Params]] = NoParams
    description: ClassVar[str] = ""
    #: True when :meth:`make` builds a ``pettingzoo.ParallelEnv`` (informational: rltool tells a multi-agent env
    #: from the env itself).
    multi_agent: ClassVar[bool] = False
    #: True when every agent gets the team's reward (Pistonball): a game's return is then one agent's, not a sum.
    team_reward: ClassVar[bool] = False

    def make(self, params: Params, *, seed: int | None = None, render_mode: str | None = None) -> Any:
        """Build a ``gymnasium.Env`` or ``pettingzoo.ParallelEnv`` from ``params``."""
        raise NotImplementedError

    def run_notes(self, params: Params, budget: Budget) -> list[str]:
        """Notes printed when a run starts, on settings that are valid but will not do what they seem to (a
        scheduled change beyond the budget); none by default."""
        return []


class AlgoPlugin:
    """Base of algo plugins: set ``Params``, ``description``, ``supports``; implement :meth:`train`."""

    Params: ClassVar[type[Params]] = NoParams
    description: ClassVar[str] = ""
    supports: ClassVar[Supports] = Supports()
    #: True when the algorithm calls ``ctx.td``/``ctx.end_episode`` for every episode it plays; without it those
    #: calls are refused (an episode's row would be written before its last TD error came).
    reports_td: ClassVar[bool] = False
    #: Tables this plugin builds from a stored run for ``rltool export NAME RUN``: name → one-line description.
    tables: ClassVar[dict[str, str]] = {}
    #: The budget of a run that names none (``--episodes``/``--steps``).
    default_budget: ClassVar[Budget] = Budget(steps=100_000)
    #: Params a ``--from`` stage may change while continuing the parent's learned state (the rest rebuild it).
    surgical_params: ClassVar[frozenset[str]] = frozenset()

    def run_notes(self, params: Params, eval_modes: set[str]) -> list[str]:
        """Notes printed when a run starts, on settings that are valid but will not do what they seem to (SB3:
        a stochastic evaluation of a policy with no noise to play); none by default."""
        return []

    def rollout_steps(self, params: Params) -> int | None:
        """Steps the algorithm always takes in whole multiples of (SB3 on-policy: n_steps × n_envs; off-policy:
        train_freq × n_envs), so that the progress bar and a note can say a --steps budget runs to the end of one;
        None when it stops anywhere."""
        return None

    def rollout_text(self, params: Params) -> str:
        """How :meth:`rollout_steps` is made up, for the note a step budget that is no multiple of it gets."""
        return f"{self.rollout_steps(params)} steps"

    def check_pairing(
        self, env_params: Params, params: Params, *, store: Any = None, lineage: Mapping[str, Any] | None = None
    ) -> None:
        """Raise :class:`rltool.errors.ParamError` when ``params`` cannot run with ``env_params`` (checks that need
        both sides, or stored runs that params refer to, looked up in ``store``); called before the run row
        exists, so bad input is a usage error, not a failed run. ``lineage``: a ``--from`` stage's (as
        :meth:`check_stage` gets it), None otherwise: a stage that starts from its parent's checkpoint need not
        find again a run its inherited params name (a plugin may leave the keyword out of its signature)."""

    def check_spaces(
        self, params: Params, observation_space: Any, *, action_space: Any = None, n_agents: int = 1
    ) -> None:
        """Raise :class:`rltool.errors.ParamError` when ``params`` cannot build a policy for these spaces (one agent's;
        ``n_agents`` acting in a multi-agent env) (SB3: nested policy kwargs against the features extractor it picks,
        gSDE with discrete actions); called before the run row, with the env built by the pairing check. Nothing to
        check by default."""

    def check_stage(self, lineage: Mapping[str, Any] | None, env_params: Params, params: Params) -> None:
        """Raise :class:`rltool.errors.ParamError` when a ``--from`` stage (``lineage``: parent, kind, changed
        params, the parent's final checkpoint or None) changes what its parent's learned state cannot go on with
        (FACL: the MF layout); called before the run row. Nothing to check by default."""

    def sources(
        self, env_params: Params, params: Params, *, store: Any = None, lineage: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        """The stored runs or files ``params`` start from, resolved now (``{param: {"run": id, "sha256": ...}}``):
        kept in the run's config as ``sources``, so that runs whose names resolved to different runs differ in
        ``rltool diff`` and ``compare``. ``lineage`` is a ``--from`` stage's (parent, kind, changed params,
        parent checkpoint), None otherwise. Called after :meth:`check_pairing`; none by default."""
        return {}

    def table(self, name: str, run: Mapping[str, Any], artifacts: Any, options: Mapping[str, str]) -> Any:
        """Table ``name`` (a pandas DataFrame) of a stored ``run`` (its row) from its ``artifacts`` (kind, episode,
        path per file); ``options`` are the ``--opt KEY=VALUE`` of the export command."""
        raise NotImplementedError(f"{type(self).__name__} builds no table '{name}'")

    def train(self, ctx: RunContext, params: Params) -> Any:
        """Train within ``ctx.budget``; return the trained policy (anything :meth:`evaluate` takes)."""
        raise NotImplementedError

    def evaluate(self, ctx: RunContext, params: Params, policy: Any, *, episodes: int, deterministic: bool) -> None:
        """Play ``episodes`` episodes with the trained ``policy`` on ``ctx.make_env()``; default: ``policy.predict``,
        game i from seed ``ctx.seed + EVAL_SEED_OFFSET + i`` (the same games for every algorithm of one run seed)."""
        env = ctx.make_env(slot=0)
        for i in range(episodes):
            obs, _ = env.reset(seed=ctx.seed + EVAL_SEED_OFFSET + i)
            done = False
            while not done:
                action, _ = policy.predict(obs, deterministic=deterministic)
                obs, _, terminated, truncated, _ = env.step(action)
                done = bool(terminated or truncated)
        env.close()

    def load(self, ctx: RunContext, params: Params, path: str) -> Any:
        """Load a policy saved by this plugin (for ``rltool eval`` and ``--from``)."""
        raise NotImplementedError(f"{type(self).__name__} cannot load checkpoints")


EnvFactory = Callable[..., Any]


def space_kind(space: Any) -> str:
    """The class name of a gymnasium space (``Discrete``, ``Box``, ...)."""
    return type(space).__name__


# ---------------------------------------------------------------------------------------
# Executable contract checks for plugin authors
# ---------------------------------------------------------------------------------------
def check_params(cls: type[Params]) -> None:
    """Raise :class:`ParamError` unless ``cls`` is a Params dataclass whose every annotated attribute is a field, typed
    and defaulted, and every default is of its field's type, in its range and among its choices (a default the
    user could not give would be stored with each run, and ``--from`` would refuse it). The error's ``where`` is the
    ``file:line: source`` of the field, when found."""
    if not (isinstance(cls, type) and issubclass(cls, Params) and dataclasses.is_dataclass(cls)):
        raise ParamError(f"{cls!r} must be a dataclass subclassing rltool.api.Params")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name, hint in hints.items():  # an undecorated subclass inherits the dataclass but none of its annotations
        owner = _declaring_class(cls, name)
        undecorated = issubclass(owner, Params) and "__dataclass_fields__" not in owner.__dict__
        if undecorated and name not in fields and typing.get_origin(hint) is not ClassVar and hint is not ClassVar:
            raise _field_error(owner, name, f"{cls.__name__}.{name} is annotated but not a field: decorate "
                                            f"{owner.__name__} with @dataclass")  # fmt: skip
    for name, f in fields.items():
        owner = _declaring_class(cls, name)
        if name not in hints:
            raise _field_error(owner, name, f"{cls.__name__}.{name} has no type annotation")
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:  # type: ignore[misc]
            raise _field_error(owner, name, f"{cls.__name__}.{name} has no default")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        head = f"{cls.__name__}.{name}: the default {default!r}"
        if not _is_of_type(default, hints[name]):
            finite = not isinstance(default, float) or math.isfinite(default)
            what = f"of its annotated type {_type_name(hints[name])}" if finite else "a finite number"
            raise _field_error(owner, name, f"{head} is not {what}")
        choices = f.metadata.get("choices")
        if choices is not None and default not in choices:
            raise _field_error(owner, name, f"{head} is not one of its choices ({', '.join(map(str, choices))})")
        rng = f.metadata.get("range")
        open_lo = bool(f.metadata.get("exclusive_lo", False))
        if rng is not None and default is not None and out_of_range(default, rng, exclusive_lo=open_lo):
            valid = range_text(rng, exclusive_lo=open_lo)
            raise _field_error(owner, name, f"{head} is out of range; it must be {valid}")
    try:
        cls().check()
    except ParamError as exc:
        raise ParamError(f"{cls.__name__}: its defaults fail its own check: {exc}") from None


def _is_of_type(value: Any, tp: Any) -> bool:
    """Whether a default is a value of annotation ``tp`` as :func:`coerce` would give it (an int is a float; a float
    must be finite, as ``--set`` requires)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_is_of_type(value, a) for a in args)
    if origin is Literal:
        return value in args
    if tp is type(None):
        return value is None
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    if tp is str:
        return isinstance(value, str)
    if origin in (dict, Mapping) or tp is dict:
        return isinstance(value, Mapping)
    if origin in (list, tuple, Sequence) or tp in (list, tuple):
        inner = args[0] if args else Any
        return isinstance(value, list | tuple) and all(_is_of_type(v, inner) for v in value)
    return isinstance(value, origin or tp) if isinstance(origin or tp, type) else True


def _declaring_class(cls: type, name: str) -> type:
    """The class in ``cls``'s MRO whose own annotations declare ``name`` (``cls`` when none does)."""
    for klass in cls.__mro__:
        if name in klass.__dict__.get("__annotations__", {}):
            return klass
    return cls


def _field_error(owner: type, name: str, message: str) -> ParamError:
    """A ParamError whose ``where`` is the ``file:line: source`` of the line declaring ``name`` in ``owner``."""
    import inspect
    import re

    err = ParamError(message)
    err.where = None  # type: ignore[attr-defined]
    try:
        lines, start = inspect.getsourcelines(owner)
        path = inspect.getsourcefile(owner)
    except (OSError, TypeError):  # made at run time (make_dataclass) or source not shipped
        return err
    for i, line in enumerate(lines):
        if re.match(rf"\s*{re.escape(name)}\s*:", line):
            err.where = f"{path}:{start + i}: {line.strip()}"  # type: ignore[attr-defined]
            break
    return err


def check_env(plugin: EnvPlugin, *, seed: int = 0, steps: int = 50) -> None:
    """Run an env plugin's default env: same seed → same rollout, valid spaces, info keys as a run takes them
    (``INFO_RULES`` a dict of rule name → finite strength ≥ 0); a rollout that fails raises :class:`PluginBroken`."""
    check_params(plugin.Params)
    from rltool.envcheck import check_env_rollout

    check_env_rollout(plugin, seed=seed, steps=steps)


def check_algo(plugin: AlgoPlugin) -> None:
    """Static checks of an algo plugin: Params well-formed, ``train`` implemented, ``supports`` set."""
    check_params(plugin.Params)
    if type(plugin).train is AlgoPlugin.train:
        raise ParamError(f"{type(plugin).__name__} does not implement train(ctx, params)")
    if not isinstance(plugin.supports, Supports):
        raise ParamError(f"{type(plugin).__name__}.supports must be an rltool.api.Supports")
