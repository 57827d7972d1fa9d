"""Interval estimates against values computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from uavbls.report.stats import (
    bootstrap_ci,
    hierarchical_bootstrap_ci,
    iqm,
    probability_of_improvement,
    stratified_bootstrap_ci,
)


def test_iqm_is_the_mean_of_the_middle_half():
    # rliable: scipy.stats.trim_mean(x, 0.25) drops ⌊8/4⌋ = 2 values at each end of 1..8 → mean(3, 4, 5, 6)
    assert iqm(np.arange(1, 9)) == pytest.approx(4.5)
    assert iqm(np.arange(1, 9).reshape(2, 4)) == pytest.approx(4.5)  # over runs × episodes together
    # n = 10: ⌊2.5⌋ = 2 at each end → mean(3..8) = 5.5; an outlier does not move it
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8, 9, 1000]) == pytest.approx(5.5)
    assert iqm([7.0]) == 7.0


def test_probability_of_improvement_known_cases():
    assert probability_of_improvement([1, 2, 3], [0, 0, 0]) == 1.0
    assert probability_of_improvement([0, 0, 0], [1, 2, 3]) == 0.0
    assert probability_of_improvement([1, 2, 3], [1, 2, 3]) == 0.5
    # x = 1: 0; x = 3: beats 2, ties 3 → 1.5; x = 5 and 7: beat both → 2 each; (0 + 1.5 + 2 + 2) / 8
    assert probability_of_improvement([1, 3, 5, 7], [2, 3]) == pytest.approx(5.5 / 8)
    # two tasks (columns): 1 on the first, 0.5 on the second → averaged 0.75
    x = np.array([[2.0, 1.0], [3.0, 2.0]])
    y = np.array([[0.0, 1.0], [1.0, 2.0]])
    assert probability_of_improvement(x, y) == pytest.approx(0.75)
    assert probability_of_improvement(x, y) + probability_of_improvement(y, x) == pytest.approx(1.0)


def test_bootstrap_ci_of_a_constant_is_degenerate():
    interval = bootstrap_ci(np.full(10, 3.25), rng=0)
    assert interval == (3.25, 3.25, 3.25)
    assert hierarchical_bootstrap_ci(np.full((3, 4), -2.0), rng=0) == (-2.0, -2.0, -2.0)
    assert stratified_bootstrap_ci(np.full((4, 2), 1.5), stat=iqm, rng=0) == (1.5, 1.5, 1.5)


def test_bootstrap_ci_covers_the_mean_of_a_normal_sample_about_95_percent_of_the_time():
    rng = np.random.default_rng(123)
    covered = 0
    trials = 300
    for _ in range(trials):
        sample = rng.normal(loc=2.0, scale=1.0, size=40)
        estimate, low, high = bootstrap_ci(sample, n_boot=500, rng=rng)
        assert low <= estimate <= high
        covered += low <= 2.0 <= high
    assert 0.88 <= covered / trials <= 0.99  # the percentile bootstrap slightly undercovers at n = 40


def test_bootstrap_ci_over_rows_gives_one_interval_per_column():
    values = np.array([[0.0, 10.0], [1.0, 10.0], [2.0, 10.0]])
    estimate, low, high = bootstrap_ci(values, rng=0)
    assert estimate == pytest.approx([1.0, 10.0])
    assert low[0] < 1.0 < high[0] and low[1] == high[1] == 10.0
    assert low[0] >= 0.0 and high[0] <= 2.0


def test_stratified_bootstrap_resamples_runs_within_each_task():
    # Each column holds one value per run; resampling within columns keeps every entry of a
    # replicate in its own column, so column 0 (values 0, 1) and column 1 (100, 101) never mix.
    scores = np.array([[0.0, 100.0], [1.0, 101.0]])
    mean_of_columns = stratified_bootstrap_ci(scores, stat=lambda s: float(s[:, 1].min() - s[:, 0].max()), rng=0)
    assert mean_of_columns.low >= 99.0
    # One run: nothing to resample.
    assert stratified_bootstrap_ci(np.array([[1.0, 2.0, 3.0]]), stat=np.mean, rng=0) == (2.0, 2.0, 2.0)


def test_probability_of_improvement_interval_contains_its_estimate():
    rng = np.random.default_rng(0)
    x = rng.normal(1.0, 1.0, size=(5, 8))
    y = rng.normal(0.0, 1.0, size=(5, 8))
    estimate, low, high = stratified_bootstrap_ci(x, y, stat=probability_of_improvement, rng=1)
    assert 0.0 <= low <= estimate <= high <= 1.0
    assert estimate > 0.6
    separated = stratified_bootstrap_ci(x + 10, y, stat=probability_of_improvement, rng=1)
    assert separated == (1.0, 1.0, 1.0)


def test_hierarchical_bootstrap_with_one_run_resamples_episodes():
    scores = np.array([[0.0, 1.0, 2.0, 3.0]])
    estimate, low, high = hierarchical_bootstrap_ci(scores, rng=0)
    assert estimate == 1.5 and low < 1.5 < high


def test_bad_confidence_is_refused():
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_ci([1.0, 2.0], confidence=95)


def test_plateau_is_a_rise_between_the_last_two_windows_below_the_tolerance():
    from uavbls.training.plateau import plateau_reached

    rising = [0, 10, 20, 30, 40, 50]  # windows of 3: means 10 and 40, a rise of 30
    assert not plateau_reached(rising, window=3, tolerance=30)
    assert plateau_reached(rising, window=3, tolerance=30.001)
    assert plateau_reached([5, 9, 7, 6], window=2, tolerance=0.6)  # a fall: means 7 then 6.5, spread 0.5
    assert not plateau_reached([5, 9, 7, 1], window=2, tolerance=0.5)  # a fall, but 7 and 1 are 3 apart
    swinging = [20, 22, 18, 20, -100, 140]  # means 20 and 20, but the last window swings by ±120
    assert plateau_reached(swinging[:4], window=2, tolerance=5) and not plateau_reached(swinging, window=2, tolerance=5)
    assert not plateau_reached([1, 1, 1], window=2, tolerance=100)  # too short for two windows
    assert plateau_reached([-100, 3, 3, 3, 3], window=2, tolerance=1e-9)  # only the last 2·window count
    with pytest.raises(ValueError, match="window=0"):
        plateau_reached([1, 2], window=0, tolerance=1)
