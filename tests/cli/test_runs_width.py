"""``rltool runs`` in an 80-column terminal: the shared env/algo, sweeps and parents leave the columns, whole."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

SWEEP = "CartPole-v1-random-20261219-015630"  # as long as the id a --seeds sweep gets by default


def _listing(*args: str, columns: int) -> list[str]:
    from rltool.cli.main import app

    res = CliRunner().invoke(app, ["runs", *args], env={"COLUMNS": str(columns)})
    assert res.exit_code == 0, res.output
    return [line.rstrip() for line in res.output.splitlines()]


@pytest.fixture
def family(cli) -> list[dict]:
    """1 named and tagged, 2-3 one sweep, 4 continued from 1, 5 another env and algo."""
    cartpole = ("run", "CartPole-v1", "random", "--episodes", "1", "-q")
    assert cli(*cartpole, "--seed", "1", "--name", "baseline", "--tag", "a").exit_code == 0
    for seed in ("2", "3"):
        assert cli(*cartpole, "--seed", seed, "--sweep", SWEEP).exit_code == 0
    assert cli("run", "--from", "1", "--episodes", "1", "-q").exit_code == 0
    assert cli("run", "hallway", "facl", "--episodes", "1", "--seed", "0", "-q").exit_code == 0
    return json.loads(cli("runs", "--json").output)


def test_a_listing_with_a_parent_and_a_sweep_fits_80_columns_and_says_them_whole_under_it(family) -> None:
    lines = _listing(columns=80)
    assert max(len(line) for line in lines) <= 80, "\n".join(lines)
    assert lines[1] == "id  name [tags]   env          algo    seed  status     eps  steps  created UTC"
    assert [line.split()[:3] for line in lines[3:8]] == [["5", "-", "hallway"], ["4", "-", "[a]"],
                                                         ["3", "-", "CartPole-v1"], ["2", "-", "CartPole-v1"],
                                                         ["1", "baseline", "[a]"]]  # fmt: skip
    assert lines[8:] == ["run 4: parent run 1", f"runs 2, 3: sweep {SWEEP}"]
    wide = _listing(columns=200)  # a wide terminal keeps every column, and nothing under the table
    assert wide[1].split() == ["id", "name", "[tags]", "env", "algo", "seed", "status", "eps", "steps", "created",
                               "(UTC)", "parent", "sweep"]  # fmt: skip
    assert [line.split()[-2:] for line in wide[3:8]] == [["-", "-"], ["1", "-"], ["-", SWEEP], ["-", SWEEP],
                                                         ["-", "-"]]  # fmt: skip
    assert len(wide) == 8
    assert [(r["parent_id"], r["sweep_id"]) for r in family] == [(None, None), (1, None), (None, SWEEP),
                                                                 (None, SWEEP), (None, None)]  # fmt: skip


def test_runs_that_share_env_and_algo_say_them_in_the_title_when_narrow(family) -> None:
    lines = _listing("--env", "CartPole-v1", columns=80)
    assert max(len(line) for line in lines) <= 80, "\n".join(lines)
    assert lines[0].strip() == "4 runs of CartPole-v1 × random"
    assert lines[1] == "id  name [tags]   seed  status     eps  steps  created UTC  parent"
    assert [line.split()[0] for line in lines[3:7]] == ["4", "3", "2", "1"] and lines[3].endswith(" 1")
    assert lines[7:] == [f"runs 2, 3: sweep {SWEEP}"]  # the parent fits in its column
    lineage = _listing("--lineage", "1", columns=80)
    assert max(len(line) for line in lineage) <= 80, "\n".join(lineage)
    assert lineage[0].strip() == "lineage of run 1: its ancestors and descendants, all CartPole-v1 × random"
    assert lineage[1] == "id  name [tags]   seed  status     eps  steps  created UTC  parent  stage"
    assert lineage[3].startswith(" 1  baseline [a]") and lineage[3].endswith("-  0 root")
    assert lineage[4].startswith(" 4  - [a]") and lineage[4].endswith("1  1 fresh") and len(lineage) == 5


def test_id_lists_under_the_table_are_ascending_with_ranges() -> None:
    from rltool.cli.runs import _id_list

    assert _id_list([3]) == "run 3"
    assert _id_list([3, 2]) == "runs 2, 3"
    assert _id_list([9, 2, 3, 4, 12, 5, 14, 13, 3]) == "runs 2-5, 9, 12-14"
