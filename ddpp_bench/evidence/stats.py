"""Interval estimates over seeds, as rliable defines them, bootstrapped in one vectorised draw.

rliable's ``get_interval_estimates`` resamples in a Python loop (through ``arch``), which takes
minutes at the 50,000 draws where its intervals stop moving with the bootstrap seed. Here every
draw is one row of an index array, and each statistic is rliable's own metric applied along
that axis: the IQM is ``scipy.stats.trim_mean(·, 0.25)`` (``rliable.metrics.aggregate_iqm``),
and the probability of improvement is the Mann-Whitney U statistic over n·m
(``rliable.metrics.probability_of_improvement``). The interval is the percentile interval of the
draws, each algorithm's seeds resampled on their own (rliable's stratified bootstrap on one task).

The verdict's p-value is the bootstrap's two-sided one for "P(A > B) = 0.5": twice the share
of draws on the far side of 0.5, so that p < 0.05 exactly when the 95% percentile interval
excludes 0.5. ``holm`` adjusts a family of them (Holm 1979).
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

import numpy as np
from scipy.stats import trim_mean

CONFIDENCE = 0.95
BLOCK = 5_000  # draws per block: bounds the (draws x n x m) comparison array's memory


# Bootstrap draws per interval: below MIN_DRAWS a percentile interval is noise (2 draws can put
# the interval beside its own estimate); above MAX_DRAWS, (draws x seeds^2) floats of the
# improvement bootstrap outgrow a laptop's memory (the default, rliable's, is 50,000).
MIN_DRAWS, MAX_DRAWS = 100, 1_000_000


def check_draws(name: str, draws: int) -> None:
    """A bootstrap's number of draws, refused (ValueError naming the setting) outside
    [MIN_DRAWS, MAX_DRAWS]."""
    if not MIN_DRAWS <= draws <= MAX_DRAWS:
        raise ValueError(f"{name} must be in [{MIN_DRAWS}, {MAX_DRAWS}] (bootstrap draws per interval), got {draws}")


def check_bootstrap_seed(seed: int) -> None:
    if not 0 <= seed < 2**32:
        raise ValueError(f"bootstrap_seed must be in [0, 2**32) (numpy's seeds), got {seed}")


def _percentile_interval(draws: np.ndarray) -> tuple[float, float]:
    low, high = np.percentile(draws, [50 * (1 - CONFIDENCE), 50 * (1 + CONFIDENCE)])
    return float(low), float(high)


def iqm(scores: np.ndarray) -> float:
    return float(trim_mean(np.asarray(scores, dtype=float), 0.25, axis=None))


def iqm_interval(scores: np.ndarray, reps: int, seed: int) -> tuple[float, float, float]:
    """The IQM of ``scores`` (one per seed) and its 95% bootstrap interval: (iqm, low, high)."""
    scores = np.asarray(scores, dtype=float)
    rng = np.random.default_rng(seed)
    draws = trim_mean(scores[rng.integers(len(scores), size=(reps, len(scores)))], 0.25, axis=1)
    return (iqm(scores), *_percentile_interval(draws))


def probability_of_improvement(better: np.ndarray, worse: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 over all pairs of a row of ``better`` and a row of ``worse``
    (the last axis holds the seeds; leading axes are draws)."""
    x, y = np.asarray(better, dtype=float)[..., :, None], np.asarray(worse, dtype=float)[..., None, :]
    return (x > y).mean(axis=(-2, -1)) + 0.5 * (x == y).mean(axis=(-2, -1))


def improvement_interval(better: np.ndarray, worse: np.ndarray, reps: int,
                         seed: int) -> tuple[float, float, float, float]:
    """P(better > worse) over seeds, its 95% bootstrap interval, and the bootstrap p-value of
    P = 0.5: (p_improvement, low, high, p_value)."""
    better, worse = np.asarray(better, dtype=float), np.asarray(worse, dtype=float)
    rng = np.random.default_rng(seed)
    draws = np.empty(reps)
    for start in range(0, reps, BLOCK):
        n = min(BLOCK, reps - start)
        draws[start:start + n] = probability_of_improvement(
            better[rng.integers(len(better), size=(n, len(better)))],
            worse[rng.integers(len(worse), size=(n, len(worse)))])
    p_value = min(1.0, 2 * min((draws <= 0.5).mean(), (draws >= 0.5).mean()))
    return (float(probability_of_improvement(better, worse)), *_percentile_interval(draws), float(p_value))


def holm(p_values: list[float], alpha: float = 1 - CONFIDENCE) -> list[bool]:
    """Which hypotheses Holm's step-down procedure rejects at family-wise error ``alpha``."""
    order = np.argsort(p_values, kind="stable")
    rejected = [False] * len(p_values)
    for rank, i in enumerate(order):
        if p_values[i] > alpha / (len(p_values) - rank):
            break
        rejected[i] = True
    return rejected


def normalizer(task: str, reference: dict):
    """R -> (R - R_random) / (R_planner - R_random), or None without both references."""
    r_rand, r_plan = reference.get((task, "random")), reference.get((task, "planner"))
    if r_rand is None or r_plan is None:
        return None
    return lambda r: (r - r_rand) / (r_plan - r_rand)


@contextmanager
def seeded_bootstrap(seed: int) -> Iterator[None]:
    """rliable 1.2 draws its resampling indices from numpy's global RNG (its ``random_state``
    only reaches arch), so seed that, and restore its state afterwards."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)
