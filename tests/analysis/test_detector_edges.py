"""Edge cases of the detectors: online ones after a warm-up without spread, and --penalty with --n-changes."""

from __future__ import annotations

import numpy as np
import pytest

from rltool.analysis.changepoints import Bocpd, Cusum, PageHinkley, make_detector
from rltool.errors import UsageError

ONLINE = [Cusum, PageHinkley, Bocpd]
BOTH = "error: give --penalty or --n-changes, not both: --n-changes fixes the number of changes, so no penalty is used"


def step(level: float = 0.3) -> np.ndarray:
    """60 zeros, then 40 samples at ``level``: a change at index 60 after a warm-up with no spread."""
    return np.r_[np.zeros(60), np.full(40, level)]


@pytest.mark.parametrize("cls", ONLINE)
@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e6])
def test_a_constant_warm_up_then_a_level_change_is_signalled_at_the_change(cls: type, scale: float) -> None:
    assert cls().fit(step() * scale).predict() == [60]


@pytest.mark.parametrize("cls", ONLINE)
def test_float_dust_in_and_after_the_warm_up_signals_nothing_before_the_change(cls: type) -> None:
    # a FACL agent's td_std: 0 or ~1e-19 while nothing is learnt, then real values
    dust = np.r_[np.tile([0.0, 1e-19], 25), np.full(10, 3e-19), np.full(40, 0.3)]
    assert cls().fit(dust).predict() == [60]
    assert cls().fit(dust * 1e6).predict() == [60]


@pytest.mark.parametrize("cls", [Cusum, PageHinkley])
def test_a_restart_on_a_constant_level_has_a_noise_unit_too(cls: type) -> None:
    stairs = np.r_[np.zeros(60), np.full(90, 0.3), np.full(100, 0.6)]
    assert cls().fit(stairs).predict() == [60, 150]


@pytest.mark.parametrize("cls", ONLINE)
@pytest.mark.parametrize("level", [0.0, 0.1, -200.0, 1e7 + 0.1])
def test_a_constant_series_has_no_detection(cls: type, level: float) -> None:
    assert cls().fit(np.full(300, level)).predict() == []


@pytest.mark.parametrize("cls", ONLINE)
def test_a_noisy_series_gives_the_same_detections_in_any_units(cls: type) -> None:
    rng = np.random.default_rng(5)
    x = np.r_[rng.normal(0, 1, 200), rng.normal(4, 1, 200)]
    found = cls().fit(x).predict()
    assert found and found[0] in range(200, 210)
    assert cls().fit(x * 1e-13).predict() == found
    assert cls().fit(x * 1e9).predict() == found


def test_make_detector_refuses_a_penalty_with_a_number_of_changes() -> None:
    with pytest.raises(UsageError) as err:
        make_detector("pelt", penalty=3.0, n_changes=1)
    assert f"error: {err.value}" == BOTH
    assert make_detector("pelt", n_changes=1).n_changes == 1


@pytest.fixture
def tiny_run(cli) -> None:
    """A real FACL run of 30 hallway episodes with a change of the hand's mass at episode 15."""
    res = cli("run", "hallway", "facl", "--episodes", "30", "--seed", "1", "--set", 'schedule={"15": {"m": 0.5}}', "-q")
    assert res.exit_code == 0, res.output


def test_analyze_refuses_penalty_with_n_changes(cli, tiny_run) -> None:
    res = cli("analyze", "latest", "--n-changes", "1", "--penalty", "3")
    assert res.exit_code == 2 and res.output.strip() == BOTH
    assert cli("analyze", "latest", "--n-changes", "1").exit_code == 0


def test_export_changes_refuses_penalty_with_n_changes(cli, tiny_run) -> None:
    res = cli("export", "changes", "latest", "--n-changes", "2", "--penalty", "99")
    assert res.exit_code == 2 and res.output.strip() == BOTH
    assert cli("export", "changes", "latest", "--penalty", "99").exit_code == 0
