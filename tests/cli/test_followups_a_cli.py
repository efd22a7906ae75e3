"""Follow-ups on the analysis commands: plot curves reads --penalty/--detector-opt as analyze does."""

from __future__ import annotations

import json

import pytest


@pytest.fixture
def markers(monkeypatch) -> list[list[float]]:
    """The change markers each ``plot curves`` draws (one list per figure), recorded on their way to the real plot."""
    from rltool.analysis import plots

    drawn: list[list[float]] = []
    real = plots.learning_curves

    def record(groups, path, **kwargs):
        drawn.append([d for g in groups for d in g.detected])
        return real(groups, path, **kwargs)

    monkeypatch.setattr(plots, "learning_curves", record)
    return drawn


def _detected(cli, *options: str) -> list[int]:
    """What analyze detects in agent_0's training td_std with these options."""
    report = json.loads(cli("analyze", "1", "--json", *options).stdout)
    lead = [s for s in report["sections"] if s["agent"] == "agent_0" and s["mode"] == "train"]
    return lead[0]["changes"]["detected"]


def test_plot_curves_marks_the_changes_analyze_finds_with_the_same_penalty_and_options(cli, tmp_path, markers) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "60", "--seed", "1", "-q").exit_code == 0
    for options, expected in (((), [25, 30, 42, 55]), (("--penalty", "2"), [11, 17, 25, 30, 40, 45, 55]),
                              (("--penalty", "2", "--detector-opt", "min_size=10"), None)):  # fmt: skip
        res = cli("plot", "curves", "1", *options, "-o", str(tmp_path / "c.png"))
        assert res.exit_code == 0, res.output
        assert markers[-1] == _detected(cli, *options), options
        if expected is not None:
            assert markers[-1] == expected
    assert markers[-1] != markers[-2]  # min_size=10 changed what was drawn


def test_plot_curves_refuses_a_bad_penalty_or_detector_option_as_analyze_does(cli, tmp_path) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "12", "--seed", "1", "-q").exit_code == 0
    out = str(tmp_path / "c.png")
    for options in (("--detector", "bocpd", "--penalty", "5"), ("--detector", "bocpd", "--detector-opt", "lag=0"),
                    ("--detector-opt", "min_sise=10"), ("--detector-opt", "penalty=3")):  # fmt: skip
        said = cli("analyze", "1", *options)
        res = cli("plot", "curves", "1", *options, "-o", out)
        assert res.exit_code == said.exit_code == 2 and res.output == said.output, (options, res.output)
        assert res.output.startswith("error: ") and res.output.count("\n") == 1
    res = cli("plot", "curves", "1", "--detector", "bocpd", "--penalty", "5", "-o", out)
    assert res.output == "error: --penalty 5 (bocpd's threshold) must be in (0, 1)\n"
    res = cli("plot", "curves", "1", "--detector", "none", "--penalty", "2", "-o", out)
    assert res.exit_code == 2 and res.output == (
        "error: --penalty sets the detector, and --detector none draws no change markers; drop one\n")
    res = cli("plot", "profile", "1", "--detector-opt", "min_size=10", "-o", out)
    assert res.exit_code == 2
    assert res.output == "error: --detector-opt does not apply to the profile plot; it is for curves\n"


@pytest.fixture
def two_groups(cli) -> None:
    """Four random CartPole seeds named a, four named b: two groups of four with --by name."""
    for name, seeds in (("a", "0246"), ("b", "1357")):
        for seed in seeds:
            assert cli("run", "CartPole-v1", "random", "--episodes", "6", "--seed", seed, "--name", name,
                       "-q").exit_code == 0  # fmt: skip


def _rows(text: str) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in ("scored", "agent")} for row in json.loads(text)]


