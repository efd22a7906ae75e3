"""Wall time of a seed sweep, ``rltool run ... --seeds`` with ``--jobs 1`` against ``--jobs N``.

Both sweeps run the same seeds of PPO on CartPole-v1 into fresh temporary databases, as subprocesses
(CLI start-up included), one after the other in the same invocation; the ratio is what running the
seeds side by side buys on this machine.

    .venv/bin/python bench/bench_sweep.py [--seeds 4] [--steps 10000] [--jobs 2]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def sweep(db: Path, seeds: int, steps: int, jobs: int) -> float:
    """Run one sweep; return its wall time in seconds."""
    args = [sys.executable, "-m", "rltool", "run", "CartPole-v1", "ppo", "--steps", str(steps),
            "--seeds", f"0-{seeds - 1}", "--jobs", str(jobs), "--db", str(db), "-q"]  # fmt: skip
    env = {**os.environ, "RLTOOL_ARTIFACTS": str(db.parent / f"art-{jobs}")}
    t0 = time.perf_counter()
    subprocess.run(args, check=True, env=env)
    return time.perf_counter() - t0


def main() -> None:
    """Print both wall times and their ratio."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        one = sweep(Path(tmp) / "one.db", a.seeds, a.steps, 1)
        many = sweep(Path(tmp) / "many.db", a.seeds, a.steps, a.jobs)
    print(f"{a.seeds} seeds x {a.steps} steps of PPO on CartPole-v1 (cores: {os.cpu_count()})")
    print(f"--jobs 1: {one:.1f} s")
    print(f"--jobs {a.jobs}: {many:.1f} s")
    print(f"speed-up (jobs 1 / jobs {a.jobs}): {one / many:.2f}x")


if __name__ == "__main__":
    main()
