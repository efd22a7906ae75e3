"""``rltool plugins show``: every parameter's doc printed as written."""

from __future__ import annotations

from typer.testing import CliRunner

from rltool.cli.main import app


def test_docs_with_brackets_are_printed_as_text_not_markup() -> None:
    def shown(name: str) -> str:
        return CliRunner().invoke(app, ["plugins", "show", name], env={"COLUMNS": "400"}).output

    assert "[lo, hi] of the TD-mean input" in shown("facl-adaptive")
    assert "ranges: {m: [lo, hi], b: [lo, hi]}" in shown("hallway")
