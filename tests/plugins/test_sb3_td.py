"""SB3 TD errors checked against a plain-loop reference over SB3's own rollout buffer."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from rltool.runner import RunSpec, execute
from rltool.store import read


class _Capture(BaseCallback):
    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        buf = self.model.rollout_buffer
        self.rewards = buf.rewards[:, 0].copy()  # truncation bootstrap already added by SB3
        self.values = buf.values[:, 0].copy()
        self.starts = buf.episode_starts[:, 0].copy()
        self.last_value = float(self.locals["values"].ravel()[0])
        self.last_done = bool(self.locals["dones"][0])


def _reference_episodes(cap: _Capture, gamma: float) -> list[np.ndarray]:
    """Per-episode δ_t = r_t + γ V(s_{t+1})(1 − start_{t+1}) − V(s_t) from the buffer, complete episodes only."""
    n = len(cap.rewards)
    deltas = np.empty(n)
    for t in range(n):
        if t == n - 1:
            next_v, next_start = cap.last_value, float(cap.last_done)
        else:
            next_v, next_start = cap.values[t + 1], cap.starts[t + 1]
        deltas[t] = cap.rewards[t] + gamma * next_v * (1.0 - next_start) - cap.values[t]
    bounds = list(np.flatnonzero(cap.starts)) + [n]
    return [deltas[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)][:-1]  # last one is unfinished


def test_ppo_td_matches_the_rollout_buffer(store) -> None:
    gamma, n_steps = 0.9, 256
    spec = RunSpec(env="CartPole-v1", algo="ppo", steps=n_steps, seed=7,
                   overrides={"n_steps": str(n_steps), "batch_size": "64", "gamma": str(gamma)})  # fmt: skip
    result = execute(store, spec)
    eps = read.episodes(store, result.run_id)

    cap = _Capture()
    model = PPO("MlpPolicy", DummyVecEnv([lambda: Monitor(gym.make("CartPole-v1"))]), seed=7, n_steps=n_steps,
                batch_size=64, gamma=gamma)  # fmt: skip
    model.learn(n_steps, callback=cap)
    ref = _reference_episodes(cap, gamma)
    assert len(ref) >= 5
    assert eps["length"].tolist()[: len(ref)] == [len(d) for d in ref]
    for row, d in zip(eps.to_dict(orient="records"), ref, strict=False):
        assert row["td_n"] == len(d)
        assert row["td_mean"] == pytest.approx(d.mean(), abs=1e-5)
        assert row["td_std"] == pytest.approx(d.std(ddof=1), abs=1e-5)
        assert row["td_min"] == pytest.approx(d.min(), abs=1e-5)
        assert row["td_max"] == pytest.approx(d.max(), abs=1e-5)


@pytest.mark.parametrize("algo", ["ppo", "a2c"])
def test_truncated_episodes_of_a_discrete_observation_env_bootstrap_from_the_final_state(store, algo) -> None:
    """FrozenLake's observation is a bare int: the time-limit bootstrap must batch it, not index it."""
    spec = RunSpec(env="FrozenLake-v1", algo=algo, steps=64, seed=0, eval_episodes=2,
                   overrides={"n_steps": "16", "max_episode_steps": "3"})  # fmt: skip
    result = execute(store, spec)
    eps = read.episodes(store, result.run_id, mode="train")
    assert result.status == "completed" and len(eps) >= 64 // 3 - 1
    assert len(read.episodes(store, result.run_id, mode="deterministic")) == 2  # predict's 0-d array as an int
    assert (eps["td_n"] == eps["length"]).all() and eps["length"].max() <= 3


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_a_surgical_stage_of_an_actor_critic_algorithm_keeps_both_optimisers(store, algo) -> None:
    """SAC/TD3/DDPG have an optimiser per network, not policy.optimizer: --from must carry both."""
    from rltool.runner import spec_from_run

    parent = execute(store, RunSpec(env="Pendulum-v1", algo=algo, steps=120, seed=0, name="p",
                                    overrides={"learning_starts": "50"}))  # fmt: skip
    child = execute(store, spec_from_run(store, "p", {"learning_rate": "1e-4"}))
    assert (parent.status, child.status) == ("completed", "completed")
    assert read.run(store, child.run_id)["config"]["lineage"]["kind"] == "surgical"


def test_a_surgical_off_policy_stage_continues_the_replay_buffer_and_the_entropy_coefficient(store) -> None:
    """With save_replay_buffer the child trains from its first step on the parent's transitions; SAC's learned
    entropy coefficient goes on from the parent's; a rebuild stage (buffer_size changed) starts both afresh."""
    from stable_baselines3 import SAC

    from rltool.runner import spec_from_run

    execute(store, RunSpec(env="Pendulum-v1", algo="sac", steps=150, seed=0, name="p",
                           overrides={"learning_starts": "50", "save_replay_buffer": "true"}))  # fmt: skip
    runs = {kind: execute(store, spec_from_run(store, "p", sets)).run_id
            for kind, sets in (("surgical", {"learning_rate": "1e-4"}), ("rebuild", {"buffer_size": "5000"}))}

    def final(run_id: int) -> tuple[int, int, float]:
        arts = read.artifacts(store, run_id)
        model = SAC.load(arts[arts["kind"] == "checkpoint"]["path"].iloc[-1])
        model.load_replay_buffer(arts[arts["kind"] == "replay_buffer"]["path"].iloc[-1])
        return model._n_updates, model.replay_buffer.size(), float(model.log_ent_coef.detach())

    parent = final(read.resolve_run(store, "p"))
    assert parent[:2] == (100, 150)  # 50 warm-up steps, then one update per step
    for kind, run_id in runs.items():
        assert read.run(store, run_id)["config"]["lineage"]["kind"] == kind
    updates, size, log_ent = final(runs["surgical"])
    assert (updates, size) == (150, 300) and log_ent < parent[2] - 0.01  # 150 more updates from the parent's value
    updates, size, log_ent = final(runs["rebuild"])
    assert (updates, size) == (100, 150) and log_ent == pytest.approx(parent[2], abs=2e-3)


def test_a_surgical_dqn_stage_goes_on_at_the_parents_last_epsilon(store) -> None:
    from rltool.runner import spec_from_run

    sets = {"learning_starts": "50", "exploration_fraction": "0.5", "exploration_final_eps": "0.1"}
    parent = execute(store, RunSpec(env="CartPole-v1", algo="dqn", steps=800, seed=0, name="q", overrides=sets))
    eps = read.metrics(store, parent.run_id, key="rollout/exploration_rate")["value"]
    assert eps.iloc[0] > 0.5 and eps.iloc[-1] == pytest.approx(0.1)  # annealed from 1 in the parent
    surgical = execute(store, spec_from_run(store, "q", {"learning_rate": "1e-4"})).run_id
    child = read.metrics(store, surgical, key="rollout/exploration_rate")["value"]
    assert len(child) and child.tolist() == pytest.approx([0.1] * len(child))
    again = execute(store, spec_from_run(store, "q", {"exploration_initial_eps": "0.5"})).run_id
    assert read.metrics(store, again, key="rollout/exploration_rate")["value"].iloc[0] > 0.3  # a new schedule
