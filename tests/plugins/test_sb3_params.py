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
