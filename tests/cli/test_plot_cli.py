"""``rltool plot rules``: one agent's rules, chosen with --agent or named in a note."""

from __future__ import annotations


def test_rules_of_a_two_agent_run_name_their_agent(cli, tmp_path) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "20", "--seed", "1", "-q").exit_code == 0
    res = cli("plot", "rules", "latest", "-o", str(tmp_path / "r.png"))
    assert res.exit_code == 0 and "note: rules of agent_" in res.output and "--agent NAME" in res.output
    res = cli("plot", "rules", "latest", "-o", str(tmp_path / "r0.png"), "--agent", "agent_0")
    assert res.exit_code == 0 and "note:" not in res.output and (tmp_path / "r0.png").stat().st_size > 10_000
    res = cli("plot", "rules", "latest", "-o", str(tmp_path / "x.png"), "--agent", "x")
    assert res.exit_code == 2 and "this run's rule firings are of agent_0, agent_1" in res.output
