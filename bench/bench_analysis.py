"""Time ``rltool analyze`` on one run of 100,000 episodes and ``rltool compare`` over 50 runs x 10,000.

Writes the runs through the store writer into a temporary SQLite file, then runs each command
as a subprocess (import time included) and prints the wall time against its 5 s target.

    .venv/bin/python bench/bench_analysis.py [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rltool.store import runs as store_runs
from rltool.store.db import open_store
from rltool.store.writer import StoreWriter, dumps

TARGET_S = 5.0


def write_run(store, *, algo: str, seed: int, n: int, change_every: int | None, rng) -> int:  # noqa: ANN001
    """One synthetic run: returns rising to a plateau, TD spread jumping at each change, a learning switch."""
    rid = store_runs.create_run(
        store,
        name=f"bench-{algo}-{seed}",
        env="bench-v0",
        algo=algo,
        seed=seed,
        config={},
        env_params={},
        algo_params={},
        versions={},
        tags=["bench"],
    )
    ep = np.arange(1, n + 1)
    level = np.ones(n)
    events = []
    if change_every:
        for k, c in enumerate(range(change_every + 1, n + 1, change_every)):
            level[ep >= c] = 1.0 + 2.0 * ((k + 1) % 2)
            events.append((rid, "train", int(c), None, "change", dumps({"m": float(k)})))
    td_std = level + rng.normal(0, 0.5, n)
    ret = 100 * (1 - np.exp(-ep / (n / 5))) + rng.normal(0, 5, n)
    learning = rng.random(n) < 0.02
    success = rng.random(n) < 0.9
    rows = [
        (
            rid,
            "train",
            "agent",
            int(i),
            int(i) * 50,
            float(r),
            50,
            50,
            0.0,
            float(s),
            -1.0,
            1.0,
            0.4,
            bool(lg),
            bool(sc),
            True,
            0.01,
            None,
        )
        for i, r, s, lg, sc in zip(ep, ret, td_std, learning, success, strict=True)
    ]
    w = StoreWriter(store, run_id=rid, background=False)
    w.add_many("episodes", rows)
    w.add_many("events", events)
    w.close()
    store_runs.finish_run(store, rid, status="completed", n_episodes=n, n_steps=n * 50)
    return rid


def timed(args: list[str], db: str) -> float:
    """Wall seconds of one ``rltool`` subprocess; raises if it fails."""
    exe = Path(sys.executable).with_name("rltool")
    start = time.perf_counter()
    proc = subprocess.run(
        [str(exe), *args, "--db", db], capture_output=True, text=True, env=os.environ.copy()
    )
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"rltool {' '.join(args)} failed:\n{proc.stdout}\n{proc.stderr}")
    return wall


def main() -> None:
    """Build both databases, time each command three times, print the best and the median."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", help="Folder for the databases (kept); default a temporary one.")
    parser.add_argument("--repeat", type=int, default=3)
    opts = parser.parse_args()
    folder = Path(opts.keep or tempfile.mkdtemp(prefix="rltool-bench-"))
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)

    one = str(folder / "analyze.db")
    many = str(folder / "compare.db")
    for path in (one, many):
        Path(path).unlink(missing_ok=True)
    t = time.perf_counter()
    store = open_store(one)
    rid = write_run(store, algo="facl", seed=0, n=100_000, change_every=10_000, rng=rng)
    print(f"wrote 1 run x 100,000 episodes in {time.perf_counter() - t:.1f} s")
    t = time.perf_counter()
    store = open_store(many)
    for k in range(50):
        write_run(store, algo=("ppo", "a2c")[k % 2], seed=k // 2, n=10_000, change_every=None, rng=rng)
    print(f"wrote 50 runs x 10,000 episodes in {time.perf_counter() - t:.1f} s")

    cases = [
        ("analyze 1 run x 100,000 episodes (pelt on td_std)", ["analyze", str(rid)], one),
        ("compare 50 runs x 10,000 episodes (train, window 100)", ["compare", "--env", "bench-v0"], many),
        (
            "compare 50 runs x 10,000 episodes, --tag filter and --power 5",
            ["compare", "--tag", "bench", "--power", "5"],
            many,
        ),
    ]
    for label, args, db in cases:
        times = sorted(timed(args, db) for _ in range(opts.repeat))
        verdict = "ok" if times[0] < TARGET_S else "SLOW"
        print(
            f"{label}: best {times[0]:.2f} s, median {times[len(times) // 2]:.2f} s "
            f"(target < {TARGET_S:.0f} s) {verdict}"
        )
    t = time.perf_counter()
    subprocess.run([str(Path(sys.executable).with_name("rltool")), "--help"], capture_output=True, check=True)
    print(f"for scale, 'rltool --help' (start-up only): {time.perf_counter() - t:.2f} s")
    in_process(one, rid, many)


def in_process(one: str, rid: int, many: str) -> None:
    """Where the time goes: the read API versus the analysis on the frames it returns."""
    from rltool.analysis.comparison import compare
    from rltool.analysis.report import build_report
    from rltool.store import read

    store = open_store(one)
    t = time.perf_counter()
    frames = (
        read.run(store, rid),
        read.episodes(store, rid),
        read.events(store, rid),
        read.rule_firings(store, rid),
    )
    t_read = time.perf_counter() - t
    build_report(*frames)  # first call imports the detector
    t = time.perf_counter()
    build_report(*frames)
    print(f"analyze in-process: read {t_read:.2f} s, analysis {time.perf_counter() - t:.2f} s")
    store = open_store(many)
    t = time.perf_counter()
    runs = read.runs(store, env="bench-v0")
    episodes = read.episodes(store, runs["id"].astype(int).tolist())
    t_read = time.perf_counter() - t
    t = time.perf_counter()
    compare(runs, episodes)
    print(f"compare in-process: read {t_read:.2f} s, analysis {time.perf_counter() - t:.2f} s")


if __name__ == "__main__":
    main()
