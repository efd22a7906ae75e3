"""Core overhead: `rltool run` vs bare SB3 PPO wall time, and the store writer vs raw sqlite3 executemany.

Run: ``.venv/bin/python bench/bench_core.py [--steps 50000] [--rows 1000000] [--repeats 2]``.
Prints ratios measured in this one invocation (the machine is noisy; compare ratios, not seconds).
"""

from __future__ import annotations

import argparse
import sqlite3
import tempfile
import time
from pathlib import Path


def bare_sb3(steps: int, seed: int, threads: int) -> float:
    """Seconds of ``PPO("MlpPolicy", "CartPole-v1", seed=seed).learn(steps)`` with ``threads`` torch threads."""
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    PPO("MlpPolicy", "CartPole-v1", seed=seed, verbose=0).learn(steps)
    return time.perf_counter() - t0


def through_rltool(steps: int, seed: int, db: Path, threads: int) -> float:
    """Seconds of the same job through the runner (recording every episode with TD statistics)."""
    from rltool.runner import RunSpec, execute
    from rltool.store.db import open_store

    store = open_store(str(db))
    t0 = time.perf_counter()
    execute(store, RunSpec(env="CartPole-v1", algo="ppo", steps=steps, seed=seed,
                           overrides={"torch_threads": str(threads)}))  # fmt: skip
    return time.perf_counter() - t0


def episode_rows(n: int, run_id: int = 1) -> list[tuple]:
    """``n`` realistic episode rows in the writer's column order."""
    return [(run_id, "train", "agent", i + 1, i * 200, 200.0, 200, 200, 0.01, 0.5, -1.2, 1.3, 0.4, None, True, False,
             0.05, None) for i in range(n)]  # fmt: skip


def rule_rows(n: int, run_id: int = 1) -> list[tuple]:
    """``n`` rule-firing rows (4 rules per episode)."""
    return [(run_id, "train", "agent_0", i // 4 + 1, str(100 + i % 4), 37, 12.5) for i in range(n)]


def raw_executemany(path: Path, table: str, rows: list[tuple], columns: tuple[str, ...]) -> float:
    """Seconds for sqlite3's own executemany of ``rows`` into an rltool schema (same pragmas)."""
    conn = sqlite3.connect(path)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")
    names = ", ".join(f'"{c}"' for c in columns)
    sql = f"INSERT INTO {table} ({names}) VALUES ({', '.join('?' * len(columns))})"
    t0 = time.perf_counter()
    with conn:
        conn.executemany(sql, rows)
    dt = time.perf_counter() - t0
    conn.close()
    return dt


def via_writer(path: Path, table: str, rows: list[tuple]) -> float:
    """Seconds to push ``rows`` through StoreWriter (as the recorder does, row by row) and close it."""
    from rltool.store.db import open_store
    from rltool.store.writer import StoreWriter

    store = open_store(str(path))
    writer = StoreWriter(store, run_id=1, background=True)
    t0 = time.perf_counter()
    add = writer.add
    for row in rows:
        add(table, row)
    writer.close()
    return time.perf_counter() - t0


def fresh_db(directory: Path, name: str) -> Path:
    """A migrated store with one run row."""
    from rltool.store.db import open_store
    from rltool.store.runs import create_run

    path = directory / name
    store = open_store(str(path))
    create_run(store, name=None, env="e", algo="a", seed=0, config={}, env_params={}, algo_params={}, versions={},
               tags=[])  # fmt: skip
    return path


def main() -> None:
    """Run both benchmarks and print their ratios."""
    from rltool.store.writer import EPISODE_COLUMNS, RULE_COLUMNS

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=50_000)
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--skip-ppo", action="store_true")
    ap.add_argument("--threads", type=int, default=1, help="torch threads for both sides (rltool's default is 1)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="rltool-bench-"))

    print(f"== store writer, {args.rows:,} rows each ==")
    for table, cols, make in (("episodes", EPISODE_COLUMNS, episode_rows), ("rule_firings", RULE_COLUMNS, rule_rows)):
        rows = make(args.rows)
        raw = min(raw_executemany(fresh_db(tmp, f"raw-{table}-{k}.db"), table, rows, cols) for k in range(2))
        ours = min(via_writer(fresh_db(tmp, f"w-{table}-{k}.db"), table, rows) for k in range(2))
        print(f"{table:13s} raw executemany {args.rows / raw:>10,.0f} rows/s | StoreWriter {args.rows / ours:>10,.0f} "
              f"rows/s | writer/raw = {raw / ours:.2f}")  # fmt: skip

    if args.skip_ppo:
        return
    print(f"== PPO CartPole-v1, {args.steps:,} steps, seed 0, {args.threads} torch thread(s), x{args.repeats} ==")
    bare_t, ours_t = [], []
    for k in range(args.repeats):
        bare_t.append(bare_sb3(args.steps, 0, args.threads))
        ours_t.append(through_rltool(args.steps, 0, tmp / f"ppo-{k}.db", args.threads))
        print(f"  repeat {k + 1}: bare SB3 {bare_t[-1]:.1f} s ({args.steps / bare_t[-1]:,.0f} steps/s), "
              f"rltool {ours_t[-1]:.1f} s")  # fmt: skip
    print(
        f"rltool/bare-SB3 wall-time ratio: {sum(ours_t) / sum(bare_t):.3f} "
        f"(min-of-repeats {min(ours_t) / min(bare_t):.3f})"
    )


if __name__ == "__main__":
    main()
