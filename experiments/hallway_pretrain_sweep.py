"""Hallway pre-training with greedy evaluations along the way: one setting per call, one JSON line out.

Calls the compiled FACL kernel directly (no store), so 200,000 episodes take about 20 s: the tool behind
the settings tables of docs/FUZZY.md, "Hallway pre-training". σ and β may be annealed linearly from their
start to ``--sigma-end``/``--beta-end``; ``--gap-mfs`` changes the partner-position MF count (the only MF
count the tables vary). Every ``--every`` episodes the greedy policy plays the same ``--eval`` start states;
with ``--average-from F`` the running mean of the actor consequents over the episodes after the fraction F of
the budget (Polyak-Ruppert averaging) plays them too.

    python experiments/hallway_pretrain_sweep.py --episodes 200000 --sigma-end 0.2 --beta-end 0.03
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rltool.plugins.algos.facl import kernels  # noqa: E402
from rltool.plugins.algos.facl.games import DEFAULTS, HALLWAY, game_fis  # noqa: E402
from rltool.plugins.algos.facl.plugin import FACL, FACLParams  # noqa: E402
from rltool.plugins.algos.facl.trainer import episode_seed, noise_for  # noqa: E402
from rltool.plugins.envs.hallway import HallwayParams  # noqa: E402

EVAL_STREAM = 1  # evaluation episodes draw their start states from their own stream
EVAL_FIRST = 10**7  # ... and episode numbers no training episode uses


def main() -> None:
    """Train one setting; print the greedy success at each evaluation, the best one and the wall time."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--episodes", type=int, default=100_000)
    ap.add_argument("--every", type=int, default=10_000, help="episodes between greedy evaluations")
    ap.add_argument("--eval", type=int, default=300, help="greedy episodes per evaluation")
    ap.add_argument("--sigma", type=float, default=None, help="exploration σ at the start (default: FACL's)")
    ap.add_argument("--sigma-end", type=float, default=None, help="σ at the end (linear; default: constant)")
    ap.add_argument("--beta", type=float, default=None, help="actor rate β at the start (default: FACL's)")
    ap.add_argument("--beta-end", type=float, default=None, help="β at the end (linear; default: constant)")
    ap.add_argument("--alpha", type=float, default=None)
    ap.add_argument("--gamma", type=float, default=None)
    ap.add_argument("--first-input", default="to_end", choices=("to_end", "position"))
    ap.add_argument("--gap-mfs", type=int, default=None, help="MFs of the partner-position input (default 7)")
    ap.add_argument("--load", default=None, help="start from a consequents .npz (actor, critic)")
    ap.add_argument("--save", default=None, help="write the best policy's consequents to this .npz")
    ap.add_argument("--average-from", type=float, default=None,
                    help="also evaluate the mean actor over the episodes after this fraction of the budget")
    a = ap.parse_args()

    setup = FACL().setup(SimpleNamespace(env_params=HallwayParams(first_input=a.first_input), seed=a.seed),
                         FACLParams(log_rules=False, snapshots=False, sigma=a.sigma, beta=a.beta, alpha=a.alpha,
                                    gamma=a.gamma))  # fmt: skip
    game, fis, h = setup.game, setup.fis, setup.hyper
    if a.gap_mfs is not None:
        counts = list(DEFAULTS[HALLWAY].mf_counts)
        counts[2] = a.gap_mfs
        fis = game_fis(DEFAULTS[HALLWAY], counts)
    fis_arrays = np.vstack([fis.first_centres, fis.widths, fis.counts.astype(np.float64)])
    phys = game.dynamics.physics(game.nominal)
    actor, critic = np.zeros((2, fis.n_rules)), np.zeros((2, fis.n_rules))
    if a.load:
        with np.load(a.load) as z:
            actor[:], critic[:] = z["actor"], z["critic"]
    n_fired = np.zeros((2, fis.n_rules), dtype=np.int64)
    strength = np.zeros((2, fis.n_rules))
    td = np.zeros((setup.max_steps, 2))
    no_summary = (np.zeros((2, 6)), np.zeros((2, 1), dtype=np.int64), np.zeros((2, 1), dtype=np.int64),
                  np.zeros((2, 1)), np.zeros(2, dtype=np.int64))  # fmt: skip

    mean_actor, n_mean = np.zeros_like(actor), 0
    average_after = None if a.average_from is None else int(a.average_from * a.episodes)

    def play(episode: int, stream: int, learn: bool, hyper: np.ndarray) -> bool:
        state = game.dynamics.start(np.random.default_rng(episode_seed(a.seed, episode, stream)), phys)
        noise = noise_for(a.seed, episode, setup.max_steps, stream)
        flags = np.array([learn, learn])
        _n, _status, ok0, ok1 = kernels.run_episode(
            game.game_id, state, phys, noise, flags, flags, actor, critic, fis_arrays, fis.strides, hyper, False,
            td, n_fired, strength, np.zeros((2, 2)), np.zeros(2), False, *no_summary)  # fmt: skip
        return bool(ok0 and ok1)

    s0, b0 = h.sigma, h.beta
    s1 = a.sigma_end if a.sigma_end is not None else s0
    b1 = a.beta_end if a.beta_end is not None else b0
    history, averaged, best = [], [], (-1.0, 0)
    t0 = time.perf_counter()
    for ep in range(1, a.episodes + 1):
        f = (ep - 1) / a.episodes
        hyper = np.array([h.alpha, b0 + (b1 - b0) * f, s0 + (s1 - s0) * f, h.gamma, h.action_low, h.action_high,
                          1.0])  # fmt: skip
        play(ep, 0, True, hyper)
        if average_after is not None and ep > average_after:
            n_mean += 1
            mean_actor += (actor - mean_actor) / n_mean
        if ep % a.every == 0:
            ok = sum(play(EVAL_FIRST + k, EVAL_STREAM, False, hyper) for k in range(a.eval)) / a.eval
            history.append((ep, round(ok, 3)))
            if n_mean:
                learned = actor.copy()
                actor[:] = mean_actor
                ok_mean = sum(play(EVAL_FIRST + k, EVAL_STREAM, False, hyper) for k in range(a.eval)) / a.eval
                actor[:] = learned
                averaged.append((ep, round(ok_mean, 3)))
            if ok > best[0]:
                best = (round(ok, 3), ep)
                if a.save:
                    np.savez(a.save, agents=np.array(game.dynamics.agents), actor=actor, critic=critic)
    print(json.dumps({"args": vars(a), "greedy_success": history, "averaged_actor": averaged, "best": best,
                      "wall_s": round(time.perf_counter() - t0, 1)}))  # fmt: skip


if __name__ == "__main__":
    main()
