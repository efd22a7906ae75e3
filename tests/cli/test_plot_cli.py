"""``rltool plot rules``: one agent's rules, chosen with --agent or named in a note."""

from __future__ import annotations


def test_rules_of_a_two_agent_run_name_their_agent(cli, tmp_path) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "20", "--seed", "1", "-q").exit_code == 0
    res = cli("plot", "rules", "latest", "-o", str(tmp_path / "r.png"))
    assert res.exit_code == 0 and "note: rules of agent_" in res.output and "--agent NAME" in res.output
    res = cli("plot", "rules", "latest", "-o", str(tmp_path / "r0.png"), "--agent", "agent_0")
    assert res.exit_code == 0 and "note: rules of" not in res.output and (tmp_path / "r0.png").stat().st_size > 10_000
    res = cli("plot", "rules", "latest", "-o", str(tmp_path / "x.png"), "--agent", "x")
    assert res.exit_code == 2 and "this run's rule firings are of agent_0, agent_1" in res.output


def test_curves_of_a_competitive_game_take_one_agent_or_say_they_pool(cli, tmp_path) -> None:
    assert cli("run", "territory", "facl", "--episodes", "3", "--seed", "1", "-q").exit_code == 0
    res = cli("plot", "curves", "latest", "-o", str(tmp_path / "c.png"))
    assert res.exit_code == 0 and "note: returns are averaged over the agents defender, invader" in res.output
    res = cli("plot", "curves", "latest", "-o", str(tmp_path / "d.png"), "--agent", "defender")
    assert res.exit_code == 0 and "averaged over the agents" not in res.output and (tmp_path / "d.png").exists()
    res = cli("plot", "curves", "latest", "-o", str(tmp_path / "x.png"), "--agent", "defendr")
    assert res.exit_code == 2 and "did you mean 'defender'?" in res.output
    res = cli("plot", "curves", "--env", "territory", "--algo", "facl", "-o", str(tmp_path / "e.png"), "--agent",
              "defender")  # fmt: skip
    assert res.exit_code == 0 and (tmp_path / "e.png").exists()
    res = cli("plot", "curves", "--env", "hallway", "-o", str(tmp_path / "h.png"))
    assert res.exit_code == 2
    assert res.output.strip() == "error: no run has env 'hallway' (stored: territory) (see 'rltool runs')"


def test_rule_heatmap_leaves_scripted_rules_out_with_a_note(cli, tmp_path) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "3", "--seed", "1", "-q").exit_code == 0
    res = cli("plot", "rules", "latest", "-o", str(tmp_path / "r.png"), "--agent", "agent_0")
    assert res.exit_code == 0
    assert "note: scripted rules left out of the heatmap of fuzzy rules: wall_hit (" in res.output


def test_figures_align_on_the_points_compare_uses_and_colour_groups_alike(store) -> None:
    import pandas as pd

    from rltool.analysis import plots
    from rltool.analysis.curves import N_POINTS, align_curves

    episodes = pd.DataFrame({"run_id": [1] * 50, "episode": range(1, 51), "return": [1.0] * 50})
    assert N_POINTS == 200 and "aligned on 200 points" in align_curves(episodes).how
    first = plots.group_colors(["ppo", "facl-adaptive", "facl"])
    assert first == plots.group_colors(["facl", "ppo", "facl-adaptive", "facl"])  # order and repeats do not matter
    assert list(first) == ["facl", "facl-adaptive", "ppo"]



SCHEDULED = ("hallway", "facl-adaptive", "--episodes", "12", "--set", 'schedule={"6": {"m": 2.5}}', "-q")


