"""The vectorised bootstrap: rliable's statistics, intervals that do not move with the seed at
50,000 draws, and Holm's procedure."""

import numpy as np
import pytest
from rliable import library, metrics

from ddpp_bench.evidence import stats

RNG = np.random.default_rng(7)
A, B = RNG.normal(0.6, 0.3, 10), RNG.normal(0.4, 0.3, 10)


def test_point_estimates_are_rlibles():
    assert stats.iqm(A) == pytest.approx(metrics.aggregate_iqm(A[:, None]))
    assert stats.probability_of_improvement(A, B) == pytest.approx(
        metrics.probability_of_improvement(A[:, None], B[:, None]))
    ties = np.array([1.0, 1.0, 2.0])
    assert stats.probability_of_improvement(ties, ties) == pytest.approx(0.5)


@pytest.mark.parametrize("estimate", ["iqm", "improvement"])
def test_interval_ends_are_stable_to_a_hundredth_across_bootstrap_seeds(estimate):
    ends = np.array([stats.iqm_interval(A, 50_000, seed)[1:] if estimate == "iqm"
                     else stats.improvement_interval(A, B, 50_000, seed)[1:3] for seed in range(4)])
    assert (ends.max(0) - ends.min(0) <= 0.01 + 1e-9).all(), ends  # P moves on a lattice of 1/200 here


def test_intervals_agree_with_rliables_bootstrap():
    np.random.seed(0)
    _, interval = library.get_interval_estimates({"a": A[:, None]}, lambda x: np.array([metrics.aggregate_iqm(x)]),
                                                 reps=5_000)
    assert stats.iqm_interval(A, 50_000, 0)[1:] == pytest.approx(tuple(interval["a"][:, 0]), abs=0.02)


def test_p_value_matches_the_interval_and_holm_steps_down():
    separated = stats.improvement_interval(A + 1.0, B, 20_000, 0)
    assert separated[:3] == (1.0, 1.0, 1.0) and separated[3] == 0.0
    p, low, high, p_value = stats.improvement_interval(A, B, 20_000, 0)
    assert low < p < high and ((low > 0.5 or high < 0.5) == (p_value < 0.05))
    # the smallest against alpha / 3, the next against alpha / 2, the largest against alpha; the first to fail stops
    assert stats.holm([0.04, 0.01, 0.02]) == [True, True, True]
    assert stats.holm([0.04, 0.01, 0.03]) == [False, True, False]  # 0.03 > 0.025: 0.04 is not tested
    assert stats.holm([0.06, 0.01, 0.02]) == [False, True, True]
    assert stats.holm([0.02, 0.02, 0.02]) == [False, False, False]
