"""``rltool export`` options: format aliases, the compare notes on stderr, --window checked."""

from __future__ import annotations

import io
import json

import pandas as pd
import pytest


def test_export_compare_prints_its_notes_beside_the_table(cli) -> None:
    assert cli("run", "CartPole-v1", "random", "--episodes", "3", "--seed", "0", "-q").exit_code == 0
    assert cli("run", "Pendulum-v1", "random", "--episodes", "2", "--seed", "0", "-q").exit_code == 0
    res = cli("export", "compare", "-f", "CSV")
    assert res.exit_code == 0
    note = "note: group random spans 2 envs (CartPole-v1, Pendulum-v1)"
    assert note in res.stderr and note not in res.stdout
    table = pd.read_csv(io.StringIO(res.stdout))
    assert table[["group", "n_seeds"]].values.tolist() == [["random", 2]]



def test_export_compare_notes_suggest_only_options_it_has(cli) -> None:
    """export compare-seeds has no --power: its notes say what to do with the options it has, or name rltool
    compare; export compare (the group table, with its seeds-needed column) takes --power."""
    assert cli("run", "CartPole-v1", "random", "--episodes", "3", "--seed", "0", "-q").exit_code == 0
    assert cli("run", "Pendulum-v1", "random", "--episodes", "2", "--seed", "0", "-q").exit_code == 0
    for table, power in (("compare", "--power DIFF"), ("compare-seeds", "rltool compare --power DIFF")):
        res = cli("export", table, "--by", "seed", "-f", "csv")
        assert res.exit_code == 0, res.output
        assert ("are pooled in its statistics and AUC (not between groups: 'mean a - b', the tests and P(a > b) are "
                "taken within each shared env and balanced over them) — select one env with --env or group by "
                "seed,env\n") in res.stderr
        assert f"run more seeds ('{power}' says how many)" in res.stderr
    assert cli("export", "compare-seeds", "--power", "1").exit_code == 2  # what the notes do not suggest
    assert cli("export", "compare", "--power", "1").exit_code == 0
    res = cli("export", "compare", "--by", "seed", "--env", "CartPole-v1", "-f", "json")  # what they suggest
    assert res.exit_code == 0 and "spans" not in res.stderr and len(json.loads(res.stdout)) == 1
    res = cli("compare", "--by", "seed", "--window", "2")
    flat = " ".join(res.output.split())
    assert "select one env with --env or group by seed,env" in flat and "('--power DIFF' says how many)" in flat

def test_format_names_are_case_blind_and_markdown_is_md(cli) -> None:
    assert cli("run", "CartPole-v1", "random", "--episodes", "2", "--seed", "0", "-q").exit_code == 0
    assert cli("export", "runs", "-f", "Markdown").stdout.startswith("| id |")
    res = cli("export", "compare", "--window", "0")
    assert res.exit_code == 2 and res.output.strip() == "error: --window 0 must be >= 1"


def test_an_empty_table_says_why_on_stderr(cli) -> None:
    assert cli("run", "CartPole-v1", "random", "--episodes", "2", "--seed", "0", "-q").exit_code == 0
    res = cli("export", "rules", "latest")
    assert res.exit_code == 0 and res.stdout.strip() == "run_id,mode,agent,kind,rule,name,n_fired,strength_sum,episodes"
    assert res.stderr.strip() == (
        "note: no rule firings stored for these runs; only fuzzy or rule-reporting runs have them"
    )


def test_exported_parent_ids_are_integers(cli) -> None:
    assert cli("run", "CartPole-v1", "random", "--episodes", "2", "--seed", "0", "-q").exit_code == 0
    assert cli("run", "--from", "latest", "-q").exit_code == 0
    table = pd.read_csv(io.StringIO(cli("export", "runs").stdout))
    assert ",1.0," not in cli("export", "runs").stdout
    assert table["parent_id"].dropna().tolist() == [1]


