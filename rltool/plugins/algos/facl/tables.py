"""FACL's export table ``consequents``: rule consequents before and after each change of the dynamics.

The paper's Table 3 lists, for a set of rules that fire near the end of the hallway, each rule's MFs and
its actor consequent before and after a change. A FACL run saves the consequents at every change
(artifact ``consequents``, episode = the last one before the change) and at the end (``consequents-final``);
this table pairs each snapshot with the next one.

    rltool export consequents RUN [--opt rules=172,173 | --opt top=16] [--opt agent=agent_0] -f md
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from rltool.errors import UsageError
from rltool.plugins.algos.facl.fis import FIS
from rltool.plugins.algos.facl.games import fuzzy_game, game_fis
from rltool.plugins.algos.facl.policy import FINAL_KIND, SNAPSHOT_KIND, load_consequents

OPTIONS = ("rules", "top", "agent")
#: The consequent columns: float64 in every row.
_VALUES = ("actor_before", "actor_after", "actor_change", "critic_before", "critic_after")


def run_fis(run: Mapping[str, Any]) -> FIS:
    """The FIS a stored FACL run used: its game's partition, with the run's ``mfs`` override."""
    from rltool import registry

    env_params = registry.get("env", str(run["env"])).load().Params.from_dict(dict(run["env_params"] or {}))
    mfs = (run["algo_params"] or {}).get("mfs")
    return game_fis(fuzzy_game(env_params).defaults, None if mfs is None else int(mfs))


def _options(options: Mapping[str, str], n_rules: int) -> tuple[list[int] | None, int, str | None]:
    unknown = sorted(set(options) - set(OPTIONS))
    if unknown:
        raise UsageError(f"consequents: unknown option(s) {', '.join(unknown)}; valid: {', '.join(OPTIONS)}")
    rules = None
    if options.get("rules"):
        try:
            rules = [int(r) for r in options["rules"].replace(" ", "").split(",") if r]
        except ValueError:
            raise UsageError(f"consequents: rules={options['rules']!r}: expected rule numbers, e.g. 112,113") from None
        bad = [r for r in rules if not 1 <= r <= n_rules]
        if bad:
            raise UsageError(f"consequents: rule(s) {bad} out of range 1..{n_rules}")
        if "top" in options:
            raise UsageError("consequents: --opt rules=... and --opt top=... do not go together: top picks how many "
                             "of the rules that moved most to list, rules names the rules to list")
    try:
        top = int(options.get("top", "16"))
    except ValueError:
        raise UsageError(f"consequents: top={options['top']!r}: expected a whole number") from None
    if top < 1:
        raise UsageError(f"consequents: top={top}: must be ≥ 1 (how many of the rules that moved most to list per "
                         "change and agent)")  # fmt: skip
    return rules, top, options.get("agent") or None


def consequents_table(run: Mapping[str, Any], artifacts: pd.DataFrame, options: Mapping[str, str]) -> pd.DataFrame:
    """Per change and agent: the chosen rules (default: the ``top`` whose actor moved most), their MFs (lo, centre,
    hi per input), actor and critic consequents before the change and at the next snapshot (or the end)."""
    fis = run_fis(run)
    rules_opt, top, agent_opt = _options(options, fis.n_rules)
    snaps = artifacts[artifacts["kind"] == SNAPSHOT_KIND].sort_values("episode")
    final = artifacts[artifacts["kind"] == FINAL_KIND]
    if snaps.empty:
        raise UsageError(
            f"run {run['id']} stored no consequents snapshots: they are saved at each change of the env's "
            "dynamics (a `schedule`), unless `snapshots = false`"
        )
    points = [(int(r.episode), str(r.path)) for r in snaps.itertuples()]
    if not final.empty:
        points.append((int(final["episode"].iloc[-1]), str(final["path"].iloc[-1])))
    policies = [(episode, load_consequents(path)) for episode, path in points]  # each file read once
    agents = policies[0][1].agents
    if agent_opt is not None and agent_opt not in agents:
        raise UsageError(f"consequents: agent={agent_opt!r}: valid: {', '.join(agents)}")
    rows = []
    for (ep_before, before), (ep_after, after) in zip(policies, policies[1:], strict=False):
        for a, agent in enumerate(agents):
            if agent_opt is not None and agent != agent_opt:
                continue
            moved = after.actor[a] - before.actor[a]
            if rules_opt is not None:
                chosen = rules_opt
            else:
                order = np.argsort(-np.abs(moved), kind="stable")[:top]
                chosen = [int(i) + 1 for i in order if moved[i] != 0.0]
            for rule in chosen:
                i = rule - 1
                rows.append({
                    "change_at": ep_before + 1, "next_snapshot": ep_after, "agent": agent, "rule": rule,
                    "mfs": " ".join(f"[{lo:g}, {c:g}, {hi:g}]" for lo, c, hi in fis.rule_mfs(rule)),
                    "actor_before": float(before.actor[a, i]), "actor_after": float(after.actor[a, i]),
                    "actor_change": float(moved[i]),
                    "critic_before": float(before.critic[a, i]), "critic_after": float(after.critic[a, i]),
                })  # fmt: skip
    if not rows and rules_opt is None and len(policies) > 1:
        who = f"agent {agent_opt}" if agent_opt is not None else "any agent"
        raise UsageError(f"no consequent of {who} changed across the stored snapshots of run {run['id']} (learning "
                         "was off, or the agent is frozen); name rules with --opt rules=... to list them anyway")
    table = pd.DataFrame(rows, columns=["change_at", "next_snapshot", "agent", "rule", "mfs", *_VALUES])
    # typed even when empty, so that the tables of several runs concatenate to the same dtypes
    ints = dict.fromkeys(("change_at", "next_snapshot", "rule"), "int64")
    return table.astype({**ints, **dict.fromkeys(_VALUES, "float64")})
