"""Bad input: one line naming what was wrong and what is valid, exit code 2, no traceback."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from rltool.cli.main import app


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["run", "CartPoel-v1", "ppo"], "did you mean 'CartPole-v1'?"),
        (["run", "CartPole-v1", "ppo", "--set", "learning_rat=1e-3"], "valid keys for ppo: batch_size"),
        (["run", "CartPole-v1", "ppo", "--set", "learning_rate=abc"], "learning_rate='abc' for ppo: expected a number"),
        (["run", "CartPole-v1", "ppo", "--set", "nokey"], "--set expects key=value"),
        (["run", "Pendulum-v1", "dqn"], "dqn supports Discrete action spaces; Pendulum-v1 has Box"),
        (["run", "CartPole-v1", "pp0"], "did you mean 'ppo'?"),
        (["run", "CartPole-v1", "ppo", "--eval-mode", "sometimes"], "--eval-mode 'sometimes' is not valid"),
        (["show", "nosuchrun"], "no run 'nosuchrun'"),
        (["runs", "--status", "donee"], "unknown status 'donee'"),
        (["plugins", "show", "ppoo"], "unknown env 'ppoo'"),
        (["rn"], "No such command 'rn'. Did you mean 'run', 'runs'? (see 'rltool --help')"),
        (["plugins", "list"], "No such command 'list'. Valid: show. (see 'rltool plugins --help')"),
        (["run", "CartPole-v1", "ppo", "--bogus"], "No such option: --bogus (see 'rltool run --help')"),
        (["run", "CartPole-v1", "ppo", "--steps", "abc"], "Invalid value for '--steps'"),
        (["export"], "Missing argument 'table'"),
    ],
)
def test_bad_input_exits_2_with_one_line(args: list[str], expected: str) -> None:
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln]
    assert len(lines) == 1 and expected in lines[0], res.output
    assert "Traceback" not in res.output


def test_unwritable_db_path_names_the_path(tmp_path) -> None:
    (tmp_path / "file").write_text("")
    bad = tmp_path / "file" / "x.db"
    res = CliRunner().invoke(app, ["run", "CartPole-v1", "ppo", "--db", str(bad)])
    assert res.exit_code == 2 and str(bad) in res.output and "Traceback" not in res.output