def test_curves_of_a_two_agent_run_say_whose_series_they_draw_and_mark_changes_on_steps(cli, store, tmp_path) -> None:
    from rltool.analysis.figures import change_steps
    from rltool.store import read

    for seed in ("1", "2"):
        assert cli("run", *SCHEDULED, "--seed", seed).exit_code == 0
    res = cli("plot", "curves", "1", "--series", "td_mean", "-o", str(tmp_path / "c.png"))
    assert res.exit_code == 0, res.output
    # pelt finds no change in run 1's td_mean: the note claims none (only what the figure draws)
    assert ("note: the td_mean panel and the learning-on shading are agent agent_0's (the "
            "first of agent_0, agent_1); --agent NAME for another's") in res.output  # fmt: skip
    res = cli("plot", "curves", "1", "--series", "td_mean", "--agent", "agent_1", "-o", str(tmp_path / "a.png"))
    assert res.exit_code == 0 and "panel" not in res.output, res.output
    # on a step axis the change at episode 6 is drawn where that episode starts: one past episode 5's last step
    lead = read.episodes(store, [1, 2], mode="train", agent="agent_0")
    ends = {(int(r), int(e)): float(s) for r, e, s in zip(lead["run_id"], lead["episode"], lead["step"], strict=True)}
    events = read.events(store, 1)
    notes: list[str] = []
    assert change_steps(lead, events[events["kind"] == "change"], [1], notes) == [ends[(1, 5)] + 1]
    assert notes == []
    assert ends[(1, 5)] != ends[(2, 5)]  # run 2 reaches episode 6 at another step: said so
    assert change_steps(lead, events[events["kind"] == "change"], [1, 2], notes) == [ends[(1, 5)] + 1]
    assert notes == [f"true changes drawn at the steps where run 1 starts its change episodes (episode 6 at step "
                     f"{ends[(1, 5)] + 1:g}); run 2 reaches them at other steps"]  # fmt: skip
    res = cli("plot", "curves", "1", "2", "--x", "step", "-o", str(tmp_path / "s.png"))
    assert res.exit_code == 0 and "note: true changes drawn at the steps where run 1 starts" in res.output


def test_curves_with_an_agent_name_the_runs_that_lack_it(cli, tmp_path) -> None:
    assert cli("run", "territory", "facl", "--episodes", "3", "-q").exit_code == 0
    assert cli("run", "ball-balance", "facl", "--episodes", "3", "-q").exit_code == 0
    for kind in ("curves", "profile"):
        res = cli("plot", kind, "1", "2", "-o", str(tmp_path / f"{kind}.png"), "--agent", "defender")
        assert res.exit_code == 0, res.output
        assert "note: left out run 2: no agent 'defender' (its agents: agent_0, agent_1)" in res.output


def test_curves_of_single_and_two_agent_runs_draw_each_run_with_its_own_first_agent(cli, tmp_path) -> None:
    assert cli("run", "CartPole-v1", "ppo", "--steps", "64", "--set", "n_steps=32", "--set", "batch_size=32",
               "--seed", "0", "-q").exit_code == 0  # fmt: skip
    assert cli("run", "hallway", "facl", "--episodes", "12", "--seed", "1", "-q").exit_code == 0
    res = cli("plot", "curves", "1", "2", "--detector", "none", "-o", str(tmp_path / "c.png"))
    assert res.exit_code == 0, res.output
    assert ("note: the td_std panel is each run's first agent's (agent for run 1; agent_0 for run 2); --agent NAME "
            "for one agent's") in " ".join(res.output.split())  # fmt: skip


def test_a_series_no_episode_records_is_named_by_analyze_export_and_plot(cli, tmp_path) -> None:
    assert cli("run", "CartPole-v1", "random", "--episodes", "12", "--seed", "0", "-q").exit_code == 0
    res = cli("analyze", "1", "--series", "success")
    assert res.exit_code == 0 and "too few episodes" not in res.output
    assert "note: no episode here records success: nothing to segment" in res.output
    res = cli("export", "changes", "1", "--series", "success")
    assert res.exit_code == 0 and "note: no episode here records success: nothing to segment" in res.stderr
    res = cli("plot", "curves", "1", "--series", "success", "-o", str(tmp_path / "s.png"))
    assert res.exit_code == 0
    assert "note: no training episode of this run records success: the figure has no lower panel" in res.output


def test_a_profile_says_what_compare_says_of_the_same_seeds(cli, tmp_path) -> None:
    for seed in ("0", "1"):
        assert cli("run", "CartPole-v1", "random", "--episodes", "5", "--seed", seed, "-q").exit_code == 0
    res = cli("plot", "profile", "--algo", "random", "-o", str(tmp_path / "p.png"))
    assert res.exit_code == 0, res.output
    flat = " ".join(res.output.split())
    assert "note: 2 of 2 runs have fewer than 100 training episodes (shortest: run 1, 5)" in flat
    assert ("note: fewer than 3 seeds in random (train): 2; their CIs collapse and the tests have little or no power: "
            "run more seeds ('rltool compare --power DIFF' says how many)") in flat  # compare's words
