"""How the recorder joins the env's and the algorithm's halves of an episode: a change is stamped with the episode
its reset started, whenever the algorithm closes the ones before; an algorithm that never closes its episodes, or
reports TD errors without declaring it, is stopped with one line instead of running on or losing numbers."""

from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import EntryPoint

import gymnasium as gym
import pytest

from rltool import registry
from rltool.api import INFO_CHANGE, AlgoPlugin, Budget, EnvPlugin, Params, Supports, param
from rltool.errors import RunFailed
from rltool.recorder import EpisodeRecorder, RecordedEnv
from rltool.runner import RunSpec, execute
from rltool.store import read
from rltool.store.runs import create_run
from rltool.store.writer import StoreWriter


class Shifting(gym.Env):
    """Three steps per episode; its reset info reports a change at episode ``change_at``."""

    def __init__(self, change_at: int) -> None:
        self.change_at = change_at
        self.observation_space = gym.spaces.Discrete(4)
        self.action_space = gym.spaces.Discrete(2)
        self.episode = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        return 0, ({INFO_CHANGE: {"slip": 0.6}} if self.episode == self.change_at else {})

    def step(self, action: int) -> tuple[int, float, bool, bool, dict]:
        self.t += 1
        return self.t, 1.0, self.t == 3, False, {}


@dataclass
class ShiftingParams(Params):
    change_at: int = param(3, "episode whose reset reports a change", range=(1, None))


class ShiftingPlugin(EnvPlugin):
    """A three-step line whose dynamics change once."""

    Params = ShiftingParams

    def make(self, params: Params, *, seed: int | None = None, render_mode: str | None = None) -> Shifting:
        return Shifting(params.change_at)  # type: ignore[attr-defined]


@dataclass
class PlayerParams(Params):
    close: str = param("at_end", "when the episode is closed", choices=("at_end", "after_next_reset", "never"))


class Player(AlgoPlugin):
    """Steps action 0 with a TD error of 0.5 per step; closes each episode at its end, after the next reset (an
    off-line update), or never."""

    Params = PlayerParams
    supports = Supports(action_spaces=("Discrete",))
    reports_td = True
    default_budget = Budget(episodes=6)

    def train(self, ctx, params):  # noqa: ANN001, ANN201
        env = ctx.make_env()
        pending = False
        while not ctx.should_stop():
            env.reset()
            if pending:
                ctx.end_episode()
            done = False
            while not done:
                _, _, term, trunc, _ = env.step(0)
                ctx.td(0.5)
                done = term or trunc
            if params.close == "at_end":
                ctx.end_episode()
            pending = params.close == "after_next_reset"
        if pending:
            ctx.end_episode()
        return None


@dataclass
class UnflaggedParams(Params):
    call: str = param("td", "the TD call it makes", choices=("td", "end_episode"))


class Unflagged(Player):
    """Reports TD errors but does not declare reports_td."""

    Params = UnflaggedParams  # type: ignore[assignment]
    reports_td = False

    def train(self, ctx, params):  # noqa: ANN001, ANN201
        env = ctx.make_env()
        while not ctx.should_stop():
            env.reset()
            done = False
            while not done:
                _, _, term, trunc, _ = env.step(0)
                if params.call == "td":
                    ctx.td(0.5)
                done = term or trunc
            ctx.end_episode()
        return None


@pytest.fixture
def plugins(monkeypatch: pytest.MonkeyPatch) -> None:
    """The plugins above registered as entry points, as an installed package registers its plugins."""
    real = registry.entry_points
    extra = [EntryPoint("shifting", f"{__name__}:ShiftingPlugin", "rltool.envs"),
             EntryPoint("player", f"{__name__}:Player", "rltool.algos"),
             EntryPoint("unflagged", f"{__name__}:Unflagged", "rltool.algos")]  # fmt: skip
    monkeypatch.setattr(registry, "entry_points",
                        lambda group: list(real(group=group)) + [e for e in extra if e.group == group])  # fmt: skip


