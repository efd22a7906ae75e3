"""What an algorithm hands the run context that cannot be stored as meant: closes that do not match the env's
episodes (noted, or refused at the second close of one episode), agent names the env has not, rule strengths that are
negative, NaN or infinite, and calls given the wrong kinds of values, each refused in one line naming the call."""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from importlib.metadata import EntryPoint

import gymnasium as gym
import pytest

from rltool import registry
from rltool.api import INFO_RULES, AlgoPlugin, Budget, EnvPlugin, Params, Supports, check_env, param
from rltool.context import RunNote
from rltool.errors import PluginBroken, RunFailed
from rltool.runner import RunSpec, execute
from rltool.store import read

STRENGTHS = {"none": None, "neg": -1.0, "nan": float("nan"), "inf": float("inf"), "zero": 0.0, "half": 0.5}


class Line(gym.Env):
    """Three steps per episode, reward 1 each; step 2 of every episode reports rule ``wall`` at strength ``rule``."""

    def __init__(self, rule: str = "none") -> None:
        self.strength = STRENGTHS.get(rule, rule)
        self.observation_space = gym.spaces.Discrete(4)
        self.action_space = gym.spaces.Discrete(2)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        self.t = 0
        return 0, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict]:
        self.t += 1
        info = {}
        if self.t == 2 and self.strength is not None:
            info[INFO_RULES] = ["wall"] if self.strength == "list" else {"wall": self.strength}
        return self.t, 1.0, self.t == 3, False, info


@dataclass
class LineParams(Params):
    rule: str = param("none", "strength of rule 'wall' at step 2", choices=(*STRENGTHS, "list"))


class LinePlugin(EnvPlugin):
    """A three-step line."""

    Params = LineParams

    def make(self, params: Params, *, seed: int | None = None, render_mode: str | None = None) -> Line:
        return Line(params.rule)  # type: ignore[attr-defined]


class Duo:
    """A two-step parallel game of agents ``a0`` and ``a1``, reward 1 each."""

    possible_agents = ["a0", "a1"]
    metadata: dict = {}

    def __init__(self) -> None:
        self.agents: list[str] = []
        self.t = 0

    def observation_space(self, agent: str) -> gym.spaces.Space:
        return gym.spaces.Discrete(3)

    def action_space(self, agent: str) -> gym.spaces.Space:
        return gym.spaces.Discrete(2)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        self.agents, self.t = list(self.possible_agents), 0
        return {a: 0 for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions: dict) -> tuple[dict, dict, dict, dict, dict]:
        self.t += 1
        done = self.t == 2
        out = ({a: self.t for a in self.agents}, dict.fromkeys(self.agents, 1.0), dict.fromkeys(self.agents, done),
               dict.fromkeys(self.agents, False), {a: {} for a in self.agents})  # fmt: skip
        if done:
            self.agents = []
        return out

    def close(self) -> None:
        pass


class DuoPlugin(EnvPlugin):
    """Two agents, each its own reward."""

    multi_agent = True

    def make(self, params: Params, *, seed: int | None = None, render_mode: str | None = None) -> Duo:
        return Duo()


class TeamDuoPlugin(DuoPlugin):
    """Two agents on one team reward: a game is one ``team`` episode."""

    team_reward = True


class Zero:
    """A policy that always plays action 0 (the default evaluate asks it)."""

    def predict(self, obs, deterministic=True):  # noqa: ANN001, ANN201
        return 0, None


WHATS = ("ok", "noclose", "every_other", "twice", "close_first", "ahead", "extra_once", "agent", "no_env",
         "rules_len", "rules_neg", "rules_nan", "rules_inf", "rules_zero", "rules_str", "td_str", "td_none",
         "metric_str", "metric_step", "totals_len", "after_reset")  # fmt: skip


@dataclass
class CloserParams(Params):
    what: str = param("ok", "what the algorithm does wrong", choices=WHATS)
    agent: str = param("", "the agent name it reports under ('': the env's own)")
    call: str = param("td", "the call given the agent name", choices=("td", "rules", "end_episode", "rule_totals"))


