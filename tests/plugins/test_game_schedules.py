"""A scripted schedule names each episode once: two spellings of one episode are refused, not one dropped."""

from __future__ import annotations

import json
import re

import pytest

from rltool.errors import ParamError
from rltool.plugins.envs import ball_balance, hallway
from rltool.store import read


def test_two_keys_naming_one_episode_are_refused_naming_both(cli, store) -> None:  # noqa: ANN001
    """'0101' and '101' both parsed to episode 101: the run kept one change and its note said 'episodes 101, 101'."""
    sched = json.dumps({"0101": {"m": 1.5}, "101": {"m": 0.5}})
    res = cli("run", "hallway", "facl", "--episodes", "110", "--set", f"schedule={sched}")
    assert res.exit_code == 2, res.output
    assert res.output.strip() == ("error: schedule keys '0101' and '101' both name episode 101; give each episode "
                                  "once, with all its changes in one table")  # fmt: skip
    assert read.runs(store).empty


@pytest.mark.parametrize(("schedule", "keys"), [
    ({"7": {"m": 1.5}, " 7": {"m": 0.5}}, "'7' and ' 7'"),
    ({"+3": {"m": 1.0}, "2": {"m": 1.0}, "03": {"m": 2.0}}, "'+3' and '03'"),
])  # fmt: skip
def test_every_game_refuses_an_episode_given_twice(schedule: dict, keys: str) -> None:
    for params in (hallway.HallwayParams, ball_balance.BallBalanceParams):
        with pytest.raises(ParamError, match="^" + re.escape(f"schedule keys {keys} both name episode ")):
            params.from_dict({"schedule": schedule})
    assert hallway.HallwayParams.from_dict({"schedule": {"3": {"m": 1.0, "b": 0.1}}}).parsed_schedule().scripted == (
        (3, (("m", 1.0), ("b", 0.1))),)
