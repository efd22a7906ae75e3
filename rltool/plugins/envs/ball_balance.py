"""Balancing a ball: two agents set the heights h1, h2 of the ends of a table, m ẍ = −c ẋ + m g (h1 − h2)/L.

From "An Adaptable Fuzzy Reinforcement Learning Method for Non-Stationary Environments", section 3.1.2.
Shared reward (Eq. 4, with ẋ in the second term): 0.8 exp(−x²/0.25) + 0.2 exp(−ẋ²/0.25). The episode ends
when |x| > L/2 (terminated) or at the time limit (truncated); success = the ball stayed on for 5 s.
Explicit Euler: x ← x + dt ẋ, ẋ ← ẋ + dt ẍ.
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
M, C, L, G, DT, MAX_STEPS, SUCCESS_STEPS, H_MAX, START_V = range(9)


@dataclass
class BallBalanceParams(ScheduledParams, Params):
    """Physical constants and the schedule of the ball-balancing game."""

    CHANGEABLE = {"m": (0.0, 1.0), "c": (0.0, 1.0), "length": (1.0, 3.0)}
    #: The paper's training changes alternate: a heavy ball on a long table, a light one on a short one.
    DEFAULT_REGIMES = (
        {"m": (0.01, 1.0), "c": (0.0, 1.0), "length": (3.0, 3.0)},
        {"m": (0.01, 0.1), "c": (0.0, 0.1), "length": (1.0, 1.0)},
    )

    m: float = param(0.1, "mass of the ball in kg (changeable)", range=(1e-4, None))
    c: float = param(0.1, "friction coefficient in N·s/m (changeable)", range=(0.0, None))
    length: float = param(1.0, "length L of the table in m (changeable)", range=(1e-2, None))
    g: float = param(9.81, "gravitational acceleration in m/s²", range=(0.0, None))
    dt: float = param(0.05, "Euler time step in s", range=(1e-4, 1.0))
    duration: float = param(10.0, "episode time limit in s (truncation)", range=(0.1, None))
    success_time: float = param(5.0, "the episode is a success when the ball stays on this long, in s")
    height_max: float = param(1.0, "bound of each end's height |h| in m", range=(0.0, None))
    start_speed: float = param(
        0.5, "start speed is uniform in [-start_speed, start_speed] m/s", range=(0.0, None)
    )
    schedule: dict[str, Any] = param(
        {},
        "changes of m, c, length: scripted {episode: {param: value}} (1-based) or periodic "
        "{every: N, seed: S, ranges|regimes: ...} (default seed 0 and the paper's two alternating regimes: m "
        "[0.01, 1], c [0, 1], length 3, then m [0.01, 0.1], c [0, 0.1], length 1)",
    )


def physics(values: dict[str, float], params: BallBalanceParams) -> np.ndarray:
    """The physics vector for the changeable ``values`` in force (m is floored at 1e-4 kg)."""
    return np.array(
        [
            max(values["m"], 1e-4),
            values["c"],
            values["length"],
            params.g,
            params.dt,
            float(round(params.duration / params.dt)),
            float(round(params.success_time / params.dt)),
            params.height_max,
            params.start_speed,
        ]
    )


def start(rng: np.random.Generator, phys: np.ndarray) -> np.ndarray:
    """State [x, ẋ, steps]: x ~ U(−L/4, L/4), ẋ ~ U(−start_speed, start_speed)."""
    quarter = phys[L] / 4.0
    x = rng.uniform(-quarter, quarter)
    v = rng.uniform(-phys[START_V], phys[START_V])
    return np.array([x, v, 0.0])


def step(
    state: np.ndarray, actions: np.ndarray, phys: np.ndarray, rewards: np.ndarray, flags: np.ndarray
) -> int:
    """Advance one Euler step in place; fill rewards and flags; return the episode status."""
    m = phys[M]
    hmax = phys[H_MAX]
    h1 = min(max(actions[0], -hmax), hmax)
    h2 = min(max(actions[1], -hmax), hmax)
    x = state[0]
    v = state[1]
    acc = (-phys[C] * v + m * phys[G] * (h1 - h2) / phys[L]) / m
    x_new = x + phys[DT] * v
    v_new = v + phys[DT] * acc
    state[0] = x_new
    state[1] = v_new
    state[2] += 1.0
    reward = 0.8 * math.exp(-(x_new * x_new) / 0.25) + 0.2 * math.exp(-(v_new * v_new) / 0.25)
    rewards[0] = reward
    rewards[1] = reward
    ok = 1.0 if state[2] >= phys[SUCCESS_STEPS] else 0.0
    flags[FLAG_SUCCESS] = ok
    flags[FLAG_SUCCESS + 1] = ok
    flags[FLAG_RULE] = 0.0
    flags[FLAG_RULE + 1] = 0.0
    if abs(x_new) > phys[L] / 2.0:
        return TERMINATED
    if state[2] >= phys[MAX_STEPS]:
        return TRUNCATED
    return RUNNING


def observe(state: np.ndarray, phys: np.ndarray, obs: np.ndarray) -> None:
    """Both agents observe (x, ẋ)."""
    for i in range(2):
        obs[i, 0] = state[0]
        obs[i, 1] = state[1]


def dynamics(params: BallBalanceParams) -> GameDynamics:
    """The ball game as data, for the env and the compiled kernel."""
    inf = math.inf
    return GameDynamics(
        name="ball-balance",
        agents=("agent_0", "agent_1"),
        obs_low=(-inf, -inf),
        obs_high=(inf, inf),
        action_low=-params.height_max,
        action_high=params.height_max,
        rule_name=None,
        physics=lambda values: physics(values, params),
        start=start,
        step=step,
        observe=observe,
    )


class BallBalance(GamePlugin):
    """Env plugin ``ball-balance``: agent_0 sets h1 (the −x end), agent_1 sets h2."""

    Params = BallBalanceParams
    description = (
        "Balancing a ball: two agents tilt a table to keep a ball on it (fuzzy RL paper, section 3.1.2)"
    )
    dynamics = staticmethod(dynamics)