class Closer(AlgoPlugin):
    """Plays action 0 with a TD error of 0.5 per step and closes each episode at its end, unless told otherwise."""

    Params = CloserParams
    supports = Supports(action_spaces=("Discrete",), multi_agent=True)
    reports_td = True
    default_budget = Budget(episodes=4)

    def train(self, ctx, params):  # noqa: ANN001, ANN201, C901, PLR0912
        w = params.what
        if w == "no_env":
            ctx.td(0.5)
        env = ctx.make_env()
        multi = hasattr(env, "possible_agents")
        pending = False
        for k in range(1, ctx.budget.episodes + 1):  # not should_stop(): the budget counts closed episodes
            env.reset()
            if w == "after_reset" and pending:
                ctx.end_episode()
            if w == "close_first":
                ctx.end_episode()
            names = (["team"] if ctx.team else list(env.possible_agents)) if multi else ["agent"]
            done = False
            while not done:
                if multi:
                    _, _, terms, _, _ = env.step(dict.fromkeys(env.agents, 0))
                    done = not env.agents
                else:
                    _, _, term, trunc, _ = env.step(0)
                    done = term or trunc
                for name in names:
                    agent = params.agent or name
                    self._report(ctx, w, params.call, agent, name)
                if w == "ahead" and not done:
                    ctx.end_episode()
            if w == "totals_len":
                ctx.rule_totals(["a"], [1, 2], [1.0])
            if w == "metric_str":
                ctx.metric("loss", "high", ctx.steps_done)
            if w == "metric_step":
                ctx.metric("loss", 0.5, "late")
            for name in names:
                agent = params.agent or name
                if w == "after_reset":
                    pending = True
                elif w == "noclose" or (w == "every_other" and k % 2):
                    pass
                else:
                    ctx.end_episode(agent=agent if params.call == "end_episode" else name)
                if w == "twice":
                    ctx.end_episode()
                if w == "extra_once" and k == 2:
                    ctx.td(0.25)
                    ctx.end_episode()
        if pending:
            ctx.end_episode()
        return Zero()

    @staticmethod
    def _report(ctx, w: str, call: str, agent: str, name: str) -> None:  # noqa: ANN001
        rules = {"rules_len": (["a"], [1.0, 2.0]), "rules_neg": (["a"], [-2.0]), "rules_nan": (["a"], [float("nan")]),
                 "rules_inf": (["a"], [float("inf")]), "rules_zero": (["a", "b"], [0.0, 0.75]),
                 "rules_str": (["a"], ["strong"])}  # fmt: skip
        if w in rules:
            ctx.rules(*rules[w])
        if call == "rules" and agent != name:
            ctx.rules(["a"], [1.0], agent=agent)
        if call == "rule_totals" and agent != name:
            ctx.rule_totals(["a"], [1], [1.0], agent=agent)
        delta = {"td_str": "x", "td_none": None}.get(w, 0.5)
        ctx.td(delta, agent=agent if call == "td" else name)


@pytest.fixture
def plugins(monkeypatch: pytest.MonkeyPatch) -> None:
    """The plugins above registered as entry points, as an installed package registers its plugins."""
    real = registry.entry_points
    extra = [EntryPoint("line", f"{__name__}:LinePlugin", "rltool.envs"),
             EntryPoint("duo", f"{__name__}:DuoPlugin", "rltool.envs"),
             EntryPoint("team-duo", f"{__name__}:TeamDuoPlugin", "rltool.envs"),
             EntryPoint("closer", f"{__name__}:Closer", "rltool.algos")]  # fmt: skip
    monkeypatch.setattr(registry, "entry_points",
                        lambda group: list(real(group=group)) + [e for e in extra if e.group == group])  # fmt: skip


def _run(store, env: str = "line", episodes: int = 4, eval_episodes: int = 0, **overrides: str) -> int:  # noqa: ANN001
    spec = RunSpec(env=env, algo="closer", episodes=episodes, seed=0, overrides=overrides, eval_episodes=eval_episodes)
    return execute(store, spec).run_id


def _noted(store, **kwargs: str) -> tuple[int, list[str]]:  # noqa: ANN001
    """Run; its id and every note it gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RunNote)
        run_id = _run(store, **kwargs)
    return run_id, [str(w.message) for w in caught if issubclass(w.category, RunNote)]


def _failed(store, message: str, **kwargs: str) -> int:  # noqa: ANN001
    """Run, expect the one-line failure ``PluginBroken: message``; the run's row says failed. Returns its id."""
    with pytest.raises(RunFailed) as info:
        _run(store, **kwargs)
    text = str(info.value)
    assert re.fullmatch(rf"run \d+ failed: PluginBroken: {re.escape(message)} \(traceback stored; see 'rltool show "
                        r"\d+'\)", text), text  # fmt: skip
    run_id = read.resolve_run(store, "latest")
    assert read.run(store, run_id)["status"] == "failed"
    return run_id


def _td_n(store, run_id: int, mode: str = "train") -> list[int]:  # noqa: ANN001
    return read.episodes(store, run_id, mode=mode)["td_n"].tolist()


# -- closes against the env's episodes ----------------------------------------------------------------
def test_an_algorithm_that_never_closes_is_noted_and_its_episodes_stored_without_td(store, plugins) -> None:
    run_id, notes = _noted(store, what="noclose")
    assert notes == ["closer closed 0 of the 4 train episodes the env finished: it must call ctx.end_episode() once "
                     "per episode; the 4 it did not close are stored without TD statistics, and the 12 TD errors "
                     "reported for them are not stored"]  # fmt: skip
    assert read.run(store, run_id)["status"] == "completed"
    assert _td_n(store, run_id) == [0, 0, 0, 0]  # not all 12 under episode 1


