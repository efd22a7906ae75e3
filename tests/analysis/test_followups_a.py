"""Offline detectors' noise floor in the series' own scale; BOCPD on a two-valued (success) series."""

from __future__ import annotations

import numpy as np
import pytest

from rltool.analysis.changepoints import Binseg, Bocpd, KernelCPD, Pelt, PeltL2, robust_sigma

LEVELS = np.repeat([0.001, 0.003, 0.002], 100)  # small values: a spread of 1e-12 once multiplied by 1e-9
NOISY = LEVELS + np.random.default_rng(0).normal(0, 5e-5, 300)


@pytest.mark.parametrize("cls", [Pelt, PeltL2, Binseg, KernelCPD])
@pytest.mark.parametrize("series", [NOISY, LEVELS], ids=["noisy", "noise-free"])
def test_offline_changes_do_not_depend_on_the_series_units(cls, series) -> None:
    for scale in (1.0, 1e-9, 1e9):
        assert cls().fit(series * scale).predict() == [100, 200], scale


def test_robust_sigma_scales_with_the_series() -> None:
    for x in (NOISY, LEVELS, np.full(50, 3.0)):
        assert robust_sigma(x * 1e-9)[0] == pytest.approx(robust_sigma(x)[0] * 1e-9, rel=1e-9)
    assert robust_sigma(np.zeros(50))[0] == 1.0  # all zeros: every standardised value is 0 whatever the unit


def _success(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    drop = np.concatenate([rng.random(300) < 0.9, rng.random(300) < 0.4]).astype(float)
    after_constant = np.concatenate([np.ones(100), rng.random(500) < 0.8]).astype(float)
    steady = (rng.random(1000) < 0.7).astype(float)
    return drop, after_constant, steady


def test_bocpd_signals_a_success_drop_once() -> None:
    drop, after_constant, steady = _success(1)
    det = Bocpd().fit(drop)
    assert det.model_ == "bernoulli" and det.predict() == [304]  # p 0.9 -> 0.4 at 300
    # Success in each of the first 100 episodes, then 1 in 5 fails (the first failure: episode 103).
    assert np.flatnonzero(after_constant == 0)[0] == 103
    assert Bocpd().fit(after_constant).predict() == [103]
    assert Bocpd().fit(steady).predict() == []
    assert Bocpd().fit(drop * 500.0 - 7.0).predict() == [304]  # any two values, not only 0 and 1


def test_bocpd_keeps_the_gaussian_model_for_other_series() -> None:
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(0, 1, 300), rng.normal(4, 1, 300)])
    det = Bocpd().fit(x)
    assert det.model_ == "normal" and det.predict()[0] == 301
