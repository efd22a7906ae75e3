"""The fuzzy inference system: the paper's test vector, rule numbering, sparse against dense evaluation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rltool.plugins.algos.facl.fis import FIS


def ball_fis() -> FIS:
    return FIS([-3.0, -4.0], [3.0, 4.0], [15, 15])


def test_ball_game_test_vector() -> None:
    idx, phi = ball_fis().fire([0.1, -0.1])
    assert list(idx + 1) == [112, 113, 127, 128]
    assert phi == pytest.approx([0.14667, 0.58667, 0.05333, 0.21333], abs=1e-4)
    assert phi.sum() == pytest.approx(1.0, abs=1e-12)


def test_rule_157_membership_functions() -> None:
    mfs = ball_fis().rule_mfs(157)
    assert mfs[0] == pytest.approx((0.75, 1.125, 1.5))
    assert mfs[1] == pytest.approx((-1.0, -0.5, 0.0))


def test_hallway_layout_has_the_papers_membership_functions() -> None:
    # The paper's MF shapes [12, 14, 16], [1, 2.5, 4], [-4, 0, 4], [1, 2.5, 4]; under this numbering the rule
    # is 2230 (the paper's own numbering calls it 1887; 2230 is in its Table 3 rule set too).
    fis = FIS([0, -3.5, -16, -3.5], [16, 8.5, 16, 8.5], [7, 7, 7, 7])
    assert fis.n_rules == 2401
    assert fis.rule_number([6, 3, 3, 3]) == 2230
    assert fis.rule_mfs(2230) == [
        pytest.approx(m) for m in [(12, 14, 16), (1, 2.5, 4), (-4, 0, 4), (1, 2.5, 4)]
    ]


def test_rule_numbering_first_input_most_significant() -> None:
    fis = FIS([0, 0, 0], [1, 1, 1], [3, 4, 5])
    assert fis.rule_number([0, 0, 0]) == 1
    assert fis.rule_number([0, 0, 1]) == 2
    assert fis.rule_number([0, 1, 0]) == 6
    assert fis.rule_number([1, 0, 0]) == 21
    assert fis.rule_number([2, 3, 4]) == 60 == fis.n_rules
    assert all(fis.rule_number(fis.mf_indices(r)) == r for r in range(1, 61))


def test_inputs_are_clamped_to_the_outer_centres() -> None:
    fis = ball_fis()
    idx, phi = fis.fire([-10.0, 10.0])
    assert list(idx + 1) == [15] and list(phi) == [1.0]  # first MF of x, last MF of ẋ


@st.composite
def fis_and_input(draw: st.DrawFn) -> tuple[FIS, list[float]]:
    d = draw(st.integers(1, 4))
    counts = draw(st.lists(st.integers(2, 6), min_size=d, max_size=d))
    lows = draw(st.lists(st.floats(-10, 0, allow_nan=False), min_size=d, max_size=d))
    spans = draw(st.lists(st.floats(0.5, 20, allow_nan=False), min_size=d, max_size=d))
    x = [draw(st.floats(lo - 5, lo + s + 5, allow_nan=False)) for lo, s in zip(lows, spans, strict=True)]
    return FIS(lows, [lo + s for lo, s in zip(lows, spans, strict=True)], counts), x


@settings(max_examples=200, deadline=None)
@given(fis_and_input())
def test_sparse_firing_equals_dense_firing(case: tuple[FIS, list[float]]) -> None:
    fis, x = case
    idx, phi = fis.fire(x)
    dense = fis.fire_dense(x)
    assert len(idx) <= 2**fis.n_inputs
    assert np.all(phi > 0)
    expected = np.zeros(fis.n_rules)
    expected[idx] = phi
    np.testing.assert_allclose(expected, dense, atol=1e-12)
    consequents = np.linspace(-1, 1, fis.n_rules)
    assert fis.output(consequents, x) == pytest.approx(float(dense @ consequents), abs=1e-12)


def test_rule_mfs_carry_no_rounding_noise_of_the_grid() -> None:
    # territory's heading input over [-π, π] with 5 MFs: the grid arithmetic puts a foot at -4.4e-16, not 0
    fis = FIS([-np.pi], [np.pi], [5])
    feet = [v for r in range(1, 6) for mf in fis.rule_mfs(r) for v in mf]
    assert 0.0 in feet and all(v == 0.0 or abs(v) > 1e-9 for v in feet)
    assert all(not (v == 0.0 and np.signbit(v)) for v in feet)  # no negative zero either
    assert fis.rule_mfs(1)[0] == pytest.approx((-np.pi, -2 * np.pi / 3, -np.pi / 3), abs=1e-12)
    assert fis.rule_mfs(2)[0][2] == 0.0
