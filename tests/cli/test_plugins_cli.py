"""``rltool plugins show``: every parameter's doc printed as written."""

from __future__ import annotations

from typer.testing import CliRunner

from rltool.cli.main import app


def test_docs_with_brackets_are_printed_as_text_not_markup() -> None:
    def shown(name: str) -> str:
        return CliRunner().invoke(app, ["plugins", "show", name], env={"COLUMNS": "400"}).output

    assert "[lo, hi] of the TD-mean input" in shown("facl-adaptive")
    assert "ranges: {m: [lo, hi], b: [lo, hi]}" in shown("hallway")


def test_ranges_are_shown_as_the_errors_state_them() -> None:
    out = CliRunner().invoke(app, ["plugins", "show", "ppo"], env={"COLUMNS": "400"}).output
    (line,) = [ln for ln in out.splitlines() if "│ eval_freq " in ln]
    assert "keeping the best (≥ 0)" in line
    res = CliRunner().invoke(app, ["run", "CartPole-v1", "ppo", "--set", "eval_freq=-1"])
    assert res.exit_code == 2 and "eval_freq=-1 is out of range; it must be ≥ 0" in res.output
