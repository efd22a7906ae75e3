"""Cart-pole bodies: gymnasium's CartPole dynamics with the embodiment of "Feudal Networks for Hierarchical
Reinforcement Learning Revisited" (Augenstein, 2019), Tables 1 and 2.

The thesis changed ``masscart``, ``masspole`` and ``length`` in gymnasium's ``cartpole.py``; this plugin sets the
same attributes on a :class:`gymnasium.envs.classic_control.cartpole.CartPoleEnv` (and the ones derived from them),
so the physics is gymnasium's own. ``length`` is gymnasium's attribute: half the pole's length.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleEnv
from gymnasium.wrappers import TimeLimit

from rltool.api import INFO_SUCCESS, EnvPlugin, Params, param
from rltool.errors import ParamError

#: The thesis's bodies (Tables 1 and 2, one per random seed 0..7): cart mass kg, pole mass kg, pole length m.
BODIES: dict[int, tuple[float, float, float]] = {
    0: (1.0, 1.0, 1.0),
    1: (1.5, 1.5, 1.5),
    2: (6.0, 1.0, 1.0),
    3: (0.75, 1.0, 1.0),
    4: (1.25, 0.5, 0.5),
    5: (4.0, 2.0, 2.0),
    6: (1.0, 1.0, 1.0),
    7: (1.0, 1.1, 1.1),
}
_BODY_KEYS = ("masscart", "masspole", "length")


@dataclass
class CartPoleBodyParams(Params):
    """The embodiment (masses, pole length) and the rest of gymnasium's CartPole constants."""

    body: int = param(
        -1, "a body of the thesis's Tables 1-2 (0..7 sets masscart, masspole, length); -1: the three params below",
        range=(-1, 7),
    )
    masscart: float | None = param(
        None, "cart mass in kg (none: the body's; body=-1: 1.0, thesis body 0; gymnasium's default is 1.0)",
        range=(0.0, None), exclusive_lo=True,
    )
    masspole: float | None = param(
        None, "pole mass in kg (none: the body's; body=-1: 1.0, thesis body 0; gymnasium's default is 0.1)",
        range=(0.0, None), exclusive_lo=True,
    )
    length: float | None = param(
        None, "gymnasium's 'length' (half the pole's length) in m, the attribute the thesis set (none: the body's; "
        "body=-1: 1.0, thesis body 0; gymnasium's default 0.5)", range=(0.0, None), exclusive_lo=True,
    )
    gravity: float = param(9.8, "gravity in m/s²", range=(0.0, None))
    force_mag: float = param(10.0, "force of a push in N", range=(0.0, None), exclusive_lo=True)
    tau: float = param(0.02, "seconds per step (Euler)", range=(0.0, 1.0), exclusive_lo=True)
    theta_threshold_deg: float = param(
        12.0, "pole angle in degrees that ends the episode (gymnasium's 12; the thesis's text says 15)",
        range=(0.0, 90.0), exclusive_lo=True,
    )
    x_threshold: float = param(2.4, "cart position |x| in m that ends the episode", range=(0.0, None),
                               exclusive_lo=True)  # fmt: skip
    max_steps: int = param(200, "steps before truncation (CartPole-v0's 200, the thesis's episode length)",
                           range=(1, None))  # fmt: skip

    def __post_init__(self) -> None:
        """Note which body params were given (not None), then fill every one with the physics in force, so the
        stored params say what the run simulated."""
        object.__setattr__(self, "_given", {k: getattr(self, k) for k in _BODY_KEYS if getattr(self, k) is not None})
        body = BODIES[self.body] if self.body in BODIES else BODIES[0]
        for key, value in zip(_BODY_KEYS, body, strict=True):
            if getattr(self, key) is None:
                setattr(self, key, value)

    @classmethod
    def inherit(cls, base: Mapping[str, Any], given: Mapping[str, Any]) -> dict[str, Any]:
        """A ``--from`` stage that gives ``body`` derives the three body params anew (the parent's stored ones are
        its body's), unless it gives them too."""
        if "body" not in given:
            return dict(base)
        return {k: v for k, v in base.items() if k not in _BODY_KEYS}

    def check(self) -> None:
        """A named body fixes the three body params: refuse one given beside it with another value (it would be
        ignored); the body's own value is accepted (a stored run's params hold it)."""
        super().check()
        if self.body >= 0:
            own = dict(zip(_BODY_KEYS, BODIES[self.body], strict=True))
            given: dict[str, float] = getattr(self, "_given", {})
            wrong = [k for k in _BODY_KEYS if k in given and given[k] != own[k]]
            if wrong:
                mine = ", ".join(f"{k}={own[k]}" for k in _BODY_KEYS)
                theirs = ", ".join(f"{k}={given[k]}" for k in wrong)
                verb = "differs" if len(wrong) == 1 else "differ"
                raise ParamError(f"body={self.body} sets {mine}; {theirs} {verb}: drop it or use body=-1 "
                                 "to give all three yourself")  # fmt: skip

    def physical(self) -> tuple[float, float, float]:
        """(masscart, masspole, length) in force: the named body's or the params'."""
        if self.body >= 0:
            return BODIES[self.body]
        return float(self.masscart), float(self.masspole), float(self.length)  # type: ignore[arg-type]


class _Success(gym.Wrapper):
    """Marks an episode that reached the time limit (the pole stayed up) as a success."""

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            info = {**info, INFO_SUCCESS: bool(truncated and not terminated)}
        return obs, reward, terminated, truncated, info


def body_env(params: CartPoleBodyParams, render_mode: str | None = None) -> CartPoleEnv:
    """A gymnasium CartPoleEnv (no time limit) whose attributes hold ``params``' body and constants."""
    env = CartPoleEnv(render_mode=render_mode)
    env.masscart, env.masspole, env.length = params.physical()
    env.total_mass = env.masscart + env.masspole
    env.polemass_length = env.masspole * env.length
    env.gravity = params.gravity
    env.force_mag = params.force_mag
    env.tau = params.tau
    env.theta_threshold_radians = params.theta_threshold_deg * math.pi / 180.0
    env.x_threshold = params.x_threshold
    high = np.array([env.x_threshold * 2, np.inf, env.theta_threshold_radians * 2, np.inf], dtype=np.float32)
    env.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
    return env


class CartPoleBody(EnvPlugin):
    """Env plugin ``cartpole-body``: CartPole with a chosen embodiment."""

    Params = CartPoleBodyParams
    description = "gymnasium CartPole with the FuN thesis's bodies (cart/pole mass, pole length; body=0..7)"

    def make(self, params: Params, *, seed: int | None = None, render_mode: str | None = None) -> Any:
        """The body's CartPoleEnv under a TimeLimit of ``max_steps``; success = the time limit reached."""
        assert isinstance(params, CartPoleBodyParams)
        env = _Success(TimeLimit(body_env(params, render_mode), max_episode_steps=params.max_steps))
        if seed is not None:
            env.action_space.seed(seed)
        return env
