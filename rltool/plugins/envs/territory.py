"""Guarding a territory: an invader drives to a hidden goal, a defender tries to capture it first.

From "An Adaptable Fuzzy Reinforcement Learning Method for Non-Stationary Environments", section 3.2.1.
Car kinematics (Eq. 5), explicit Euler: x ← x + dt v cos θ, y ← y + dt v sin θ, θ ← θ + dt v tan(φ)/L,
positions clipped to the field (rule ``boundary_hit``), headings wrapped to [−π, π). Rewards (Eq. 6):
R_I = W_I (d_IG(t) − d_IG(t+1)) + (1 − W_I)(d_ID(t+1) − d_ID(t)),
R_D = W_D (d_ID(t) − d_ID(t+1)) + k (1 − W_D)(d_DG(t) − d_DG(t+1)), k = 0 when the defender moves away from
the goal. Capture (d_ID ≤ capture radius) is checked before the invader's win (d_IG ≤ goal radius).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba.extending import register_jitable

from rltool.api import Params, param
from rltool.errors import ParamError
from rltool.plugins.envs._games import (
    FLAG_RULE,
    FLAG_SUCCESS,
    RUNNING,
    TERMINATED,
    TRUNCATED,
    GameDynamics,
    GamePlugin,
    ScheduledParams,
    wrap_angle,
)

# Layout of the physics vector.
(SPEED, AXLES, DT, MAX_STEPS, FIELD, CAPTURE_R, GOAL_R, GOAL_X, GOAL_Y, W_I, W_D, PHI_MAX,
 INV_X, INV_Y, DEF_X, DEF_Y, START_NOISE) = range(17)  # fmt: skip


@dataclass
class TerritoryParams(ScheduledParams, Params):
    """Kinematics, field, reward weights and the schedule of the territory game."""

    CHANGEABLE = {"goal_x": (5.0, 45.0), "goal_y": (5.0, 45.0)}

    goal_x: float = param(10.0, "x of the goal (changeable)")
    goal_y: float = param(40.0, "y of the goal (changeable)")
    speed: float = param(1.0, "speed v of both cars", range=(0.0, None))
    axles: float = param(1.0, "distance L between the axles", range=(1e-3, None))
    dt: float = param(0.1, "Euler time step in s", range=(1e-4, 1.0))
    duration: float = param(100.0, "episode time limit in s (truncation)", range=(0.1, None))
    field_size: float = param(50.0, "the field is [0, size]², positions are clipped to it", range=(1.0, None))
    capture_radius: float = param(2.0, "the defender captures within this distance", range=(0.0, None))
    goal_radius: float = param(2.0, "the invader wins within this distance of the goal", range=(0.0, None))
    w_invader: float = param(0.675, "invader reward weight W_I (Eq. 6)", range=(0.0, 1.0))
    w_defender: float = param(0.45, "defender reward weight W_D (Eq. 6)", range=(0.0, 1.0))
    steer_max: float = param(math.pi / 4, "bound of the steering angle |φ| in rad", range=(0.0, math.pi / 2))
    invader_start_x: float = param(5.0, "mean start x of the invader")
    invader_start_y: float = param(5.0, "mean start y of the invader")
    defender_start_x: float = param(30.0, "mean start x of the defender")
    defender_start_y: float = param(30.0, "mean start y of the defender")
    start_noise: float = param(1.0, "std of the Gaussian noise on start positions", range=(0.0, None))
    schedule: dict[str, Any] = param(
        {},
        "goal moves: scripted {episode: {goal_x: X, goal_y: Y}} (1-based) or periodic "
        "{every: N, seed: S, ranges: {goal_x: [lo, hi], goal_y: [lo, hi]}} (default ranges [5, 45] each, "
        "seed 0); goals must lie on the field",
    )

    def check(self) -> None:
        """The fields' ranges and the schedule, then every goal (nominal, scheduled, drawn) on the field."""
        super().check()
        sched = self.parsed_schedule()
        goals = [(name, getattr(self, name)) for name in self.CHANGEABLE]
        goals += [(f"schedule[{ep}].{name}", v) for ep, items in sched.scripted for name, v in items]
        goals += [(f"schedule range {name}", b) for regime in sched.regimes for name, *bs in regime for b in bs]
        for where, value in goals:
            if not 0.0 <= value <= self.field_size:
                raise ParamError(f"{where}={value!r} lies off the field; goals must be in [0, {self.field_size:g}] "
                                 "(field_size)")  # fmt: skip


def physics(values: dict[str, float], params: TerritoryParams) -> np.ndarray:
    """The physics vector for the changeable ``values`` in force."""
    return np.array(
        [
            params.speed,
            params.axles,
            params.dt,
            float(round(params.duration / params.dt)),
            params.field_size,
            params.capture_radius,
            params.goal_radius,
            values["goal_x"],
            values["goal_y"],
            params.w_invader,
            params.w_defender,
            params.steer_max,
            params.invader_start_x,
            params.invader_start_y,
            params.defender_start_x,
            params.defender_start_y,
            params.start_noise,
        ]
    )


