"""FACL speed on territory (3,125 rules, 5 inputs): agent-steps/s with logging on (a real run into a store)
against the same loop with logging off, the reference engine, and the fuzzy protocol's wall times.

    python bench/bench_facl.py [--episodes 2000] [--repeats 5] [--append docs/BENCHMARKS.md]

Logging off and on are timed in alternation, ``--repeats`` times each, and compared by their fastest
repeat (the machine's noise only ever adds time), by the median of the pairwise ratios, and by their
least CPU time (all threads, so the store's writer thread counts; other processes' load does not).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from rltool import runner
from rltool.api import Budget
from rltool.plugins.algos.facl.plugin import FACL, FACLParams
from rltool.plugins.algos.facl.trainer import Fixed, Loop
from rltool.plugins.envs.territory import TerritoryParams
from rltool.store.db import open_store

ROOT = Path(__file__).resolve().parents[1]


class SilentContext:
    """A run context that counts episodes and keeps nothing: the logging-off side of the comparison."""

    def __init__(self, episodes: int, seed: int = 1) -> None:
        self.seed = seed
        self.budget = Budget(episodes=episodes)
        self.env_params = TerritoryParams()
        self.mode = "train"
        self.stop_requested = False
        self.episodes = 0
        self.steps = 0
        self.artifacts_dir = tempfile.mkdtemp()

    def record_episode(self, *, length: int, count_steps: bool = True, **_: Any) -> None:
        """Count only."""
        if count_steps:
            self.episodes += 1
            self.steps += length

    def event(self, *_: Any, **__: Any) -> None:
        """Nothing to keep."""

    def artifact_path(self, name: str) -> str:
        """A scratch file."""
        return str(Path(self.artifacts_dir) / name)

    def save_artifact(self, *_: Any, **__: Any) -> None:
        """Nothing to register."""

    def should_stop(self) -> bool:
        """Budget reached."""
        return self.episodes >= (self.budget.episodes or 0)

    @property
    def episodes_done(self) -> int:
        """Episodes played."""
        return self.episodes

    @property
    def steps_done(self) -> int:
        """Env steps played."""
        return self.steps


def logging_off(episodes: int) -> tuple[float, int, float]:
    """Wall time, env steps and CPU time of the compiled loop without TD/rule accounting or any store (plugin
    setup included)."""
    ctx = SilentContext(episodes)
    plugin = FACL()
    params = FACLParams(log_rules=False, snapshots=False)
    t0, c0 = time.perf_counter(), time.process_time()
    setup = plugin.setup(ctx, params)  # type: ignore[arg-type]
    setup.summarize = False
    policy = plugin.initial_policy(ctx, params, setup)  # type: ignore[arg-type]
    Loop(ctx, setup, policy, Fixed(True)).run()
    return time.perf_counter() - t0, ctx.steps, time.process_time() - c0


def logging_on(episodes: int, engine: str = "compiled") -> tuple[float, int, float]:
    """Wall time, env steps and CPU time (all threads: the store's writer thread included) of a real run (TD,
    rules, episodes into an SQLite store).

    Timed from the moment the run row exists (plugin setup, training, final flush and status included),
    so that both sides time the same work: rltool's one-off plugin lookup and pairing check are left out.
    """
    with tempfile.TemporaryDirectory() as tmp:
        store = open_store(str(Path(tmp) / "bench.db"))
        spec = runner.RunSpec(
            env="territory", algo="facl", episodes=episodes, seed=1, overrides={"engine": engine}
        )
        start: list[tuple[float, float]] = []
        result = runner.execute(
            store, spec, on_start=lambda *_: start.append((time.perf_counter(), time.process_time()))
        )
        wall, cpu = time.perf_counter() - start[0][0], time.process_time() - start[0][1]
        store.dispose()
    return wall, result.steps, cpu


def main() -> None:
    """Measure, print, optionally append to docs/BENCHMARKS.md."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--append", default=None, help="append the results as a section to this markdown file")
    args = p.parse_args()
    logging_off(2)  # compile (or load the cached kernel) before timing
    logging_on(2)
    offs, ons = [], []
    for _ in range(args.repeats):
        offs.append(logging_off(args.episodes))
        ons.append(logging_on(args.episodes))
    (off_wall, off_steps, _), (on_wall, on_steps, _) = min(offs), min(ons)
    pair_ratios = sorted(on[0] / off[0] for on, off in zip(ons, offs, strict=True))
    cpu_ratio = min(on[2] for on in ons) / min(off[2] for off in offs)
    ref_wall, ref_steps, _ = logging_on(3, engine="python")
    off_rate, on_rate, ref_rate = 2 * off_steps / off_wall, 2 * on_steps / on_wall, 2 * ref_steps / ref_wall
    lines = [
        "## FACL on territory (fuzzy actor-critic, 3,125 rules, 5 inputs, 2 agents)",
        "",
        f"Measured with `python bench/bench_facl.py --episodes {args.episodes} --repeats {args.repeats}` "
        "(compiled numba kernel: env, FIS, actor-critic updates, TD and sparse rule accounting per episode; "
        "learning on). Fastest of the repeats of each side:",
        "",
        "| loop | agent-steps | wall s | agent-steps/s |",
        "|---|---|---|---|",
        f"| compiled, logging off (no accounting, no store) | {2 * off_steps} | {off_wall:.2f} | "
        f"{off_rate:,.0f} |",
        f"| compiled, logging on (`rltool` run into SQLite: episodes, TD, rule firings) | {2 * on_steps} | "
        f"{on_wall:.2f} | {on_rate:,.0f} |",
        f"| python reference engine, logging on | {2 * ref_steps} | {ref_wall:.2f} | {ref_rate:,.0f} |",
        "",
        f"Logging overhead: {off_rate / on_rate:.2f}× fastest against fastest, median of the {args.repeats} "
        f"alternating pairs {pair_ratios[len(pair_ratios) // 2]:.2f}× (pairs: "
        + ", ".join(f"{r:.2f}" for r in pair_ratios)
        + f"); CPU time (every thread, least against least) {cpu_ratio:.2f}×; target ≤ 1.2×, and ≥ 300,000 "
        "agent-steps/s with logging.",
        "",
    ]
    walls_file = ROOT / "out" / "fuzzy" / "protocol.walls.json"
    if walls_file.exists():
        walls = json.loads(walls_file.read_text())
        stages = list(dict.fromkeys(s for w in walls.values() for s in w))  # games may have extra stages
        lines += ["Whole fuzzy protocol (`python experiments/run_fuzzy_protocol.py`), wall time per game:",
                  "",
                  "| game | " + " | ".join(stages) + " | total |",
                  "|---|" + "---|" * (len(stages) + 1)]  # fmt: skip
        for game, w in walls.items():
            cells = " | ".join(f"{w[s]:.0f} s" if s in w else "–" for s in stages)
            lines.append(f"| {game} | {cells} | {sum(w.values()):.0f} s |")
        total = sum(sum(w.values()) for w in walls.values())
        lines += ["", f"All games: {total:.0f} s ({total / 60:.1f} min; target < 15 min).", ""]
    text = "\n".join(lines)
    print(text)
    if args.append:
        path = Path(args.append)
        before = path.read_text() if path.exists() else "# Benchmarks\n"
        path.write_text(before.rstrip("\n") + "\n\n" + text)


if __name__ == "__main__":
    main()
