"""Core overhead: `rltool run` vs bare SB3 PPO wall time, and the store writer vs raw sqlite3 executemany.

Run: ``.venv/bin/python bench/bench_core.py [--steps 50000] [--rows 1000000] [--repeats 2]``.
Prints ratios measured in this one invocation (the machine is noisy; compare ratios, not seconds).
"""

from __future__ import annotations

import argparse
import json
import sqlite3
import tempfile
import time
from pathlib import Path

import numpy as np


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


RULES_PER_EPISODE = 50


def rule_blocks(n: int, run_id: int = 1) -> list[tuple]:
    """``n`` episodes' rule totals as a plugin reports them: (head, rule ids, counts, strength sums)."""
    ids = np.arange(100, 100 + RULES_PER_EPISODE)
    return [((run_id, "train", "agent_0", i + 1), ids + i % 7, np.full(RULES_PER_EPISODE, 37),
             np.full(RULES_PER_EPISODE, 12.5)) for i in range(n)]  # fmt: skip


def rule_rows(blocks: list[tuple]) -> list[tuple]:
    """The ``episode_rules`` rows of ``blocks``, encoded as the writer stores them (ids JSON, arrays binary)."""
    from rltool.store.models import N_FIRED_DTYPE, STRENGTH_DTYPE

    return [(*head, json.dumps(ids.tolist()), n.astype(N_FIRED_DTYPE).tobytes(), s.astype(STRENGTH_DTYPE).tobytes())
            for head, ids, n, s in blocks]  # fmt: skip


def raw_executemany(path: Path, table: str, rows: list[tuple], columns: tuple[str, ...], encode: bool = False) -> float:
    """Seconds for sqlite3's own executemany of ``rows`` into an rltool schema (same pragmas).

    ``encode``: ``rows`` are rule blocks, JSON-encoded inside the timed part.
    """
    conn = sqlite3.connect(path)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")
    names = ", ".join(f'"{c}"' for c in columns)
    sql = f"INSERT INTO {table} ({names}) VALUES ({', '.join('?' * len(columns))})"
    t0 = time.perf_counter()
    with conn:
        conn.executemany(sql, rule_rows(rows) if encode else rows)
    dt = time.perf_counter() - t0
    conn.close()
    return dt


def via_writer(path: Path, table: str, rows: list[tuple]) -> float:
    """Seconds to push ``rows`` through StoreWriter (as the recorder does, one call per row) and close it.

    For ``episode_rules`` the rows are rule blocks, queued with ``add_rules`` and encoded by the writer.
    """
    from rltool.store.db import open_store
    from rltool.store.writer import StoreWriter

    store = open_store(str(path))
    writer = StoreWriter(store, run_id=1, background=True)
    t0 = time.perf_counter()
    if table == "episode_rules":
        add_rules = writer.add_rules
        for head, ids, counts, sums in rows:
            add_rules(head, ids, counts, sums)
    else:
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

    print(f"== store writer, {args.rows:,} episode rows; {args.rows // 10:,} episodes of {RULES_PER_EPISODE} rules ==")
    for table, cols in (("episodes", EPISODE_COLUMNS), ("episode_rules", RULE_COLUMNS)):
        if table == "episodes":
            n, ours_rows = args.rows, episode_rows(args.rows)
            raw_t = min(raw_executemany(fresh_db(tmp, f"raw-{table}-{k}.db"), table, ours_rows, cols) for k in range(2))
        else:  # the raw side encodes the JSON too, as the writer must
            n, ours_rows = args.rows // 10, rule_blocks(args.rows // 10)
            raw_t = min(raw_executemany(fresh_db(tmp, f"raw-{table}-{k}.db"), table, ours_rows, cols, encode=True)
                        for k in range(2))  # fmt: skip
        ours = min(via_writer(fresh_db(tmp, f"w-{table}-{k}.db"), table, ours_rows) for k in range(2))
        print(f"{table:13s} raw executemany {n / raw_t:>10,.0f} rows/s | StoreWriter {n / ours:>10,.0f} "
              f"rows/s | writer/raw = {raw_t / ours:.2f}")  # fmt: skip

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
