"""A minimum segment that leaves a series no split is said plainly (with the value that would split it), not as
advice to be stricter; a CSV keeps rltool's '-' placeholder and negative numbers as they are; export's --by help
names every key that groups."""

from __future__ import annotations

import io
import json

import numpy as np
import pandas as pd
import pytest

from rltool.analysis import tables
from rltool.analysis.changepoints import Pelt, largest_min_size

NO_SPLIT = ("nothing can be detected: pelt cannot split 40 episodes with min_size=50 (a change needs a segment of at "
            "least min_size episodes on each side); --detector-opt min_size=20 or less lets it split them")  # fmt: skip


@pytest.fixture
def hall(cli) -> None:
    """40 hallway episodes of facl with changes at 12, 25 and 38."""
    res = cli("run", "hallway", "facl", "--episodes", "40", "--seed", "7", "--name", "hall", "-q", "--set",
              'schedule={"12": {"b": 0.01}, "25": {"b": 0.3}, "38": {"m": 2.0}}')  # fmt: skip
    assert res.exit_code == 0, res.output


def test_largest_min_size_is_the_last_one_that_splits() -> None:
    assert largest_min_size(40, 2000) == 20 and largest_min_size(40, 2000, segments=3) == 13
    assert largest_min_size(5000, 2000) == 2499  # bins of 3: 1667 bins, 833 a side
    assert largest_min_size(40, 3) == 0  # 3 bins: no segment of 2 bins on each side
    x = np.r_[np.zeros(20), np.ones(20)] + np.random.default_rng(0).normal(0, 0.1, 40)
    assert Pelt(min_size=20).fit(x).predict() == [20]
    det = Pelt(min_size=21).fit(x)
    assert det.predict() == [] and det.largest_min_size_ == 20
    assert det.penalty_ == pytest.approx(3 * np.log(40))  # the penalty in effect, not a blank


def test_analyze_says_plainly_when_min_size_leaves_no_split(cli, hall) -> None:
    res = cli("analyze", "hall", "--detector-opt", "min_size=50")
    assert res.exit_code == 0, res.output
    text = " ".join(res.output.split())
    assert "(offline; penalty 11.07; min_size=50; 40 episodes with data)" in text
    assert text.count(f"note: {NO_SPLIT}") == 2  # one per agent
    assert "are few for pelt" not in text and "stricter" not in text
    ch = json.loads(cli("analyze", "hall", "--detector-opt", "min_size=50", "--json").stdout)["sections"][0]["changes"]
    assert ch["penalty"] == pytest.approx(11.0666, abs=1e-4) and ch["detected"] == []
    # one episode short of no split: the advice to be stricter says how far it can go
    text = " ".join(cli("analyze", "hall", "--detector-opt", "min_size=20").output.split())
    assert ("--penalty higher or --detector-opt min_size=N larger to be stricter (at most 20: a larger one leaves no "
            "split)") in text and "nothing can be detected" not in text  # fmt: skip
    res = cli("export", "changes", "hall", "--detector-opt", "min_size=50")
    assert res.exit_code == 0 and f"note: {NO_SPLIT}\n" in res.stderr  # said once for the two agents
    res = cli("export", "changes", "hall", "--detector-opt", "min_size=21")  # the change at 12 is still scored
    assert "nothing can be detected: pelt cannot split 40 episodes with min_size=21" in res.stderr
    assert [r.split(",")[5] for r in res.stdout.splitlines()[1:]] == ["11.06663836234181"] * 2  # not blank


def test_n_changes_that_min_size_leaves_no_room_for_says_which_min_size_would(cli, hall) -> None:
    res = cli("analyze", "hall", "--detector-opt", "min_size=50", "--n-changes", "1")
    assert res.exit_code == 2
    assert res.output == ("error: --n-changes 1 must be <= 0 (a series of 40 holds at most 1 segment of at least 50; "
                          "with min_size <= 20 it holds 2)\n")  # fmt: skip


def test_csv_keeps_a_lone_dash_and_negative_numbers() -> None:
    df = pd.DataFrame({"g": ["-", "--", "-x", "- ", "-1.5", "-2e3", "=1+1"], "v": [-1, -2, -3, -4, -5, -6, -7]})
    back = pd.read_csv(io.StringIO(tables.to_csv(df)), dtype=str)
    assert back["g"].tolist() == ["-", "'--", "'-x", "'- ", "-1.5", "-2e3", "'=1+1"]
    assert back["v"].tolist() == ["-1", "-2", "-3", "-4", "-5", "-6", "-7"]


def test_export_compare_by_name_writes_an_unnamed_group_as_dash(cli) -> None:
    for seed in ("1", "2"):
        assert cli("run", "CartPole-v1", "random", "--episodes", "5", "--seed", seed, "-q").exit_code == 0
    rows = cli("export", "compare", "1", "2", "--by", "name", "-f", "csv").stdout.splitlines()
    assert rows[1].startswith("train,-,2,")
    rows = cli("export", "compare-seeds", "1", "2", "--by", "name", "-f", "csv").stdout.splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["-", "-"]


def test_export_help_names_every_by_key(cli) -> None:
    text = " ".join(cli("export", "--help").output.replace("│", " ").split())
    assert ("compare, compare-seeds, compare-pairs: group by algo, env, name, seed, sweep_id, status, grid (a --grid "
            "sweep's values) or config.KEY / algo_params.KEY / env_params.KEY; several: algo,env.") in text  # fmt: skip
