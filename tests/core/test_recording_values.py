"""Values a plugin hands the recorder that the store cannot hold: refused at the call that made them, with one line
naming what was wrong, and every row before it kept (or, for a metric, the bad value alone left out and noted)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from importlib.metadata import EntryPoint

import gymnasium as gym
import numpy as np
import pytest

from rltool import registry
from rltool.api import INFO_CHANGE, INFO_RULES, AlgoPlugin, Budget, EnvPlugin, Params, Supports, param
from rltool.context import RunNote
from rltool.errors import RunFailed
from rltool.runner import RunSpec, execute
from rltool.store import read


class Line(gym.Env):
    """Three steps per episode, reward 1 each; ``mode`` misbehaves at step 2 of episode ``bad_at``."""

    def __init__(self, mode: str, bad_at: int) -> None:
        self.mode, self.bad_at = mode, bad_at
        self.observation_space = gym.spaces.Discrete(4)
        self.action_space = gym.spaces.Discrete(2)
        self.episode = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        return 0, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict]:
        self.t += 1
        reward, info = 1.0, {}
        if self.episode == self.bad_at and self.t == 2:
            if self.mode == "nan_reward":
                reward = float("nan")
            elif self.mode == "rules_list":
                info[INFO_RULES] = ["wall_bump"]
            elif self.mode == "change_in_step":
                info[INFO_CHANGE] = {"slip": 0.9}
        return self.t, reward, self.t == 3, False, info


@dataclass
class LineParams(Params):
    mode: str = param("none", "misbehaviour", choices=("none", "nan_reward", "rules_list", "change_in_step"))
    bad_at: int = param(3, "episode of the misbehaviour", range=(1, None))


class LinePlugin(EnvPlugin):
    """A three-step line that can misbehave."""

    Params = LineParams

    def make(self, params: Params, *, seed: int | None = None, render_mode: str | None = None) -> Line:
        return Line(params.mode, params.bad_at)  # type: ignore[attr-defined]


@dataclass
class StepperParams(Params):
    what: str = param("none", "misbehaviour", choices=("none", "metric_nan", "event_np", "event_obj", "extra_np",
                                                       "extra_obj", "ret_nan", "refused_last", "overrun",
                                                       "td_nan", "overrun_steps"))  # fmt: skip
    at: int = param(2, "episode of the misbehaviour", range=(1, None))


class Stepper(AlgoPlugin):
    """Steps action 0, reports a TD error of 0.5 per step and closes each episode."""

    Params = StepperParams
    supports = Supports(action_spaces=("Discrete",))
    reports_td = True
    default_budget = Budget(episodes=4)

    def train(self, ctx, params):  # noqa: ANN001, ANN201
        env = ctx.make_env()
        k = 0
        losses = [float("nan"), float("inf"), float("nan"), float("nan")]
        past = k  # overrun_steps: the episodes played once the step budget was spent
        while (not ctx.should_stop() or (params.what == "overrun" and k < ctx.budget.episodes + params.at)
               or (params.what == "overrun_steps" and past < params.at)):  # fmt: skip
            past += ctx.budget_spent()
            k += 1
            if params.what == "ret_nan" and k == params.at:
                ctx.record_episode(ret=float("nan"), length=3)
                continue
            env.reset(seed=k)
            done = False
            while not done:
                _, _, term, trunc, _ = env.step(0)
                ctx.td(float("nan") if params.what == "td_nan" and k >= params.at else 0.5)
                done = term or trunc
            extra = {}
            if params.what == "metric_nan":
                ctx.metric("loss", losses[k - 1], ctx.steps_done)
                ctx.metric("lr", np.float32(0.25), np.int64(ctx.steps_done))
            elif k == params.at and params.what == "event_np":
                ctx.event("mine", {"v": np.float32(1.0), "arr": np.arange(3), "n": np.int64(7)})
            elif k == params.at and params.what == "event_obj":
                ctx.event("mine", {"ok": 1, "obj": object()})
            elif k == params.at and params.what == "extra_np":
                extra = {"loss": np.float32(0.5), "hist": np.array([1.5, 2.5])}
            elif k == params.at and params.what == "extra_obj":
                extra = {"obj": object()}
            ctx.end_episode(**extra)
        if params.what == "refused_last":  # a row the database refuses, queued after the last episode
            ctx.writer.add("metrics", (ctx.run_id, 1, "raw", None))
        return None


@pytest.fixture
def plugins(monkeypatch: pytest.MonkeyPatch) -> None:
    """``line`` and ``stepper`` registered as entry points, as an installed package registers its plugins."""
    real = registry.entry_points
    extra = [EntryPoint("line", f"{__name__}:LinePlugin", "rltool.envs"),
             EntryPoint("stepper", f"{__name__}:Stepper", "rltool.algos")]  # fmt: skip
    monkeypatch.setattr(registry, "entry_points",
                        lambda group: list(real(group=group)) + [e for e in extra if e.group == group])  # fmt: skip


def _run(store, episodes: int = 4, **overrides: str) -> int:  # noqa: ANN001
    return execute(store, RunSpec(env="line", algo="stepper", episodes=episodes, seed=0, overrides=overrides)).run_id


def _failed(store, match: str, **overrides: str) -> int:  # noqa: ANN001
    """Run, expect the one-line failure ``match``; the run's row says failed. Returns its id."""
    with pytest.raises(RunFailed, match=match) as info:
        _run(store, **overrides)
    assert "\n" not in str(info.value)
    run_id = read.resolve_run(store, "latest")
    assert read.run(store, run_id)["status"] == "failed"
    return run_id


