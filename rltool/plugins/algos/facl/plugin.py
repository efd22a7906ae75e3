"""Algo plugins ``facl``, ``facl-adaptive`` and ``facl-threshold``: FACL in the three differential games.

``facl`` learns always (or never); ``facl-adaptive`` lets a higher-level FACL switch learning on and off per
episode from the TD statistics; ``facl-threshold`` switches on when a TD statistic exceeds a threshold.
Parameters left at ``None`` take the game's default (see docs/FUZZY.md).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from types import SimpleNamespace
from typing import Any, ClassVar

import numpy as np

from rltool.api import EVENT_LOADED, AlgoPlugin, Budget, Params, RunContext, Supports, param
from rltool.errors import ParamError, UsageError
from rltool.plugins.algos.facl.facl import Hyper
from rltool.plugins.algos.facl.games import BALL, DEFAULTS, HALLWAY, TERRITORY, FuzzyGame, fuzzy_game, game_fis
from rltool.plugins.algos.facl.policy import (
    FINAL_KIND,
    FACLPolicy,
    check_shape,
    load_consequents,
    resolve_consequents,
)
from rltool.plugins.algos.facl.switch import LearningSwitch, SwitchConfig, ThresholdSwitch
from rltool.plugins.algos.facl.trainer import (
    EVAL_STREAM,
    Adaptive,
    Controller,
    Fixed,
    Frozen,
    Loop,
    Setup,
    Threshold,
    frozen_mask,
)

_POS = (0.0, None)
#: Learning modes that belong to one plugin each: ``learning=switch`` on ``facl`` points there.
_MODE_PLUGIN = {"switch": "facl-adaptive", "threshold": "facl-threshold"}
#: The env each game is registered as (a source run must have played the same one).
_GAME_ENV = {HALLWAY: "hallway", BALL: "ball-balance", TERRITORY: "territory"}


def _record_loaded(ctx: RunContext, key: str, ref: str, path: str) -> None:
    """Which file a name resolved to, with its checksum: a ``loaded`` event, so the run says what it started from."""
    from rltool.store.runs import sha256_of

    ctx.event(EVENT_LOADED, {"param": key, "ref": ref, "path": path, "sha256": sha256_of(path)})


def _parent_final(lineage: Mapping[str, Any] | None, key: str, given: frozenset[str] | None = None) -> str | None:
    """A ``--from`` stage's parent final consequents, unless the stage gives ``key`` itself (init_from: the
    consequents, switch_from: the switch, each on its own; the one it inherits was the parent's start).

    ``given``: the algo params the stage's own settings name (:func:`_stage_sets`), whatever their text; without
    it (before the run row) only the params whose value differs from the parent's are known."""
    lineage = lineage or {}
    if not lineage.get("checkpoint"):
        return None
    if key in (given if given is not None else (lineage.get("changed") or {}).get("algo", {})):
        return None
    return str(lineage["checkpoint"])


def _parent_switch(lineage: Mapping[str, Any] | None, given: frozenset[str] | None = None) -> FACLPolicy | None:
    """The parent's final consequents when a ``--from`` stage takes its switch from them: it does not give
    switch_from (:func:`_parent_final`) and the parent saved one (else its switch_from, inherited or not, holds)."""
    path = _parent_final(lineage, "switch_from", given)
    loaded = None if path is None else load_consequents(path)
    return loaded if loaded is not None and loaded.switch_actor is not None else None


def _resolve(store: Any, key: str, ref: str) -> tuple[str, int | None]:
    """The consequents file ``key=ref`` names and its run (None for a file), as a usage error naming the key."""
    try:
        return resolve_consequents(SimpleNamespace(store=store), ref)
    except UsageError as exc:
        raise ParamError(f"{key}={ref!r}: {exc}") from None


def _run_config(ctx: RunContext) -> dict[str, Any] | None:
    """This run's stored config, or None where the context has no stored run."""
    store, run_id = getattr(ctx, "store", None), getattr(ctx, "run_id", None)
    if store is None or run_id is None:
        return None
    from rltool.store import read

    try:
        return dict(read.run(store, run_id)["config"] or {})
    except UsageError:
        return None


