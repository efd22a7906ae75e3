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

