"""The passing parameter study (Table 1: 6 simple-PG and 6 VPG configurations) and its two baselines, at a budget.

Runs every ``experiments/passing/*.toml`` as ``rltool run --config`` would, with ``--episodes EPISODES`` (the
configs hold the source's 300 games: 30 updates of 10 games), in ``JOBS`` worker processes, one torch thread
each, then writes ``docs/RESULTS-passing.md`` from the store: passes per game in training, the periodic greedy
evaluations (5 games before training and after every update), each robot's role frequencies in the last update,
and wall time. Usage (from the repository root):

    python experiments/passing/run_study.py [--episodes 150] [--jobs 2] [--db out/passing/study.db]
    python experiments/passing/run_study.py --report-only --db out/passing/study.db
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
SOURCE_GAMES = 300
ROLES = ("pass", "receive", "move", "intercept")


def configs() -> list[Path]:
    """The 12 Table 1 configs in order (1-spg ... 6-vpg), then the baselines."""
    table = sorted(HERE.glob("[0-9]-*.toml"), key=lambda p: (p.stem.split("-")[1], int(p.stem.split("-")[0])))
    return table + [HERE / "uniform.toml", HERE / "rule-based.toml"]


def run_one(cfg: Path, episodes: int, db: str) -> int:
    """One config as ``rltool run --config CFG --episodes EPISODES`` would run it, in this process; its run id."""
    from rltool.runner import RunSpec, execute
    from rltool.store.db import open_store

    meta = tomllib.loads(cfg.read_text())
    params = meta.get("params", {})
    spec = RunSpec(env=meta["env"], algo=meta["algo"], episodes=episodes, seed=meta["seed"], name=meta["name"],
                   tags=list(meta.get("tags", [])), sweep_id=meta.get("sweep"), env_base=params.get("env", {}),
                   algo_base=params.get("algo", {}))  # fmt: skip
    return int(execute(open_store(db), spec).run_id)


def train(episodes: int, jobs: int, db: str) -> float:
    """Every config in ``jobs`` worker processes (torch is imported once per worker); returns the wall time."""
    from concurrent.futures import ProcessPoolExecutor

    os.environ["OMP_NUM_THREADS"] = "1"
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        ids = list(pool.map(run_one, configs(), [episodes] * len(configs()), [db] * len(configs())))
    print(f"runs {ids[0]}-{ids[-1]} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return time.perf_counter() - t0


def summarise(db: str) -> list[dict]:
    """One row per config of the study's newest runs: passes in training and evaluation, final role frequencies."""
    from rltool.store import read
    from rltool.store.db import open_store

    store = open_store(db)
    runs = read.runs(store, sweep="passing-study")
    rows = []
    for cfg in configs():
        meta = tomllib.loads(cfg.read_text())
        mine = runs[(runs["name"] == meta["name"]) & (runs["status"] == "completed")]
        if mine.empty:
            continue
        run = mine.sort_values("id").iloc[-1]
        eps = read.episodes(store, int(run["id"]), mode="train")
        t2 = eps[eps["agent"] == "turtle_2"].sort_values("episode")
        metrics = read.metrics(store, int(run["id"]))
        evals = metrics[metrics["key"] == "eval/deterministic_return"].sort_values("step")["value"].to_numpy()
        last_step = metrics["step"].max() if not metrics.empty else None
        freq = {}
        for agent in ("turtle_2", "turtle_3"):
            at = metrics[(metrics["step"] == last_step) & metrics["key"].str.startswith(f"actions/{agent}/")]
            freq[agent] = {k.rsplit("/", 1)[1]: v for k, v in zip(at["key"], at["value"], strict=True)}
        params = meta.get("params", {}).get("algo", {})
        rows.append({
            "config": cfg.stem, "algo": meta["algo"], "lr": params.get("lr"), "hidden": params.get("hidden_sizes"),
            "games": len(t2), "train_mean": float(t2["return"].mean()),
            "train_last10": float(t2["return"].tail(10).mean()), "success": float(t2["success"].astype(float).mean()),
            "eval": evals, "freq": freq,
            "wall_s": (run["finished_at"] - run["started_at"]).total_seconds(),
        })  # fmt: skip
    return rows


def fmt_freq(freq: dict[str, float]) -> str:
    """Role frequencies as ``p/r/m/i`` percentages."""
    return "/".join(f"{100 * freq.get(r, 0.0):.0f}" for r in ROLES) if freq else "-"