def _lineage_given(lineage: Mapping[str, Any] | None) -> frozenset[str] | None:
    """The algo params a ``--from`` stage's own settings give, by bare name, from its lineage (before the run row
    exists); None for a lineage stored before it said."""
    if lineage is None or "given" not in lineage:
        return None
    return frozenset(str(k).removeprefix("algo.") for k in lineage["given"] or ())


def _stage_sets(ctx: RunContext) -> frozenset[str] | None:
    """The algo params this run's own settings give (its stored ``overrides``: --set, config file, grid), by bare
    name: a stage that gives init_from sets it even when the text is its parent's. None: no stored config."""
    config = _run_config(ctx)
    if config is None:
        return None
    return frozenset(str(k).removeprefix("algo.") for k in (config.get("overrides") or {}))


def _recorded_source(ctx: RunContext, key: str) -> str | None:
    """The run id that ``key`` resolved to when this run started (its config's ``sources``), so that the run
    loads the very run its config names even when a newer run took the name since."""
    source = (((_run_config(ctx) or {}).get("sources") or {}).get(key) or {}).get("run")
    return None if source is None else str(source)


def _refuse_unfinished(store: Any, key: str, ref: str, run_id: int) -> None:
    """A name means its newest run: refuse it when that run did not complete (a re-run stopped with Ctrl-C
    would silently hand over a half-trained policy); its id still takes it on purpose."""
    from rltool.store import read

    status = read.run(store, run_id)["status"]
    if status != "completed":
        raise ParamError(f"{key}={ref!r}: the newest run named {ref!r} (run {run_id}) is {status}; "
                         f"give its id ({key}={run_id}) to use it anyway, or the id of the completed one")  # fmt: skip


def _same_game(key: str, ref: str, run_id: int, source: Mapping[str, Any], game: FuzzyGame, env_params: Params) -> None:
    """Refuse consequents a run learned on another game (equal array shapes say nothing about that), and, for
    the policy, in another hallway input layout (``first_input``)."""
    this = _GAME_ENV[game.game_id]
    if str(source["env"]) != this:
        raise ParamError(f"{key}={ref!r}: run {run_id} was trained on {source['env']}, this run plays {this}; "
                         f"give a run of {this}")  # fmt: skip
    theirs = (source["env_params"] or {}).get("first_input")
    ours = getattr(env_params, "first_input", None)
    if key == "init_from" and theirs is not None and ours is not None and theirs != ours:
        raise ParamError(f"{key}={ref!r}: run {run_id} learned with first_input={theirs!r}, this run has "
                         f"first_input={ours!r} (the FIS's first input means something else); set "
                         f"first_input={theirs}")  # fmt: skip


def _check_switch_shape(ref: str, loaded: FACLPolicy, game: FuzzyGame, params: Params) -> None:
    """The loaded switches fit this configuration: as many as it has, of as many rules."""
    d = game.defaults
    mfs = _or(getattr(params, "switch_mfs", None), d.switch_mfs)
    shared = _or(getattr(params, "switch_source", None), d.switch_source) == "first"
    need = (1 if shared else 2, mfs * mfs)
    if loaded.switch_actor is not None and loaded.switch_actor.shape != need:
        raise ParamError(f"switch_from={ref!r}: switch shape {loaded.switch_actor.shape}, this configuration "
                         f"needs {need} (switch_source first: one switch, own: one each; switch_mfs²)")  # fmt: skip


def _check_switch_ranges(ref: str, run_id: int, source: Mapping[str, Any], game: FuzzyGame, params: Params) -> None:
    """The source run's switch read the TD statistics over the ranges this run's switch reads them over."""
    d = game.defaults
    stored = source["algo_params"] or {}
    for name, what in (("switch_mean_range", "TD mean"), ("switch_std_range", "TD std")):
        theirs = [float(v) for v in _or(stored.get(name), getattr(d, name))]
        ours = [float(v) for v in _or(getattr(params, name, None), getattr(d, name))]
        if theirs != ours:
            raise ParamError(f"switch_from={ref!r}: run {run_id}'s switch reads the {what} over {theirs}, this "
                             f"run's over {ours}; set {name}={json.dumps(theirs)} to use it")  # fmt: skip


