"""Continuous hallway: two agents (m ẍ + b ẋ = F) must reach the end of a hall in the same step.

From "An Adaptable Fuzzy Reinforcement Learning Method for Non-Stationary Environments", section 3.1.1.
Reward (Eq. 2): r = w (D_ig(t) − D_ig(t+1)) + 0.01 (1 − w) exp(−(D_ij(t)/0.1)²); at the end +15 each when
both arrive in the same step (success), +3 to an agent arriving alone (the episode ends, no success).
Explicit Euler: x ← x + dt ẋ, ẋ ← ẋ + dt (F − b ẋ)/m; the wall at x = 0 stops an agent (rule ``wall_hit``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rltool.api import Params, param
from rltool.plugins.envs._games import (
    FLAG_RULE,
    FLAG_SUCCESS,
    RUNNING,
    TERMINATED,
    TRUNCATED,
    GameDynamics,
    GamePlugin,
    ScheduledParams,
)

# Layout of the physics vector.
M, B, HALL, DT, MAX_STEPS, F_MAX, W, R_JOINT, R_ALONE, START_MAX, OBS_FROM_START = range(11)


@dataclass
class HallwayParams(ScheduledParams, Params):
    """Physical constants, rewards and the schedule of the hallway game."""

    CHANGEABLE = {"m": (0.1, 1.5), "b": (0.01, 0.2)}

    m: float = param(1.0, "mass of each agent in kg (changeable)", range=(1e-3, None))
    b: float = param(0.1, "friction coefficient in N·s/m (changeable)", range=(0.0, None))
    hall_length: float = param(15.0, "length of the hall in m", range=(1.0, None))
    duration: float = param(30.0, "episode time limit in s (truncation)", range=(0.1, None))
    dt: float = param(0.1, "Euler time step in s", range=(1e-4, 1.0))
    force_max: float = param(3.0, "bound of the force |F| in N", range=(0.0, None))
    w: float = param(0.98, "reward weight of progress against staying close (Eq. 2)", range=(0.0, 1.0))
    joint_reward: float = param(15.0, "terminal reward of each agent when both arrive in the same step")
    alone_reward: float = param(3.0, "terminal reward of an agent arriving alone")
    start_max: float = param(
        7.5, "start positions are uniform in [0, start_max] m, at rest", range=(0.0, None)
    )
    first_input: str = param(
        "to_end",
        "first observation: to_end (distance left to the end, the specification's reading) | position (distance "
        "travelled from the start, the reading of the paper's rule analysis, section 6.2.1)",
        choices=("to_end", "position"),
    )
    schedule: dict[str, Any] = param(
        {},
        "changes of m, b: scripted {episode: {param: value}} (1-based) or periodic "
        "{every: N, seed: S, ranges: {m: [lo, hi], b: [lo, hi]}} (default ranges m [0.1, 1.5], b [0.01, 0.2], "
        "seed 0)",
    )


def physics(values: dict[str, float], params: HallwayParams) -> np.ndarray:
    """The physics vector for the changeable ``values`` in force."""
    return np.array(
        [
            values["m"],
            values["b"],
            params.hall_length,
            params.dt,
            float(round(params.duration / params.dt)),
            params.force_max,
            params.w,
            params.joint_reward,
            params.alone_reward,
            params.start_max,
            1.0 if params.first_input == "position" else 0.0,
        ]
    )


def start(rng: np.random.Generator, phys: np.ndarray) -> np.ndarray:
    """State [x0, ẋ0, x1, ẋ1, steps]: positions uniform in [0, start_max], at rest."""
    x = rng.uniform(0.0, phys[START_MAX], 2)
    return np.array([x[0], 0.0, x[1], 0.0, 0.0])


def step(
    state: np.ndarray, actions: np.ndarray, phys: np.ndarray, rewards: np.ndarray, flags: np.ndarray
) -> int:
    """Advance one Euler step in place; fill rewards and flags; return the episode status."""
    m = phys[M]
    b = phys[B]
    hall = phys[HALL]
    dt = phys[DT]
    fmax = phys[F_MAX]
    w = phys[W]
    closeness = 0.01 * (1.0 - w) * math.exp(-((abs(state[0] - state[2]) / 0.1) ** 2))
    for i in range(2):
        x = state[2 * i]
        v = state[2 * i + 1]
        force = min(max(actions[i], -fmax), fmax)
        before = hall - min(x, hall)
        x_new = x + dt * v
        v_new = v + dt * (force - b * v) / m
        flags[FLAG_RULE + i] = 0.0
        if x_new < 0.0:
            x_new = 0.0
            v_new = max(v_new, 0.0)
            flags[FLAG_RULE + i] = 1.0
        state[2 * i] = x_new
        state[2 * i + 1] = v_new
        rewards[i] = w * (before - (hall - min(x_new, hall))) + closeness
    state[4] += 1.0
    flags[FLAG_SUCCESS] = 0.0
    flags[FLAG_SUCCESS + 1] = 0.0
    at0 = state[0] >= hall
    at1 = state[2] >= hall
    if at0 and at1:
        rewards[0] += phys[R_JOINT]
        rewards[1] += phys[R_JOINT]
        flags[FLAG_SUCCESS] = 1.0
        flags[FLAG_SUCCESS + 1] = 1.0
        return TERMINATED
    if at0 or at1:
        if at0:
            rewards[0] += phys[R_ALONE]
        else:
            rewards[1] += phys[R_ALONE]
        return TERMINATED
    if state[4] >= phys[MAX_STEPS]:
        return TRUNCATED
    return RUNNING


def observe(state: np.ndarray, phys: np.ndarray, obs: np.ndarray) -> None:
    """Per agent: own distance left to the end (or own position, ``first_input``), own velocity,
    partner − own position, partner velocity."""
    hall = phys[HALL]
    from_start = phys[OBS_FROM_START] > 0.0
    for i in range(2):
        j = 1 - i
        obs[i, 0] = state[2 * i] if from_start else hall - state[2 * i]
        obs[i, 1] = state[2 * i + 1]
        obs[i, 2] = state[2 * j] - state[2 * i]
        obs[i, 3] = state[2 * j + 1]


def dynamics(params: HallwayParams) -> GameDynamics:
    """The hallway game as data, for the env and the compiled kernel."""
    inf = math.inf
    return GameDynamics(
        name="hallway",
        agents=("agent_0", "agent_1"),
        obs_low=(-inf, -inf, -inf, -inf),
        obs_high=(inf, inf, inf, inf),
        action_low=-params.force_max,
        action_high=params.force_max,
        rule_name="wall_hit",
        physics=lambda values: physics(values, params),
        start=start,
        step=step,
        observe=observe,
    )


class Hallway(GamePlugin):
    """Env plugin ``hallway``."""

    Params = HallwayParams
    description = "Continuous hallway: two agents must reach the end together (fuzzy RL paper, section 3.1.1)"
    dynamics = staticmethod(dynamics)
