"""The passing env (roles, pass counting, rules), the policy-gradient updates and CLI runs of every passing algo."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rltool.api import INFO_RULES, check_algo, check_env
from rltool.plugins.algos.pg import (
    VPG,
    PGPolicy,
    RuleBased,
    RuleBasedRoles,
    SimplePG,
    SimplePGParams,
    Trajectory,
    discount_cumsum,
    gae,
    simple_pg_loss,
    td_errors,
)
from rltool.plugins.envs.passing import (
    INTERCEPT,
    MOVE,
    PASS,
    RECEIVE,
    Passing,
    PassingEnv,
    PassingParams,
    PassingSim,
)
from rltool.store import read
from rltool.store.db import open_store


def _game(seed: int, actions: list[tuple[int, int]]) -> list:
    env = Passing().make(PassingParams(), seed=seed)
    obs, _ = env.reset()
    trace = [obs]
    for a in actions:
        trace.append(env.step({"turtle_2": a[0], "turtle_3": a[1]}))
    return trace


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return bool(np.array_equal(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


# -- env contract -----------------------------------------------------------------------------------------
def test_contract_and_seeded_determinism() -> None:
    check_env(Passing())
    for algo in (SimplePG(), VPG(), RuleBased()):
        check_algo(algo)
    acts = [(3, 2), (0, 1), (1, 0), (3, 3)]
    first, again, other = _game(7, acts), _game(7, acts), _game(8, acts)
    assert _same(first, again)
    assert not np.array_equal(first[0]["turtle_2"], other[0]["turtle_2"])
    obs = first[0]["turtle_2"]
    assert obs.shape == (20,) and obs.dtype == np.float32
    assert obs[14] == 0.0 and obs[17] == 0.0  # the ball stays on the ground: height and vertical speed 0
    assert obs[3:6].tolist() == [0.0, 0.0, 0.0]  # robots start at rest
    assert obs[18:].tolist() == [0.0, 0.0]  # nobody holds the ball at the start


def test_episode_is_fifteen_decisions_and_ends_with_success_and_pass_count() -> None:
    env = PassingEnv(PassingParams(), seed=0)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        _, rew, terms, truncs, infos = env.step({"turtle_2": MOVE, "turtle_3": MOVE})
        steps += 1
        assert rew == {"turtle_2": 0.0, "turtle_3": 0.0}
        assert infos["turtle_2"][INFO_RULES]["role_move"] == 1.0
    assert steps == 15 and truncs["turtle_3"] and not terms["turtle_3"]
    assert infos["turtle_2"]["is_success"] is False and infos["turtle_2"]["passes"] == 0


def _sim(**kw) -> PassingSim:
    return PassingSim(PassingParams(**kw))


def test_a_pass_to_a_receiver_is_rewarded_for_both_robots_at_the_hand_computed_time() -> None:
    env = PassingEnv(PassingParams(), seed=0)
    env.reset(seed=0)
    # turtle_2 at the origin facing +x holds the ball; turtle_3 5 m ahead faces it
    env.sim.set_state([(0.0, 0.0, 0.0), (5.0, 0.0, math.pi)], (0.0, 0.0), holder=0)
    obs, rew, _, _, infos = env.step({"turtle_2": PASS, "turtle_3": RECEIVE})
    assert rew == {"turtle_2": 1.0, "turtle_3": 1.0}
    assert env.sim.holder == 1 and obs["turtle_3"][18:].tolist() == [1.0, 0.0]
    assert infos["turtle_2"][INFO_RULES] == {"role_pass": 1.0, "pass_kick": 1.0, "pass_given": 1.0}
    assert infos["turtle_3"][INFO_RULES] == {"role_receive": 1.0, "pass_received": 1.0}
    # aimed already: kicked at the first step from x = 0.3 at 8 m/s, slowing 0.5 m/s²; held at x = 5 - 0.45,
    # i.e. after 4.25 m: 8 t - t²/4 = 4.25 → t = 16 - sqrt(239) = 0.540 s
    sim = _sim()
    sim.set_state([(0.0, 0.0, 0.0), (5.0, 0.0, math.pi)], (0.0, 0.0), holder=0)
    events: list[dict] = [{}, {}]
    steps = 0
    while sim.holder != 1:
        assert sim.substep((PASS, RECEIVE), events) == (1 if sim.holder == 1 else 0)
        steps += 1
    assert steps * 0.01 == pytest.approx(16 - math.sqrt(239), abs=0.015)


def test_no_kick_without_a_receiver_and_a_missed_pass_times_out_unrewarded() -> None:
    env = PassingEnv(PassingParams(), seed=0)
    env.reset(seed=0)
    env.sim.set_state([(0.0, 0.0, 0.0), (5.0, 0.0, math.pi)], (0.0, 0.0), holder=0)
    _, rew, _, _, infos = env.step({"turtle_2": PASS, "turtle_3": MOVE})
    assert rew["turtle_2"] == 0.0 and env.sim.holder == 0 and "pass_kick" not in infos["turtle_2"][INFO_RULES]
    # a pass rolling away from the peer: after T_pass (4 s) it no longer counts
    env.sim.set_state([(0.0, 0.0, 0.0), (-8.0, 5.0, 0.0)], (0.5, 0.0), ball_v=(1.0, 0.0))
    env.sim.kicker = 0
    fired = {}
    for _ in range(5):
        _, rew, _, _, infos = env.step({"turtle_2": MOVE, "turtle_3": MOVE})
        assert rew["turtle_2"] == 0.0
        fired.update(infos["turtle_2"][INFO_RULES])
    assert fired.get("pass_timeout") == 1.0 and env.sim.kicker == -1


def test_role_controllers_on_set_states() -> None:
    p = PassingParams()
    sim = _sim()
    # pass without the ball, or without a receiver: stay in place
    sim.set_state([(0.0, 0.0, 0.0), (5.0, 0.0, math.pi)], (3.0, 3.0))
    assert sim.command(0, PASS, RECEIVE) == (0.0, 0.0, 0.0, False)
    # pass with the ball facing +y, peer on +x: turn clockwise at the full rate, no kick until aimed
    sim.set_state([(0.0, 0.0, math.pi / 2), (5.0, 0.0, math.pi)], (0.0, 0.0), holder=0)
    assert sim.command(0, PASS, RECEIVE) == (0.0, 0.0, -p.turn_rate, False)
    sim.phi[0] = math.radians(4.0)
    assert sim.command(0, PASS, RECEIVE)[3] is True
    # receive a pass rolling along y = 0 while standing at (5, 1): drive straight down onto its line, face the ball
    sim.set_state([(0.0, 0.0, 0.0), (5.0, 1.0, 0.0)], (1.0, 0.0), ball_v=(8.0, 0.0))
    sim.kicker = 0
    vx, vy, w, kick = sim.command(1, RECEIVE, PASS)
    assert vx == pytest.approx(0.0, abs=1e-12) and vy == pytest.approx(-math.sqrt(2 * p.robot_accel * 1.0))
    assert w == -p.turn_rate and not kick  # the ball is behind-left: turn towards it at the full rate
    # receive with nothing coming: stay
    sim.kicker = -1
    assert sim.command(1, RECEIVE, MOVE) == (0.0, 0.0, 0.0, False)
    # move: to the centre at full speed from (6, 4)
    sim.set_state([(6.0, 4.0, 0.0), (-6.0, -4.0, 0.0)], (0.0, -6.0))
    vx, vy, _, _ = sim.command(0, MOVE, MOVE)
    assert math.hypot(vx, vy) == pytest.approx(p.robot_speed) and vx / vy == pytest.approx(6 / 4)
    # intercept: the ball rolls from the origin at 4 m/s along +x; from (6, 3) at 3 m/s the robot first reaches
    # it (within the 0.45 m capture radius) at t = 1.1 s, where x = 4·1.1 − 0.25·1.1² = 4.0975
    sim.set_state([(6.0, 3.0, 0.0), (-6.0, -4.0, 0.0)], (0.0, 0.0), ball_v=(4.0, 0.0))
    assert sim.interception_point(0) == pytest.approx((4.0975, 0.0))
    vx, vy, _, _ = sim.command(0, INTERCEPT, MOVE)
    assert math.atan2(vy, vx) == pytest.approx(math.atan2(-3.0, 4.0975 - 6.0))
    # the boundary condition overrides the role: closer than 2.5 m, drive apart at full speed
    sim.set_state([(0.0, 0.0, 0.0), (2.0, 0.0, 0.0)], (5.0, 5.0))
    events: list[dict] = [{}, {}]
    sim.substep((MOVE, MOVE), events)
    assert events == [{"boundary": 1.0}, {"boundary": 1.0}] and sim.apart
    assert sim.command(0, INTERCEPT, MOVE)[:2] == pytest.approx((-p.robot_speed, 0.0))
    assert sim.command(1, MOVE, INTERCEPT)[:2] == pytest.approx((p.robot_speed, 0.0))


def test_rule_based_roles_follow_algorithm_4() -> None:
    rules = RuleBasedRoles(["turtle_3", "turtle_2"])
    free = np.zeros((2, 20), dtype=np.float32)
    assert rules.act(["turtle_2", "turtle_3"], free).tolist() == [INTERCEPT, MOVE]  # nobody had the ball yet
    held = free.copy()
    held[0, 18] = 1.0  # turtle_2 holds it: its own bit, and turtle_3's peer bit
    held[1, 19] = 1.0
    assert rules.act(["turtle_2", "turtle_3"], held).tolist() == [PASS, RECEIVE]
    assert rules.act(["turtle_2", "turtle_3"], free).tolist() == [INTERCEPT, RECEIVE]  # turtle_3 keeps its role
    rules.reset()
    assert rules.act(["turtle_2", "turtle_3"], free).tolist() == [INTERCEPT, MOVE]


# -- the updates, by hand -----------------------------------------------------------------------------------
def _zero_policy(value: bool = False) -> PGPolicy:
    import torch

    pol = PGPolicy(3, 4, [2], value=value, seed=0)
    with torch.no_grad():
        for p in pol.pi.parameters():
            p.zero_()
    return pol


def test_one_simple_pg_update_by_hand() -> None:
    """All-zero weights: π is uniform (p = 1/4) and only the output bias b gets a gradient,
    ∂L/∂b = mean_i R_i (p − e_{a_i}). Samples (a, R): (0, 1), (1, 1) from a game of return 1 and (2, 2), (2, 2)
    from one of return 2: ∂L/∂b = (6/4 (1,1,1,1) − (1,1,4,0))/4 = (1/8, 1/8, −5/8, 3/8); L = 6 log 4 / 4; Adam's
    first step moves each coordinate by lr against the sign of its gradient."""
    pol = _zero_policy()
    o = np.ones(3, dtype=np.float32)
    batch = [Trajectory("a", [o, o], [0, 1], [1.0, 0.0]), Trajectory("b", [o, o], [2, 2], [1.0, 1.0])]
    loss = simple_pg_loss(pol, batch)
    assert loss.item() == pytest.approx(1.5 * math.log(4), rel=1e-6)
    loss.backward()
    assert pol.pi[-1].bias.grad.tolist() == [0.125, 0.125, -0.625, 0.375]
    import torch

    pol = _zero_policy()
    opt = torch.optim.Adam(pol.pi.parameters(), lr=0.01)
    stats = SimplePG()._update(pol, opt, None, batch, [], SimplePGParams(lr=0.01))
    assert stats["losses/policy_loss"] == pytest.approx(1.5 * math.log(4), rel=1e-6)
    assert stats["train/mean_return"] == 1.5
    assert pol.pi[-1].bias.tolist() == pytest.approx([-0.01, -0.01, 0.01, -0.01], abs=1e-7)
    assert all(float(p.detach().abs().sum()) == 0.0 for p in list(pol.pi.parameters())[:-1])


def test_rewards_to_go_gae_and_td_errors_by_hand() -> None:
    assert discount_cumsum(np.array([1.0, 0.0, 2.0]), 0.5).tolist() == [1.5, 1.0, 2.0]
    assert gae(np.array([1.0, 1.0]), 0.5, 0.5).tolist() == [1.25, 1.0]
    import torch

    pol = _zero_policy(value=True)
    with torch.no_grad():
        for p in pol.v.parameters():
            p.zero_()
        pol.v[-1].bias.fill_(2.0)  # V ≡ 2
    o = np.ones(3, dtype=np.float32)
    cut = Trajectory("a", [o, o], [0, 0], [1.0, 0.0], last_obs=o, terminated=False)
    deltas, rtg = td_errors(pol, cut, 0.5)  # a time limit: bootstrap V(s_T) = 2
    assert deltas.tolist() == pytest.approx([1 + 0.5 * 2 - 2, 0 + 0.5 * 2 - 2])
    assert rtg.tolist() == pytest.approx([1 + 0.5 * 0 + 0.25 * 2, 0 + 0.5 * 2])
    cut.terminated = True
    deltas, _ = td_errors(pol, cut, 0.5)
    assert deltas.tolist() == pytest.approx([0.0, -2.0])


# -- CLI runs -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("algo", ["simple-pg", "vpg", "rule-based", "random"])
def test_cli_run_of_each_algo(algo: str, cli, db_path) -> None:
    res = cli("run", "passing", algo, "--episodes", "20", "--seed", "3", "--json", "--db", str(db_path))
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output[res.output.index("{"):])
    store = open_store(str(db_path))
    eps = read.episodes(store, summary["id"])
    train = eps[eps["mode"] == "train"]
    assert summary["n_episodes"] == 20 and len(train) == 40 and set(train["agent"]) == {"turtle_2", "turtle_3"}
    assert (train["length"] == 15).all()
    pivot = train.pivot(index="episode", columns="agent", values="return")
    assert (pivot["turtle_2"] == pivot["turtle_3"]).all()  # a pass counts for both robots
    if algo == "vpg":
        assert (train["td_n"] == 15).all() and train["td_std"].notna().all()
    else:
        assert train["td_n"].fillna(0).eq(0).all()
    rules = read.rule_firings(store, summary["id"])
    roles = set(rules.loc[rules["rule"].astype(str).str.startswith("role_"), "rule"])
    assert roles <= {"role_pass", "role_receive", "role_move", "role_intercept"} and roles
    if algo == "rule-based":
        t3 = rules[(rules["agent"] == "turtle_3") & (rules["mode"] == "train")]
        assert "role_intercept" not in set(t3["rule"])  # turtle 3 never intercepts (the source's Fig. 5)
        assert train["return"].mean() > 5
    if algo in ("simple-pg", "vpg"):
        metrics = read.metrics(store, summary["id"])
        evals = metrics[metrics["key"] == "eval/deterministic_return"]
        assert len(evals) == 3  # before training and after each of the 2 updates of 10 games
        assert read.artifacts(store, summary["id"], kind="checkpoint")["path"].str.endswith("final.pt").any()


def test_rule_based_refuses_another_env(cli) -> None:
    res = cli("run", "ball-balance", "rule-based", "--episodes", "1")
    assert res.exit_code == 2
    assert "error: rule-based plays the passing env's roles only; use it with env 'passing'" in res.output
