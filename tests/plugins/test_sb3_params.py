"""SB3 Params: defaults stored as their declared type, and constructor keywords checked before the run row."""

from __future__ import annotations

import dataclasses
import typing

import pytest
import torch

from rltool.plugins.algos import sb3
from rltool.store import read
from rltool.store.db import open_store

ALGOS = ("PPO", "A2C", "DQN", "SAC", "TD3", "DDPG")


@pytest.mark.parametrize("algo", ALGOS)
def test_every_float_default_is_a_float(algo: str) -> None:
    cls = getattr(sb3, f"{algo}Plugin").Params
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        args = typing.get_args(hints[f.name]) or (hints[f.name],)
        if float in args and int not in args and isinstance(f.default, int | float) and f.default is not None:
            assert type(f.default) is float, (f.name, f.default)
    assert type(cls.from_dict({}).to_dict().get("max_grad_norm", 0.5)) is float


def test_a_fresh_dqn_run_and_its_from_stage_store_max_grad_norm_alike(cli, db_path) -> None:
    tiny = ["--steps", "64", "--seed", "0", "-q", "--set", "learning_starts=32"]
    assert cli("run", "CartPole-v1", "dqn", *tiny).exit_code == 0
    assert cli("run", "--from", "1", "--set", "learning_rate=1e-3", "-q").exit_code == 0
    store = open_store(str(db_path))
    a, b = (read.run(store, i)["algo_params"]["max_grad_norm"] for i in (1, 2))
    assert (a, type(a)) == (10.0, float) and (b, type(b)) == (10.0, float)
    res = cli("diff", "1", "2")
    assert res.exit_code == 0 and "learning_rate" in res.output and "max_grad_norm" not in res.output


@pytest.mark.parametrize(
    ("algo", "value", "expected"),
    [
        ("ppo", '{"bogus": 1}', "ActorCriticPolicy/ActorCriticCnnPolicy takes no keyword 'bogus'"),
        ("ppo", '{"net_arc": [8]}', "did you mean 'net_arch'?"),
        ("ppo", '{"use_sde": true}', "policy_kwargs.use_sde: give it as a ppo parameter (--set use_sde=...)"),
        ("ppo", '{"net_arch": [64, "a"]}', "policy_kwargs.net_arch=[64, 'a']: expected a list of layer sizes"),
        ("dqn", '{"observation_space": 1}', "policy_kwargs.observation_space: SB3 sets it itself"),
        ("dqn", '{"optimizer_class": "Adam"}', "a Python class is needed here"),
    ],
)
def test_policy_kwargs_sb3_would_reject_are_refused_before_the_run_row(cli, db_path, algo, value, expected) -> None:
    res = cli("run", "CartPole-v1", algo, "--steps", "64", "--set", f"policy_kwargs={value}")
    assert res.exit_code == 2, res.output
    assert expected in res.output and len(res.output.strip().splitlines()) == 1, res.output
    assert read.runs(open_store(str(db_path)), status=None).empty


def test_buffer_kwargs_are_checked_against_the_buffer_class(cli, db_path) -> None:
    res = cli("run", "CartPole-v1", "dqn", "--steps", "64", "--set",
              'replay_buffer_kwargs={"handle_timeout": false}')  # fmt: skip
    assert res.exit_code == 2 and "did you mean 'handle_timeout_termination'?" in res.output, res.output
    res = cli("run", "CartPole-v1", "ppo", "--steps", "64", "--set", 'rollout_buffer_kwargs={"gamma": 0.5}')
    assert res.exit_code == 2 and "rollout_buffer_kwargs.gamma: SB3 sets it itself" in res.output, res.output


def test_valid_policy_kwargs_still_train(cli) -> None:
    res = cli("run", "CartPole-v1", "ppo", "--steps", "64", "-q", "--set", "n_steps=64", "--set", "batch_size=32",
              "--set", 'policy_kwargs={"net_arch": {"pi": [8], "vf": [8]}, "activation_fn": "Tanh"}')  # fmt: skip
    assert res.exit_code == 0, res.output


def test_a_device_this_machine_lacks_is_refused(cli, db_path) -> None:
    n = torch.cuda.device_count() if torch.cuda.is_available() else 0
    device = f"cuda:{n}" if n else "cuda"
    res = cli("run", "CartPole-v1", "ppo", "--steps", "64", "--set", f"device={device}")
    assert res.exit_code == 2 and f"device '{device}' is not available here" in res.output, res.output
    assert "valid: cpu, auto" in res.output
    assert read.runs(open_store(str(db_path)), status=None).empty


