"""``rltool plugins``: every parameter's doc and range printed as checked; ``--check`` fails on a broken plugin."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rltool.cli.main import app


def test_docs_with_brackets_are_printed_as_text_not_markup() -> None:
    def shown(name: str) -> str:
        return CliRunner().invoke(app, ["plugins", "show", name], env={"COLUMNS": "400"}).output

    assert "[lo, hi] of the TD-mean input" in shown("facl-adaptive")
    assert "ranges: {m: [lo, hi], b: [lo, hi]}" in shown("hallway")


def test_ranges_are_shown_as_the_errors_state_them() -> None:
    out = CliRunner().invoke(app, ["plugins", "show", "ppo"], env={"COLUMNS": "400"}).output
    (line,) = [ln for ln in out.splitlines() if "│ eval_freq " in ln]
    assert "keeping the best (≥ 0)" in line
    res = CliRunner().invoke(app, ["run", "CartPole-v1", "ppo", "--set", "eval_freq=-1"])
    assert res.exit_code == 2 and "eval_freq=-1 for ppo is out of range; it must be ≥ 0" in res.output


@pytest.mark.parametrize(
    ("algo", "name"),
    [("facl-adaptive", "switch_a"), ("facl-adaptive", "switch_d"), ("facl-threshold", "threshold_mean"),
     ("facl-threshold", "threshold_std")],
)  # fmt: skip
def test_a_lower_bound_the_run_refuses_is_shown_as_exclusive(algo: str, name: str) -> None:
    out = CliRunner().invoke(app, ["plugins", "show", algo], env={"COLUMNS": "400"}).output
    (line,) = [ln for ln in out.splitlines() if f"│ {name} " in ln]
    assert line.rstrip(" │").endswith("(> 0.0)"), line
    res = CliRunner().invoke(app, ["run", "hallway", algo, "--set", f"{name}=0"])
    assert res.exit_code == 2 and f"{name}=0 for {algo} is out of range; it must be > 0" in res.output


def _broken_plugin_dir(tmp_path: Path) -> Path:
    """A real installed distribution (dist-info on the path) whose env entry point names a missing module."""
    info = tmp_path / "brokenplug-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: brokenplug\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[rltool.envs]\nbrokenenv = brokenplug_nothere:Nope\n")
    return tmp_path


def _plugins(args: list[str], path: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(path), "COLUMNS": "300"}
    return subprocess.run([sys.executable, "-m", "rltool", "plugins", *args], capture_output=True, text=True,
                          env=env, timeout=120)  # fmt: skip


def test_plugins_check_fails_when_a_plugin_is_broken(tmp_path: Path) -> None:
    path = _broken_plugin_dir(tmp_path)
    res = _plugins(["--check", "--kind", "env"], path)
    assert res.returncode == 1, res.stdout + res.stderr
    (row,) = [ln for ln in res.stdout.splitlines() if "brokenenv" in ln]
    assert "broken" in row and "ModuleNotFoundError" in row  # the table is still printed
    assert "hallway" in res.stdout and "1 plugin broken: env brokenenv" in res.stderr
    as_json = _plugins(["--check", "--kind", "env", "--json"], path)
    assert as_json.returncode == 1
    assert {r["name"]: r["status"] for r in json.loads(as_json.stdout)}["brokenenv"] == "broken"
    assert _plugins(["--kind", "env"], path).returncode == 0  # listing imports nothing, so nothing is broken yet


def test_plugins_check_passes_when_every_plugin_loads() -> None:
    res = CliRunner().invoke(app, ["plugins", "--check", "--kind", "algo"])
    assert res.exit_code == 0 and "broken" not in res.output


def test_detector_parameters_name_the_option_that_sets_them() -> None:
    out = CliRunner().invoke(app, ["plugins", "show", "cusum"], env={"COLUMNS": "400"}).output
    assert "set with --detector-opt drift=VALUE" in out and "set with --penalty" in out
    res = CliRunner().invoke(app, ["plugins", "show", "bocpd"], env={"COLUMNS": "400"})
    assert "set with --detector-opt expected_run=VALUE" in res.output and "Python API" not in res.output


def test_a_plugin_described_by_its_docstring_gets_its_whole_first_paragraph(cli) -> None:
    """The first line alone cut pelt's description mid-sentence ('... per segment): the exact')."""
    from rltool import registry

    assert registry.get("detector", "pelt").description() == (
        "PELT (Killick et al. 2012) with a Gaussian cost (mean and variance per segment): the exact optimal "
        "segmentation for a penalty.")
