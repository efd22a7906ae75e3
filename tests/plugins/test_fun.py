"""cartpole-body env and the fun algo: bodies reach the physics, FuN shapes, intrinsic reward, CLI runs, transfer."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from rltool.errors import ParamError
from rltool.plugins.algos.fun import Agent, FuNParams, build_model, intrinsic_reward, read_checkpoint
from rltool.plugins.envs.cartpole_body import CartPoleBody, CartPoleBodyParams
from rltool.store import read
from rltool.store.db import open_store


def _step_from(state: tuple[float, ...], params: CartPoleBodyParams, action: int) -> np.ndarray:
    env = CartPoleBody().make(params, seed=0)
    env.reset(seed=0)
    env.unwrapped.state = np.array(state, dtype=np.float64)
    obs, *_ = env.step(action)
    return obs


def test_named_body_reaches_the_physics() -> None:
    # body 2: cart 6 kg, pole 1 kg, length 1 m; from rest, push right (10 N):
    # temp = 10/7, θ̈ = −temp / (1 · (4/3 − 1/7)) = −1.2, ẍ = temp + 1.2/7 = 1.6; Euler with τ = 0.02
    obs = _step_from((0.0, 0.0, 0.0, 0.0), CartPoleBodyParams(body=2), 1)
    assert obs == pytest.approx([0.0, 0.032, 0.0, -0.024], abs=1e-7)
    env = CartPoleBody().make(CartPoleBodyParams(body=2))
    assert (env.unwrapped.masscart, env.unwrapped.masspole, env.unwrapped.length) == (6.0, 1.0, 1.0)


def test_own_body_params_reach_the_physics() -> None:
    # cart 1.25, pole 0.5, length 0.5 (the thesis's body 4) given one by one: θ̈ = −120/11, ẍ = 80/11; push left
    params = CartPoleBodyParams.from_dict({"masscart": "1.25", "masspole": "0.5", "length": "0.5"})
    obs = _step_from((0.0, 0.0, 0.0, 0.0), params, 0)
    assert obs == pytest.approx([0.0, -0.02 * 80 / 11, 0.0, 0.02 * 120 / 11], abs=1e-6)
    assert obs == pytest.approx(_step_from((0.0, 0.0, 0.0, 0.0), CartPoleBodyParams(body=4), 0), abs=1e-7)


def test_named_body_with_own_mass_is_refused() -> None:
    with pytest.raises(ParamError, match=r"^body=2 sets masscart, masspole and length; drop masscart or use body=-1"):
        CartPoleBodyParams.from_dict({"body": "2", "masscart": "3"})


def test_intrinsic_reward_by_hand() -> None:
    s = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    g = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    # t = 2, c = 2: d_cos(s2 − s1 = (0, 1), g1 = (0, 1)) = 1 and d_cos(s2 − s0 = (1, 1), g0 = (1, 0)) = 1/√2
    assert intrinsic_reward(s, g, 2, 2) == pytest.approx((1.0 + 1.0 / np.sqrt(2.0)) / 2.0, abs=1e-12)
    assert intrinsic_reward(s, g, 2, 1) == pytest.approx(1.0)
    assert intrinsic_reward(s, g, 0, 2) == 0.0
    # a 1-D state with the stub's goal +1: the sign of the motion (left: −1)
    assert intrinsic_reward(np.array([[0.3], [0.1]]), np.ones((2, 1)), 1, 200) == -1.0


def test_fun_shapes_and_step_forward_match_the_sequence_forward() -> None:
    torch.manual_seed(0)
    cfg = {"obs_dim": 4, "n_actions": 2, "hidden": 6, "embed_dim": 3, "goal_dim": 5, "dilation": 3}
    agent = Agent(build_model(cfg), FuNParams(horizon=2, embed_dim=3, goal_dim=5, dilation=3),
                  w_fixed=None, frozen=False)  # fmt: skip
    obs = torch.randn(2, 7, 4)
    with torch.no_grad():
        out = agent.forward(obs)
        st = agent.start()
        steps = [agent.step(obs[1, t].numpy(), st) for t in range(7)]
    assert out["logits"].shape == (2, 7, 2) and out["vw"].shape == (2, 7) and out["vm"].shape == (2, 7)
    assert out["s"].shape == (2, 7, 5) and out["g"].shape == (2, 7, 5)
    assert out["g"].norm(dim=-1).numpy() == pytest.approx(np.ones((2, 7)), abs=1e-5)
    assert np.stack([o["logits"] for o in steps]) == pytest.approx(out["logits"][1].numpy(), abs=1e-5)
    assert np.stack([o["g"] for o in steps]) == pytest.approx(out["g"][1].numpy(), abs=1e-5)


def _run(cli, db: Path, *args: str) -> dict:
    res = cli("run", "cartpole-body", "fun", "--json", "--db", str(db), *args)
    assert res.exit_code == 0, res.output
    return json.loads(res.output[res.output.index("{"):])


def test_seeded_cli_run_stores_td_per_step_and_repeats(cli, db_path: Path) -> None:
    first = _run(cli, db_path, "--episodes", "10", "--seed", "3", "--set", "manager=trained")
    again = _run(cli, db_path, "--episodes", "10", "--seed", "3", "--set", "manager=trained")
    store = open_store(str(db_path))
    eps = read.episodes(store, first["id"])
    assert first["n_episodes"] == 10 and list(eps["episode"]) == list(range(1, 11))
    assert (eps["td_n"] == eps["length"]).all() and eps["td_std"].notna().all()
    assert list(eps["return"]) == list(read.episodes(store, again["id"])["return"])
    assert not read.metrics(store, first["id"], key="losses/policy").empty
    (path,) = read.artifacts(store, first["id"], kind="checkpoint")["path"]
    assert path.endswith("final.pt") and read_checkpoint(path)["manager"] == "trained"


def test_manager_transfer_with_init_from(cli, db_path: Path) -> None:
    src = _run(cli, db_path, "--episodes", "4", "--seed", "0", "--name", "mgr", "--set", "batch_episodes=2")
    child = _run(cli, db_path, "--episodes", "4", "--seed", "1", "--set", "body=5", "--set", "manager=trained",
                 "--set", "init_from=mgr", "--set", "batch_episodes=2")  # fmt: skip
    store = open_store(str(db_path))
    assert read.run(store, child["id"])["config"]["sources"]["init_from"]["run"] == src["id"]
    (a,) = read.artifacts(store, src["id"], kind="checkpoint")["path"]
    (b,) = read.artifacts(store, child["id"], kind="checkpoint")["path"]
    sa, sb = read_checkpoint(a)["state"], read_checkpoint(b)["state"]
    manager = [k for k in sa if k.split(".")[0] in ("mspace", "mrnn", "mcritic")]
    assert len(manager) == 10 and all(torch.equal(sa[k], sb[k]) for k in manager)  # loaded and kept frozen
    assert not torch.equal(sa["u.weight"], sb["u.weight"])  # a new Worker
    stub = _run(cli, db_path, "--episodes", "2", "--seed", "0", "--name", "stub", "--set", "manager=untrained")
    res = cli("run", "cartpole-body", "fun", "--db", str(db_path), "--set", "init_from=stub")
    assert res.exit_code == 2
    assert ("error: init_from='stub': that run's Manager was never trained (manager=untrained); give a run with "
            "manager=learned") in res.output  # fmt: skip
    assert stub["n_episodes"] == 2
