"""``rltool export rules`` as CSV: ``rule`` is written as an integer, empty for a scripted rule."""

from __future__ import annotations

import csv
import io


def test_rule_numbers_are_integers_in_csv_beside_scripted_rules(cli, tmp_path) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "3", "--seed", "1", "-q").exit_code == 0
    for out in (None, tmp_path / "r.csv"):
        res = cli("export", "rules", "1", *(["-o", str(out)] if out else []))
        assert res.exit_code == 0, res.output
        rows = list(csv.DictReader(io.StringIO(out.read_text() if out else res.stdout)))
        scripted = [r for r in rows if r["kind"] == "scripted"]
        fuzzy = [r for r in rows if r["kind"] == "fuzzy"]
        assert scripted and {(r["name"], r["rule"]) for r in scripted} == {("wall_hit", "")}
        assert fuzzy and all(r["rule"].isdigit() and r["rule"] == r["name"] for r in fuzzy)