@pytest.mark.parametrize(
    ("algo", "value", "expected"),
    [
        ("ppo", '{"optimizer_kwargs": {"bogus": 1}}', "policy_kwargs.optimizer_kwargs: Adam takes no keyword 'bogus'"),
        ("dqn", '{"optimizer_kwargs": {"ep": 1e-5}}', "did you mean 'eps'?"),
        ("ppo", '{"optimizer_kwargs": {"lr": 0.1}}', "SB3 sets it itself from learning_rate"),
        ("ppo", '{"features_extractor_kwargs": {"z": 1}}', "FlattenExtractor takes no keyword 'z' (valid: none)"),
        ("dqn", '{"features_extractor_kwargs": [1]}', "expected an object of keyword arguments"),
    ],
)
def test_nested_policy_kwargs_are_checked_against_their_classes_before_the_run_row(cli, db_path, algo, value,
                                                                                    expected) -> None:
    res = cli("run", "CartPole-v1", algo, "--steps", "64", "--set", f"policy_kwargs={value}")
    assert res.exit_code == 2, res.output
    assert expected in res.output and len(res.output.strip().splitlines()) == 1, res.output
    assert read.runs(open_store(str(db_path)), status=None).empty


def test_valid_optimizer_kwargs_still_train(cli) -> None:
    res = cli("run", "CartPole-v1", "ppo", "--steps", "64", "-q", "--set", "n_steps=64", "--set", "batch_size=32",
              "--set", 'policy_kwargs={"optimizer_kwargs": {"eps": 1e-5, "weight_decay": 0.0}}')  # fmt: skip
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize(
    ("env", "algo", "sets", "expected"),
    [
        ("CartPole-v1", "ppo", ["policy=CnnPolicy"],
         "policy=CnnPolicy needs image observations (a Box of shape (C, H, W) or (H, W, C), uint8 in [0, 255]); "
         "this env's are a Box of shape (4,), float32: use MlpPolicy (or auto)"),
        ("CartPole-v1", "dqn", ["policy=MultiInputPolicy"],
         "policy=MultiInputPolicy is for Dict observations; this env's are a Box of shape (4,), float32"),
        ("CartPole-v1", "ppo", ["n_steps=1"], "n_steps=1 with n_envs=1: PPO normalises the advantages over each "
                                              "rollout of n_steps × n_envs steps, which must be >= 2"),
        ("CartPole-v1", "ppo", ["n_steps=64", "batch_size=1"], "batch_size=1: PPO normalises the advantages of each "
                                                               "minibatch, so batch_size must be >= 2"),
        ("CartPole-v1", "ppo", ['policy_kwargs={"optimizer_kwargs":{"eps":"x"}}'],
         "policy_kwargs.optimizer_kwargs.eps='x': expected a number (Adam's default is 1e-08)"),
        ("CartPole-v1", "ppo", ['policy_kwargs={"optimizer_kwargs":{"betas":[0.9]}}'],
         "policy_kwargs.optimizer_kwargs.betas=[0.9]: expected a list of 2 numbers (Adam's default is [0.9, 0.999])"),
        ("CartPole-v1", "dqn", ['policy_kwargs={"optimizer_kwargs":{"eps":-1}}'],
         "Adam refuses them (ValueError: Invalid epsilon value: -1)"),
        ("CartPole-v1", "a2c", ['policy_kwargs={"optimizer_kwargs":{"eps":1e-6}}'],
         "with use_rms_prop=true, A2C builds its RMSprop optimiser itself"),
        ("CartPole-v1", "ppo", ["clip_range_vf=0"], "clip_range_vf=0.0 for ppo is out of range; it must be > 0.0"),
        ("Pendulum-v1", "sac", ["ent_coef=auto_0"], "ent_coef='auto_0': expected a number (fixed), auto"),
        ("Pendulum-v1", "sac", ["target_entropy=x"], "target_entropy='x': expected a number or auto"),
        ("CartPole-v1", "dqn", ["optimize_memory_usage=true"],
         "optimize_memory_usage=true: SB3's ReplayBuffer cannot also handle timeouts"),
        ("pistonball", "ppo", ["resize=16", "n_pistons=4"],
         "CnnPolicy's NatureCNN needs images of at least 36×36 pixels; this env's are 16×16"),
        ("CartPole-v1", "ppo", ["use_sde=true"],
         "use_sde=true needs continuous (Box) actions; this env's are Discrete (set use_sde=false)"),
    ],
)
def test_values_sb3_asserts_on_are_refused_before_the_run_row(cli, db_path, env, algo, sets, expected) -> None:
    res = cli("run", env, algo, "--steps", "64", *[a for s in sets for a in ("--set", s)])
    assert res.exit_code == 2, res.output
    assert expected in res.output and len(res.output.strip().splitlines()) == 1, res.output
    assert read.runs(open_store(str(db_path)), status=None).empty