def test_export_changes_takes_the_settings_of_analyze(cli) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "40", "--seed", "1", "-q").exit_code == 0
    res = cli("export", "changes", "latest", "--n-changes", "1", "--detector-opt", "min_size=8")
    assert res.exit_code == 0, res.output
    table = pd.read_csv(io.StringIO(res.stdout))
    assert len(table) == 2 and table["n_changes"].tolist() == [1, 1] and table["penalty"].isna().all()
    assert table["detector_opts"].tolist() == ['{"min_size": 8}'] * 2
    report = cli("analyze", "latest", "--n-changes", "1", "--detector-opt", "min_size=8", "--json")
    detected = [s["changes"]["detected"][0] for s in json.loads(report.stdout)["sections"]]
    assert table["detected"].tolist() == detected
    res = pd.read_csv(io.StringIO(cli("export", "changes", "latest", "--penalty", "2", "--tolerance", "7").stdout))
    assert len(res) > 2 and set(res["penalty"]) == {2.0} and set(res["tolerance"]) == {7}
    res = cli("export", "changes", "latest", "--detector", "bocpd", "--penalty", "5")
    assert res.exit_code == 2 and res.output.strip() == "error: --penalty 5 (bocpd's threshold) must be in (0, 1)"


def test_options_a_table_does_not_read_are_refused(cli, tmp_path) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "3", "--seed", "1", "-q").exit_code == 0
    for args, message in (
        (["rules", "1", "--opt", "episodes=1-500"], "--opt does not apply to the rules table"),
        (["summary", "--by", "env"], "--by does not apply to the summary table; it is for compare, compare-seeds"),
        (["events", "1", "--opt", "kinds=change"], "--opt kinds: the events table has no option 'kinds'; did you "
                                                   "mean 'kind'?"),
        (["episodes", "1", "-f", "md", "-o", str(tmp_path / "x.parquet")], "-f md contradicts the output file "
                                                                           "x.parquet (parquet)"),
        (["episodes", "1", "-o", str(tmp_path / "x.xlsx")], "cannot tell the format of x.xlsx from its extension; "
                                                            "give -f csv, md, latex, json or parquet"),
    ):  # fmt: skip
        res = cli("export", *args)
        assert res.exit_code == 2 and message in res.output, res.output
    assert not (tmp_path / "x.parquet").exists() and not (tmp_path / "x.xlsx").exists()
    assert cli("export", "episodes", "1", "-o", str(tmp_path / "x.md")).exit_code == 0
    assert (tmp_path / "x.md").read_text().startswith("| run_id |")
    assert cli("export", "episodes", "1", "-o", str(tmp_path / "x.latex")).exit_code == 0
    assert (tmp_path / "x.latex").read_text().startswith("\\begin{tabular}")
    assert cli("export", "episodes", "1", "-f", "csv", "-o", str(tmp_path / "x.txt")).exit_code == 0  # -f says


def test_summary_honours_mode(cli) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "3", "--eval-episodes", "2", "--seed", "1", "-q").exit_code == 0
    every = pd.read_csv(io.StringIO(cli("export", "summary").stdout))
    assert sorted(set(every["mode"])) == ["deterministic", "train"]
    det = pd.read_csv(io.StringIO(cli("export", "summary", "--mode", "deterministic").stdout))
    assert set(det["mode"]) == {"deterministic"} and det["episodes"].tolist() == [2, 2]


def test_a_plugin_table_needs_a_run_and_a_format_is_not_a_table(cli) -> None:
    res = cli("export", "consequents")
    assert res.exit_code == 2
    assert "the consequents table (facl, facl-adaptive, facl-threshold runs) needs a RUN" in res.output
    res = cli("export", "latex")
    assert res.exit_code == 2 and "'latex' is a format, not a table: rltool export TABLE -f latex" in res.output
    assert "metrics, events, consequents)" in res.output