def test_an_algorithm_closing_every_other_episode_is_noted(store, plugins) -> None:
    run_id, notes = _noted(store, what="every_other", episodes=6)
    assert notes == ["closer closed 3 of the 6 train episodes the env finished: it must call ctx.end_episode() once "
                     "per episode (each call closed the oldest episode still open, so the TD statistics of the 3 it "
                     "closed may hold other episodes' TD errors); the 3 it did not close are stored without TD "
                     "statistics"]  # fmt: skip
    assert _td_n(store, run_id) == [6, 6, 6, 0, 0, 0]


def test_one_extra_close_is_noted_at_the_end(store, plugins) -> None:
    run_id, notes = _noted(store, what="extra_once")
    assert notes == ["closer closed 5 train episodes but the env finished 4: it must call ctx.end_episode() once per "
                     "episode (each call closes the oldest episode not yet closed, so after an extra call every "
                     "episode's TD statistics hold the TD errors reported for the one before)"]  # fmt: skip
    assert _td_n(store, run_id) == [3, 3, 1, 3]


def test_a_second_close_of_one_episode_fails_at_that_call(store, plugins) -> None:
    run_id = _failed(store, "closer called ctx.end_episode() for train episode 2 before the env finished it, with no "
                            "ctx.td since the previous call: a second close of one episode gives each later one the TD "
                            "errors of the one before; call it once per episode", what="twice")  # fmt: skip
    assert _td_n(store, run_id) == [3]


def test_a_close_before_any_td_of_the_first_episode_fails_at_that_call(store, plugins) -> None:
    run_id = _failed(store, "closer called ctx.end_episode() for train episode 1 before the env finished it, with no "
                            "ctx.td before it: a second close of one episode gives each later one the TD errors of the "
                            "one before; call it once per episode", what="close_first")  # fmt: skip
    assert _td_n(store, run_id) == []


def test_two_closes_ahead_of_the_env_fail_at_the_second(store, plugins) -> None:
    _failed(store, "closer called ctx.end_episode() for train episode 2 while the env has not finished episode 1, "
                   "closed already: a second close of one episode gives each later one the TD errors of the one "
                   "before; call it once per episode", what="ahead")  # fmt: skip


@pytest.mark.parametrize("what", ["ok", "after_reset"])
def test_closes_at_the_end_or_after_the_next_reset_are_not_noted(store, plugins, what: str) -> None:
    """An evaluation that reports nothing (the default evaluate plays policy.predict) is no mismatch either."""
    run_id, notes = _noted(store, what=what, eval_episodes=2)
    assert notes == []
    assert _td_n(store, run_id) == [3, 3, 3, 3] and _td_n(store, run_id, "deterministic") == [0, 0]


def test_sb3_closing_after_the_vector_env_reset_is_not_noted(store, plugins) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RunNote)
        overrides = {"n_steps": "16", "batch_size": "16", "n_envs": "2"}
        run_id = execute(store, RunSpec(env="line", algo="ppo", steps=96, seed=0, eval_episodes=2,
                                        overrides=overrides)).run_id  # fmt: skip
    assert [str(w.message) for w in caught if "end_episode" in str(w.message)] == []
    assert set(_td_n(store, run_id)) == {3} and _td_n(store, run_id, "deterministic") == [3, 3]


# -- agent names ------------------------------------------------------------------------------------
@pytest.mark.parametrize("call", ["td", "rules", "end_episode", "rule_totals"])
def test_an_agent_the_env_has_not_is_refused_at_the_first_call(store, plugins, call: str) -> None:
    run_id = _failed(store, f"ctx.{call}(agent='bogus'): line has no agent 'bogus' (valid: agent)", agent="bogus",
                     call=call)  # fmt: skip
    assert _td_n(store, run_id) == ([3] if call == "end_episode" else [])  # the first episode's end, or none


def test_an_agent_of_a_multi_agent_env_is_one_of_its_agents(store, plugins) -> None:
    _failed(store, "ctx.td(agent='agent'): duo has no agent 'agent' (valid: a0, a1)", env="duo", agent="agent")
    run_id, notes = _noted(store, env="duo")
    assert notes == [] and _td_n(store, run_id) == [2] * 8  # 4 games × 2 agents


def test_a_team_env_names_its_one_agent_when_given_one_of_its_own(store, plugins) -> None:
    _failed(store, "ctx.td(agent='a0'): team-duo gives its agents one team reward (team_reward = True), so a game is "
                   "one episode of the agent 'team' (valid: team)", env="team-duo", agent="a0")  # fmt: skip
    run_id, notes = _noted(store, env="team-duo")
    assert notes == [] and _td_n(store, run_id) == [2] * 4