def test_a_nan_metric_is_left_out_and_noted_once_per_key_with_the_valid_rows_all_stored(store, plugins) -> None:
    with pytest.warns(RunNote) as notes:
        run_id = _run(store, what="metric_nan")
    texts = [str(n.message) for n in notes if "metric" in str(n.message)]
    assert texts == ["metric 'loss' was NaN at step 3: not stored (and 3 more NaN or infinite values)"]
    row = read.run(store, run_id)
    assert row["status"] == "completed"
    metrics = read.metrics(store, run_id)
    assert list(zip(metrics["key"], metrics["step"], metrics["value"], strict=True)) == [
        ("lr", 3, 0.25), ("lr", 6, 0.25), ("lr", 9, 0.25), ("lr", 12, 0.25)]  # fmt: skip
    eps = read.episodes(store, run_id)
    assert eps["return"].tolist() == [3.0] * 4 and eps["td_n"].tolist() == [3] * 4


def test_a_nan_reward_fails_the_run_at_its_step_and_keeps_the_episodes_before(store, plugins) -> None:
    run_id = _failed(store, r"ValueError: line returned a reward of nan at step 2 of episode 3: rewards must be "
                            r"finite numbers", mode="nan_reward", bad_at="3")  # fmt: skip
    eps = read.episodes(store, run_id)
    assert eps["episode"].tolist() == [1, 2] and eps["return"].tolist() == [3.0, 3.0]
    assert eps["td_n"].tolist() == [3, 3]


def test_a_nan_return_given_to_record_episode_fails_at_that_call(store, plugins) -> None:
    run_id = _failed(store, r"ValueError: ctx.record_episode: ret is nan for episode 2 of agent 'agent' "
                            r"\(stepper on line\)", what="ret_nan", at="2")  # fmt: skip
    assert read.episodes(store, run_id)["return"].tolist() == [3.0]


def test_scripted_rules_that_are_not_a_dict_name_the_key_and_the_step(store, plugins) -> None:
    run_id = _failed(store, r"ValueError: line: info\['rltool.rules'\] must be a dict of rule name → strength .*got "
                            r"list \['wall_bump'\] at step 2 of episode 2", mode="rules_list", bad_at="2")  # fmt: skip
    assert read.episodes(store, run_id)["episode"].tolist() == [1]


def test_a_change_in_a_step_info_is_noted_once_and_not_stored(store, plugins) -> None:
    with pytest.warns(RunNote) as notes:
        run_id = _run(store, mode="change_in_step", bad_at="2")
    texts = [str(n.message) for n in notes]
    assert texts == ["line put info['rltool.change'] in a step info (step 2 of episode 2): a change is read from the "
                     "reset info only, as the change of the episode that starts, so it and any later one in a step "
                     "info are not stored"]  # fmt: skip
    assert read.events(store, run_id).empty and len(read.episodes(store, run_id)) == 4


