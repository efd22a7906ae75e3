"""Contract tests of the three differential games: determinism, ends, reward formulas, schedules."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from rltool.api import INFO_CHANGE, INFO_RULES, INFO_SUCCESS, Budget, check_params
from rltool.errors import ParamError
from rltool.plugins.envs import ball_balance, hallway, territory
from rltool.plugins.envs._games import RUNNING, TERMINATED, TRUNCATED
from rltool.plugins.envs.ball_balance import BallBalance
from rltool.plugins.envs.hallway import Hallway
from rltool.plugins.envs.territory import Territory

GAMES = [Hallway, BallBalance, Territory]


def _rollout(plugin_cls: type, seed: int, steps: int = 60) -> list[tuple]:
    env = plugin_cls().make(plugin_cls.Params(), seed=0)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    out = [tuple(np.concatenate([obs[a] for a in env.possible_agents]))]
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        actions = {
            a: env.action_space(a).low + rng.random(1) * 2 * env.action_space(a).high for a in env.agents
        }
        obs, rewards, terms, truncs, _ = env.step(actions)
        out.append(
            (*np.concatenate([obs[a] for a in env.possible_agents]), *rewards.values(), *terms.values())
        )
    return out


@pytest.mark.parametrize("plugin_cls", GAMES)
def test_params_and_pettingzoo_api(plugin_cls: type) -> None:
    check_params(plugin_cls.Params)
    parallel_api_test(plugin_cls().make(plugin_cls.Params(), seed=0), num_cycles=50)


@pytest.mark.parametrize("plugin_cls", GAMES)
def test_same_seed_same_rollout(plugin_cls: type) -> None:
    first, again, other = _rollout(plugin_cls, 7), _rollout(plugin_cls, 7), _rollout(plugin_cls, 8)
    assert first == again
    assert first[0] != other[0]


def _phys(module, params) -> np.ndarray:  # noqa: ANN001
    return module.physics(params.nominal(), params)


def _step(module, state: list[float], actions: list[float], params=None) -> tuple:  # noqa: ANN001
    params = params or {hallway: hallway.HallwayParams, ball_balance: ball_balance.BallBalanceParams,
                        territory: territory.TerritoryParams}[module]()  # fmt: skip
    s = np.array(state, dtype=np.float64)
    rewards, flags = np.zeros(2), np.zeros(4)
    status = module.step(s, np.array(actions, dtype=np.float64), _phys(module, params), rewards, flags)
    return status, s, rewards, flags


# -- hallway -------------------------------------------------------------------------------------------------
def test_hallway_reward_eq2_on_a_hand_computed_state() -> None:
    status, s, r, flags = _step(hallway, [5.0, 1.0, 5.05, 2.0, 0.0], [1.0, -1.0])
    closeness = 0.01 * 0.02 * math.exp(-0.25)  # D_ij(t) = 0.05
    assert status == RUNNING
    assert s[:4] == pytest.approx([5.1, 1.09, 5.25, 1.88], abs=1e-12)
    assert r[0] == pytest.approx(0.98 * 0.1 + closeness, abs=1e-12)
    assert r[1] == pytest.approx(0.98 * 0.2 + closeness, abs=1e-12)


def test_hallway_force_is_clipped_to_its_bound() -> None:
    _, s, _, _ = _step(hallway, [5.0, 0.0, 1.0, 0.0, 0.0], [10.0, -10.0])
    assert s[1] == pytest.approx(0.3) and s[3] == pytest.approx(-0.3)


def test_hallway_joint_arrival_is_a_success_worth_15_each() -> None:
    status, _, r, flags = _step(hallway, [14.95, 1.0, 14.9, 2.0, 10.0], [0.0, 0.0])
    closeness = 0.01 * 0.02 * math.exp(-0.25)
    assert status == TERMINATED
    assert r[0] == pytest.approx(0.98 * 0.05 + closeness + 15.0, abs=1e-9)
    assert r[1] == pytest.approx(0.98 * 0.1 + closeness + 15.0, abs=1e-9)
    assert list(flags[:2]) == [1.0, 1.0]


def test_hallway_arriving_alone_gives_3_and_ends_without_success() -> None:
    status, _, r, flags = _step(hallway, [14.95, 1.0, 10.0, 0.0, 10.0], [0.0, 0.0])
    assert status == TERMINATED
    assert r[0] == pytest.approx(0.98 * 0.05 + 3.0, abs=1e-9)
    assert r[1] == pytest.approx(0.0, abs=1e-9)
    assert list(flags[:2]) == [0.0, 0.0]


def test_hallway_wall_stops_an_agent_and_fires_its_rule() -> None:
    env = Hallway().make(hallway.HallwayParams(start_max=0.0), seed=0)
    env.reset(seed=1)
    _, rewards, _, _, infos = env.step({"agent_0": np.array([-3.0]), "agent_1": np.array([0.0])})
    _, rewards, _, _, infos = env.step({"agent_0": np.array([-3.0]), "agent_1": np.array([0.0])})
    assert env.state()[0] == 0.0 and env.state()[1] == 0.0
    assert infos["agent_0"][INFO_RULES] == {"wall_hit": 1.0}
    assert INFO_RULES not in infos["agent_1"]


def test_hallway_truncates_at_30_s() -> None:
    env = Hallway().make(hallway.HallwayParams(), seed=0)
    env.reset(seed=1)
    steps = 0
    while env.agents:
        _, _, terms, truncs, infos = env.step({a: np.array([0.0]) for a in env.agents})
        steps += 1
    assert steps == 300
    assert truncs == {"agent_0": True, "agent_1": True} and not any(terms.values())
    assert infos["agent_0"][INFO_SUCCESS] is False


def test_hallway_starts_at_rest_within_the_first_half() -> None:
    env = Hallway().make(hallway.HallwayParams(), seed=0)
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        for a in env.possible_agents:
            assert 7.5 <= obs[a][0] <= 15.0 and obs[a][1] == 0.0


# -- ball ----------------------------------------------------------------------------------------------------
def test_ball_dynamics_and_reward_eq4_on_a_hand_computed_state() -> None:
    status, s, r, _ = _step(ball_balance, [0.1, -0.2, 0.0], [0.5, -0.5])
    # ẍ = (−c ẋ + m g (h1 − h2)/L)/m = (0.02 + 0.981)/0.1 = 10.01
    assert status == RUNNING
    assert s[0] == pytest.approx(0.09, abs=1e-12) and s[1] == pytest.approx(-0.2 + 0.05 * 10.01, abs=1e-12)
    expected = 0.8 * math.exp(-(0.09**2) / 0.25) + 0.2 * math.exp(-(0.3005**2) / 0.25)
    assert r[0] == pytest.approx(expected, abs=1e-12) and r[1] == r[0]


def test_ball_falls_off_beyond_half_the_table() -> None:
    status, _, _, flags = _step(ball_balance, [0.49, 1.0, 10.0], [0.0, 0.0])
    assert status == TERMINATED and flags[0] == 0.0


def test_ball_success_after_5_s_and_truncation_at_10_s() -> None:
    status, _, _, flags = _step(ball_balance, [0.0, 0.0, 99.0], [0.0, 0.0])
    assert status == RUNNING and list(flags[:2]) == [1.0, 1.0]
    status, _, _, flags = _step(ball_balance, [0.0, 0.0, 199.0], [0.0, 0.0])
    assert status == TRUNCATED and flags[0] == 1.0


def test_ball_success_is_reported_in_the_final_info() -> None:
    env = BallBalance().make(ball_balance.BallBalanceParams(), seed=0)
    env.reset(seed=3)
    steps = 0
    while env.agents:
        obs, _, _, _, infos = env.step({"agent_0": np.array([0.0]), "agent_1": np.array([0.0])})
        steps += 1
    assert infos["agent_0"][INFO_SUCCESS] == (steps >= 100)


# -- territory -----------------------------------------------------------------------------------------------
def test_territory_rewards_eq6_toward_the_goal() -> None:
    status, s, r, _ = _step(territory, [10.0, 10.0, 0.0, 20.0, 10.0, math.pi, 0.0], [0.0, 0.0])
    assert status == RUNNING
    assert s[0] == pytest.approx(10.1) and s[3] == pytest.approx(19.9)
    d_ig1 = math.sqrt(0.1**2 + 30.0**2)
    d_dg0, d_dg1 = math.sqrt(10.0**2 + 30.0**2), math.sqrt(9.9**2 + 30.0**2)
    assert r[0] == pytest.approx(0.675 * (30.0 - d_ig1) + 0.325 * (9.8 - 10.0), abs=1e-9)
    assert r[1] == pytest.approx(0.45 * (10.0 - 9.8) + 0.55 * (d_dg0 - d_dg1), abs=1e-9)


def test_territory_defender_term_is_dropped_when_moving_away_from_the_goal() -> None:
    _, _, r, _ = _step(territory, [10.0, 10.0, 0.0, 20.0, 10.0, -math.pi / 2, 0.0], [0.0, 0.0])
    d_id1 = math.sqrt(9.9**2 + 0.1**2)
    assert r[1] == pytest.approx(0.45 * (10.0 - d_id1), abs=1e-9)


def test_territory_steering_turns_by_v_tan_phi_over_L() -> None:
    _, s, _, _ = _step(territory, [10.0, 10.0, 0.0, 30.0, 30.0, 0.0, 0.0], [math.pi / 4, 2.0])
    assert s[2] == pytest.approx(0.1 * math.tan(math.pi / 4)) and s[5] == pytest.approx(0.1)


def test_territory_capture_and_invader_win() -> None:
    status, _, _, flags = _step(territory, [10.0, 10.0, 0.0, 12.0, 10.0, math.pi, 0.0], [0.0, 0.0])
    assert status == TERMINATED and list(flags[:2]) == [0.0, 1.0]
    status, _, _, flags = _step(territory, [10.0, 37.9, math.pi / 2, 30.0, 30.0, 0.0, 0.0], [0.0, 0.0])
    assert status == TERMINATED and list(flags[:2]) == [1.0, 0.0]


def test_territory_clips_to_the_field_and_fires_the_boundary_rule() -> None:
    _, s, _, flags = _step(territory, [0.05, 10.0, math.pi, 30.0, 30.0, 0.0, 0.0], [0.0, 0.0])
    assert s[0] == 0.0 and list(flags[2:]) == [1.0, 0.0]


def test_territory_truncates_at_100_s() -> None:
    status, _, _, _ = _step(territory, [5.0, 5.0, 0.0, 45.0, 45.0, 0.0, 999.0], [0.0, 0.0])
    assert status == TRUNCATED


# -- schedules -----------------------------------------------------------------------------------------------
def test_scripted_change_is_reported_at_its_1_based_episode_only() -> None:
    params = hallway.HallwayParams.from_dict({"schedule": {"3": {"b": 0.01}, "5": {"m": 0.5, "b": 0.05}}})
    env = Hallway().make(params, seed=0)
    changes = {}
    for episode in range(1, 7):
        _, infos = env.reset(seed=episode)
        if INFO_CHANGE in infos["agent_0"]:
            assert infos["agent_1"][INFO_CHANGE] == infos["agent_0"][INFO_CHANGE]
            changes[episode] = infos["agent_0"][INFO_CHANGE]
        assert env.physics_vector[hallway.B] == (0.1 if episode < 3 else 0.01 if episode < 5 else 0.05)
    assert changes == {3: {"b": 0.01}, 5: {"m": 0.5, "b": 0.05}}


def test_periodic_schedule_draws_seeded_values_in_range_every_n_episodes() -> None:
    raw = {"schedule": {"every": 4, "seed": 11, "ranges": {"goal_x": [20, 30], "goal_y": [5, 6]}}}
    params = territory.TerritoryParams.from_dict(raw)
    sched = params.parsed_schedule()
    nominal = params.nominal()
    assert sched.change_episodes(20, nominal) == [5, 9, 13, 17]
    assert sched.values_at(4, nominal) == nominal
    values = [sched.values_at(e, nominal) for e in (5, 9)]
    assert all(20 <= v["goal_x"] <= 30 and 5 <= v["goal_y"] <= 6 for v in values)
    assert values[0] != values[1]
    assert territory.TerritoryParams.from_dict(raw).parsed_schedule().values_at(9, nominal) == values[1]


def test_ball_periodic_schedule_alternates_the_papers_regimes() -> None:
    params = ball_balance.BallBalanceParams.from_dict({"schedule": {"every": 10}})
    sched, nominal = params.parsed_schedule(), params.nominal()
    assert [sched.values_at(e, nominal)["length"] for e in (1, 11, 21, 31)] == [1.0, 3.0, 1.0, 3.0]


@pytest.mark.parametrize(
    ("schedule", "message"),
    [
        ({"501": {"mass": 1.0}}, "'mass' cannot change; changeable: m, b"),
        ({"0": {"m": 1.0}}, "numbered from 1"),
        ({"soon": {"m": 1.0}}, "expected a 1-based episode number"),
        ({"every": 0}, "expected an integer ≥ 1"),
        ({"every": 5, "ranges": {"b": [1, 0]}}, "lo must not exceed hi"),
        ({"every": 5, "regimes": []}, "schedule.regimes is empty"),
    ],
)
def test_bad_schedules_are_param_errors_naming_the_entry(schedule: dict, message: str) -> None:
    with pytest.raises(ParamError, match=message.replace("(", r"\(")):
        hallway.HallwayParams.from_dict({"schedule": schedule})


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"goal_x": 1e155}, "goal_x=1e+155 lies off the field; goals must be in [0, 50] (field_size)"),
        ({"goal_y": -5.0}, "goal_y=-5.0 lies off the field"),
        ({"schedule": {"2": {"goal_x": 1e200}}}, "schedule[2].goal_x=1e+200 lies off the field"),
        ({"schedule": {"every": 5, "ranges": {"goal_y": [5, 60]}}}, "schedule range goal_y=60.0 lies off the field"),
    ],
)
def test_territory_goals_off_the_field_are_refused(values: dict, message: str) -> None:
    """A goal far off the field overflowed the squared distances (NaN observations) instead of being bad input."""
    with pytest.raises(ParamError, match=re.escape(message)):
        territory.TerritoryParams.from_dict(values)
    assert territory.TerritoryParams.from_dict({"field_size": 100.0, "goal_x": 80.0}).goal_x == 80.0


def test_hallway_first_input_is_distance_to_the_end_or_position() -> None:
    state = np.array([4.0, 1.5, 6.5, 2.0, 0.0])
    obs = np.zeros((2, 4))
    hallway.observe(state, _phys(hallway, hallway.HallwayParams()), obs)
    assert obs.tolist() == [[11.0, 1.5, 2.5, 2.0], [8.5, 2.0, -2.5, 1.5]]
    hallway.observe(state, _phys(hallway, hallway.HallwayParams(first_input="position")), obs)
    assert obs.tolist() == [[4.0, 1.5, 2.5, 2.0], [6.5, 2.0, -2.5, 1.5]]


def test_scheduled_changes_beyond_the_episode_budget_are_noted_at_run_start(cli) -> None:  # noqa: ANN001
    late = cli("run", "hallway", "facl", "--episodes", "5", "--set", 'schedule={"3": {"m": 2}, "5000": {"m": 2}}')
    assert late.exit_code == 0, late.output
    assert ("note: schedule change at episode 5000 lies beyond the budget of 5 episodes: it will not happen"
            in " ".join(late.output.split()))  # fmt: skip
    periodic = cli("run", "ball-balance", "facl", "--episodes", "4", "--set", 'schedule={"every": 10}')
    assert "first at episode 11, beyond the budget of 4 episodes: none will happen" in " ".join(periodic.output.split())
    within = cli("run", "hallway", "facl", "--episodes", "5", "--set", 'schedule={"5": {"m": 2}}')
    assert within.exit_code == 0 and "note:" not in within.output
    params = Hallway.Params.from_dict({"schedule": {"1501": {"m": 2}, "1600": {"b": 0.0}}})
    assert Hallway().run_notes(params, Budget(episodes=1500)) == [
        "schedule changes at episodes 1501, 1600 lie beyond the budget of 1500 episodes: they will not happen"]
    assert Hallway().run_notes(params, Budget(steps=10)) == []  # a step budget: episodes unknown
