"""The hallway pre-training sweep script runs on a tiny budget and reports what docs/FUZZY.md quotes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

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


def test_reference_policy_puts_the_hand_force_on_every_rule_centre() -> None:
    """The hand policy's consequent at a rule centre is the force there, clipped; the FIS then returns it."""
    sys.path.insert(0, str(ROOT / "experiments"))
    import hallway_reference_policy as ref

    fis = ref.hallway_fis()
    policy = ref.hand_policy(fis, lambda d, v, gap, vp: 3.0 + 3.0 * min(gap, 0.0) + 2.0 * (vp - v))
    behind = fis.rule_number([6, 3, 2, 4]) - 1  # to_end 14, v 2.5, gap −4, partner v 4: 3 − 12 + 3 → clip −3
    level = fis.rule_number([6, 4, 3, 3]) - 1  # to_end 14, v 4, gap 0, partner v 2.5: 3 + 0 − 3 = 0
    assert policy.actor[:, behind].tolist() == [-3.0, -3.0] and policy.actor[:, level].tolist() == [0.0, 0.0]
    assert fis.output(policy.actor[0], [14.0, 4.0, 0.0, 2.5]) == 0.0 and not policy.critic.any()
    # full force from rest, explicit Euler (m 1, b 0.1): x after each 0.1 s = 0, 0.03, 0.0897, 0.1788, 0.2970, 0.4440
    assert ref.time_to_go(0.44, 0.0) == pytest.approx(0.6) and ref.time_to_go(0.45, 0.0) == pytest.approx(0.7)
    assert ref.time_to_go(0.0, 5.0) == 0.0
