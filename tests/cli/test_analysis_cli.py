"""analyze / compare / export / plot through the CLI on a temp database written by the store writer."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rltool.store import read
from rltool.store import runs as store_runs
from rltool.store.writer import StoreWriter, dumps

EVIL = "=cmd|' /C calc'!A0"


def _write_run(
    store,
    *,
    name: str,
    algo: str,
    seed: int,
    episodes: list[tuple],
    tags: list[str] = (),
    events: list[tuple] = (),
    rules: list[tuple] = (),
    metrics: list[tuple] = (),
) -> int:
    rid = store_runs.create_run(
        store,
        name=name,
        env="CartPole-v1" if algo != "facl" else "hallway",
        algo=algo,
        seed=seed,
        config={"algo_params": {"lr": 0.001}},
        env_params={},
        algo_params={"lr": 0.001},
        versions={},
        tags=list(tags),
    )
    w = StoreWriter(store, run_id=rid, background=False)
    w.add_many("episodes", [(rid, *row) for row in episodes])
    w.add_many("events", [(rid, *row) for row in events])
    w.add_many("metrics", [(rid, *row) for row in metrics])
    for mode, agent, episode, rule, n, strength in rules:
        w.add_rules((rid, mode, agent, episode), [rule], [n], [strength])
    w.close()
    store_runs.finish_run(store, rid, status="completed", n_episodes=len(episodes), n_steps=len(episodes) * 10)
    return rid


def _episode(mode: str, i: int, ret: float, *, td_std: float = 0.5, learning=None, success=None) -> tuple:
    return (
        mode,
        "agent",
        i,
        10 * i,
        ret,
        10,
        10,
        0.0,
        td_std,
        -1.0,
        1.0,
        0.3,
        learning,
        success,
        True,
        0.01,
        None,
    )


@pytest.fixture
def filled(store) -> object:
    """A fuzzy-style run with two env changes, and 3 seeds each of ppo and a2c with eval episodes."""
    rng = np.random.default_rng(0)
    rows = []
    for i in range(1, 1001):
        level = 1.0 if i < 301 else 3.0 if i < 701 else 1.5
        rows.append(
            _episode(
                "train",
                i,
                10.0,
                td_std=level + rng.normal(0, 0.5),
                learning=i in (305, 306, 307, 703),
                success=i not in (301, 302, 701),
            )
        )
    events = [
        ("train", 301, None, "change", dumps({"m": 1.4})),
        ("train", 701, None, "change", dumps({"m": 0.5})),
    ]
    rules = [("train", "agent", i, "1838" if i >= 301 else "1830", 20, 5.0) for i in range(201, 401)]
    _write_run(store, name="hall", algo="facl", seed=0, episodes=rows, events=events, rules=rules)
    for algo, base in (("ppo", 100.0), ("a2c", 40.0)):
        for seed in range(3):
            eps = [_episode("train", i, base * i / 60 + rng.normal(0, 3)) for i in range(1, 61)]
            eps += [_episode("deterministic", i, base + seed + rng.normal(0, 2)) for i in range(1, 6)]
            eps += [_episode("stochastic", i, base - 5 + seed + rng.normal(0, 2)) for i in range(1, 6)]
            _write_run(
                store,
                name=f"{algo}-{seed}",
                algo=algo,
                seed=seed,
                episodes=eps,
                tags=[EVIL] if seed == 0 else ["plain"],
                metrics=[(step, "eval/deterministic_return", base * step / 600 + seed) for step in (0, 300, 600)],
            )
    return store


def test_analyze_reports_and_scores_the_true_changes(cli, filled) -> None:
    res = cli("analyze", "hall")
    assert res.exit_code == 0, res.output
    assert "precision 1.000  recall 1.000  F1 1.000" in res.output
    assert "learning switch" in res.output and "rules changing most around episode 301" in res.output
    data = json.loads(cli("analyze", "hall", "--json", "--detector", "cusum").output)
    newest = json.loads(cli("analyze", "--json", "--detector", "cusum").output)  # RUN defaults to latest
    assert newest["run"]["id"] == max(int(r["id"]) for r in json.loads(cli("runs", "--json").output))
    assert data["run"]["id"] != newest["run"]["id"]
    ch = data["sections"][0]["changes"]
    assert ch["true"] == [301, 701] and ch["online"] is True
    assert all(0 <= m["delay"] <= 30 for m in ch["score"]["matches"])
    assert [c["first_learning_delay"] for c in data["sections"][0]["switch"]["changes"]] == [4, 2]


def test_analyze_bad_input_is_one_line_and_exit_2(cli, filled) -> None:
    res = cli("analyze", "hall", "--detector", "pelx")
    assert res.exit_code == 2 and "did you mean 'pelt'" in res.output
    res = cli("analyze", "hall", "--series", "td_sdt")
    assert res.exit_code == 2 and "did you mean 'td_std'" in res.output


def test_compare_prints_both_tables_and_repeats_exactly(cli, filled) -> None:
    args = ("compare", "--env", "CartPole-v1", "--mode", "both", "--power", "5")
    first = cli(*args)
    assert first.exit_code == 0, first.output
    assert "per seed" in first.output and "per group" in first.output and "P(a > b)" in first.output
    assert cli(*args).output == first.output
    data = json.loads(cli("compare", "--env", "CartPole-v1", "--mode", "stochastic", "--json").output)
    groups = {g["group"]: g for g in data["groups"]}
    assert groups["ppo"]["n_seeds"] == 3 and groups["ppo"]["mean"] > groups["a2c"]["mean"]
    (pair,) = data["pairs"]
    assert (pair["a"], pair["b"], pair["p_improve"]) == ("a2c", "ppo", 0.0)
    assert "fewer than 3 seeds" not in first.output  # three seeds per group: no warning
    power = json.loads(cli(*args, "--json").output)
    needed = [g["seeds_needed"] for g in power["groups"]] + [p["seeds_needed"] for p in power["pairs"]]
    cells = [ln.split()[-2] for ln in first.output.splitlines() if ln.startswith("│ ") and "[" in ln]  # group rows
    assert cells and all(c.isdigit() or c == "-" for c in cells), cells  # seeds are whole numbers, not 6.000
    assert {int(c) for c in cells if c != "-"} <= {int(v) for v in needed if v is not None}


def test_compare_warns_when_a_group_has_fewer_than_three_seeds(cli, filled) -> None:
    res = cli("compare", "ppo-0", "a2c-0", "a2c-1")
    assert res.exit_code == 0, res.output
    assert "note: fewer than 3 seeds in a2c (train): 2, ppo (train): 1" in " ".join(res.output.split())


@pytest.mark.parametrize("table", ["runs", "episodes", "summary", "compare", "changes", "rules", "metrics"])
def test_export_every_table_round_trips(cli, filled, table, tmp_path: Path) -> None:
    refs = {"episodes": ["hall"], "changes": ["hall"], "rules": ["hall"], "metrics": ["ppo-1", "a2c-2"]}.get(table, [])
    as_json = cli("export", table, *refs, "--format", "json")
    assert as_json.exit_code == 0, as_json.output
    records = json.loads(as_json.stdout)  # stdout: notes (compare) go to stderr
    assert records
    csv_text = cli("export", table, *refs, "--format", "csv").stdout
    back = pd.read_csv(io.StringIO(csv_text), keep_default_na=False)
    assert list(back.columns) == list(records[0])
    assert len(back) == len(records)
    tex = cli("export", table, *refs, "--format", "latex").stdout
    assert tex.startswith("\\begin{tabular}") and tex.rstrip().endswith("\\end{tabular}")
    assert "\\toprule" in tex and "\\bottomrule" in tex
    md = cli("export", table, *refs, "--format", "md").stdout
    assert md.count("\n") == len(records) + 2
    out = tmp_path / f"{table}.parquet"
    assert cli("export", table, *refs, "--format", "parquet", "-o", str(out)).exit_code == 0
    assert len(pd.read_parquet(out)) == len(records)


def test_export_keeps_a_formula_tag_inert(cli, filled) -> None:
    back = pd.read_csv(io.StringIO(cli("export", "runs", "ppo-0").output))
    assert back["tags"].iloc[0] == "[\"=cmd|' /C calc'!A0\"]"
    assert not back["tags"].iloc[0].startswith(("=", "+", "-", "@"))
    df = pd.read_csv(io.StringIO(cli("export", "summary", "hall").output))
    assert df["episodes"].tolist() == [1000] and df["name"].tolist() == ["hall"]


def test_export_metrics_gives_each_runs_logged_values(cli, filled) -> None:
    df = pd.read_csv(io.StringIO(cli("export", "metrics", "ppo-1", "a2c-2").stdout))
    assert list(df.columns) == ["run_id", "key", "step", "value"] and set(df["key"]) == {"eval/deterministic_return"}
    assert df["value"].tolist() == [1.0, 51.0, 101.0, 2.0, 22.0, 42.0]


def test_plot_writes_pngs(cli, filled, tmp_path: Path) -> None:
    for kind, refs in (("curves", ["hall"]), ("rules", ["hall"]), ("profile", ["ppo-0", "ppo-1", "a2c-0"]),
                       ("metrics", ["ppo-0", "a2c-0"])):  # fmt: skip
        out = tmp_path / f"{kind}.png"
        res = cli("plot", kind, *refs, "-o", str(out))
        assert res.exit_code == 0, res.output
        assert out.read_bytes()[:4] == b"\x89PNG"
    assert cli("plot", "curvs", "hall", "-o", str(tmp_path / "x.png")).exit_code == 2


def test_compare_on_real_cartpole_runs(cli) -> None:
    tiny = {
        "ppo": ["--set", "n_steps=64", "--set", "batch_size=32", "--set", "n_epochs=1"],
        "a2c": ["--set", "n_steps=8"],
    }
    for algo, sets in tiny.items():
        for seed in range(3):
            res = cli(
                "run",
                "CartPole-v1",
                algo,
                "--steps",
                "256",
                "--seed",
                str(seed),
                "-q",
                "--eval-episodes",
                "3",
                "--eval-mode",
                "both",
                *sets,
            )
            assert res.exit_code == 0, res.output
    first = cli("compare", "--env", "CartPole-v1", "--mode", "both")
    assert first.exit_code == 0, first.output
    assert "per seed" in first.output and "per group" in first.output and "P(a > b)" in first.output
    assert cli("compare", "--env", "CartPole-v1", "--mode", "both").output == first.output


def test_export_per_seed_table_of_both_evaluation_modes(cli, tmp_path) -> None:
    for seed in (0, 1):
        res = cli("run", "CartPole-v1", "random", "--episodes", "2", "--seed", str(seed), "-q",
                  "--eval-episodes", "3", "--eval-mode", "both")  # fmt: skip
        assert res.exit_code == 0, res.output
    out = tmp_path / "seeds.csv"
    res = cli("export", "compare-seeds", "--mode", "both", "--format", "csv", "-o", str(out))
    assert res.exit_code == 0, res.output
    import pandas as pd

    table = pd.read_csv(out)
    assert sorted(table["mode"]) == ["deterministic", "deterministic", "stochastic", "stochastic"]
    assert (table["n"] == 3).all() and sorted(table["seed"]) == [0, 0, 1, 1]
    res = cli("export", "compare", "--mode", "sometimes")
    assert res.exit_code == 2 and "unknown --mode 'sometimes'" in res.output


def test_a_table_no_core_or_plugin_offers_is_a_usage_error(cli, filled) -> None:
    """ppo offers no plugin tables: the error lists the core ones; without a run the name is checked alone."""
    res = cli("export", "consequents", "ppo-0")
    assert res.exit_code == 2
    assert "unknown table 'consequents' for run" in res.output and "(ppo)" in res.output
    valid = "valid: runs, episodes, summary, compare, compare-seeds, compare-pairs, changes, rules, metrics, events)"
    assert valid in res.output
    res = cli("export", "rulez")
    assert res.exit_code == 2 and "did you mean 'rules'" in res.output


def test_plot_selects_runs_by_tag_or_sweep(cli, filled, tmp_path: Path) -> None:
    out = tmp_path / "p.png"
    res = cli("plot", "metrics", "--tag", "plain", "-o", str(out))  # ppo-1, ppo-2, a2c-1, a2c-2
    assert res.exit_code == 0 and out.read_bytes()[:4] == b"\x89PNG"
    res = cli("plot", "curves", "--sweep", "nope", "-o", str(out))
    assert res.exit_code == 2 and "no run has a sweep (see 'rltool runs')" in res.output
    res = cli("plot", "curves", "-o", str(out))
    assert res.exit_code == 2 and "select them with --env, --algo, --sweep or --tag" in res.output
    res = cli("plot", "curves", "hall")
    assert res.exit_code == 2 and "-o FILE.png" in res.output


def test_export_selects_runs_by_tag(cli, filled) -> None:
    df = pd.read_csv(io.StringIO(cli("export", "summary", "--tag", "plain").stdout))
    assert sorted(set(df["name"])) == ["a2c-1", "a2c-2", "ppo-1", "ppo-2"]
    res = cli("export", "compare", "--sweep", "nope")
    assert res.exit_code == 2 and "no run has a sweep (see 'rltool runs')" in res.output
    res = cli("compare", "--algo", "ppp", "--env", "CartPole-v1")
    assert res.exit_code == 2 and res.output.strip() == (
        "error: no run has algo 'ppp' (stored: a2c, facl, ppo; did you mean 'ppo'?) (see 'rltool runs')")


def test_compare_by_filter_leaves_out_evaluation_replays(cli, filled, db_path) -> None:
    from rltool.store.db import open_store

    store = open_store(str(db_path))
    rid = store_runs.create_run(store, name="replay", env="CartPole-v1", algo="ppo", seed=1,
                                config={"evaluation": {"of_run": 3, "checkpoint": "final"}}, env_params={},
                                algo_params={"lr": 0.001}, versions={}, tags=["plain", "eval"])  # fmt: skip
    w = StoreWriter(store, run_id=rid, background=False)
    w.add_many("episodes", [(rid, *_episode("deterministic", i, 1000.0)) for i in range(1, 6)])
    w.close()
    store_runs.finish_run(store, rid, status="completed", n_episodes=0, n_steps=0)
    out = json.loads(cli("compare", "--tag", "plain", "--mode", "deterministic", "--json").stdout)
    assert {g["group"]: g["n_seeds"] for g in out["groups"]} == {"a2c": 2, "ppo": 2}
    assert any(n.startswith(f"left out 1 evaluation run ({rid}): replays")
               and "with --mode deterministic, stochastic or both" in n for n in out["notes"])
    named = json.loads(cli("compare", "ppo-1", "ppo-2", "replay", "--mode", "deterministic", "--json").stdout)
    assert {g["group"]: g["n_seeds"] for g in named["groups"]} == {"ppo": 3}  # named: it counts
    alone = cli("compare", "replay")  # an evaluation run has no training episodes: say which modes it has
    assert alone.exit_code == 2 and alone.output.strip().endswith(
        "no episodes in mode train (they have deterministic: --mode deterministic)")


def test_profile_leaves_out_runs_that_did_not_complete_and_curves_name_them(cli, filled, db_path, tmp_path) -> None:
    from sqlalchemy import text

    from rltool.store.db import open_store

    with open_store(str(db_path)).engine.begin() as conn:
        conn.execute(text("UPDATE runs SET status = 'interrupted' WHERE name = 'ppo-2'"))
    res = cli("plot", "profile", "ppo-0", "ppo-1", "ppo-2", "-o", str(tmp_path / "p.png"))
    note = "note: left out 1 run not completed (interrupted: run 4); --include-incomplete to keep them"
    assert res.exit_code == 0 and note in res.output
    res = cli("plot", "profile", "ppo-0", "ppo-1", "ppo-2", "-o", str(tmp_path / "p.png"), "--include-incomplete")
    assert res.exit_code == 0 and "note: kept 1 run not completed (interrupted: run 4) as seeds" in res.output
    res = cli("plot", "profile", "ppo-2", "-o", str(tmp_path / "p.png"))
    refused = "the selected run did not complete (interrupted: run 4); --include-incomplete to count it anyway"
    assert res.exit_code == 2 and refused in res.output
    res = cli("plot", "curves", "ppo-0", "ppo-2", "-o", str(tmp_path / "c.png"))
    assert res.exit_code == 0 and "note: run 4 (interrupted) did not complete: drawn as far as they got" in res.output


def test_export_by_tag_leaves_out_evaluation_replays_too(cli, filled, db_path) -> None:
    from rltool.store.db import open_store

    store = open_store(str(db_path))
    rid = store_runs.create_run(store, name="replay", env="CartPole-v1", algo="ppo", seed=1,
                                config={"evaluation": {"of_run": 3}}, env_params={}, algo_params={"lr": 0.001},
                                versions={}, tags=["plain", "eval"])  # fmt: skip
    store_runs.finish_run(store, rid, status="completed", n_episodes=0, n_steps=0)
    res = cli("export", "runs", "--tag", "plain")
    assert "replay" not in res.stdout and f"left out 1 evaluation run ({rid})" in res.output


def test_analyze_with_n_changes_reports_the_count_not_a_penalty(cli, filled) -> None:
    res = cli("analyze", "hall", "--n-changes", "2")
    assert res.exit_code == 0, res.output
    assert "(offline; n_changes 2; 1000 episodes with data)" in res.output and "penalty" not in res.output
    assert "detected: 301, 701" in res.output
    ch = json.loads(cli("analyze", "hall", "--n-changes", "2", "--json").stdout)["sections"][0]["changes"]
    assert ch["n_changes"] == 2 and ch["penalty"] is None
    res = cli("analyze", "hall", "--n-changes", "5000")
    assert res.exit_code == 2
    assert res.output.strip() == ("error: --n-changes 5000 must be <= 199 (a series of 1000 holds at most 200 "
                                  "segments of at least 5)")  # fmt: skip


def test_analyze_detector_opts_are_checked_and_used(cli, filled) -> None:
    res = cli("analyze", "hall", "--detector", "cusum", "--detector-opt", "drfit=1")
    assert res.exit_code == 2
    assert res.output.strip() == ("error: --detector-opt drfit: cusum has no parameter 'drfit'; did you mean "
                                  "'drift'? (valid: drift, warmup)")  # fmt: skip
    res = cli("analyze", "hall", "--detector", "cusum", "--detector-opt", "warmup=2")
    assert res.exit_code == 2 and res.output.strip() == "error: --detector-opt warmup=2: cusum's warmup must be >= 3"
    res = cli("analyze", "hall", "--detector-opt", "penalty=3")
    assert res.exit_code == 2 and "set pelt's penalty with --penalty" in res.output
    late = json.loads(cli("analyze", "hall", "--detector", "cusum", "--detector-opt", "warmup=400", "--json").stdout)
    ch = late["sections"][0]["changes"]
    assert ch["detector_opts"] == {"warmup": 400} and 301 not in ch["detected"] and ch["detected"][0] > 400
    assert "warmup=400" in cli("analyze", "hall", "--detector", "cusum", "--detector-opt", "warmup=400").output


def test_analyze_names_the_option_behind_a_bad_threshold(cli, filled) -> None:
    res = cli("analyze", "hall", "--detector", "bocpd", "--penalty", "5")
    assert res.exit_code == 2 and res.output.strip() == "error: --penalty 5 (bocpd's threshold) must be in (0, 1)"
    res = cli("analyze", "hall", "--detector", "bocpd", "--detector-opt", "lag=0")
    assert res.exit_code == 2 and res.output.strip() == "error: --detector-opt lag=0: bocpd's lag must be >= 1"


def test_analyze_warns_that_a_short_series_is_unreliable(cli, filled) -> None:
    res = cli("analyze", "ppo-1")  # 60 training and 5 + 5 evaluation episodes
    assert res.exit_code == 0, res.output
    assert "note: 60 episodes are few for pelt (segments of at least 5)" in res.output
    assert "note: 1000 episodes" not in cli("analyze", "hall").output
    forced = " ".join(cli("analyze", "ppo-1", "--n-changes", "3").output.split())  # a count asked for: no penalty
    assert "detections here are unreliable; --detector-opt min_size=N larger to be stricter" in forced
    assert "--penalty" not in forced


def test_compare_set_names_an_unknown_key(cli, filled) -> None:
    res = cli("compare", "--set", "lrr=0.001")
    assert res.exit_code == 2 and "--set lrr: no parameter 'lrr' in the selected runs; did you mean 'lr'?" in res.output
    assert cli("compare", "--set", "lr=0.001", "--env", "CartPole-v1").exit_code == 0


def test_compare_set_takes_bare_env_keys_as_run_does(cli) -> None:
    for m in ("1.0", "2.0"):
        assert cli("run", "hallway", "facl", "--episodes", "2", "--seed", "1", "-q", "--set", f"m={m}").exit_code == 0
    for key in ("m", "env.m"):
        out = json.loads(cli("compare", "--set", f"{key}=2", "--json", "--include-incomplete").stdout)
        assert [s["run_id"] for s in out["seeds"]] == [2], key
    res = cli("compare", "--set", "mm=1")
    assert res.exit_code == 2 and "--set mm: no parameter 'mm' in the selected runs; did you mean 'm'?" in res.output


def test_compare_power_must_be_positive(cli, filled) -> None:
    for bad in ("-1", "0"):
        res = cli("compare", "--env", "CartPole-v1", "--power", bad)
        assert res.exit_code == 2 and f"--power {bad} must be > 0" in res.output


def test_summary_of_a_grid_sweep_names_each_cell(cli, store) -> None:
    for i, lr in enumerate(("1e-3", "3e-4")):
        rid = store_runs.create_run(
            store, name=f"cell-{i}", env="CartPole-v1", algo="ppo", seed=0, config={"grid": {"learning_rate": lr}},
            env_params={}, algo_params={"learning_rate": float(lr)}, versions={}, tags=[], sweep_id="lr",
        )  # fmt: skip
        w = StoreWriter(store, run_id=rid, background=False)
        w.add_many("episodes", [(rid, *_episode("train", e, 1.0 * e)) for e in (1, 2)])
        w.close()
        store_runs.finish_run(store, rid, status="completed", n_episodes=2, n_steps=25)
    res = cli("export", "summary", "--sweep", "lr")
    assert res.exit_code == 0, res.output
    table = pd.read_csv(io.StringIO(res.stdout))
    assert table[["name", "learning_rate"]].values.tolist() == [["cell-0", 0.001], ["cell-1", 0.0003]]
    assert table["last_episode_step"].tolist() == [20, 20] and "steps" not in table
    rows = json.loads(cli("export", "summary", "--sweep", "lr", "-f", "json").stdout)
    assert [r["learning_rate"] for r in rows] == [0.001, 0.0003]  # typed as the params, not the text given
    empty = cli("export", "summary", "--sweep", "lr", "--mode", "deterministic")  # no such episodes
    assert empty.stdout.splitlines()[0].split(",")[:7] == ["run_id", "name", "env", "algo", "seed", "learning_rate",
                                                            "mode"]  # the same columns, no rows  # fmt: skip


def test_compare_and_export_score_an_episode_range(cli, filled, store) -> None:
    out = json.loads(cli("compare", "ppo-0", "ppo-1", "--episodes", "11-20", "--json").stdout)
    assert out["episodes"] == [11, 20] and out["window"] is None
    ids = [read.resolve_run(store, n) for n in ("ppo-0", "ppo-1")]
    eps = read.episodes(store, ids, mode="train")
    expected = eps[eps["episode"].between(11, 20)].groupby("run_id")["return"].mean()
    assert {s["run_id"]: s["mean"] for s in out["seeds"]} == pytest.approx(expected.to_dict())
    assert "return over training episodes 11-20" in cli("compare", "ppo-0", "ppo-1", "--episodes", "11-20").stdout
    both = cli("compare", "ppo-0", "--episodes", "11-20", "--window", "5")
    assert both.exit_code == 2 and "give --window (the last K training episodes) or --episodes" in both.output
    table = cli("export", "compare-seeds", "ppo-0", "ppo-1", "--episodes", "11-20", "-f", "json")
    assert [r["n"] for r in json.loads(table.stdout)] == [10, 10]
