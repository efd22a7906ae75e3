"""Pistonball env plugin and shared-policy PPO: preprocessing, team episodes, success, per-game TD."""

from __future__ import annotations

import json

import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback

from rltool.plugins.envs.pistonball import Pistonball, PistonballParams, area_resize
from rltool.runner import RunSpec, execute
from rltool.store import read


def _rollout(seed: int, steps: int = 30) -> tuple[list[float], dict]:
    env = Pistonball().make(PistonballParams(n_pistons=3, max_cycles=steps), seed=seed)
    obs, _ = env.reset()
    rng = np.random.default_rng(0)
    rewards, infos = [], {}
    while env.agents:
        acts = {a: int(rng.integers(3)) for a in env.agents}
        obs, rew, _, _, infos = env.step(acts)
        assert len(set(rew.values())) == 1  # the reward is shared
        rewards.append(next(iter(rew.values())))
    env.close()
    return rewards, {"obs": obs, "infos": infos}


def test_preprocessed_observations_and_shared_reward() -> None:
    env = Pistonball().make(PistonballParams(n_pistons=3), seed=0)
    obs, _ = env.reset()
    assert env.observation_space("piston_0").shape == (64, 64, 2)
    assert obs["piston_1"].shape == (64, 64, 2) and obs["piston_1"].dtype == np.uint8
    assert obs["piston_1"][..., 0].max() == 0  # the stack starts from a blank frame
    assert obs["piston_1"][..., 1].max() > 0
    env.close()


def test_same_seed_same_game_and_success_in_final_info() -> None:
    r1, end1 = _rollout(5)
    r2, _ = _rollout(5)
    assert r1 == r2
    final = end1["infos"]["piston_0"]
    assert final["is_success"] == (len(r1) < 30)


def test_area_resize_matches_a_plain_loop() -> None:
    x = np.random.default_rng(1).random((2, 457, 5, 1)).astype(np.float32)
    out = area_resize(x, 1, 64)
    edges = np.linspace(0, 457, 65)
    j = 10
    lo, hi = edges[j], edges[j + 1]
    cells = range(int(lo), int(np.ceil(hi)))
    ref = sum(x[1, i, 3, 0] * (min(hi, i + 1) - max(lo, i)) for i in cells) / (hi - lo)
    assert out.shape == (2, 64, 5, 1)
    assert out[1, j, 3, 0] == pytest.approx(ref, rel=1e-5)


def test_ci_run_stores_team_games_of_both_modes_with_td(cli, db_path) -> None:
    res = cli("run", "pistonball", "ppo", "--steps", "2048", "--set", "n_pistons=4", "--set", "n_steps=256",
              "--eval-episodes", "2", "--eval-mode", "both", "--seed", "1", "--json", "--db", str(db_path))
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output[res.output.index("{"):])
    from rltool.store.db import open_store

    store = open_store(str(db_path))
    eps = read.episodes(store, summary["id"])
    assert set(eps["agent"]) == {"team"}
    counts = eps.groupby("mode").size().to_dict()
    assert counts["deterministic"] == 2 and counts["stochastic"] == 2
    assert counts["train"] == summary["n_episodes"] >= 1
    # --steps counts agent-steps: 2 rollouts of 256 steps × 4 pistons, and the run's step count says so
    assert summary["n_steps"] == 2048 and eps.loc[eps["mode"] == "train", "step"].max() <= 2048
    # every piston's δ of a game is pooled into its one team row
    assert (eps["td_n"] == 4 * eps["length"]).all()
    assert eps["td_std"].notna().all() and eps["return"].notna().all()
    ends = eps["success"].astype(bool) == (eps["length"] < 125)
    assert ends.all()
    assert read.artifacts(store, summary["id"], kind="checkpoint")["path"].str.endswith("final.zip").any()


def test_ten_games_of_twenty_pistons_are_ten_team_episodes(store) -> None:
    spec = RunSpec(env="pistonball", algo="random", episodes=10, seed=0,
                   overrides={"n_pistons": "20", "max_cycles": "15"})  # fmt: skip
    result = execute(store, spec)
    eps = read.episodes(store, result.run_id)
    assert result.episodes == 10
    assert len(eps) == 10 and set(eps["agent"]) == {"team"}
    assert list(eps["episode"]) == list(range(1, 11))


