"""Run and store follow-ups: in-memory URLs for reading, older read-only stores, run names, config-file values,
step-budget overruns, one vocabulary across the --json outputs."""

from __future__ import annotations

import pytest


@pytest.mark.parametrize("args", [["eval", "1"], ["show", "1"], ["runs"], ["run", "--from", "1"]])
def test_a_read_of_an_in_memory_database_is_refused_not_told_there_is_no_run(cli, args) -> None:
    res = cli(*args, "--db", "sqlite://")
    assert res.exit_code == 2
    assert res.output == ("error: 'sqlite://' is an in-memory database: it holds no runs (nothing in one outlives the "
                          "command that made it); give an SQLite file or a server URL with --db\n")
