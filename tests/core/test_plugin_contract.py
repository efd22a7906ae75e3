"""Contract tests over every discovered plugin: Params well-formed, envs deterministic under a seed."""

from __future__ import annotations

import pytest

from rltool import api, registry
from rltool.errors import PluginBroken

ENVS = sorted(registry.discover("env"))
ALGOS = sorted(registry.discover("algo"))


@pytest.mark.parametrize("name", ALGOS)
def test_every_algo_plugin_meets_the_contract(name: str) -> None:
    api.check_algo(registry.get("algo", name).instance())


@pytest.mark.parametrize("name", ENVS)
def test_every_env_plugin_is_deterministic_under_a_seed(name: str) -> None:
    api.check_env(registry.get("env", name).instance(), seed=3, steps=40)


def test_a_nondeterministic_env_is_caught() -> None:
    import gymnasium as gym
    import numpy as np

    class Noisy(api.EnvPlugin):
        def make(self, params, *, seed=None, render_mode=None):  # noqa: ANN001, ANN201
            env = gym.make("CartPole-v1")
            rng = np.random.default_rng()  # ignores the seed on purpose
            return gym.wrappers.TransformObservation(
                env, lambda o: (o + 1e-6 * rng.normal()).astype(o.dtype), env.observation_space
            )

    with pytest.raises(PluginBroken, match="different rollouts"):
        api.check_env(Noisy(), seed=0, steps=5)
