"""Export formats: round trips, inert formulas, escaped LaTeX."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rltool.analysis import tables
from rltool.errors import UsageError

EVIL = "=cmd|' /C calc'!A0"


def frame() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "id": [1, 2],
            "name": ["ppo_seed-0", "a2c 100% & #1"],
            "mean": [25.605, -2.7875],
            "sd": [22.0894, math.nan],
            "tags": [["baseline"], [EVIL]],
            "config": [{"lr": 0.001}, {"lr": 0.01, "gamma": 0.99}],
        }
    )


def test_csv_round_trips() -> None:
    df = frame()[["id", "name", "mean", "sd"]]
    back = pd.read_csv(io.StringIO(tables.to_csv(df)))
    pd.testing.assert_frame_equal(back, df)


def test_json_round_trips_with_nested_cells() -> None:
    df = frame()
    back = json.loads(tables.to_json(df))
    assert back[1]["config"] == {"lr": 0.01, "gamma": 0.99}
    assert back[1]["tags"] == [EVIL]
    assert back[1]["sd"] is None
    pd.testing.assert_frame_equal(pd.DataFrame(back).drop(columns=["sd"]), df.drop(columns=["sd"]))


def test_formula_cells_export_inert() -> None:
    df = pd.DataFrame({"tag": [EVIL, "-1.5", "+cmd", "@SUM(A1)", "-x", "plain"], "v": [1, -2, 3, 4, 5, 6]})
    back = pd.read_csv(io.StringIO(tables.to_csv(df)), dtype=str)
    assert back["tag"].tolist() == ["'" + EVIL, "-1.5", "'+cmd", "'@SUM(A1)", "'-x", "plain"]
    assert back["v"].tolist() == ["1", "-2", "3", "4", "5", "6"]  # numbers stay numbers
    # a formula inside a list cell is inert too: the JSON text starts with '['
    assert tables.to_csv(frame()[["tags"]]).splitlines()[2] == '"[""=cmd|\' /C calc\'!A0""]"'


def test_latex_is_booktabs_balanced_and_escaped() -> None:
    tex = tables.to_latex(frame()[["id", "name", "mean"]])
    lines = tex.splitlines()
    assert lines[0] == r"\begin{tabular}{rlr}"
    assert lines[1] == r"\toprule" and lines[3] == r"\midrule" and lines[-2] == r"\bottomrule"
    assert lines[-1] == r"\end{tabular}"
    assert r"ppo\_seed-0" in tex and r"a2c 100\% \& \#1" in tex
    body = lines[4:-2]
    assert all(row.count(" & ") == 2 and row.endswith(r"\\") for row in body)
    assert tex.count("{") - tex.count(r"\{") == tex.count("}") - tex.count(r"\}")
    assert tables.latex_escape("a~b^c\\d$e{f}") == (
        r"a\textasciitilde{}b\textasciicircum{}c\textbackslash{}d\$e\{f\}"
    )


def test_markdown_table() -> None:
    md = tables.to_markdown(pd.DataFrame({"group": ["a|b"], "mean": [25.605]}))
    assert md.splitlines() == ["| group | mean |", "| --- | ---: |", "| a\\|b | 25.605 |"]


def test_whole_and_nearly_whole_floats_read_alike() -> None:
    md = tables.to_markdown(pd.DataFrame({"actor": [-3.0, -2.99999, 2.5, 0.12345]}))
    assert md.splitlines()[2:] == ["| -3.0 |", "| -3.0 |", "| 2.5 |", "| 0.1235 |"]


def test_csv_writes_times_as_iso_text_in_utc() -> None:
    df = pd.DataFrame({"id": [1, 2], "created_at": pd.to_datetime(["2026-12-15 08:01:13.5", None])})
    assert tables.to_csv(df).splitlines() == ["id,created_at", "1,2026-12-15T08:01:13.500000+00:00", "2,"]


def test_parquet_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "t.parquet"
    tables.write(frame(), "parquet", path)
    back = pd.read_parquet(path)
    assert back["config"].tolist()[0] == '{"lr": 0.001}'
    pd.testing.assert_frame_equal(back[["id", "name", "mean"]], frame()[["id", "name", "mean"]])


def test_bad_format_and_parquet_to_stdout() -> None:
    with pytest.raises(UsageError, match="did you mean 'latex'"):
        tables.check_format("latx")
    with pytest.raises(UsageError, match="-o FILE"):
        tables.write(frame(), "parquet", None)


def test_sparkline_bins_and_scales() -> None:
    from rltool.analysis.sparkline import sparkline

    assert sparkline(np.arange(8.0), width=8) == "▁▂▃▄▅▆▇█"
    assert sparkline(np.r_[np.zeros(50), np.ones(50)], width=4) == "▁▁██"
    assert sparkline(np.array([0.5, 0.5]), width=2, lo=0.0, hi=1.0) == "▅▅"
    assert sparkline(np.array([np.nan, 1.0]), width=2) == " ▅"
    assert sparkline(np.zeros(0)) == ""


def test_summary_reports_all_episodes_and_the_last_window_of_training() -> None:
    from rltool.analysis.export import summary_table

    runs = pd.DataFrame({"id": [1], "name": ["r"], "env": ["e"], "algo": ["a"], "seed": [0]})
    train = pd.DataFrame({"run_id": 1, "mode": "train", "agent": "agent", "episode": np.arange(1, 11),
                          "step": np.arange(1, 11) * 5, "return": np.arange(1.0, 11.0), "length": 5,
                          "success": [False] * 6 + [True] * 4, "td_mean": 0.0, "td_std": 1.0})  # fmt: skip
    evaluation = train.head(3).assign(mode="deterministic", **{"return": [7.0, 8.0, 9.0]})
    out = summary_table(runs, pd.concat([train, evaluation]), window=4).set_index("mode")
    assert out.loc["train", "episodes"] == 10 and out.loc["train", "return_mean"] == pytest.approx(5.5)
    assert out.loc["train", "last_n"] == 4 and out.loc["train", "return_last"] == pytest.approx(8.5)
    assert out.loc["train", "success_rate"] == pytest.approx(0.4) and out.loc["train", "success_last"] == 1.0
    assert out.loc["deterministic", "last_n"] == 3 and out.loc["deterministic", "return_last"] == 8.0
    whole = summary_table(runs, train, window=None).iloc[0]
    assert whole["last_n"] == 10 and whole["return_last"] == pytest.approx(5.5)


def test_parquet_keeps_the_stores_naive_times_as_utc(tmp_path: Path) -> None:
    # the store keeps naive UTC; CSV and JSON say +00:00, so Parquet must carry the same instant and zone
    df = pd.DataFrame({"id": [1, 2], "created_at": pd.to_datetime(["2026-12-15 08:01:13.5", None])})
    path = tmp_path / "t.parquet"
    tables.write(df, "parquet", path)
    back = pd.read_parquet(path)
    assert str(back["created_at"].dt.tz) == "UTC"
    assert back["created_at"][0] == pd.Timestamp("2026-12-15T08:01:13.500000+00:00")
    assert pd.isna(back["created_at"][1])
    assert df["created_at"].dt.tz is None  # the caller's frame is left as it was


def test_an_export_cut_short_leaves_the_file_it_was_to_replace(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A Ctrl-C while the new file is written (here half a Parquet file, then the interrupt) leaves the old file
    whole and no temporary file beside it; a whole write replaces it."""
    target = tmp_path / "eps.parquet"
    target.write_bytes(b"OLD")
    df = pd.DataFrame({"episode": [1, 2], "return": [0.5, 1.5]})

    def half_then_interrupt(self, path, **_kw) -> None:  # noqa: ANN001
        Path(path).write_bytes(b"PAR1 half")
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(pd.DataFrame, "to_parquet", half_then_interrupt)
        with pytest.raises(KeyboardInterrupt):
            tables.write(df, "parquet", target)
    assert target.read_bytes() == b"OLD" and sorted(p.name for p in tmp_path.iterdir()) == ["eps.parquet"]
    tables.write(df, "parquet", target)
    assert pd.read_parquet(target)["return"].tolist() == [0.5, 1.5]
    csv = tmp_path / "eps.csv"
    tables.write(df, "csv", csv)
    assert csv.read_text(encoding="utf-8").splitlines() == ["episode,return", "1,0.5", "2,1.5"]
    with pytest.raises(UsageError, match="it is a folder"):
        tables.write(df, "csv", tmp_path)


def test_an_export_through_a_symlink_or_into_a_fifo_writes_what_they_name(tmp_path: Path) -> None:
    """A symlink stays a link and its file (mode kept) gets the table; a FIFO stays a FIFO and its reader gets it."""
    import os
    import stat
    import threading

    df = pd.DataFrame({"episode": [1], "return": [2.5]})
    real, link = tmp_path / "real.csv", tmp_path / "link.csv"
    real.write_text("old\n")
    real.chmod(0o640)
    link.symlink_to(real)
    tables.write(df, "csv", link)
    assert link.is_symlink() and real.read_text().splitlines() == ["episode,return", "1,2.5"]
    assert stat.S_IMODE(real.stat().st_mode) == 0o640
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    got: list[str] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text()))
    reader.start()
    tables.write(df, "csv", fifo)
    reader.join(timeout=10)
    assert got == ["episode,return\n1,2.5\n"] and stat.S_ISFIFO(fifo.stat().st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.csv", "pipe.csv", "real.csv"]
