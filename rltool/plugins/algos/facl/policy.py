"""A FACL policy's consequents (both agents' actor and critic, the switches' too) and where to find them.

Files are ``.npz`` archives: ``agents``, ``actor`` and ``critic`` of shape (n_agents, n_rules), optionally
``switch_actor`` and ``switch_critic`` of shape (n_switches, n_switch_rules). A run's final consequents are
registered as an artifact of kind :data:`FINAL_KIND`; :func:`final_consequents_path` is the one place that
asks the store for them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from rltool.errors import ParamError

SNAPSHOT_KIND = "consequents"
FINAL_KIND = "consequents-final"


@dataclass
class FACLPolicy:
    """Consequent parameters of the two low-level agents and, when trained, of the learning switches."""

    agents: tuple[str, ...]
    actor: np.ndarray
    critic: np.ndarray
    switch_actor: np.ndarray | None = None
    switch_critic: np.ndarray | None = None

    def save(self, path: str) -> None:
        """Write the consequents to an ``.npz`` file."""
        arrays: dict[str, Any] = {"agents": np.array(self.agents), "actor": self.actor, "critic": self.critic}
        if self.switch_actor is not None and self.switch_critic is not None:
            arrays["switch_actor"] = self.switch_actor
            arrays["switch_critic"] = self.switch_critic
        with open(path, "wb") as f:
            np.savez(f, **arrays)

    def rule_table(self, agent: int, rules: list[int]) -> list[tuple[int, float, float]]:
        """(1-based rule, actor, critic) rows of one agent, e.g. for before/after tables."""
        return [(r, float(self.actor[agent, r - 1]), float(self.critic[agent, r - 1])) for r in rules]


def load_consequents(path: str) -> FACLPolicy:
    """Read a policy written by :meth:`FACLPolicy.save`."""
    try:
        with np.load(path) as data:
            return FACLPolicy(
                agents=tuple(str(a) for a in data["agents"]),
                actor=np.array(data["actor"], dtype=np.float64),
                critic=np.array(data["critic"], dtype=np.float64),
                switch_actor=np.array(data["switch_actor"]) if "switch_actor" in data else None,
                switch_critic=np.array(data["switch_critic"]) if "switch_critic" in data else None,
            )
    except (OSError, KeyError, ValueError) as exc:
        # numpy's own words about another kind of file's bytes (pickled data...) would only mislead
        reason = (str(exc) if str(path).endswith(".npz") else
                  "not an .npz archive of consequents (a FACL run saves its own as final.npz; or give a run id)")
        raise ParamError(f"cannot read FACL consequents from '{path}': {reason}") from None


def final_consequents_path(ctx: Any, ref: str) -> str:
    """The final consequents of run ``ref`` (id, name or ``latest``), or ``ref`` itself when it is a file."""
    return resolve_consequents(ctx, ref)[0]


def resolve_consequents(ctx: Any, ref: str) -> tuple[str, int | None]:
    """The final consequents file of run ``ref`` and that run's id; ``(ref, None)`` when ``ref`` is a file."""
    if ref.endswith(".npz") or os.path.isfile(ref):
        if not os.path.isfile(ref):
            raise ParamError(f"init file '{ref}' does not exist")
        return ref, None
    if os.path.isdir(ref):
        raise ParamError("it is a directory; give a run id or name, or an .npz file of consequents")
    store = getattr(ctx, "store", None)
    if store is None:
        raise ParamError(f"cannot look up run '{ref}': this run context has no store; give an .npz path")
    from rltool.store import read

    run_id = read.resolve_run(store, ref)
    rows = read.artifacts(store, run_id, kind=FINAL_KIND)
    if rows.empty:
        raise ParamError(_no_final_message(read.run(store, run_id), run_id))
    return read.verified_file(rows.iloc[-1]), run_id


#: Why a run has no final consequents, by its status (a completed FACL run always saves them).
_ENDED_EARLY = {
    "crashed": "crashed before saving its final consequents",
    "failed": "failed before saving its final consequents",
    "interrupted": "was interrupted before saving its final consequents",
    "running": "is still running: its final consequents are saved when it ends",
}


def _no_final_message(row: Any, run_id: int) -> str:
    """Why run ``run_id`` has no final consequents: how it ended, or that it was not a FACL run."""
    algo, status = str(row["algo"]), str(row["status"])
    if not algo.startswith("facl"):
        return f"run {run_id} is a {algo} run, not a FACL one: it has no FACL consequents"
    if status in _ENDED_EARLY:
        return f"run {run_id} {_ENDED_EARLY[status]}"
    return f"run {run_id} ({algo}, {status}) saved no final FACL consequents (artifact '{FINAL_KIND}')"


def check_shape(policy: FACLPolicy, n_agents: int, n_rules: int, ref: str) -> None:
    """Refuse consequents made for another game or FIS layout."""
    if policy.actor.shape != (n_agents, n_rules) or policy.critic.shape != (n_agents, n_rules):
        raise ParamError(
            f"consequents from '{ref}' have shape {policy.actor.shape}; "
            f"this game's FIS needs ({n_agents}, {n_rules})"
        )