def _per_game(field: str) -> str:
    """'hallway 1.0, ball-balance 0.1, territory 0.02': a game default for ``plugins show``."""
    names = {HALLWAY: "hallway", BALL: "ball-balance", TERRITORY: "territory"}

    def text(v: Any) -> str:
        return "[" + ", ".join(map(str, v)) + "]" if isinstance(v, tuple) else str(v)

    return ", ".join(f"{names[g]} {text(getattr(DEFAULTS[g], field))}" for g in (HALLWAY, BALL, TERRITORY))


@dataclass
class FACLParams(Params):
    """The low-level fuzzy actor-critic (one per agent, both on the same FIS layout)."""

    learning: str = param(
        "always", "always | never: whether the low-level policy learns", choices=("always", "never")
    )
    engine: str = param("compiled", "compiled (numba kernel) | python (reference, steps the env)",
                        choices=("compiled", "python"))  # fmt: skip
    alpha: float | None = param(
        None, "critic learning rate α (None: hallway 0.5, ball 0.1, territory 0.5)", range=_POS
    )
    beta: float | None = param(
        None, "actor learning rate β (None: hallway 0.3, ball 0.05, territory 0.25)", range=_POS
    )
    sigma: float | None = param(None, "exploration noise std σ (None: hallway 1.0, ball 0.2, territory 0.1)",
                                range=_POS)  # fmt: skip
    gamma: float | None = param(
        None, "discount γ (None: hallway 0.99, ball 0.9, territory 0.5)", range=(0.0, 1.0)
    )
    mfs: int | None = param(None, "MFs per input (None: hallway 7, ball 15, territory 5)", range=(2, 50))
    clip_actor: bool = param(True, "clip actor consequents to the action bounds")
    init_from: str = param("", "start from another run's final consequents: run id, name or an .npz path")
    snapshots: bool = param(
        True, "save the consequents at each change of the dynamics (artifact 'consequents')"
    )
    log_rules: bool = param(
        True, "store every episode's rule firings (~1.5 KB per agent and episode in hallway; off for long pre-training)"
    )
    frozen: list[str] = param(
        [], "agents that never learn whatever the learning mode says (a fixed opponent), e.g. invader"
    )

    def check(self) -> None:
        """Ranges and choices; a learning mode of a sibling plugin names that plugin."""
        offered = type(self).__dataclass_fields__["learning"].metadata["choices"]
        if self.learning in _MODE_PLUGIN and self.learning not in offered:
            raise ParamError(
                f"learning={self.learning!r} is the mode of {_MODE_PLUGIN[self.learning]} (rltool run ENV "
                f"{_MODE_PLUGIN[self.learning]}); this algo's modes are {', '.join(offered)}"
            )
        super().check()


@dataclass
class FACLAdaptiveParams(FACLParams):
    """FACL whose learning is switched per episode by a higher-level FACL on (TD mean, TD std)."""

    learning: str = param("switch", "switch | always | never", choices=("switch", "always", "never"))
    switch_source: str | None = param(
        None,
        "first: one switch on the first agent's TD for both | own: one each (None: hallway first, else own)",
        choices=(None, "first", "own"),
    )
    switch_mfs: int | None = param(None, "MFs per switch input (None: 10)", range=(2, 50))
    switch_mean_range: list[float] | None = param(
        None, f"[lo, hi] of the TD-mean input (None: {_per_game('switch_mean_range')})"
    )
    switch_std_range: list[float] | None = param(
        None, f"[lo, hi] of the TD-std input (None: {_per_game('switch_std_range')})"
    )
    switch_a: float | None = param(
        None, f"a > 0 of the switch reward exp(−μ²/a²) (None: {_per_game('switch_a')})", range=_POS,
        exclusive_lo=True,
    )
    switch_d: float | None = param(
        None, f"d > 0 of the switch reward exp(−σ²/d²) (None: {_per_game('switch_d')})", range=_POS,
        exclusive_lo=True,
    )
    switch_gamma: float | None = param(
        None, "switch discount (None: hallway 0, others 0.5)", range=(0.0, 1.0)
    )
    switch_alpha: float | None = param(None, "switch critic learning rate (None: 0.2)", range=_POS)
    switch_beta: float | None = param(
        None, "switch actor learning rate (None: hallway 0.5, others 0.1)", range=_POS
    )
    switch_sigma: float | None = param(None, "switch exploration noise std (None: 0.1)", range=_POS)
    switch_cost: float | list[float] | None = param(
        None,
        "cost c subtracted from the switch reward of a learning episode, R = Eq. 18 − c: c for every switch "
        "or [c, c'] one per agent in the env's order (None: hallway 0.03, territory [0.55, 0.8] for invader, "
        "defender, ball 0; "
        "the paper has no cost)",
    )
    switch_train: bool = param(True, "train the switch (false: frozen, no noise, as at test time)")
    switch_from: str = param("", "load the switch from another run's final consequents: run id, name or .npz")

    def check(self) -> None:
        """Ranges, choices and the [lo, hi] pairs; a and d divide, so they must be > 0."""
        for name in ("switch_a", "switch_d"):
            if getattr(self, name) == 0:
                raise ParamError(f"{self.value_text(name, 0)} is out of range; it must be > 0 (it divides in Eq. 18)")
        super().check()
        costs = as_costs(self.switch_cost)
        if self.switch_cost is not None and (len(costs) not in (1, 2) or any(c < 0 for c in costs)):
            raise ParamError(f"switch_cost={self.switch_cost!r}: expected c or [c_first, c_second], each ≥ 0")
        for name in ("switch_mean_range", "switch_std_range"):
            value = getattr(self, name)
            if value is not None and (len(value) != 2 or value[0] >= value[1]):
                raise ParamError(f"{name}={value!r}: expected [lo, hi] with lo < hi")