def test_td_before_any_recorded_env_is_refused(store, plugins) -> None:
    _failed(store, "ctx.td(agent='agent'): no recorded env was made yet (ctx.make_env()): TD errors and rule firings "
                   "belong to a recorded env's episodes (one played elsewhere is given whole to ctx.record_episode)",
            what="no_env")  # fmt: skip


# -- rule strengths -----------------------------------------------------------------------------------
@pytest.mark.parametrize(("what", "value"), [("rules_neg", "-2.0"), ("rules_nan", "nan"), ("rules_inf", "inf"),
                                             ("rules_str", "str 'strong'")])  # fmt: skip
def test_a_strength_from_ctx_rules_that_is_not_finite_and_positive_stops_the_run(store, plugins, what: str,
                                                                                  value: str) -> None:  # fmt: skip
    run_id = _failed(store, f"ctx.rules: rule 'a' has strength {value}: a strength must be a finite number ≥ 0 (0: not "
                            "fired)", what=what)  # fmt: skip
    assert read.rule_firings(store, run_id).empty


def test_a_zero_strength_is_allowed_and_not_stored(store, plugins) -> None:
    run_id = _run(store, what="rules_zero", episodes=2)
    firings = read.rule_firings(store, run_id)
    assert firings[["episode", "rule", "n_fired", "strength_sum"]].values.tolist() == [[1, "b", 3, 2.25],
                                                                                       [2, "b", 3, 2.25]]  # fmt: skip


@pytest.mark.parametrize(("rule", "value"), [("neg", "-1.0"), ("nan", "nan"), ("inf", "inf")])
def test_a_strength_in_info_rules_that_is_not_finite_and_positive_stops_the_run(store, plugins, rule: str,
                                                                                 value: str) -> None:  # fmt: skip
    run_id = _failed(store, f"line: info['rltool.rules'] at step 2 of episode 1: rule 'wall' has strength {value}: a "
                            "strength must be a finite number ≥ 0 (0: not fired)", rule=rule)  # fmt: skip
    assert _td_n(store, run_id) == []


def test_a_zero_strength_in_info_rules_is_not_stored(store, plugins) -> None:
    run_id = _run(store, rule="zero", episodes=2)
    assert read.rule_firings(store, run_id).empty and _td_n(store, run_id) == [3, 3]


@pytest.mark.parametrize(("rule", "message"), [
    ("list", "must be a dict of rule name → strength, got list ['wall']"),
    ("neg", ": rule 'wall' has strength -1.0: a strength must be a finite number ≥ 0 (0: not fired)"),
    ("inf", ": rule 'wall' has strength inf: a strength must be a finite number ≥ 0 (0: not fired)"),
    ("nan", ": rule 'wall' has strength nan: a strength must be a finite number ≥ 0 (0: not fired)"),
])  # fmt: skip
def test_check_env_refuses_what_a_run_refuses(rule: str, message: str) -> None:
    with pytest.raises(PluginBroken) as info:
        check_env(_line_with(rule), steps=5)
    assert str(info.value) == f"info['rltool.rules']{'' if message[0] == ':' else ' '}{message}"


@pytest.mark.parametrize("rule", ["zero", "half"])
def test_check_env_passes_zero_and_positive_strengths(rule: str) -> None:
    check_env(_line_with(rule), steps=5)


def _line_with(strength: str) -> EnvPlugin:
    """The line plugin whose default rule strength is ``strength`` (check_env plays the defaults)."""

    @dataclass
    class WithRule(Params):
        rule: str = param(strength, "strength of rule 'wall' at step 2", choices=(*STRENGTHS, "list"))

    class Plugin(LinePlugin):
        Params = WithRule

    return Plugin()


# -- values of the wrong kind --------------------------------------------------------------------------
@pytest.mark.parametrize(("what", "message"), [
    ("rules_len", "ctx.rules: 1 ids and 2 strengths"),
    ("totals_len", "ctx.rule_totals: 1 ids, 2 n_fired and 1 strength_sum"),
    ("td_str", "ctx.td: TD errors must be a number or an array of numbers, got str 'x'"),
    ("td_none", "ctx.td: TD errors must be a number or an array of numbers, got NoneType None"),
    ("metric_str", "ctx.metric('loss'): the value must be a number, got str 'high'"),
    ("metric_step", "ctx.metric('loss'): the step must be an integer, got str 'late'"),
])  # fmt: skip
def test_a_call_given_values_of_the_wrong_kind_names_the_call(store, plugins, what: str, message: str) -> None:
    _failed(store, message, what=what)