def test_numpy_values_in_events_and_extras_are_stored_as_numbers_and_lists(store, plugins) -> None:
    ev = read.events(store, _run(store, what="event_np", at="2"))
    assert list(ev["episode"]) == [3] and ev["data"].iloc[0] == {"v": 1.0, "arr": [0, 1, 2], "n": 7}
    eps = read.episodes(store, _run(store, what="extra_np", at="2"))
    assert eps["extra"].iloc[1] == {"loss": 0.5, "hist": [1.5, 2.5]} and eps["extra"].drop(index=1).isna().all()


@pytest.mark.parametrize(("what", "where"), [("event_obj", r"ctx.event\('mine'\) data\['obj'\]"),
                                             ("extra_obj", r"ctx.end_episode extra\['obj'\]")])  # fmt: skip
def test_an_object_json_cannot_hold_fails_the_run_naming_its_key(store, plugins, what: str, where: str) -> None:
    run_id = _failed(store, rf"ValueError: {where} is object <object object at .*>, which JSON cannot store: give "
                            r"numbers, strings", what=what, at="2")  # fmt: skip
    assert read.episodes(store, run_id)["episode"].tolist() == ([1] if what == "extra_obj" else [1, 2])


def test_a_row_refused_at_the_final_write_fails_the_run_and_keeps_the_rest(store, plugins) -> None:
    run_id = _failed(store, "NOT NULL constraint failed: metrics.value", what="refused_last")
    assert read.episodes(store, run_id)["episode"].tolist() == [1, 2, 3, 4]  # every episode stored
    assert "RunFailed" in read.run(store, run_id)["error"]


def test_an_algorithm_playing_past_its_episode_budget_is_noted(store, plugins) -> None:
    with pytest.warns(RunNote) as notes:
        run_id = _run(store, what="overrun", at="2")
    assert [str(n.message) for n in notes] == [
        "stepper played 6 training episodes against a budget of 4: it does not stop when ctx.should_stop() says so "
        "(every episode is stored and counted)"
    ]
    assert read.run(store, run_id)["n_episodes"] == 6
    with warnings.catch_warnings():  # one episode past: an algorithm closing its episodes may play it, unnoted
        warnings.simplefilter("error", RunNote)
        _run(store, what="overrun", at="1")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RunNote)  # one that stops on time gets no note
        _run(store)


def test_an_algorithm_playing_past_its_step_budget_is_noted(store, plugins) -> None:
    """A step budget of 7 ends with the third 3-step episode (9 steps); two more begun after it are noted."""
    def steps_run(at: str) -> int:
        spec = RunSpec(env="line", algo="stepper", steps=7, seed=0, overrides={"what": "overrun_steps", "at": at})
        return execute(store, spec).run_id

    with pytest.warns(RunNote) as notes:
        run_id = steps_run("2")
    assert [str(n.message) for n in notes] == [
        "stepper took 15 training steps against a budget of 7, beginning 2 episodes once it was spent: it does not "
        "stop when ctx.should_stop() says so (every step is stored and counted)"
    ]
    assert read.run(store, run_id)["n_steps"] == 15
    with warnings.catch_warnings():  # one episode past: an algorithm closing its episodes may play it, unnoted
        warnings.simplefilter("error", RunNote)
        steps_run("1")
    with warnings.catch_warnings():  # one that stops with the episode reaching the budget gets no note
        warnings.simplefilter("error", RunNote)
        assert read.run(store, execute(store, RunSpec(env="line", algo="stepper", steps=7, seed=0)).run_id)[
            "n_steps"] == 9  # fmt: skip


def test_nan_td_errors_are_said_once_and_their_episodes_stored_without_td_statistics(store, plugins) -> None:
    with pytest.warns(RunNote) as notes:
        run_id = _run(store, what="td_nan", at="3")
    assert [str(n.message) for n in notes] == [
        "2 episodes had NaN or infinite TD errors (the first: train episode 3): their TD statistics are stored empty"
    ]
    eps = read.episodes(store, run_id)
    assert eps["td_mean"].isna().tolist() == [False, False, True, True]
    assert eps["td_mean"].iloc[0] == 0.5 and eps["return"].tolist() == [3.0] * 4
