"""What limits hallway pre-training: a hand-set policy on the same FIS, and what FACL learning does to it.

Writes the consequents of a PD controller on the partner gap, F = clip(3 + kp·min(gap, 0) + kd·(v_partner − v),
−3, 3) evaluated at every rule's centre (the FIS then interpolates it), to an ``.npz`` that ``init_from``
reads, and runs through the CLI:

1. the hand policy greedy (``learning = never``): the success the 7-MF FIS can carry; beside it a faster
   hand policy that matches the agents' times to go at full force, F = clip(3 + k·(T_own − T_partner), −3, 3);
2. FACL learning from it with the default settings (``learning = always``), critic from zero, then greedy;
3. the same after the critic was learned first with the actor frozen (β = 0), then greedy again;
4. the protocol's pre-trained policy greedy, for comparison (when the store holds it).

Each greedy evaluation also reports the discounted return at the game's γ, computed here with the plain
dynamics, to show which policy FACL's objective prefers. Usage (from the repository root):

    python experiments/hallway_reference_policy.py [--db out/fuzzy/protocol.db] [--learn 20000]
"""

from __future__ import annotations

import argparse
import itertools
import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rltool.plugins.algos.facl.fis import FIS  # noqa: E402
from rltool.plugins.algos.facl.games import DEFAULTS, HALLWAY, game_fis  # noqa: E402
from rltool.plugins.algos.facl.policy import FACLPolicy, final_consequents_path, load_consequents  # noqa: E402
from rltool.plugins.envs import hallway  # noqa: E402

EVAL_EPISODES = 500


def rltool(*args: str) -> dict:
    """Run the rltool CLI and return its --json summary."""
    exe = Path(sys.executable).with_name("rltool")
    out = subprocess.run([str(exe), *args, "-q", "--json"], check=True, capture_output=True, text=True, cwd=ROOT)
    return json.loads(out.stdout)


def hallway_fis() -> FIS:
    """The hallway FIS of FACL's defaults (7 MFs per input)."""
    return game_fis(DEFAULTS[HALLWAY])


def hand_policy(fis: FIS, force: Callable[[float, float, float, float], float]) -> FACLPolicy:
    """Both agents' actor = ``force(to_end, v, gap, v_partner)`` at the rule centres, clipped; critics zero."""
    centres = [fis.first_centres[i] + fis.widths[i] * np.arange(fis.counts[i]) for i in range(len(fis.counts))]
    actor = np.zeros(fis.n_rules)
    for ks in itertools.product(*[range(c) for c in fis.counts]):
        rule = int(sum(k * s for k, s in zip(ks, fis.strides, strict=True)))
        actor[rule] = float(np.clip(force(*(centres[i][k] for i, k in enumerate(ks))), -3.0, 3.0))
    return FACLPolicy(agents=("agent_0", "agent_1"), actor=np.vstack([actor, actor]),
                      critic=np.zeros((2, fis.n_rules)))  # fmt: skip


def time_to_go(distance: float, v: float) -> float:
    """Seconds to cover ``distance`` at full force from velocity ``v`` (the nominal dynamics, explicit Euler)."""
    p = hallway.HallwayParams()
    x = t = 0.0
    while x < distance and t < p.duration:
        x, v, t = x + p.dt * v, v + p.dt * (p.force_max - p.b * v) / p.m, t + p.dt
    return t


def discounted_return(
    policy: FACLPolicy, fis: FIS, gammas: tuple[float, ...], episodes: int = 300, seed: int = 7
) -> tuple[np.ndarray, float, float]:
    """Mean return discounted at each γ (agents averaged), success rate and mean length of greedy episodes."""
    params = hallway.HallwayParams()
    phys = hallway.physics({"m": params.m, "b": params.b}, params)
    rng = np.random.default_rng(seed)
    total, succ, length = np.zeros(len(gammas)), 0.0, 0.0
    discount = np.asarray(gammas)
    obs, rewards, flags = np.zeros((2, 4)), np.zeros(2), np.zeros(4)
    for _ in range(episodes):
        state = hallway.start(rng, phys)
        t = 0
        while True:
            hallway.observe(state, phys, obs)
            actions = np.array([fis.output(policy.actor[i], obs[i]) for i in range(2)])
            status = hallway.step(state, actions, phys, rewards, flags)
            total += discount**t * rewards.mean()
            t += 1
            if status:
                break
        succ += flags[0] > 0
        length += t
    return total / episodes, succ / episodes, length / episodes


def success(db: str, name: str, last: int | None = None) -> float:
    """Success rate of agent_0 over a run's episodes (the last ``last`` if given)."""
    from rltool.store import read
    from rltool.store.db import open_store

    store = open_store(db)
    eps = read.episodes(store, read.resolve_run(store, name), agent="agent_0", columns=["success"])
    s = eps["success"].to_numpy(dtype=float)
    return float(s[-last:].mean() if last else s.mean())


