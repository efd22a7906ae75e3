"""What FACL needs to know about each game: its dynamics, FIS partitions and the default hyperparameters.

Defaults come from the paper where it gives them (MF counts and ranges, α, β, territory σ and γ, switch MFs
and rates, ball a = d); the others (hallway and ball σ, γ; the switch's ranges, a, d, γ for the other games;
thresholds) are this project's choices, documented in docs/FUZZY.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from rltool.api import Params
from rltool.errors import IncompatiblePair
from rltool.plugins.algos.facl.fis import FIS
from rltool.plugins.envs import ball_balance, hallway, territory
from rltool.plugins.envs._games import GameDynamics, Schedule

HALLWAY, BALL, TERRITORY = 0, 1, 2


@dataclass(frozen=True)
class GameDefaults:
    """Per-game FIS layout and default hyperparameters of the low-level FACL and of the switch."""

    mf_counts: tuple[int, ...]
    lows: tuple[float, ...]
    highs: tuple[float, ...]
    alpha: float
    beta: float
    sigma: float
    gamma: float
    switch_source: str
    switch_mfs: int
    switch_mean_range: tuple[float, float]
    switch_std_range: tuple[float, float]
    switch_a: float
    switch_d: float
    switch_gamma: float
    switch_alpha: float
    switch_beta: float
    switch_sigma: float
    switch_cost: tuple[float, ...]  # one for every switch, or one per agent
    threshold_mean: float
    threshold_std: float


DEFAULTS = {
    HALLWAY: GameDefaults(
        mf_counts=(7, 7, 7, 7),
        lows=(0.0, -3.5, -16.0, -3.5),
        highs=(16.0, 8.5, 16.0, 8.5),
        alpha=0.5,
        beta=0.3,
        sigma=1.0,
        gamma=0.99,
        switch_source="first",
        switch_mfs=10,
        switch_mean_range=(-1.0, 1.0),
        switch_std_range=(0.0, 4.0),
        switch_a=1.0,
        switch_d=1.2,
        switch_gamma=0.0,
        switch_alpha=0.2,
        switch_beta=0.5,
        switch_sigma=0.1,
        switch_cost=(0.03,),
        threshold_mean=0.2,
        threshold_std=1.0,
    ),
    BALL: GameDefaults(
        mf_counts=(15, 15),
        lows=(-3.0, -4.0),
        highs=(3.0, 4.0),
        alpha=0.1,
        beta=0.05,
        sigma=0.2,
        gamma=0.9,
        switch_source="own",
        switch_mfs=10,
        switch_mean_range=(-0.2, 0.2),
        switch_std_range=(0.0, 0.4),
        switch_a=0.1,
        switch_d=0.1,
        switch_gamma=0.5,
        switch_alpha=0.2,
        switch_beta=0.1,
        switch_sigma=0.1,
        switch_cost=(0.0,),
        threshold_mean=0.05,
        threshold_std=0.1,
    ),
    TERRITORY: GameDefaults(
        mf_counts=(5, 5, 5, 5, 5),
        lows=(0.0, 0.0, -math.pi, 0.0, 0.0),
        highs=(50.0, 50.0, math.pi, 50.0, 50.0),
        alpha=0.5,
        beta=0.25,
        sigma=0.1,
        gamma=0.5,
        switch_source="own",
        switch_mfs=10,
        switch_mean_range=(-0.05, 0.05),
        switch_std_range=(0.0, 0.1),
        switch_a=0.02,
        switch_d=0.05,
        switch_gamma=0.5,
        switch_alpha=0.2,
        switch_beta=0.1,
        switch_sigma=0.1,
        switch_cost=(0.55, 0.8),
        threshold_mean=0.02,
        threshold_std=0.05,
    ),
}


@dataclass(frozen=True)
class FuzzyGame:
    """A game as FACL sees it: its id in the kernel, dynamics, schedule, nominal values and defaults."""

    game_id: int
    dynamics: GameDynamics
    schedule: Schedule
    nominal: dict[str, float]
    defaults: GameDefaults


def fuzzy_game(env_params: Params) -> FuzzyGame:
    """Resolve the env plugin's Params to one of the three games FACL can play; anything else is refused."""
    if isinstance(env_params, hallway.HallwayParams):
        game_id, dyn = HALLWAY, hallway.dynamics(env_params)
    elif isinstance(env_params, ball_balance.BallBalanceParams):
        game_id, dyn = BALL, ball_balance.dynamics(env_params)
    elif isinstance(env_params, territory.TerritoryParams):
        game_id, dyn = TERRITORY, territory.dynamics(env_params)
    else:
        raise IncompatiblePair(
            "FACL (facl, facl-adaptive, facl-threshold) drives only the two-agent games hallway, ball-balance and "
            "territory, whose dynamics its kernel compiles; pick one of them, e.g. 'rltool run hallway facl'"
        )
    return FuzzyGame(
        game_id=game_id,
        dynamics=dyn,
        schedule=env_params.parsed_schedule(),
        nominal=env_params.nominal(),
        defaults=DEFAULTS[game_id],
    )


def game_fis(defaults: GameDefaults, mfs: int | Sequence[int] | None = None) -> FIS:
    """The game's FIS over its MF ranges: the default MF counts, one count for every input, or one per input."""
    if mfs is None:
        counts = list(defaults.mf_counts)
    elif isinstance(mfs, int):
        counts = [mfs] * len(defaults.mf_counts)
    else:
        counts = [int(c) for c in mfs]
    return FIS(defaults.lows, defaults.highs, counts)