def test_export_compare_takes_compare_statistics_options(cli, two_groups) -> None:
    settings = ("--target", "50", "--power", "5", "--seed", "3", "--align", "step")
    shown = json.loads(cli("compare", "--by", "name", *settings, "--json").stdout)
    res = cli("export", "compare", "--by", "name", *settings, "-f", "json")
    assert res.exit_code == 0, res.output
    groups = _rows(res.stdout)
    assert groups == shown["groups"]
    assert [(g["optimality_gap"], g["seeds_needed"]) for g in groups] == [(pytest.approx(29.2916667), 10), (26.875, 24)]
    plain = _rows(cli("export", "compare", "--by", "name", "-f", "json").stdout)
    assert "optimality_gap" not in plain[0] and "seeds_needed" not in plain[0]
    assert [g["auc"] for g in plain] != [g["auc"] for g in groups]  # aligned on episodes, not steps
    pairs = _rows(cli("export", "compare-pairs", "--by", "name", "--power", "5", "--seed", "3", "-f", "json").stdout)
    assert pairs == shown["pairs"] and pairs[0]["seeds_needed"] == 17
    assert pairs[0]["p_improve_high"] == 1.0  # the bootstrap of seed 3
    assert _rows(cli("export", "compare-pairs", "--by", "name", "-f", "json").stdout)[0]["p_improve_high"] == 0.75


def test_export_refuses_statistics_options_a_table_does_not_read_and_bad_values(cli, two_groups) -> None:
    for table, option, value, users in (("compare-seeds", "--power", "5", "compare, compare-pairs"),
                                        ("compare-pairs", "--target", "50", "compare"),
                                        ("compare-pairs", "--align", "step", "compare"),
                                        ("summary", "--seed", "1", "compare, compare-pairs")):  # fmt: skip
        res = cli("export", table, option, value)
        assert res.exit_code == 2
        assert res.output == f"error: {option} does not apply to the {table} table; it is for {users}\n"
    for command in (("export", "compare"), ("compare",)):
        res = cli(*command, "--seed", "-1")
        assert res.exit_code == 2
        assert res.output == "error: --seed -1 must be >= 0 (the seed of the bootstrap resampling)\n"
        res = cli(*command, "--align", "steps")
        assert res.exit_code == 2
        assert res.output == "error: unknown --align 'steps'; valid: episode, step (did you mean 'step'?)\n"
        res = cli(*command, "--power", "0")
        assert res.exit_code == 2
        assert res.output == "error: --power 0 must be > 0: the difference in mean return to detect\n"


def test_too_few_seeds_is_one_note_in_compare_export_and_plot_profile(cli, tmp_path) -> None:
    for seed in ("0", "1"):
        assert cli("run", "CartPole-v1", "random", "--episodes", "3", "--seed", seed, "-q").exit_code == 0
    said = ("fewer than 3 seeds in random (train): 2; their CIs collapse and the tests have little or no power: "
            "run more seeds")
    flat = " ".join(cli("compare").output.split())
    assert f"note: {said} ('--power DIFF' says how many)" in flat
    assert f"note: {said} ('--power DIFF' says how many)\n" in cli("export", "compare").stderr  # export has --power now
    assert f"note: {said} ('rltool compare --power DIFF' says how many)\n" in cli("export", "compare-seeds").stderr
    res = cli("plot", "profile", "1", "2", "-o", str(tmp_path / "p.png"))
    assert f"note: {said} ('rltool compare --power DIFF' says how many)\n" in res.output


@pytest.fixture
def gammas(store) -> None:
    """Two runs whose env and algo both have a 'gamma' (env 0.9 / algo 0.99, env 0.8 / algo 0.9), 5 episodes each."""
    from rltool.store import runs as store_runs
    from rltool.store.writer import StoreWriter

    for seed, env_gamma, algo_gamma in ((0, 0.9, 0.99), (1, 0.8, 0.9)):
        rid = store_runs.create_run(store, name=None, env="CartPole-v1", algo="random", seed=seed, config={},
                                    env_params={"gamma": env_gamma, "size": 4}, algo_params={"gamma": algo_gamma},
                                    versions={}, tags=[])  # fmt: skip
        w = StoreWriter(store, run_id=rid, background=False)
        w.add_many("episodes", [(rid, "train", "agent", i, 10 * i, float(i), 10, 10, 0.0, 0.5, -1.0, 1.0, 0.3,
                                 None, None, True, 0.01, None) for i in range(1, 6)])  # fmt: skip
        w.close()
        store_runs.finish_run(store, rid, status="completed", n_episodes=5, n_steps=50)