@dataclass
class FACLThresholdParams(FACLParams):
    """FACL learning in the next episode when a TD statistic of the last one exceeds a threshold."""

    learning: str = param("threshold", "threshold | always | never", choices=("threshold", "always", "never"))
    switch_source: str | None = param(None, "first | own: whose TD the threshold watches (None: per game)",
                                      choices=(None, "first", "own"))  # fmt: skip
    threshold_mean: float | None = param(
        None, f"learn when |TD mean| exceeds this, > 0 (None: {_per_game('threshold_mean')})", range=_POS,
        exclusive_lo=True,
    )
    threshold_std: float | None = param(
        None, f"learn when TD std exceeds this, > 0 (None: {_per_game('threshold_std')})", range=_POS,
        exclusive_lo=True,
    )

    def check(self) -> None:
        """Ranges and choices; a threshold of 0 would divide by zero in the switch's output."""
        for name in ("threshold_mean", "threshold_std"):
            if getattr(self, name) == 0:
                raise ParamError(f"{self.value_text(name, 0)} is out of range; it must be > 0")
        super().check()


def as_costs(cost: float | Sequence[float] | None) -> list[float]:
    """``switch_cost`` as a list: one cost for every switch, or one per agent."""
    return list(cost) if isinstance(cost, list | tuple) else [cost]  # type: ignore[list-item]


#: Params that change what the consequents or the switch mean: a ``--from`` stage changing one is a rebuild.
_LAYOUT_PARAMS = frozenset({"mfs", "init_from", "switch_from", "switch_mfs", "switch_source", "switch_mean_range",
                            "switch_std_range"})  # fmt: skip


def _surgical(params: type[Params]) -> frozenset[str]:
    """Rates, noise, learning mode and switch settings: a stage changing only these goes on learning."""
    return frozenset(params.field_names()) - _LAYOUT_PARAMS


def _or(value: Any, default: Any) -> Any:
    return default if value is None else value


