"""The Pistonball study: shared-policy PPO on 3 seeds, 200 games per evaluation mode, a random reference.

Trains ``experiments/pistonball/baseline.toml`` for each seed (the seeds run side by side, one torch thread
each), plays the random policy's 200 reference games, then prints the comparison table and exports it to
LaTeX and CSV.  Usage (from the repository root):

    python experiments/run_pistonball_study.py [--seeds 0 1 2] [--db out/pistonball/study.db]
    python experiments/run_pistonball_study.py --report-only     # tables from a finished store
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "experiments" / "pistonball" / "baseline.toml"
RLTOOL = [sys.executable, "-m", "rltool.cli.main"]


def rltool(*args: str, db: str, log: Path | None = None) -> subprocess.Popen:
    """Start one ``rltool`` command (output to ``log``)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-c", "from rltool.cli.main import main; main()", *args, "--db", db]
    out = open(log, "w") if log else subprocess.DEVNULL  # noqa: SIM115 - closed with the process
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)


def train(seeds: list[int], db: str, logs: Path) -> None:
    """All seeds side by side, then the random policy's 200 reference games."""
    t0 = time.perf_counter()
    procs = [rltool("run", "--config", str(CONFIG), "--seed", str(s), "--name", f"pistonball-ppo-s{s}", "-q",
                    db=db, log=logs / f"ppo-s{s}.log") for s in seeds]  # fmt: skip
    random_args = ("run", "pistonball", "random", "--episodes", "1", "--eval-episodes", "200", "--eval-mode",
                   "stochastic", "--set", "n_pistons=4", "--seed", "0", "--name", "pistonball-random",
                   "--tag", "pistonball-study", "-q")
    procs.append(rltool(*random_args, db=db, log=logs / "random.log"))
    codes = [p.wait() for p in procs]
    print(f"trained {len(seeds)} seeds + random in {time.perf_counter() - t0:.0f} s; exit codes {codes}")


def report(seeds: list[int], db: str, out: Path) -> None:
    """``rltool compare`` of both evaluation modes (printed and kept), and ``rltool export`` to LaTeX and CSV."""
    names = [f"pistonball-ppo-s{s}" for s in seeds] + ["pistonball-random"]
    env = {**os.environ, "COLUMNS": "200"}
    cmd = [sys.executable, "-c", "from rltool.cli.main import main; main()", "compare", *names, "--mode", "both",
           "--db", db]  # fmt: skip
    text = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, check=True).stdout
    (out / "compare.txt").write_text(text)
    print(text)
    for label, table in (("seeds", "compare-seeds"), ("groups", "compare")):
        for fmt, ext in (("latex", "tex"), ("csv", "csv")):
            path = out / f"table-{label}.{ext}"
            export = [sys.executable, "-c", "from rltool.cli.main import main; main()", "export", table, *names,
                      "--mode", "both", "--format", fmt, "-o", str(path), "--db", db]  # fmt: skip
            subprocess.run(export, cwd=ROOT, env=env, check=True)
            print(f"wrote {path}")


def main() -> None:
    """Parse arguments and run the study."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--db", default="out/pistonball/study.db")
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    out = ROOT / Path(args.db).parent
    out.mkdir(parents=True, exist_ok=True)
    if not args.report_only:
        train(args.seeds, args.db, out)
    report(args.seeds, args.db, out)


if __name__ == "__main__":
    main()