def test_compare_set_refuses_a_bare_key_of_both_env_and_algo(cli, gammas) -> None:
    res = cli("compare", "--set", "gamma=0.9")
    assert res.exit_code == 2 and res.output == (
        "error: --set gamma: 'gamma' is both an env and an algo parameter of the selected runs; write env.gamma or "
        "algo.gamma\n")
    for key, run in (("env.gamma", 1), ("algo.gamma", 2)):
        out = json.loads(cli("compare", "--set", f"{key}=0.9", "--json").stdout)
        assert [s["run_id"] for s in out["seeds"]] == [run], key
    out = json.loads(cli("compare", "--set", "size=4", "--json").stdout)  # a bare key of one of them still works
    assert [s["run_id"] for s in out["seeds"]] == [1, 2]
    res = cli("compare", "--set", "gama=0.9")
    assert res.exit_code == 2 and res.output == (
        "error: --set gama: no parameter 'gama' in the selected runs; did you mean 'gamma'? (a bare key is an algo or "
        "env param; or algo.KEY, env.KEY, config.KEY)\n")


@pytest.fixture
def grid_cells(store) -> None:
    """Runs of two --grid sweeps as the sweep stores them (the values as given in config.grid, typed in the params):
    size 9 and 10 with alpha 0.1, then alpha 0.2 without size; returns 1-5, 2-6, 3-7 per run."""
    from rltool.store import runs as store_runs
    from rltool.store.writer import StoreWriter

    cells = [({"size": "9", "alpha": "0.1"}, "s"), ({"size": "10", "alpha": "0.1"}, "s"), ({"alpha": "0.2"}, "t")]
    for i, (grid, sweep) in enumerate(cells):
        env = {"size": int(grid.get("size", 5))}
        rid = store_runs.create_run(store, name=None, env="gridworld", algo="q-learning", seed=i, config={"grid": grid},
                                    env_params=env, algo_params={"alpha": float(grid["alpha"])}, versions={}, tags=[],
                                    sweep_id=sweep)  # fmt: skip
        w = StoreWriter(store, run_id=rid, background=False)
        w.add_many("episodes", [(rid, "train", "agent", e, 10 * e, float(e + i), 10, 10, 0.0, 0.5, -1.0, 1.0, 0.3,
                                 None, None, True, 0.01, None) for e in range(1, 6)])  # fmt: skip
        w.close()
        store_runs.finish_run(store, rid, status="completed", n_episodes=5, n_steps=50)


def test_summary_grid_values_keep_their_type_beside_a_run_without_the_key(cli, grid_cells) -> None:
    res = cli("export", "summary", "-f", "csv")
    assert res.exit_code == 0, res.output
    cells = [line.split(",")[5:7] for line in res.stdout.splitlines()]
    assert cells == [["size", "alpha"], ["9", "0.1"], ["10", "0.1"], ["", "0.2"]]  # 9, not 9.0
    rows = json.loads(cli("export", "summary", "-f", "json").stdout)
    assert [(r["size"], r["alpha"]) for r in rows] == [(9, 0.1), (10, 0.1), (None, 0.2)]
    md = cli("export", "summary", "-f", "md").stdout.splitlines()
    assert [line.split("|")[6:8] for line in md[2:]] == [[" 9 ", " 0.1 "], [" 10 ", " 0.1 "], ["  ", " 0.2 "]]


def test_grid_groups_sort_by_value_not_as_text(cli, grid_cells) -> None:
    out = json.loads(cli("compare", "--by", "grid", "--json").stdout)
    order = ["alpha=0.2", "size=9/alpha=0.1", "size=10/alpha=0.1"]
    assert [g["group"] for g in out["groups"]] == order
    assert [s["group"] for s in out["seeds"]] == order
    assert [(p["a"], p["b"]) for p in out["pairs"]] == [(order[0], order[1]), (order[0], order[2]),
                                                        (order[1], order[2])]  # fmt: skip
    res = cli("export", "compare", "--by", "grid", "-f", "csv")
    assert [line.split(",")[1] for line in res.stdout.splitlines()[1:]] == order
