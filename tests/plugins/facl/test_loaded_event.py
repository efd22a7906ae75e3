"""A FACL run started from another run's consequents says which file it loaded, with its checksum."""

from __future__ import annotations

from rltool.runner import RunSpec, execute
from rltool.store import read
from rltool.store.runs import sha256_of


def test_init_from_records_the_file_it_resolved_to(store) -> None:
    first = execute(store, RunSpec(env="hallway", algo="facl", episodes=2, seed=1, name="pre"))
    second = execute(store, RunSpec(env="hallway", algo="facl", episodes=2, seed=1, overrides={"init_from": "pre"}))
    final = read.artifacts(store, first.run_id, kind="checkpoint")["path"].iloc[-1]
    events = read.events(store, second.run_id, kind="loaded")
    assert events["data"].tolist() == [{"param": "init_from", "ref": "pre", "path": final, "sha256": sha256_of(final)}]
    assert events["episode"].tolist() == [1]
