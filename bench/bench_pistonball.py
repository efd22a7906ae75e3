"""Pistonball throughput: (a) raw env, (b) preprocessed vec env, (c) PPO through rltool, (d) PPO on bare SB3.

(d) is the same PPO setup written directly against SB3 + SuperSuit (grayscale, resize 64×64, 2-frame stack,
parallel env → vec env); (c) runs it through ``rltool.runner.execute`` with a temporary store, once with
rltool's builtin preprocessing and once with SuperSuit's.  (c) and (d) alternate ``--reps`` times so that
load on a shared machine hits both alike; the best of each is compared.  Usage (repository root):

    OMP_NUM_THREADS=1 python bench/bench_pistonball.py [--pistons 20] [--steps 10240] [--reps 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

PPO_SETUP = {"n_steps": 256, "batch_size": 256, "n_epochs": 4, "ent_coef": 0.006}


def raw_env(pistons: int, steps: int) -> float:
    """(a) game-steps/s of ``pistonball_v6.parallel_env`` with random actions."""
    from pettingzoo.butterfly import pistonball_v6

    env = pistonball_v6.parallel_env(n_pistons=pistons, continuous=False)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step({a: env.action_space(a).sample() for a in env.agents})
        if not env.agents:
            env.reset()
    return steps / (time.perf_counter() - t0)


def vec_env(pistons: int, steps: int, preprocessing: str) -> float:
    """(b) game-steps/s of rltool's GameVecEnv over preprocessed games, random actions."""
    from rltool.plugins.algos.sb3_multi import GameVecEnv
    from rltool.plugins.envs.pistonball import Pistonball, PistonballParams

    params = PistonballParams(n_pistons=pistons, preprocessing=preprocessing)  # type: ignore[arg-type]
    vec = GameVecEnv([Pistonball().make(params, seed=0)], team=True)
    vec.reset()
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(steps):
        vec.step(rng.integers(0, 3, size=vec.num_envs))
    return steps / (time.perf_counter() - t0)


def ppo_rltool(pistons: int, steps: int, preprocessing: str) -> float:
    """(c) wall seconds of ``execute`` training PPO for ``steps`` agent-steps (store, recorder, TD included)."""
    from rltool.runner import RunSpec, execute
    from rltool.store.db import open_store

    with tempfile.TemporaryDirectory() as tmp:
        store = open_store(str(Path(tmp) / "bench.db"))  # an existing store: its creation is not timed
        sets = {**PPO_SETUP, "n_pistons": pistons, "preprocessing": preprocessing, "save_checkpoint": False}
        overrides = {k: str(v) for k, v in sets.items()}
        spec = RunSpec(env="pistonball", algo="ppo", steps=steps, seed=0, overrides=overrides)
        t0 = time.perf_counter()
        execute(store, spec)
        return time.perf_counter() - t0


def ppo_bare(pistons: int, steps: int) -> float:
    """(d) wall seconds of the same PPO on SB3 + SuperSuit, written directly."""
    import supersuit as ss
    import torch
    from pettingzoo.butterfly import pistonball_v6
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    torch.manual_seed(0)
    t0 = time.perf_counter()
    env = pistonball_v6.parallel_env(n_pistons=pistons, continuous=False)
    env.reset(seed=0)
    env = ss.color_reduction_v0(env, mode="full")
    env = ss.resize_v1(env, x_size=64, y_size=64)
    env = ss.frame_stack_v1(env, 2)
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 1, num_cpus=0, base_class="stable_baselines3")
    # SuperSuit 3.11's vec env has no seed() for SB3 2.9, so PPO gets no seed; the game is seeded instead.
    model = PPO("CnnPolicy", vec, verbose=0, **PPO_SETUP)
    model.learn(total_timesteps=steps)
    return time.perf_counter() - t0


def main() -> None:
    """Measure and print every figure and the (c)/(d) ratios."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pistons", type=int, default=20)
    ap.add_argument("--steps", type=int, default=10_240, help="PPO agent-steps per timed run")
    ap.add_argument("--env-steps", type=int, default=300, help="game steps for (a) and (b)")
    ap.add_argument("--reps", type=int, default=2)
    args = ap.parse_args()
    n = args.pistons
    a = raw_env(n, args.env_steps)
    print(f"(a) raw env            {a:8.1f} game-steps/s {a * n:9.1f} agent-steps/s")
    for pre in ("builtin", "supersuit"):
        b = vec_env(n, args.env_steps, pre)
        print(f"(b) vec env {pre:10s} {b:8.1f} game-steps/s {b * n:9.1f} agent-steps/s")
    walls: dict[str, list[float]] = {"c-builtin": [], "c-supersuit": [], "d": []}
    ppo_bare(n, n * 8)  # warm-up: imports and first-touch costs out of the timed runs
    for _ in range(args.reps):
        walls["d"].append(ppo_bare(n, args.steps))
        walls["c-builtin"].append(ppo_rltool(n, args.steps, "builtin"))
        walls["c-supersuit"].append(ppo_rltool(n, args.steps, "supersuit"))
    best = {k: min(v) for k, v in walls.items()}
    for key, wall in best.items():
        rate = args.steps / wall
        print(f"({key:11s}) PPO    {rate / n:8.1f} game-steps/s {rate:9.1f} agent-steps/s  (best of {args.reps}: "
              f"{wall:.1f} s; all {', '.join(f'{w:.1f}' for w in walls[key])})")  # fmt: skip
    for key in ("c-builtin", "c-supersuit"):
        print(f"ratio ({key}) / (d) wall = {best[key] / best['d']:.3f}")


if __name__ == "__main__":
    main()
