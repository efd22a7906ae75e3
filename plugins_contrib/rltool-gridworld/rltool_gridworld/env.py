"""A deterministic gridworld: start top-left, goal bottom-right, -1 per step, +10 at the goal."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
from gymnasium import spaces

from rltool.api import INFO_RULES, INFO_SUCCESS, EnvPlugin, Params, param

MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))  # up, right, down, left


class GridWorld(gym.Env):
    """``size`` × ``size`` grid; bumping into a wall fires the scripted rule ``wall_hit``."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, size: int = 5, max_steps: int = 100, slip: float = 0.0) -> None:
        self.size, self.max_steps, self.slip = size, max_steps, slip
        self.observation_space = spaces.Discrete(size * size)
        self.action_space = spaces.Discrete(4)
        self.pos = (0, 0)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[int, dict]:
        """Back to the start cell."""
        super().reset(seed=seed)
        self.pos, self.t = (0, 0), 0
        return 0, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict]:
        """Move (with probability ``slip`` in a random direction)."""
        if self.slip > 0 and self.np_random.random() < self.slip:
            action = int(self.np_random.integers(4))
        dr, dc = MOVES[int(action)]
        r, c = self.pos[0] + dr, self.pos[1] + dc
        info: dict[str, Any] = {}
        if not (0 <= r < self.size and 0 <= c < self.size):
            r, c = self.pos
            info[INFO_RULES] = {"wall_hit": 1.0}
        self.pos = (r, c)
        self.t += 1
        goal = self.pos == (self.size - 1, self.size - 1)
        truncated = not goal and self.t >= self.max_steps
        if goal or truncated:
            info[INFO_SUCCESS] = goal
        return r * self.size + c, (10.0 if goal else -1.0), goal, truncated, info


@dataclass
class GridWorldParams(Params):
    """Gridworld size, step limit and slipperiness."""

    size: int = param(5, "cells per side", range=(2, 50))
    max_steps: int = param(100, "steps before the episode is truncated", range=(1, None))
    slip: float = param(0.0, "probability that a move goes in a random direction", range=(0.0, 1.0))


class GridWorldPlugin(EnvPlugin):
    """Tabular gridworld (discrete states and actions)."""

    Params = GridWorldParams
    description = "tabular gridworld: reach the far corner; wall hits are logged as a scripted rule"

    def make(self, params: Params, *, seed: int | None = None, render_mode: str | None = None) -> GridWorld:
        """A new gridworld."""
        assert isinstance(params, GridWorldParams)
        return GridWorld(params.size, params.max_steps, params.slip)


__all__ = ["GridWorld", "GridWorldParams", "GridWorldPlugin"]