def _changes(store, run_id: int) -> list[int]:  # noqa: ANN001
    ev = read.events(store, run_id, kind="change")
    return [int(e) for e in ev["episode"]]


@pytest.mark.parametrize("close", ["at_end", "after_next_reset"])
def test_a_change_is_stamped_with_the_episode_its_reset_started(store, plugins, close: str) -> None:
    run_id = execute(store, RunSpec(env="shifting", algo="player", episodes=6, seed=0,
                                    overrides={"close": close, "change_at": "3"})).run_id  # fmt: skip
    assert _changes(store, run_id) == [3]
    eps = read.episodes(store, run_id)
    assert eps["episode"].tolist()[:6] == [1, 2, 3, 4, 5, 6] and eps["td_n"].eq(3).all()


def test_sb3_stamps_a_change_at_its_episode_though_it_closes_episodes_after_the_auto_reset(store, plugins) -> None:
    overrides = {"change_at": "5", "n_steps": "16", "batch_size": "16"}
    run_id = execute(store, RunSpec(env="shifting", algo="ppo", steps=48, seed=0, overrides=overrides)).run_id
    assert _changes(store, run_id) == [5]
    assert read.episodes(store, run_id)["td_n"].tolist()[:4] == [3, 3, 3, 3]


def test_sb3_on_ball_balance_keeps_the_scripted_change_at_its_episode(store) -> None:
    run_id = execute(store, RunSpec(env="ball-balance", algo="ppo", episodes=5, seed=0,
                                    overrides={"schedule": {"4": {"m": 0.5}}, "n_steps": "32"})).run_id  # fmt: skip
    ev = read.events(store, run_id, kind="change")
    assert ev["episode"].tolist() == [4] and ev["data"].iloc[0] == {"m": 0.5}


def test_a_change_whose_episode_never_ended_is_stored_at_the_next_number(store) -> None:
    run_id = create_run(store, name="t", env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                        versions={}, tags=[])  # fmt: skip
    writer = StoreWriter(store, run_id=run_id, background=False)
    rec = EpisodeRecorder(writer, run_id, wait_for_algo=True)
    env = RecordedEnv(Shifting(change_at=2), rec, slot=0)
    env.reset()
    for _ in range(3):
        env.step(0)
    env.reset()  # episode 2 starts changed; the run ends before it does, and before episode 1 is closed
    rec.drain()
    writer.close()
    assert _changes(store, run_id) == [2] and read.episodes(store, run_id)["episode"].tolist() == [1]


def test_an_algorithm_that_never_closes_its_episodes_fails_once_a_thousand_wait(store, plugins) -> None:
    with pytest.raises(RunFailed, match=r"PluginBroken: player declares reports_td = True but has not closed any of "
                                        r"the last 1001 episodes the env finished: it must call ctx.end_episode\(\) "
                                        r"once per episode \(at most 1000 may wait for it\)"):  # fmt: skip
        execute(store, RunSpec(env="shifting", algo="player", episodes=20, seed=0, overrides={"close": "never"}))
    row = read.run(store, read.resolve_run(store, "latest"))
    assert row["status"] == "failed" and row["n_episodes"] == 1001
    assert len(read.episodes(store, int(row["id"]))) == 1001  # the env's episodes are kept, without TD errors


@pytest.mark.parametrize("call", ["td", "end_episode"])
def test_td_reports_without_reports_td_fail_at_the_first_call(store, plugins, call: str) -> None:
    with pytest.raises(RunFailed, match=rf"PluginBroken: unflagged calls ctx.{call} but does not declare reports_td = "
                                        r"True: set it on the plugin class"):  # fmt: skip
        execute(store, RunSpec(env="shifting", algo="unflagged", episodes=3, seed=0, overrides={"call": call}))
    row = read.run(store, read.resolve_run(store, "latest"))
    assert row["status"] == "failed"