def start(rng: np.random.Generator, phys: np.ndarray) -> np.ndarray:
    """State [x_I, y_I, θ_I, x_D, y_D, θ_D, steps]: Gaussian-perturbed starts, uniform headings."""
    noise = rng.normal(0.0, 1.0, 4) * phys[START_NOISE]
    heading = rng.uniform(-math.pi, math.pi, 2)
    size = phys[FIELD]
    xi = min(max(phys[INV_X] + noise[0], 0.0), size)
    yi = min(max(phys[INV_Y] + noise[1], 0.0), size)
    xd = min(max(phys[DEF_X] + noise[2], 0.0), size)
    yd = min(max(phys[DEF_Y] + noise[3], 0.0), size)
    return np.array([xi, yi, heading[0], xd, yd, heading[1], 0.0])


@register_jitable
def _distance(x0: float, y0: float, x1: float, y1: float) -> float:
    # sqrt rather than hypot: numba's hypot rounds differently from CPython's, and both engines must agree
    dx = x0 - x1
    dy = y0 - y1
    return math.sqrt(dx * dx + dy * dy)


@register_jitable
def _distances(state: np.ndarray, phys: np.ndarray) -> tuple[float, float, float]:
    d_ig = _distance(state[0], state[1], phys[GOAL_X], phys[GOAL_Y])
    d_id = _distance(state[0], state[1], state[3], state[4])
    d_dg = _distance(state[3], state[4], phys[GOAL_X], phys[GOAL_Y])
    return d_ig, d_id, d_dg


def step(
    state: np.ndarray, actions: np.ndarray, phys: np.ndarray, rewards: np.ndarray, flags: np.ndarray
) -> int:
    """Advance one Euler step in place; fill rewards and flags; return the episode status."""
    d_ig0, d_id0, d_dg0 = _distances(state, phys)
    v = phys[SPEED]
    dt = phys[DT]
    size = phys[FIELD]
    smax = phys[PHI_MAX]
    for i in range(2):
        k = 3 * i
        theta = state[k + 2]
        phi = min(max(actions[i], -smax), smax)
        x = state[k] + dt * v * math.cos(theta)
        y = state[k + 1] + dt * v * math.sin(theta)
        state[k + 2] = wrap_angle(theta + dt * v * math.tan(phi) / phys[AXLES])
        xc = min(max(x, 0.0), size)
        yc = min(max(y, 0.0), size)
        flags[FLAG_RULE + i] = 1.0 if (xc != x or yc != y) else 0.0
        state[k] = xc
        state[k + 1] = yc
    d_ig1, d_id1, d_dg1 = _distances(state, phys)
    w_i = phys[W_I]
    w_d = phys[W_D]
    rewards[0] = w_i * (d_ig0 - d_ig1) + (1.0 - w_i) * (d_id1 - d_id0)
    toward = 0.0 if d_dg1 > d_dg0 else 1.0
    rewards[1] = w_d * (d_id0 - d_id1) + toward * (1.0 - w_d) * (d_dg0 - d_dg1)
    state[6] += 1.0
    flags[FLAG_SUCCESS] = 0.0
    flags[FLAG_SUCCESS + 1] = 0.0
    if d_id1 <= phys[CAPTURE_R]:
        flags[FLAG_SUCCESS + 1] = 1.0
        return TERMINATED
    if d_ig1 <= phys[GOAL_R]:
        flags[FLAG_SUCCESS] = 1.0
        return TERMINATED
    if state[6] >= phys[MAX_STEPS]:
        return TRUNCATED
    return RUNNING


def observe(state: np.ndarray, phys: np.ndarray, obs: np.ndarray) -> None:
    """Invader [x_I, y_I, θ_I, x_D, y_D]; defender [x_D, y_D, θ_D, x_I, y_I] (Eq. 7)."""
    for i in range(2):
        own = 3 * i
        other = 3 * (1 - i)
        obs[i, 0] = state[own]
        obs[i, 1] = state[own + 1]
        obs[i, 2] = state[own + 2]
        obs[i, 3] = state[other]
        obs[i, 4] = state[other + 1]


def dynamics(params: TerritoryParams) -> GameDynamics:
    """The territory game as data, for the env and the compiled kernel."""
    size = params.field_size
    return GameDynamics(
        name="territory",
        agents=("invader", "defender"),
        obs_low=(0.0, 0.0, -math.pi, 0.0, 0.0),
        obs_high=(size, size, math.pi, size, size),
        action_low=-params.steer_max,
        action_high=params.steer_max,
        rule_name="boundary_hit",
        physics=lambda values: physics(values, params),
        start=start,
        step=step,
        observe=observe,
    )


class Territory(GamePlugin):
    """Env plugin ``territory`` (agents ``invader``, ``defender``)."""

    Params = TerritoryParams
    description = (
        "Guarding a territory: invader against defender, goal hidden (fuzzy RL paper, section 3.2.1)"
    )
    dynamics = staticmethod(dynamics)
