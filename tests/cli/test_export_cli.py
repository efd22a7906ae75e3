"""``rltool export`` options: format aliases, the compare notes on stderr, --window checked."""

from __future__ import annotations

import io

import pandas as pd


def test_export_compare_prints_its_notes_beside_the_table(cli) -> None:
    assert cli("run", "CartPole-v1", "random", "--episodes", "3", "--seed", "0", "-q").exit_code == 0
    assert cli("run", "Pendulum-v1", "random", "--episodes", "2", "--seed", "0", "-q").exit_code == 0
    res = cli("export", "compare", "-f", "CSV")
    assert res.exit_code == 0
    note = "note: group random spans 2 envs (CartPole-v1, Pendulum-v1)"
    assert note in res.stderr and note not in res.stdout
    table = pd.read_csv(io.StringIO(res.stdout))
    assert table[["group", "n_seeds"]].values.tolist() == [["random", 2]]


def test_format_names_are_case_blind_and_markdown_is_md(cli) -> None:
    assert cli("run", "CartPole-v1", "random", "--episodes", "2", "--seed", "0", "-q").exit_code == 0
    assert cli("export", "runs", "-f", "Markdown").stdout.startswith("| id |")
    res = cli("export", "compare", "--window", "0")
    assert res.exit_code == 2 and res.output.strip() == "error: --window 0 must be >= 1"


def test_an_empty_table_says_why_on_stderr(cli) -> None:
    assert cli("run", "CartPole-v1", "random", "--episodes", "2", "--seed", "0", "-q").exit_code == 0
    res = cli("export", "rules", "latest")
    assert res.exit_code == 0 and res.stdout.strip() == "run_id,mode,agent,rule,n_fired,strength_sum,episodes"
    assert res.stderr.strip() == (
        "note: no rule firings stored for these runs; only fuzzy or rule-reporting runs have them"
    )


def test_exported_parent_ids_are_integers(cli) -> None:
    assert cli("run", "CartPole-v1", "random", "--episodes", "2", "--seed", "0", "-q").exit_code == 0
    assert cli("run", "--from", "latest", "-q").exit_code == 0
    table = pd.read_csv(io.StringIO(cli("export", "runs").stdout))
    assert ",1.0," not in cli("export", "runs").stdout
    assert table["parent_id"].dropna().tolist() == [1]