def _start_note(lineage: Mapping[str, Any] | None, params: Params, *, consequents: bool, switch: bool,
                given: frozenset[str] | None) -> str | None:
    """What a ``--from`` stage took from its parent's final consequents (``consequents``, ``switch``) and what from
    its own init_from/switch_from, for the start note; None when it uses nothing of the parent's."""
    uses_switch = getattr(params, "learning", None) == "switch"
    if lineage is None or not lineage.get("checkpoint") or not (consequents or (switch and uses_switch)):
        return None
    parent = lineage["parent_id"]
    ref = str(getattr(params, "switch_from", "") or "")
    own_switch = f"the learning switch of switch_from={ref!r}" if ref else "a fresh learning switch"
    if consequents and not uses_switch:
        return f"this run continues from run {parent}'s final consequents (set init_from to start from another policy)"
    if consequents and switch:
        return (f"this run continues from run {parent}'s final consequents and learning switch (set init_from to "
                "start from another policy, switch_from to load another switch)")
    if consequents:  # the switch is the stage's own, or the parent saved none
        why = "" if _parent_final(lineage, "switch_from", given) is None else f", as run {parent} saved none"
        return (f"this run continues from run {parent}'s final consequents, with {own_switch}{why} (set init_from "
                "to start from another policy)")
    init = str(getattr(params, "init_from", "") or "")
    start = f"the consequents of init_from={init!r}" if init else "zero consequents (init_from is empty)"
    return (f"this run starts from {start} and continues with run {parent}'s final learning switch (set switch_from "
            "to load another switch)")


