"""The FuN thesis's convergence comparison at a small budget, and a Manager-transfer check beyond it.

Part 1 (the thesis's Tables 1 and 2): seed i on body i (i = 0..7), untrained Manager (|w_t| = 1e-5) against the
trained-Manager stub (g_t = +1, |w_t| = 1). Part 2: a full FuN learned on body 0 whose Manager, frozen, is reused
over new Workers on bodies 2 and 5, against a full FuN from scratch on the same bodies and seeds. Then writes
docs/RESULTS-fun.md. Runs in one process (one torch import), one torch thread, about 2 minutes on a shared CPU:

    nice -n 10 python experiments/fun/run_study.py [--db out/fun/study.db] [--steps 4000] [--out docs/RESULTS-fun.md]
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
#: The rolling-10 mean return that counts as converged at this budget (a random policy plays about 25).
THRESHOLD = 60.0
TRANSFER_BODIES = (2, 5)


def run(store: Any, config: str, *, seed: int, body: int | None, steps: int, name: str | None = None) -> int:
    """One run of ``experiments/fun/CONFIG.toml`` (its budget replaced by ``steps``, on ``body``); returns its id."""
    from rltool.runner import RunSpec, execute

    cfg = tomllib.loads((HERE / f"{config}.toml").read_text())
    overrides = {f"algo.{k}": v for k, v in cfg.get("params", {}).get("algo", {}).items()}
    overrides |= {f"env.{k}": v for k, v in cfg.get("params", {}).get("env", {}).items()}
    if body is not None:
        overrides["env.body"] = body
    spec = RunSpec(env=cfg["env"], algo=cfg["algo"], overrides=overrides, steps=steps, seed=seed, name=name,
                   tags=list(cfg.get("tags", [])))  # fmt: skip
    return execute(store, spec).run_id


def summary(store: Any, run_id: int) -> dict[str, float]:
    """Episodes, first/last-20 mean return, best rolling mean, episodes and steps to THRESHOLD, TD std; the rolling
    window is min(10, episodes), so a run of fewer than 10 episodes is measured over all of them."""
    from rltool.store import read

    eps = read.episodes(store, run_id)
    eps = eps[eps["mode"] == "train"]
    ret = eps["return"].to_numpy(float)
    window = min(10, len(ret))
    if not window:
        nan = float("nan")
        return {"episodes": 0, "window": 0, "first20": nan, "last20": nan, "best10": nan, "to_eps": nan,
                "to_steps": nan, "td_std": nan}  # fmt: skip
    roll = np.convolve(ret, np.ones(window) / window, mode="valid")
    hit = np.flatnonzero(roll >= THRESHOLD)
    steps = np.cumsum(eps["length"].to_numpy(int))
    return {"episodes": len(ret), "window": window, "first20": float(ret[:20].mean()),
            "last20": float(ret[-20:].mean()), "best10": float(roll.max()),
            "to_eps": float(hit[0] + window) if len(hit) else float("nan"),
            "to_steps": float(steps[hit[0] + window - 1]) if len(hit) else float("nan"),
            "td_std": float(eps["td_std"].to_numpy(float)[-20:].mean())}  # fmt: skip


def fmt(x: float, digits: int = 1) -> str:
    """A number for the tables ('-' for not reached)."""
    return "-" if not np.isfinite(x) else f"{x:.{digits}f}"


def main() -> None:
    """Run both parts and write the results page."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--db", default="out/fun/study.db")
    ap.add_argument("--steps", type=int, default=4000, help="env steps per run (part 2's source: twice this)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "RESULTS-fun.md"))
    args = ap.parse_args()
    if args.steps < 1:
        ap.exit(2, f"error: --steps must be at least 1 env step, got {args.steps}\n")
    from rltool.plugins.envs.cartpole_body import BODIES
    from rltool.store.db import open_store

    Path(args.db).parent.mkdir(parents=True, exist_ok=True)
    store = open_store(args.db)
    t0 = time.perf_counter()
    rows: dict[str, dict[int, dict[str, float]]] = {"untrained": {}, "trained": {}}
    for body in BODIES:
        for cond in rows:
            rid = run(store, cond, seed=body, body=body, steps=args.steps)
            rows[cond][body] = {**summary(store, rid), "run": rid}
            print(f"{cond:9s} body {body}: {rows[cond][body]}", flush=True)
    t1 = time.perf_counter()
    source = run(store, "manager-source", seed=0, body=None, steps=2 * args.steps, name="fun-manager-body0")
    transfer: dict[str, dict[int, dict[str, float]]] = {"scratch": {}, "transfer": {}}
    for body in TRANSFER_BODIES:
        for cond, config in (("scratch", "learned-scratch"), ("transfer", "transfer")):
            rid = run(store, config, seed=body, body=body, steps=args.steps)
            transfer[cond][body] = {**summary(store, rid), "run": rid}
        print(f"transfer body {body}: scratch {transfer['scratch'][body]} frozen {transfer['transfer'][body]}")
    t2 = time.perf_counter()
    write(Path(args.out), rows, transfer, summary(store, source), args, t1 - t0, t2 - t1)
    print(f"wrote {args.out} ({t2 - t0:.0f} s)")


def write(out: Path, rows: dict, transfer: dict, source: dict, args: argparse.Namespace, t_a: float,
          t_b: float) -> None:  # fmt: skip
    """docs/RESULTS-fun.md from the measured numbers."""
    from scipy.stats import wilcoxon

    from rltool.plugins.envs.cartpole_body import BODIES

    u, t = rows["untrained"], rows["trained"]
    diff = [t[b]["last20"] - u[b]["last20"] for b in BODIES]
    p = wilcoxon(diff).pvalue if any(diff) else float("nan")
    n_eps = np.array([d[b]["episodes"] for d in (u, t) for b in BODIES], int)
    rand = np.array([u[b]["first20"] for b in BODIES])
    window = min(d[b]["window"] for d in (u, t) for b in BODIES)
    rolling = "10 returns" if window == 10 else (
        f"min(10, episodes) returns (some runs here played only {window} episode{'s' if window != 1 else ''})")
    lines = [
        "# FuN on cart-pole bodies: results at a small budget",
        "",
        "Produced by `nice -n 10 python experiments/fun/run_study.py` (configs in `experiments/fun/`; its runs go "
        "to `--db`, default `out/fun/study.db`). What the algorithm and env are: docs/FUN.md.",
        "",
        "## Budget, against the thesis's",
        "",
        f"Each run here trains for **{args.steps} env steps** ({n_eps.min()}-{n_eps.max()} episodes of at most 200 "
        f"steps); the Manager source of part 2 for {2 * args.steps}. Part 1 took {t_a:.0f} s, part 2 {t_b:.0f} s, "
        "on a shared 2-core CPU, one torch thread. The thesis does not state its budget in the text (its Figures "
        "11-12 are plots not recoverable from it); it ran Spinning Up's VPG, whose defaults are 50 epochs of 4000 "
        f"steps, 200,000 steps per run: these runs are 1/{200_000 / args.steps:.0f} of that. Only the early part "
        "of training is compared.",
        "",
        f"Convergence here: the first episode at which the rolling mean of {rolling} reaches {THRESHOLD:.0f} "
        "(200 is the maximum). The untrained condition plays a uniformly random policy (see Reading): its first-20 "
        f"returns, {rand.min():.0f} to {rand.max():.0f} by body, are each body's random level, so a heavy, long "
        "pole can pass the threshold without learning.",
        "",
        "## Part 1: the thesis's Tables 1 and 2 (seed i on body i)",
        "",
        "| body (seed) | cart, pole kg, length m | untrained: last-20 return | episodes to "
        f"{THRESHOLD:.0f} | trained stub: last-20 return | episodes to {THRESHOLD:.0f} |",
        "|---|---|---|---|---|---|",
    ]
    for b, (mc, mp, ln) in BODIES.items():
        lines.append(f"| {b} | {mc:g}, {mp:g}, {ln:g} | {fmt(u[b]['last20'])} | {fmt(u[b]['to_eps'], 0)} | "
                     f"{fmt(t[b]['last20'])} | {fmt(t[b]['to_eps'], 0)} |")  # fmt: skip

    def mean_sd(d: dict, key: str) -> str:
        v = np.array([d[b][key] for b in d], float)
        return f"{v.mean():.1f} ± {v.std(ddof=1):.1f}"

    def reached(d: dict) -> str:
        return f"{sum(np.isfinite(d[b]['to_eps']) for b in d)}/{len(d)}"

    lines += [
        "",
        "| condition | first-20 return | last-20 return | best rolling-10 | bodies converged | TD std (last 20) |",
        "|---|---|---|---|---|---|",
        f"| untrained Manager (w = 1e-5) | {mean_sd(u, 'first20')} | {mean_sd(u, 'last20')} | "
        f"{mean_sd(u, 'best10')} | {reached(u)} | {mean_sd(u, 'td_std')} |",
        f"| trained-Manager stub (w = 1) | {mean_sd(t, 'first20')} | {mean_sd(t, 'last20')} | "
        f"{mean_sd(t, 'best10')} | {reached(t)} | {mean_sd(t, 'td_std')} |",
        "",
        f"Mean ± SD over the 8 bodies. Trained minus untrained last-20 return, paired by body: "
        f"{np.mean(diff):.1f} (higher on {sum(d > 0 for d in diff)} of 8 bodies; Wilcoxon signed-rank p = "
        f"{fmt(p, 3)}).",
        "",
        verdict(float(np.mean(diff)), p),
        "",
        "## Part 2: a learned Manager transferred to other bodies (not in the thesis)",
        "",
        f"Source: full FuN on body 0, seed 0, {2 * args.steps} steps: last-20 return {fmt(source['last20'])}. "
        "Its Manager (f^Mspace, dilated LSTM, critic) is loaded frozen over a new Worker (`manager=trained "
        "init_from=RUN`), against a full FuN from scratch (`manager=learned`), same body and seed.",
        "",
        f"| body | scratch: last-20 | episodes to {THRESHOLD:.0f} | frozen transferred Manager: last-20 | "
        f"episodes to {THRESHOLD:.0f} |",
        "|---|---|---|---|---|",
    ]
    for b in TRANSFER_BODIES:
        s, f = transfer["scratch"][b], transfer["transfer"][b]
        lines.append(f"| {b} | {fmt(s['last20'])} | {fmt(s['to_eps'], 0)} | {fmt(f['last20'])} | "
                     f"{fmt(f['to_eps'], 0)} |")  # fmt: skip
    lines += ["", "## Reading", "", READING, ""]
    out.write_text("\n".join(lines))


def verdict(mean_diff: float, p: float) -> str:
    """Whether part 1 reproduces the thesis's conclusion, from the paired difference and its p-value."""
    if mean_diff > 0 and np.isfinite(p) and p < 0.05:
        return (f"At this budget the thesis's conclusion is reproduced: the Workers under the trained-Manager stub "
                f"end higher (paired mean difference {mean_diff:.1f}, p = {p:.3f}).")
    return (f"At this budget the thesis's conclusion is not reproduced: the Workers under the trained-Manager stub "
            f"do not end reliably higher than the untrained-Manager ones (paired mean difference {mean_diff:.1f}, "
            f"p = {fmt(p, 3)}).")


READING = (
    "The thesis's result (sections 6-7) is that an untrained Worker converges faster under a trained Manager than "
    "under an untrained one. In this setup the untrained side cannot learn by construction: with |w_t| = 1e-5 the "
    "logits U_t w_t are about 0, so the policy stays uniform and its gradient is scaled by 1e-5; its returns are "
    "those of a random policy on each body (a heavy, long pole such as body 5's stays up longer at random). This is "
    "a difference from the thesis: its network (appendix) ended in a softmax layer with a bias b_softmax, through "
    "which its untrained arm could still learn a preference between the two actions (one that does not depend on "
    "the state); rltool's policy softmax(U_t w_t) has no bias (the FuN paper's form), so here that arm learns "
    "nothing. Under "
    "the stub the Worker does learn, but its intrinsic reward (alpha = 1, goal +1: move right) pulls against "
    "balancing, so within this budget it can also end lower than random on a body. Neither part says whether a "
    "Manager's transition policy carries over between bodies in general: part 2 has two bodies and one seed each, "
    "too few to conclude from. The thesis's own section 6 says both ways (the baseline 'converges in fewer total "
    "environment interactions', then 'faster overall convergence rates given a trained Manager')."
)


if __name__ == "__main__":
    main()