class _Buffer(BaseCallback):
    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        buf = self.model.rollout_buffer
        self.rewards, self.values = buf.rewards.copy(), buf.values.copy()
        self.starts = buf.episode_starts.copy()


def test_team_td_pools_every_piston_of_a_game(store, monkeypatch) -> None:
    """Per game, the team row's δ statistics equal those pooled from SB3's buffer over all 3 piston slots."""
    from rltool.plugins.algos import sb3_multi

    captured: list[_Buffer] = []
    real = sb3_multi.Evaluator.callback

    def with_capture(self):
        cap = _Buffer()
        captured.append(cap)
        from stable_baselines3.common.callbacks import CallbackList

        return CallbackList([real(self), cap])

    monkeypatch.setattr(sb3_multi.Evaluator, "callback", with_capture)
    gamma = 0.9
    spec = RunSpec(env="pistonball", algo="ppo", steps=3 * 200, seed=3,
                   overrides={"n_pistons": "3", "max_cycles": "40", "n_steps": "200", "batch_size": "200",
                              "n_epochs": "1", "gamma": str(gamma)})  # fmt: skip
    result = execute(store, spec)
    cap = captured[0]
    eps = read.episodes(store, result.run_id, mode="train")
    starts = cap.starts[:, 0]
    bounds = list(np.flatnonzero(starts)) + [len(starts)]
    games = list(zip(bounds[:-1], bounds[1:], strict=True))[:-1]  # the last game is unfinished
    assert len(games) >= 3
    for k, (a, b) in enumerate(games):
        nxt_v = cap.values[a + 1 : b + 1]
        nxt_start = cap.starts[a + 1 : b + 1]
        deltas = cap.rewards[a:b] + gamma * nxt_v * (1 - nxt_start) - cap.values[a:b]
        row = eps.iloc[k + (1 if starts[0] == 0 else 0)]
        assert row["length"] == b - a
        assert row["td_n"] == deltas.size
        assert row["td_mean"] == pytest.approx(deltas.mean(), rel=1e-4, abs=1e-5)
        assert row["td_std"] == pytest.approx(deltas.std(ddof=1), rel=1e-3, abs=1e-5)


class _TwoAgents:
    """A 3-step parallel game whose agents' rewards differ only when ``split`` is set."""

    possible_agents = ["a", "b"]

    def __init__(self, split: bool) -> None:
        self.split = split
        self.agents: list[str] = []
        self.t = 0

    def action_space(self, agent: str):
        from gymnasium import spaces

        return spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        self.agents, self.t = list(self.possible_agents), 0
        return {a: 0 for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        self.t += 1
        rew = {"a": 1.0, "b": 3.0 if self.split else 1.0}
        done = self.t == 3
        out = ({a: 0 for a in self.agents}, rew, dict.fromkeys(self.agents, done), dict.fromkeys(self.agents, False),
               {a: {} for a in self.agents})  # fmt: skip
        if done:
            self.agents = []
        return out


@pytest.mark.parametrize("split", [False, True])
def test_agent_rows_beside_the_team_row_only_when_rewards_differ(store, split: bool) -> None:
    from rltool.recorder import EpisodeRecorder, RecordedParallelEnv
    from rltool.store.runs import create_run
    from rltool.store.writer import StoreWriter

    run_id = create_run(store, name=None, env="fake", algo="none", seed=0, config={}, env_params={},
                        algo_params={}, versions={}, tags=[])  # fmt: skip
    writer = StoreWriter(store, run_id=run_id, background=False)
    rec = EpisodeRecorder(writer, run_id, wait_for_algo=False)
    env = RecordedParallelEnv(_TwoAgents(split), rec, 0, team=True)
    for _ in range(2):
        env.reset()
        while env.agents:
            env.step({"a": 0, "b": 0})
    writer.close()
    eps = read.episodes(store, run_id)
    assert rec.episodes_done() == 2
    team = eps[eps["agent"] == "team"]
    assert list(team["return"]) == ([6.0, 6.0] if split else [3.0, 3.0])
    if split:
        per = eps[eps["agent"] != "team"].groupby("agent")["return"].apply(list).to_dict()
        assert per == {"a": [3.0, 3.0], "b": [9.0, 9.0]}
    else:
        assert set(eps["agent"]) == {"team"}
