"""Any registered gymnasium id used as an env, without a plugin of its own."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rltool.api import EnvPlugin, Params, param


@dataclass
class GymParams(Params):
    """Parameters of a plain gymnasium environment."""

    max_episode_steps: int | None = param(None, "episode step limit (None: the id's registered limit)")
    kwargs: dict = param({}, "keyword arguments passed to gymnasium.make, as JSON")


class GymEnv(EnvPlugin):
    """A registered gymnasium environment, made with ``gymnasium.make``."""

    Params = GymParams

    def __init__(self, env_id: str) -> None:
        self.env_id = env_id
        self.description = f"gymnasium environment {env_id}"

    def make(self, params: Params, *, seed: int | None = None, render_mode: str | None = None) -> Any:
        """``gymnasium.make(env_id, **kwargs)``."""
        import gymnasium as gym

        assert isinstance(params, GymParams)
        kwargs: dict[str, Any] = dict(params.kwargs)
        if params.max_episode_steps is not None:
            kwargs["max_episode_steps"] = params.max_episode_steps
        if render_mode is not None:
            kwargs["render_mode"] = render_mode
        return gym.make(self.env_id, **kwargs)
