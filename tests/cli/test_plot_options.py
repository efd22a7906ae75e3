"""``rltool plot`` refuses an option its kind does not read, as ``export`` does, instead of ignoring it."""

from __future__ import annotations

import pytest

#: Each plot option with a value it takes, and the kinds that read it.
OPTIONS = {
    "--by": (["--by", "env"], "curves, profile, metrics"),
    "--series": (["--series", "td_mean"], "curves"),
    "--detector": (["--detector", "none"], "curves"),
    "--x": (["--x", "step"], "curves"),
    "--window": (["--window", "5"], "profile"),
    "--mode": (["--mode", "train"], "profile"),
    "--include-incomplete": (["--include-incomplete"], "profile"),
    "--agent": (["--agent", "agent_0"], "curves, rules, profile"),
    "--key": (["--key", "eval/deterministic_return"], "metrics"),
}


@pytest.mark.parametrize("kind", ["curves", "rules", "profile", "metrics"])
def test_an_option_the_plot_kind_does_not_read_is_one_line_naming_the_kinds_that_do(cli, tmp_path, kind) -> None:
    from rltool.analysis.figures import KINDS

    assert kind in KINDS
    assert cli("run", "hallway", "facl", "--episodes", "2", "--seed", "0", "-q").exit_code == 0
    out = tmp_path / "p.png"
    refused = [option for option, (_, users) in OPTIONS.items() if kind not in users.split(", ")]
    assert refused  # every kind ignores some option
    for option in refused:
        res = cli("plot", kind, "1", *OPTIONS[option][0], "-o", str(out))
        assert res.exit_code == 2 and res.output == (
            f"error: {option} does not apply to the {kind} plot; it is for {OPTIONS[option][1]}\n"), res.output
    assert not out.exists()


def test_the_options_a_kind_reads_are_taken(cli, tmp_path) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "3", "--seed", "0", "-q").exit_code == 0
    for kind in ("curves", "rules", "profile"):  # the run logs no metrics
        given = [arg for option, (args, users) in OPTIONS.items() if kind in users.split(", ") for arg in args]
        res = cli("plot", kind, "1", *given, "-o", str(tmp_path / f"{kind}.png"))
        assert res.exit_code == 0 and res.output.splitlines()[-1] == f"wrote {tmp_path / f'{kind}.png'}", res.output
    res = cli("plot", "curves", "1", "--window", "5", "-o", str(tmp_path / "p.png"))  # the finding's examples
    assert res.exit_code == 2 and res.output == "error: --window does not apply to the curves plot; it is for profile\n"
    res = cli("plot", "rules", "1", "--x", "step", "-o", str(tmp_path / "r.png"))
    assert res.exit_code == 2 and res.output == "error: --x does not apply to the rules plot; it is for curves\n"
    for bad in ("0", "-5"):  # as compare and export refuse it, not as 'no episodes'
        res = cli("plot", "profile", "1", "--window", bad, "-o", str(tmp_path / "w.png"))
        assert res.exit_code == 2 and res.output == f"error: --window {bad} must be >= 1\n", res.output
