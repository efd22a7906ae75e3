"""The hallway pre-training sweep script runs on a tiny budget and reports what docs/FUZZY.md quotes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]


def test_pretrain_sweep_prints_its_evaluations_and_saves_the_best_policy(tmp_path: Path) -> None:
    best = tmp_path / "best.npz"
    out = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "hallway_pretrain_sweep.py"), "--episodes", "40", "--every",
         "20", "--eval", "5", "--gap-mfs", "9", "--beta-end", "0.1", "--save", str(best)],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    report = json.loads(out.stdout)
    assert [ep for ep, _ in report["greedy_success"]] == [20, 40]
    assert all(0.0 <= s <= 1.0 for _, s in report["greedy_success"])
    assert report["best"][0] == max(s for _, s in report["greedy_success"])
    with np.load(best) as z:  # 7 · 7 · 9 · 7 rules with 9 partner-position MFs, both agents
        assert z["actor"].shape == (2, 3087) and np.abs(z["actor"]).max() <= 3.0
