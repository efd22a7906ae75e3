"""Figures are written as readable PNGs (opened and looked at while developing), or PDF/SVG by the suffix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rltool.analysis.figures import curves_figure, profile_figure, rules_figure
from rltool.errors import UsageError

PNG = b"\x89PNG\r\n\x1a\n"


def runs_and_episodes(n_seeds: int = 3) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """Two algorithms, seeds of unequal length, TD spread jumping at the true changes 301 and 701."""
    rng = np.random.default_rng(2)
    runs, rows = [], []
    for k, algo in enumerate(("facl", "facl-adaptive")):
        for s in range(n_seeds):
            rid = len(runs) + 1
            runs.append({"id": rid, "name": f"{algo}-{s}", "env": "hallway", "algo": algo, "seed": s})
            n = 1000 - 40 * s
            ep = np.arange(1, n + 1)
            level = np.where(ep < 301, 1.0, np.where(ep < 701, 3.0, 1.5))
            ret = (
                50 * (1 - np.exp(-ep / (150 + 100 * k)))
                - 15 * ((ep >= 301) & (ep < 340))
                + rng.normal(0, 4, n)
            )
            rows.append(
                pd.DataFrame(
                    {
                        "run_id": rid,
                        "mode": "train",
                        "agent": "agent",
                        "episode": ep,
                        "step": ep * 50,
                        "return": ret,
                        "length": 50,
                        "td_std": level + rng.normal(0, 0.4, n),
                        "td_mean": rng.normal(0, 0.1, n),
                        "learning": pd.array(np.isin(ep, np.r_[303:320, 705:712]), dtype="boolean"),
                        "success": pd.array(ret > 25, dtype="boolean"),
                    }
                )
            )
    events = pd.DataFrame(
        {
            "run_id": 1,
            "mode": "train",
            "episode": [301, 701],
            "agent": [None, None],
            "kind": "change",
            "data": [{}, {}],
        }
    )
    return pd.DataFrame(runs), pd.concat(rows, ignore_index=True), events


def test_learning_curves_png(tmp_path: Path) -> None:
    runs, episodes, events = runs_and_episodes()
    out = curves_figure(runs, episodes, events, tmp_path / "curves.png")
    data = out.read_bytes()
    assert data.startswith(PNG) and len(data) > 20_000


def test_single_run_curves_show_learning_and_detections(tmp_path: Path) -> None:
    runs, episodes, events = runs_and_episodes(1)
    one = runs.iloc[[0]]
    out = curves_figure(one, episodes[episodes["run_id"] == 1], events, tmp_path / "one.png")
    assert out.read_bytes().startswith(PNG)


def test_rule_heatmap_and_profile_png(tmp_path: Path) -> None:
    runs, episodes, events = runs_and_episodes()
    ep = np.arange(1, 1001)
    rules = pd.DataFrame(
        {
            "run_id": 1,
            "mode": "train",
            "agent": "agent",
            "episode": np.tile(ep, 3),
            "rule": np.repeat(["12", "157", "1838"], 1000),
            "n_fired": np.r_[np.full(1000, 5), (ep >= 301) * 40, (ep < 701) * 10],
            "strength_sum": 1.0,
        }
    )
    rules = rules[rules["n_fired"] > 0]
    assert rules_figure(rules, episodes[episodes["run_id"] == 1], events, tmp_path / "r.png").exists()
    assert profile_figure(runs, episodes, tmp_path / "p.png").read_bytes().startswith(PNG)


def test_plot_writes_pdf_and_svg_and_refuses_other_suffixes_and_empty_rules(tmp_path: Path) -> None:
    runs, episodes, events = runs_and_episodes(1)
    assert curves_figure(runs, episodes, events, tmp_path / "c.pdf").read_bytes()[:5] == b"%PDF-"
    svg = curves_figure(runs, episodes, events, tmp_path / "c.SVG").read_text(encoding="utf-8")
    assert "<svg" in svg[:1000] and "</svg>" in svg[-100:]
    with pytest.raises(UsageError, match=r"cannot tell the figure format of 'c\.jpg': give a file ending in \.png, "
                                         r"\.pdf or \.svg"):  # fmt: skip
        curves_figure(runs, episodes, events, tmp_path / "c.jpg")
    with pytest.raises(UsageError, match="no rule firings"):
        rules_figure(
            pd.DataFrame(columns=["mode", "agent", "episode", "rule", "n_fired"]),
            episodes,
            events,
            tmp_path / "r.png",
        )


def _logged() -> tuple[pd.DataFrame, pd.DataFrame]:
    runs = pd.DataFrame({"id": [1, 2, 3], "name": ["a", "b", "c"], "env": "e", "algo": ["ppo", "ppo", "a2c"],
                         "seed": [0, 1, 0]})  # fmt: skip
    rows = [(1, "eval/stochastic_return", s, v) for s, v in ((0, 10.0), (100, 20.0), (200, 40.0))]
    rows += [(2, "eval/stochastic_return", s, v) for s, v in ((0, 30.0), (100, 40.0), (200, 60.0), (300, 90.0))]
    rows += [(1, "eval/deterministic_return", s, v) for s, v in ((0, 1.0), (200, 2.0))]
    rows += [(3, "train/loss", 50, 0.5)]
    return runs, pd.DataFrame(rows, columns=["run_id", "key", "step", "value"])


def test_a_metric_is_drawn_per_group_on_the_common_step_range(tmp_path: Path) -> None:
    from rltool.analysis.figures import metric_groups, metrics_figure

    runs, logged = _logged()
    data = logged[logged["key"] == "eval/stochastic_return"]
    (ppo,) = metric_groups(runs, data, n_points=5)
    assert ppo.label == "ppo" and ppo.grid.tolist() == [0.0, 50.0, 100.0, 150.0, 200.0]  # run 2's 300 is cut
    assert ppo.values.mean(axis=0).tolist() == [20.0, 25.0, 30.0, 40.0, 50.0]
    notes: list[str] = []
    out = metrics_figure(runs, logged, tmp_path / "m.png", key="eval/stochastic_return", notes=notes)
    assert out.read_bytes()[:8] == PNG and notes == ["run 3 logged no 'eval/stochastic_return'"]
    notes.clear()  # default key: the deterministic evaluation return first
    metrics_figure(runs, logged, tmp_path / "d.png", notes=notes)
    assert notes == ["runs 2, 3 logged no 'eval/deterministic_return'"]
    with pytest.raises(UsageError, match="no run logged metric 'eval/stochastic_retrn'; did you mean "
                                         "'eval/stochastic_return'"):  # fmt: skip
        metrics_figure(runs, logged, tmp_path / "x.png", key="eval/stochastic_retrn")
    with pytest.raises(UsageError, match=r"name the metric with --key \(logged: train/loss\)"):
        metrics_figure(runs, logged[logged["run_id"] == 3], tmp_path / "x.png")


def test_learning_on_a_step_axis_shades_whole_episodes() -> None:
    from rltool.analysis.plots import _spans

    ends = np.array([10.0, 25.0, 30.0, 42.0])  # each episode's last step
    on = np.array([False, True, True, False])
    assert _spans(np.arange(1.0, 5.0), on) == [(1.5, 3.5)]  # episodes 2-3, half an episode either side
    assert _spans(ends, on, np.r_[0.0, ends[:-1]]) == [(10.0, 30.0)]  # from where episode 2 began to episode 3's end