def report(rows: list[dict], episodes: int, wall: float | None, out: Path) -> str:
    """The results page as Markdown."""
    n_updates = episodes // 10
    lines = [
        "# Passing study: results at a small budget",
        "",
        "Reproduces the parameter study of the passing experiment (Table 1 of the source: simple PG and VPG at",
        "learning rates 1e-2, 1e-3, 1e-4 with hidden layers [256, 128, 64] or [128]) on rltool's `passing` env,",
        "against the uniform-role and rule-based (Algorithm 4) baselines. Written by",
        "`python experiments/passing/run_study.py` (see `docs/PASSING.md` for the env and algorithms).",
        "",
        f"**Budget: {episodes} games of 15 s per configuration ({n_updates} updates of 10 games), one seed (0)**, "
        f"against the source's {SOURCE_GAMES} games (30 updates; about 4·10⁵ frames at 100 Hz, 75 min of real-time "
        f"simulation per configuration). Here a configuration takes seconds"
        + (f"; the whole study took {wall:.0f} s of wall time (2 processes at a time, shared CPU)." if wall else "."),
        "One seed per configuration, as in the source: the numbers below are single runs, not estimates with error "
        "bars; differences between learning configurations of a pass or so per game are within run-to-run noise.",
        "",
        "Columns: *train* = mean passes per game over all training games (sampled roles) and over the last 10; "
        "*eval* = mean passes of 5 greedy (argmax) games before training, at the end, and the best of the "
        f"{n_updates + 1} evaluations; *roles t2 / t3* = each robot's role frequencies (%) "
        "pass/receive/move/intercept in the last update's games (for a baseline: over all training games, "
        "from the rule-firing counts); *success* = share of training games with at least one pass.",
        "",
        "| config | algo | lr | hidden | train (all) | train (last 10) | eval start | eval end | eval best | "
        "success | roles t2 | roles t3 | wall s |",
        "|---|---|---:|---|---:|---:|---:|---:|---:|---:|---|---|---:|",
    ]
    for r in rows:
        ev = r["eval"]
        e0, e1, eb = (f"{ev[0]:.1f}", f"{ev[-1]:.1f}", f"{ev.max():.1f}") if len(ev) else ("-", "-", "-")
        hidden = str(r["hidden"]) if r["hidden"] else "-"
        lr = f"{r['lr']:g}" if r["lr"] else "-"
        lines.append(f"| {r['config']} | {r['algo']} | {lr} | {hidden} | {r['train_mean']:.2f} | "
                     f"{r['train_last10']:.2f} | {e0} | {e1} | {eb} | {r['success']:.2f} | "
                     f"{fmt_freq(r['freq']['turtle_2'])} | {fmt_freq(r['freq']['turtle_3'])} | {r['wall_s']:.0f} |")
    learners = [r for r in rows if r["algo"] in ("simple-pg", "vpg")]
    base = {r["algo"]: r for r in rows if r["algo"] not in ("simple-pg", "vpg")}
    if learners and base:
        uni = base.get("random", {}).get("train_mean", float("nan"))
        rule = base.get("rule-based", {}).get("train_mean", float("nan"))
        better = [r["config"] for r in learners if len(r["eval"]) and r["eval"][-1] > uni]
        lines += [
            "",
            f"Baselines: uniform {uni:.2f} passes per game, rule-based {rule:.2f}. "
            f"{len(better)} of {len(learners)} learning configurations end (greedy evaluation) above the uniform "
            f"baseline{': ' + ', '.join(better) if better else ''}; none reaches the rule-based one"
            if not any(len(r["eval"]) and r["eval"][-1] >= rule for r in learners) else
            f"Baselines: uniform {uni:.2f} passes per game, rule-based {rule:.2f}.",
        ]
    text = "\n".join(lines) + "\n"
    out.write_text(text)
    return text


def baseline_freqs(db: str, rows: list[dict]) -> None:
    """A baseline has no action metrics: its role frequencies come from its rule firings (role_* counts)."""
    from rltool.store import read
    from rltool.store.db import open_store

    store = open_store(db)
    runs = read.runs(store, sweep="passing-study")
    for r in rows:
        if r["algo"] in ("simple-pg", "vpg"):
            continue
        meta = tomllib.loads((HERE / f"{r['config']}.toml").read_text())
        run_id = int(runs[runs["name"] == meta["name"]].sort_values("id").iloc[-1]["id"])
        fir = read.rule_firings(store, run_id, mode="train")
        for agent in ("turtle_2", "turtle_3"):
            mine = fir[(fir["agent"] == agent) & fir["rule"].str.startswith("role_")]
            total = mine["n_fired"].sum()
            r["freq"][agent] = {role: float(mine.loc[mine["rule"] == f"role_{role}", "n_fired"].sum() / total)
                                for role in ROLES} if total else {}  # fmt: skip
        r["eval"] = np.array([])


def main() -> None:
    """Train (unless --report-only), then write the results page."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=150, help="games per configuration (the source: 300)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--db", default=str(ROOT / "out" / "passing" / "study.db"))
    ap.add_argument("--out", default=str(ROOT / "docs" / "RESULTS-passing.md"))
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    Path(args.db).parent.mkdir(parents=True, exist_ok=True)
    wall = None if args.report_only else train(args.episodes, args.jobs, args.db)
    rows = summarise(args.db)
    baseline_freqs(args.db, rows)
    print(report(rows, args.episodes, wall, Path(args.out)))


if __name__ == "__main__":
    main()