def test_consequents_skip_runs_without_snapshots(cli) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "3", "--seed", "1", "-q").exit_code == 0
    schedule = json.dumps({"3": {"m": 0.5}})
    assert cli("run", "hallway", "facl", "--episodes", "4", "--seed", "1", "-q", "--set", f"schedule={schedule}",
               "--tag", "sched").exit_code == 0  # fmt: skip
    res = cli("export", "consequents", "1", "2", "--opt", "top=2")
    assert res.exit_code == 0, res.output
    assert "note: skipped: run 1 stored no consequents snapshots" in res.stderr
    assert set(pd.read_csv(io.StringIO(res.stdout))["run_id"]) == {2}
    res = cli("export", "consequents", "1")
    assert res.exit_code == 2 and "run 1 stored no consequents snapshots" in res.output
    res = cli("export", "consequents", "1", "--sweep", "nosuch")
    assert res.exit_code == 2 and res.output.strip() == "error: no run has a sweep (see 'rltool runs')"
    res = cli("export", "consequents", "1", "--tag", "shed")  # a typo of a stored tag
    assert res.output.strip() == ("error: no run has tag 'shed' (stored: sched; did you mean 'sched'?) (see 'rltool "
                                  "runs')")
    res = cli("export", "consequents", "1", "--tag", "sched")
    assert res.exit_code == 2 and "none of the runs named (1) has tag 'sched'" in res.output
    res = cli("export", "runs", "--env", "halway")
    assert res.exit_code == 2
    assert res.output.strip() == ("error: no run has env 'halway' (stored: hallway; did you mean 'hallway'?) (see "
                                  "'rltool runs')")  # fmt: skip
    res = cli("export", "runs", "--env", "hallway", "--algo", "facl", "--tag", "sched", "-f", "json")
    assert res.exit_code == 0, res.output
    assert [r["id"] for r in json.loads(res.stdout)] == [2]
    res = cli("export", "runs", "1", "--env", "hallway", "--algo", "ppo")
    assert res.exit_code == 2
    assert res.output.strip() == "error: no run has algo 'ppo' (stored: facl) (see 'rltool runs')"


def test_events_table_shows_what_a_schedule_drew(cli) -> None:
    schedule = json.dumps({"3": {"m": 0.5, "b": 0.2}})
    assert cli("run", "hallway", "facl", "--episodes", "4", "--seed", "1", "-q", "--set",
               f"schedule={schedule}").exit_code == 0  # fmt: skip
    res = cli("export", "events", "1", "--opt", "kind=change")
    assert res.exit_code == 0, res.output
    table = pd.read_csv(io.StringIO(res.stdout))
    assert table[["episode", "kind", "data.m", "data.b"]].values.tolist() == [[3, "change", 0.5, 0.2]]
    rows = json.loads(cli("export", "events", "1", "-f", "json").stdout)
    assert {r["kind"] for r in rows} >= {"change"} and rows[0]["data"] == {"m": 0.5, "b": 0.2}


def test_rules_table_keeps_fuzzy_rule_numbers_apart_from_scripted_rules(cli) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "3", "--seed", "1", "-q").exit_code == 0
    rows = json.loads(cli("export", "rules", "1", "-f", "json").stdout)
    fuzzy = [r for r in rows if r["kind"] == "fuzzy"]
    scripted = [r for r in rows if r["kind"] == "scripted"]
    assert fuzzy and all(isinstance(r["rule"], int) and r["name"] == str(r["rule"]) for r in fuzzy)
    assert {r["name"] for r in scripted} == {"wall_hit"} and all(r["rule"] is None for r in scripted)


def test_export_compare_takes_one_agent(cli) -> None:
    for seed in (1, 2):
        assert cli("run", "territory", "facl", "--episodes", "3", "--seed", str(seed), "-q").exit_code == 0
    pooled = cli("export", "compare-seeds")
    assert "note: returns are averaged over the agents defender, invader" in pooled.stderr
    one = cli("export", "compare-seeds", "--agent", "defender")
    assert one.exit_code == 0 and "averaged over the agents" not in one.stderr
    mine = pd.read_csv(io.StringIO(one.stdout))["mean"].tolist()
    both = pd.read_csv(io.StringIO(pooled.stdout))["mean"].tolist()
    assert mine != both
    res = cli("export", "compare", "--agent", "defendr")
    assert res.exit_code == 2 and "did you mean 'defender'?" in res.output