def greedy(db: str, init: str, name: str) -> float:
    """Greedy success over EVAL_EPISODES episodes starting from ``init`` (a run name or .npz)."""
    rltool("run", "hallway", "facl", "--db", db, "--episodes", str(EVAL_EPISODES), "--seed", "11", "--name", name,
           "--set", f"init_from={init}", "--set", "learning=never", "--set", "log_rules=false")  # fmt: skip
    return success(db, name)


def main() -> None:
    """Run the four steps and print one table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", default="out/fuzzy/reference.db", help="store for the runs of this script")
    ap.add_argument("--protocol-db", default="out/fuzzy/protocol.db", help="store holding the pre-trained run")
    ap.add_argument("--learn", type=int, default=20000, help="episodes of each learning stage")
    ap.add_argument("--kp", type=float, default=3.0)
    ap.add_argument("--kd", type=float, default=2.0)
    ap.add_argument("--k-time", type=float, default=10.0, help="gain of the time-to-go policy, N per s")
    a = ap.parse_args()
    Path(a.db).parent.mkdir(parents=True, exist_ok=True)
    fis = hallway_fis()
    gammas = (DEFAULTS[HALLWAY].gamma, 0.999)  # FACL's default, and one that weighs the +15 over speed
    hand = Path(a.db).with_name("hallway-pd-policy.npz")
    hand_policy(fis, lambda d, v, gap, vp: 3.0 + a.kp * min(gap, 0.0) + a.kd * (vp - v)).save(str(hand))
    timed = Path(a.db).with_name("hallway-time-to-go-policy.npz")
    hand_policy(fis, lambda d, v, gap, vp: 3.0 + a.k_time * (time_to_go(d, v) - time_to_go(d - gap, vp))).save(
        str(timed))
    rows = []

    def row(label: str, greedy_success: float, policy: FACLPolicy, during: float | None = None) -> None:
        ret, _s, length = discounted_return(policy, fis, gammas)
        rows.append((label, during, greedy_success, ret, length))
        print(f"{label}: greedy {greedy_success:.3f}", flush=True)

    row(f"PD on the FIS (kp {a.kp:g}, kd {a.kd:g})", greedy(a.db, str(hand), "ref-pd-greedy"),
        load_consequents(str(hand)))  # fmt: skip
    row(f"time-to-go matching on the FIS (k {a.k_time:g})", greedy(a.db, str(timed), "ref-time-greedy"),
        load_consequents(str(timed)))
    common = ("--db", a.db, "--episodes", str(a.learn), "--seed", "3", "--set", "log_rules=false")
    rltool("run", "hallway", "facl", *common, "--name", "ref-pd-learn", "--set", f"init_from={hand}")
    row(f"PD, then {a.learn} FACL episodes (critic from 0)", greedy(a.db, "ref-pd-learn", "ref-pd-learn-greedy"),
        load_consequents(_final(a.db, "ref-pd-learn")), success(a.db, "ref-pd-learn", 100))  # fmt: skip
    rltool("run", "hallway", "facl", *common, "--name", "ref-pd-critic", "--set", f"init_from={hand}",
           "--set", "beta=0")  # fmt: skip
    rltool("run", "hallway", "facl", *common, "--name", "ref-pd-critic-learn", "--set", "init_from=ref-pd-critic")
    row(f"PD, critic learned ({a.learn}, β = 0), then {a.learn} FACL episodes",
        greedy(a.db, "ref-pd-critic-learn", "ref-pd-critic-learn-greedy"),
        load_consequents(_final(a.db, "ref-pd-critic-learn")), success(a.db, "ref-pd-critic-learn", 100))
    if Path(a.protocol_db).exists():
        pre = _final(a.protocol_db, "fuzzy-hallway-pretrain")
        row("protocol pre-training (100,000 episodes)", greedy(a.db, pre, "ref-pretrained-greedy"),
            load_consequents(pre), success(a.protocol_db, "fuzzy-hallway-pretrain", 100))
    print()
    returns = " | ".join(f"return, γ = {g:g}" for g in gammas)
    print(f"| policy | success, last 100 learning episodes | greedy success ({EVAL_EPISODES}) | {returns} "
          "| mean length (steps) |")
    print("|---|---|---|" + "---|" * len(gammas) + "---|")
    for label, during, g, ret, length in rows:
        cells = " | ".join(f"{r:.2f}" for r in ret)
        print(f"| {label} | {'' if during is None else f'{during:.2f}'} | {g:.3f} | {cells} | {length:.1f} |")


def _final(db: str, name: str) -> str:
    """Path of a run's final consequents."""
    from rltool.store.db import open_store

    return final_consequents_path(type("Ctx", (), {"store": open_store(db)})(), name)


if __name__ == "__main__":
    main()
