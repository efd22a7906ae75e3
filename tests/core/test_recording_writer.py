"""A batch the database refuses for a value in it: the writer stores every other row and names the refused ones,
once, in the caller (not in a thread nobody reads, and not only at close)."""

from __future__ import annotations

import time

import pytest

from rltool.errors import RunFailed
from rltool.store import read
from rltool.store.runs import create_run
from rltool.store.writer import StoreWriter


def _run(store) -> int:  # noqa: ANN001
    return create_run(store, name="t", env="e", algo="a", seed=0, config={}, env_params={}, algo_params={},
                      versions={}, tags=[])  # fmt: skip


def _episode(run_id: int, ep: int, ret: float | None = 1.0) -> tuple:
    return (run_id, "train", "agent", ep, 3 * ep, ret, 3, 0, None, None, None, None, None, None, None, True, 0.1, None)


def test_a_refused_row_is_left_out_and_every_other_row_of_its_batch_is_stored(store) -> None:
    run_id = _run(store)
    writer = StoreWriter(store, run_id=run_id, background=False)
    rows = [_episode(run_id, 1), _episode(run_id, 2), _episode(run_id, 3, ret=None), _episode(run_id, 4)]
    writer.add_many("episodes", [*rows, _episode(run_id, 2)])  # 3: NOT NULL; the second 2: unique
    writer.add_many("metrics", [(run_id, 3, "loss", 0.5), (run_id, 6, "loss", 0.25)])
    writer.add("events", (run_id, "train", 2, None, "change", '{"m": 0.5}'))
    writer.add_rules((run_id, "train", "agent", 1), ["wall"], [2, 1], [1.0])  # the arrays do not line up
    assert writer.flush() == 6
    assert read.episodes(store, run_id)["episode"].tolist() == [1, 2, 4]
    assert read.metrics(store, run_id)["value"].tolist() == [0.5, 0.25] and len(read.events(store, run_id)) == 1
    first = r"^the rule firings of episode 1 of agent 'agent' \(train\) and 2 more rows could not be stored: "
    with pytest.raises(RunFailed, match=first + r"rule totals: 1 ids, 2 counts, 1 sums; every other row was stored$"):
        writer.add("metrics", (run_id, 9, "loss", 0.125))  # the next call names them; its own row is kept
    writer.close()  # said once: closing raises nothing more
    assert read.metrics(store, run_id)["value"].tolist() == [0.5, 0.25, 0.125]


def test_rows_refused_in_the_writer_thread_are_named_at_the_next_add(store) -> None:
    run_id = _run(store)
    writer = StoreWriter(store, run_id=run_id, interval_s=0.05)
    writer.add_many("metrics", [(run_id, 3, None, 0.5), (run_id, 6, "loss", 0.25)])
    deadline = time.monotonic() + 20.0
    while writer.rows_written < 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert writer.rows_written == 1
    with pytest.raises(RunFailed, match=r"^metric None at step 3 \(value 0.5\) could not be stored: NOT NULL "
                                        r"constraint failed: metrics.key; every other row was stored$"):  # fmt: skip
        writer.add("metrics", (run_id, 9, "loss", 0.125))
    writer.close()
    assert read.metrics(store, run_id)["step"].tolist() == [6, 9]


def test_rows_refused_by_the_final_flush_are_raised_by_close(store) -> None:
    run_id = _run(store)
    writer = StoreWriter(store, run_id=run_id, background=False, batch_rows=100)
    writer.add("episodes", _episode(run_id, 1, ret=None))
    writer.add("episodes", _episode(run_id, 2))
    with pytest.raises(RunFailed, match=r"^episode 1 of agent 'agent' \(train\) could not be stored: NOT NULL "
                                        r"constraint failed: episodes.return"):  # fmt: skip
        writer.close()
    assert read.episodes(store, run_id)["episode"].tolist() == [2]


def test_a_drain_at_the_end_of_a_run_stores_every_episode_and_leaves_the_failure_to_close(store) -> None:
    from rltool.recorder import EnvSide, EpisodeRecorder

    run_id = _run(store)
    writer = StoreWriter(store, run_id=run_id, background=False)
    rec = EpisodeRecorder(writer, run_id, wait_for_algo=True)
    writer.add("metrics", (run_id, 3, None, 0.5))
    writer.flush()  # refused; the next add would say so
    rec.env_end("agent", 0, EnvSide(ret=2.0, length=2))
    rec.env_end("agent", 0, EnvSide(ret=4.0, length=4))
    rec.drain()  # the run's end: both episodes get out, no exception half-way
    with pytest.raises(RunFailed, match=r"^metric None at step 3 \(value 0.5\) could not be stored"):
        writer.close()
    assert read.episodes(store, run_id)["return"].tolist() == [2.0, 4.0]


def test_a_flush_interrupted_before_its_commit_puts_every_row_back_for_the_retry(store) -> None:
    class InterruptedOnce(list):
        """Rule ids whose first encoding is cut short by a Ctrl-C."""

        calls = 0

        def tolist(self) -> list:
            InterruptedOnce.calls += 1
            if InterruptedOnce.calls == 1:
                raise KeyboardInterrupt
            return list(self)

    run_id = _run(store)
    writer = StoreWriter(store, run_id=run_id, background=False)
    writer.add_many("episodes", [_episode(run_id, 1), _episode(run_id, 2)])
    writer.add_rules((run_id, "train", "agent", 1), InterruptedOnce(["wall"]), [2], [1.5])
    with pytest.raises(KeyboardInterrupt):
        writer.flush()
    assert writer.rows_written == 0 and len(writer._buffers["episodes"]) == 2 and len(writer._blocks) == 1
    assert writer.flush() == 3
    writer.close()
    assert read.episodes(store, run_id)["episode"].tolist() == [1, 2]
    assert read.rule_firings(store, run_id)[["rule", "n_fired"]].values.tolist() == [["wall", 2]]