class FACL(AlgoPlugin):
    """Algo plugin ``facl``: fuzzy actor-critic learning for the two agents of a differential game."""

    Params: ClassVar[type[Params]] = FACLParams
    surgical_params: ClassVar[frozenset[str]] = _surgical(FACLParams)
    description = (
        "Fuzzy actor-critic (zero-order TSK actor and critic per agent), compiled, TD and rules logged"
    )
    supports = Supports(action_spaces=("Box",), single_agent=False, multi_agent=True, pixels=False)
    reports_td = True
    default_budget = Budget(episodes=1000)
    tables: ClassVar[dict[str, str]] = {
        "consequents": "rule consequents before and after each change of the dynamics (the paper's Table 3)"
    }

    def table(self, name: str, run: Mapping[str, Any], artifacts: Any, options: Mapping[str, str]) -> Any:
        """The ``consequents`` table of a stored FACL run (see :mod:`tables`)."""
        from rltool.plugins.algos.facl.tables import consequents_table

        return consequents_table(run, artifacts, options)

    def check_pairing(
        self, env_params: Params, params: Params, *, store: Any = None, lineage: Mapping[str, Any] | None = None
    ) -> None:
        """One of the fuzzy games, ``frozen`` names its agents, and the runs or files that ``init_from`` and
        ``switch_from`` name exist, hold FACL consequents of this game and fit this configuration's FIS and
        switches: refused now, not after the run has started. A ``--from`` stage that starts from its parent's
        consequents (or switch) instead of the init_from (switch_from) it inherits does not look that up again
        (:meth:`check_stage` checks the parent's)."""
        game = fuzzy_game(env_params)
        frozen_mask(list(getattr(params, "frozen", [])), game.dynamics.agents)
        cost = getattr(params, "switch_cost", None)
        source = _or(getattr(params, "switch_source", None), game.defaults.switch_source)
        if getattr(params, "learning", None) == "switch" and len(as_costs(cost)) == 2 and source == "first":
            raise ParamError(f"switch_cost={cost!r} gives two costs, but with switch_source=first there is one "
                             "switch (for both agents); give one cost, or switch_source=own for one switch each")
        given = _lineage_given(lineage)
        for key in ("init_from", "switch_from"):
            ref = str(getattr(params, key, "") or "")
            if not ref or (store is None and not ref.endswith(".npz")):
                continue
            if (_parent_switch(lineage, given) if key == "switch_from" else _parent_final(lineage, key, given)):
                continue  # the stage starts from its parent's instead
            path, run_id = _resolve(store, key, ref)
            if run_id is not None and not ref.strip().isdigit():
                _refuse_unfinished(store, key, ref, run_id)
            source = None
            if store is not None:  # the source run's game first: it says more than shapes that may happen to fit
                from rltool.store import read

                if run_id is None:  # a file by path: the run that saved it, if this store's
                    run_id = read.artifact_run(store, path, kind=FINAL_KIND)
                if run_id is not None:
                    source = read.run(store, run_id)
                    _same_game(key, ref, run_id, source, game, env_params)
            loaded = load_consequents(path)
            uses_switch = key == "switch_from" and getattr(params, "learning", None) == "switch"
            if key == "init_from":  # a policy of another FIS layout
                n_rules = game_fis(game.defaults, getattr(params, "mfs", None)).n_rules
                check_shape(loaded, len(game.dynamics.agents), n_rules, ref)
            if key == "switch_from" and loaded.switch_actor is None:
                raise ParamError(f"switch_from={ref!r}: that run saved no learning switch (a facl-adaptive "
                                 "run that trained one is needed)")  # fmt: skip
            if uses_switch:
                _check_switch_shape(ref, loaded, game, params)
            if uses_switch and source is not None and run_id is not None:
                _check_switch_ranges(ref, run_id, source, game, params)

    def check_stage(self, lineage: Mapping[str, Any] | None, env_params: Params, params: Params) -> None:
        """A ``--from`` stage goes on from its parent's consequents (unless it gives init_from) and switch (unless it
        gives switch_from), so it keeps their layout: the hallway first_input, the MF counts, the switch's count and
        size (refused here, before the run row)."""
        if lineage is None or not lineage.get("checkpoint"):
            return
        parent, checkpoint = lineage["parent_id"], str(lineage["checkpoint"])
        given = _lineage_given(lineage)
        loaded = None
        if _parent_final(lineage, "init_from", given) is not None:
            if "first_input" in (lineage.get("changed") or {}).get("env", {}):
                raise ParamError(f"--from run {parent}: a stage cannot change first_input (the parent's FIS reads "
                                 "the other input); set init_from to start another policy")  # fmt: skip
            game = fuzzy_game(env_params)
            loaded = load_consequents(checkpoint)
            need = (len(game.dynamics.agents), game_fis(game.defaults, getattr(params, "mfs", None)).n_rules)
            if loaded.actor.shape != need:
                raise ParamError(f"--from run {parent}: its consequents have shape {loaded.actor.shape}, this "
                                 f"configuration's FIS needs {need}: a stage keeps its parent's MF counts (mfs); set "
                                 "init_from to start another policy")  # fmt: skip
        if getattr(params, "learning", None) == "switch" and _parent_final(lineage, "switch_from", given) is not None:
            loaded = loaded or load_consequents(checkpoint)
            if loaded.switch_actor is None:
                return  # the parent saved no switch: the stage's switch_from (checked as any) or a fresh one
            d = fuzzy_game(env_params).defaults
            mfs = _or(getattr(params, "switch_mfs", None), d.switch_mfs)
            shared = _or(getattr(params, "switch_source", None), d.switch_source) == "first"
            if loaded.switch_actor.shape != (1 if shared else 2, mfs * mfs):
                raise ParamError(f"--from run {parent}: its switch has shape {loaded.switch_actor.shape}, this "
                                 f"configuration needs {(1 if shared else 2, mfs * mfs)}: a stage keeps its parent's "
                                 "switch_source and switch_mfs; set switch_from to load another switch")  # fmt: skip

    def sources(
        self, env_params: Params, params: Params, *, store: Any = None, lineage: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        """The run (or file) and sha256 that ``init_from`` and, when the switch is used, ``switch_from`` resolved
        to: stored in the run's config, so that runs of one config that loaded different runs differ. A ``--from``
        stage starts from its parent instead of the source it inherits: none is recorded for that (for switch_from
        only where the parent saved a switch)."""
        from rltool.store.runs import sha256_of

        keys = ["init_from"] + (["switch_from"] if getattr(params, "learning", None) == "switch" else [])
        given = _lineage_given(lineage)
        out: dict[str, Any] = {}
        for key in keys:
            ref = str(getattr(params, key, "") or "")
            if not ref or (store is None and not ref.endswith(".npz")):
                continue
            from_parent = _parent_switch(lineage, given) if key == "switch_from" else _parent_final(lineage, key, given)
            if from_parent is not None:
                continue
            path, run_id = _resolve(store, key, ref)
            out[key] = {"run": run_id} if run_id is not None else {"file": path}
            out[key]["sha256"] = sha256_of(path)
        return out

    # -- building blocks ---------------------------------------------------------------------------------
    def setup(self, ctx: RunContext, params: FACLParams) -> Setup:
        """Resolve the game, the FIS and the hyperparameters."""
        game = fuzzy_game(ctx.env_params)
        d = game.defaults
        fis = game_fis(d, params.mfs)
        dyn = game.dynamics
        hyper = Hyper(
            alpha=_or(params.alpha, d.alpha), beta=_or(params.beta, d.beta), sigma=_or(params.sigma, d.sigma),
            gamma=_or(params.gamma, d.gamma), action_low=dyn.action_low, action_high=dyn.action_high,
            clip_actor=params.clip_actor,
        )  # fmt: skip
        env_params = ctx.env_params
        max_steps = int(round(env_params.duration / env_params.dt))  # type: ignore[attr-defined]
        return Setup(game=game, fis=fis, hyper=hyper, engine=params.engine, max_steps=max_steps,
                     snapshots=params.snapshots, account=params.log_rules)  # fmt: skip

    def initial_policy(self, ctx: RunContext, params: FACLParams, setup: Setup) -> FACLPolicy:
        """Zero consequents or another run's final ones (``init_from``) without its switch; a ``--from`` stage takes
        its parent's final consequents unless it gives init_from, and its switch unless it gives switch_from (each
        on its own, whatever the text given; a note says which came from where)."""
        n_rules = setup.fis.n_rules
        lineage = getattr(ctx, "lineage", None)
        given = _stage_sets(ctx)
        parent = _parent_final(lineage, "init_from", given)
        if parent is not None:  # its layout was checked before the run (check_stage)
            policy = load_consequents(parent)
            _record_loaded(ctx, "--from", str(lineage["parent_id"]), parent)  # type: ignore[index]
        elif params.init_from:
            path, _ = resolve_consequents(ctx, _recorded_source(ctx, "init_from") or params.init_from)
            policy = load_consequents(path)
            check_shape(policy, 2, n_rules, params.init_from)
            _record_loaded(ctx, "init_from", params.init_from, path)
        else:
            policy = FACLPolicy(setup.game.dynamics.agents, np.zeros((2, n_rules)), np.zeros((2, n_rules)))
        kept = _parent_switch(lineage, given)  # None: the switch is the stage's own (switch_from, or fresh)
        if kept is not None and parent is None:
            _record_loaded(ctx, "--from", str(lineage["parent_id"]), str(lineage["checkpoint"]))  # type: ignore[index]
        policy.switch_actor = None if kept is None else kept.switch_actor
        policy.switch_critic = None if kept is None else kept.switch_critic
        note = _start_note(lineage, params, consequents=parent is not None, switch=kept is not None, given=given)
        if note:
            ctx.note(note)
        return policy

    def controller(
        self, ctx: RunContext, params: FACLParams, game: FuzzyGame, policy: FACLPolicy
    ) -> Controller:
        """Learning always on or off."""
        return Fixed(params.learning == "always")

    # -- the plugin contract -------------------------------------------------------------------------------
    def train(self, ctx: RunContext, params: FACLParams) -> FACLPolicy:
        """Play and learn until the budget is spent; consequents snapshots at changes and at the end."""
        setup = self.setup(ctx, params)
        policy = self.initial_policy(ctx, params, setup)
        controller = self.controller(ctx, params, setup.game, policy)
        if params.frozen:
            controller = Frozen(controller, frozen_mask(params.frozen, setup.game.dynamics.agents))
        Loop(ctx, setup, policy, controller).run()
        return policy

    def evaluate(
        self, ctx: RunContext, params: FACLParams, policy: FACLPolicy, *, episodes: int, deterministic: bool
    ) -> None:
        """Play ``episodes`` episodes without learning (stochastic: with the exploration noise)."""
        setup = self.setup(ctx, params)
        setup.snapshots = False
        loop = Loop(ctx, setup, policy, Fixed(False))
        loop.run(episodes=episodes, stream=EVAL_STREAM, evaluate=True, explore=not deterministic)

    def load(self, ctx: RunContext, params: FACLParams, path: str) -> FACLPolicy:
        """Consequents saved by a FACL run."""
        return load_consequents(path)


class FACLAdaptive(FACL):
    """Algo plugin ``facl-adaptive``: FACL with the TD-driven learning switch (a higher-level FACL)."""

    Params: ClassVar[type[Params]] = FACLAdaptiveParams
    surgical_params: ClassVar[frozenset[str]] = _surgical(FACLAdaptiveParams)

    def run_notes(self, params: Params, eval_modes: set[str]) -> list[str]:
        """A frozen switch that was never trained: all-zero consequents output 0, so learning never turns on."""
        if getattr(params, "learning", None) == "switch" and not getattr(params, "switch_train", True) \
                and not getattr(params, "switch_from", ""):  # fmt: skip
            return ["switch_train=false without switch_from: the switch starts untrained (output 0, learning off) "
                    "and stays so, unless this is a --from stage of a run that trained one"]
        return []
    description = "FACL with a learned switch that turns learning on/off per episode from TD mean and std"

    def controller(
        self, ctx: RunContext, params: FACLAdaptiveParams, game: FuzzyGame, policy: FACLPolicy
    ) -> Controller:
        """The learning switches, fresh or loaded from ``switch_from``; saved with the policy."""
        if params.learning != "switch":
            return Fixed(params.learning == "always")
        d = game.defaults
        config = SwitchConfig(
            mfs=_or(params.switch_mfs, d.switch_mfs),
            mean_range=tuple(_or(params.switch_mean_range, d.switch_mean_range)),  # type: ignore[arg-type]
            std_range=tuple(_or(params.switch_std_range, d.switch_std_range)),  # type: ignore[arg-type]
            a=_or(params.switch_a, d.switch_a), d=_or(params.switch_d, d.switch_d),
            gamma=_or(params.switch_gamma, d.switch_gamma), alpha=_or(params.switch_alpha, d.switch_alpha),
            beta=_or(params.switch_beta, d.switch_beta), sigma=_or(params.switch_sigma, d.switch_sigma),
        )  # fmt: skip
        shared = _or(params.switch_source, d.switch_source) == "first"
        n = 1 if shared else 2
        costs = as_costs(_or(params.switch_cost, d.switch_cost))
        costs = costs * n if len(costs) == 1 else costs[:n]
        switches = [LearningSwitch(replace(config, cost=float(c))) for c in costs]
        if policy.switch_actor is not None and policy.switch_critic is not None:
            for k, sw in enumerate(switches):  # a stage's parent's switch (initial_policy; shape: check_stage)
                sw.actor[:] = policy.switch_actor[k]
                sw.critic[:] = policy.switch_critic[k]
        elif params.switch_from:
            path, _ = resolve_consequents(ctx, _recorded_source(ctx, "switch_from") or params.switch_from)
            loaded = load_consequents(path)
            _record_loaded(ctx, "switch_from", params.switch_from, path)
            if loaded.switch_actor is None or loaded.switch_critic is None:
                raise ParamError(f"switch_from={params.switch_from!r}: that run saved no learning switch")
            if loaded.switch_actor.shape != (n, switches[0].fis.n_rules):
                raise ParamError(
                    f"switch_from={params.switch_from!r}: switch shape {loaded.switch_actor.shape}, "
                    f"this configuration needs ({n}, {switches[0].fis.n_rules})"
                )
            for k, sw in enumerate(switches):
                sw.actor[:] = loaded.switch_actor[k]
                sw.critic[:] = loaded.switch_critic[k]
        # the policy saves the switches' live arrays
        policy.switch_actor = np.stack([sw.actor for sw in switches])
        policy.switch_critic = np.stack([sw.critic for sw in switches])
        for k, sw in enumerate(switches):
            sw.actor = policy.switch_actor[k]
            sw.critic = policy.switch_critic[k]
        return Adaptive(switches, shared=shared, train=params.switch_train, seed=ctx.seed)


class FACLThreshold(FACL):
    """Algo plugin ``facl-threshold``: FACL learning when the last episode's TD std or |mean| is too large."""

    Params: ClassVar[type[Params]] = FACLThresholdParams
    surgical_params: ClassVar[frozenset[str]] = _surgical(FACLThresholdParams)
    description = "FACL with a threshold switch on TD statistics (the baseline the paper found lacking)"

    def controller(
        self, ctx: RunContext, params: FACLThresholdParams, game: FuzzyGame, policy: FACLPolicy
    ) -> Controller:
        """The threshold switch."""
        if params.learning != "threshold":
            return Fixed(params.learning == "always")
        d = game.defaults
        switch = ThresholdSwitch(
            _or(params.threshold_mean, d.threshold_mean), _or(params.threshold_std, d.threshold_std)
        )
        return Threshold(switch, shared=_or(params.switch_source, d.switch_source) == "first")