def test_an_empty_rules_table_names_the_runs_made_with_log_rules_false(cli) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "2", "--seed", "1", "-q", "--set", "log_rules=false",
               "--name", "quiet").exit_code == 0  # fmt: skip
    res = cli("export", "rules", "quiet")
    assert res.exit_code == 0 and res.stdout.strip() == "run_id,mode,agent,kind,rule,name,n_fired,strength_sum,episodes"
    assert res.stderr.strip() == "note: no rule firings stored for these runs: run 1 was run with log_rules=false"
    assert cli("run", "CartPole-v1", "random", "--episodes", "2", "--seed", "0", "-q").exit_code == 0
    res = cli("export", "rules", "1", "2")
    assert res.exit_code == 0 and res.stderr.strip() == (
        "note: no rule firings stored for these runs: run 1 was run with log_rules=false, and only fuzzy or "
        "rule-reporting runs have them"
    )


def test_an_unknown_event_kind_is_refused_with_the_valid_ones(cli) -> None:
    from rltool.analysis.export import check_event_kinds
    from rltool.errors import UsageError

    assert cli("run", "hallway", "facl", "--episodes", "2", "--seed", "1", "-q").exit_code == 0
    res = cli("export", "events", "1", "--opt", "kind=bogus")
    assert res.exit_code == 2 and res.output.strip() == (
        "error: --opt kind=bogus: unknown event kind 'bogus' (valid: change, switch, loaded, checkpoint, resolved, "
        "step_unit)"
    )
    res = cli("export", "events", "1", "--opt", "kind=resolved")  # every kind rltool stores is valid, here empty
    assert res.exit_code == 0 and res.stderr.strip() == "note: no events stored for these runs (of the kinds asked for)"
    res = cli("export", "events", "1", "--opt", "kind=change,chnage")
    assert res.exit_code == 2 and "unknown event kind 'chnage'; did you mean 'change'?" in res.output
    res = cli("export", "events", "1", "--opt", "kind=checkpoint")  # a kind this run has none of: empty, said so
    assert res.exit_code == 0 and res.stderr.strip() == "note: no events stored for these runs (of the kinds asked for)"
    check_event_kinds(["reset_seed"], stored=["reset_seed"])  # a plugin's own kind, once stored, is valid
    with pytest.raises(UsageError, match=r"did you mean 'reset_seed'\? \(valid: change, switch, loaded, checkpoint, "
                                         r"resolved, step_unit, reset_seed\)"):  # fmt: skip
        check_event_kinds(["reset_sed"], stored=["reset_seed"])


def test_compare_pairs_exports_the_between_groups_tests_and_every_compare_table_says_what_it_scored(cli) -> None:
    for algo in ("random", "ppo"):
        for seed in ("0", "1"):
            extra = ("--steps", "64", "--set", "n_steps=32", "--set", "batch_size=32") if algo == "ppo" else (
                "--episodes", "4")  # fmt: skip
            assert cli("run", "CartPole-v1", algo, *extra, "--seed", seed, "-q").exit_code == 0
    res = cli("export", "compare-pairs", "--window", "2", "-f", "json")
    assert res.exit_code == 0, res.output
    (pair,) = json.loads(res.stdout)
    asked = json.loads(cli("compare", "--window", "2", "--json").stdout)["pairs"][0]
    assert (pair["a"], pair["b"]) == (asked["a"], asked["b"])
    assert pair["welch_p"] == pytest.approx(asked["welch_p"]) and pair["p_improve"] == asked["p_improve"]
    assert (pair["scored"], pair["agent"]) == ("last 2 training episodes", "mean over agents")
    seeds = json.loads(cli("export", "compare-seeds", "--episodes", "1-2", "-f", "json").stdout)
    assert {s["scored"] for s in seeds} == {"training episodes 1-2"}