@pytest.mark.parametrize(
    ("env", "algo", "sets"),
    [
        ("CartPole-v1", "ppo", ["n_steps=64", "batch_size=1", "normalize_advantage=false"]),
        ("CartPole-v1", "a2c", ["n_steps=1"]),
        ("pistonball", "ppo", ["n_steps=1", "n_envs=1", "batch_size=4", "n_pistons=4", "max_cycles=4"]),
        # ^ a rollout of one step per piston: 4 steps
        ("Pendulum-v1", "ppo", ["use_sde=true", "n_steps=32", "batch_size=32"]),
        ("CartPole-v1", "a2c", ["use_rms_prop=false", 'policy_kwargs={"optimizer_kwargs":{"eps":1e-6}}']),
        ("Pendulum-v1", "sac", ["ent_coef=auto_0.1", "learning_starts=32"]),
        ("CartPole-v1", "dqn", ["optimize_memory_usage=true", "learning_starts=32",
                                'replay_buffer_kwargs={"handle_timeout_termination":false}']),
    ],
)
def test_the_valid_neighbours_of_those_values_still_train(cli, env, algo, sets) -> None:
    res = cli("run", env, algo, "--steps", "64", "-q", *[a for s in sets for a in ("--set", s)])
    assert res.exit_code == 0, res.output


def test_auto_picks_multi_input_policy_for_dict_observations() -> None:
    from gymnasium import spaces

    box = spaces.Box(0, 1, (3,))
    assert sb3.SB3Plugin.resolve_policy("auto", spaces.Dict({"a": box})) == "MultiInputPolicy"
    assert sb3.SB3Plugin.resolve_policy("auto", box) == "MlpPolicy"


def test_train_freq_takes_sb3s_frequency_and_unit(cli, db_path) -> None:
    from stable_baselines3 import DQN

    tiny = ["--steps", "120", "--seed", "0", "-q", "--set", "learning_starts=50"]
    assert cli("run", "CartPole-v1", "dqn", *tiny, "--set", 'train_freq=[2, "episode"]').exit_code == 0
    assert cli("run", "CartPole-v1", "dqn", *tiny, "--set", 'train_freq=[3, "step"]').exit_code == 0
    store = open_store(str(db_path))
    assert [read.run(store, i)["algo_params"]["train_freq"] for i in (1, 2)] == [[2, "episode"], 3]
    path = read.artifacts(store, 1, kind="checkpoint")["path"].iloc[-1]
    freq = DQN.load(str(db_path.parent / path)).train_freq
    assert (freq.frequency, freq.unit.value) == (2, "episode")
    doc = next(f["doc"] for f in sb3.DQNPlugin.Params.describe() if f["name"] == "train_freq")
    assert doc.endswith("On the command line: --set train_freq=4, or --set 'train_freq=[2, \"episode\"]' for the tuple")


@pytest.mark.parametrize(
    ("value", "extra", "expected"),
    [
        ('[0, "episode"]', [], "train_freq=[0, 'episode']: the frequency must be an integer >= 1"),
        ('[2, "episodes"]', [], "the unit must be step or episode; did you mean 'episode'?"),
        ("[2]", [], 'train_freq=[2]: expected an integer N >= 1 (steps) or [N, "step"|"episode"]'),
        ("0", [], "train_freq=0 is out of range; it must be ≥ 1"),
        ('[1, "episode"]', ["--set", "n_envs=2"], "SB3 trains per episode on one env copy only"),
    ],
)
def test_a_train_freq_sb3_would_refuse_is_refused_before_the_run_row(cli, db_path, value, extra, expected) -> None:
    res = cli("run", "CartPole-v1", "dqn", "--steps", "64", "--set", f"train_freq={value}", *extra)
    assert res.exit_code == 2, res.output
    assert expected in res.output and len(res.output.strip().splitlines()) == 1, res.output
    assert read.runs(open_store(str(db_path)), status=None).empty
