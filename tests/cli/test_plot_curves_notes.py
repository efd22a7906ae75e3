"""``plot curves``' note on whose series it draws names only what the figure draws of that agent."""

from __future__ import annotations

SCHEDULED = ("hallway", "facl-adaptive", "--episodes", "12", "--set", 'schedule={"6": {"m": 2.5}}', "-q")
TAIL = "agent agent_0's (the first of agent_0, agent_1); --agent NAME for another's"


def test_with_many_runs_the_note_claims_no_detections_and_no_shading(cli, tmp_path) -> None:
    """Five runs: no detections (drawn for four runs at most) and no learning shading (one run only)."""
    for seed in range(1, 6):
        assert cli("run", *SCHEDULED, "--seed", str(seed)).exit_code == 0
    res = cli("plot", "curves", "1", "2", "3", "4", "5", "--x", "step", "-o", str(tmp_path / "c.png"))
    assert res.exit_code == 0, res.output
    assert [line for line in res.output.splitlines() if "panel" in line] == [f"note: the td_std panel is {TAIL}"]
    res = cli("plot", "curves", "1", "--detector", "none", "-o", str(tmp_path / "one.png"))
    assert res.exit_code == 0, res.output
    assert f"note: the td_std panel and the learning-on shading are {TAIL}\n" in res.output


def test_the_agent_note_lists_only_what_is_drawn() -> None:
    from rltool.analysis.figures import lead_agent_note

    agents = ["agent_0", "agent_1"]
    assert lead_agent_note("td_std", "agent_0", agents, panel=True, detected=True, shaded=True) == (
        f"the td_std panel, its detected changes and the learning-on shading are {TAIL}")
    assert lead_agent_note("td_std", "agent_0", agents, panel=True, detected=False, shaded=False) == (
        f"the td_std panel is {TAIL}")
    assert lead_agent_note("td_std", "agent_0", agents, panel=True, detected=False, shaded=True) == (
        f"the td_std panel and the learning-on shading are {TAIL}")
    assert lead_agent_note("td_std", "agent_0", agents, panel=False, detected=False, shaded=False) is None
