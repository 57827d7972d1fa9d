"""Interval estimates for comparing policies over a few seeds, in numpy only.

Follows Agarwal et al., *Deep RL at the Edge of the Statistical Precipice* (NeurIPS 2021) and
their library rliable (``rliable/metrics.py``, ``rliable/library.py``):

- a score matrix has shape ``(runs, tasks)``; here a "task" column is one held-out evaluation
  episode, which has the same episode seed for every run and every policy, so it is a stratum;
- :func:`iqm` is rliable's ``aggregate_iqm``: the 25 % trimmed mean of all entries (scipy's
  ``trim_mean(x, 0.25, axis=None)``, which drops ⌊n/4⌋ values at each end);
- :func:`probability_of_improvement` is rliable's: the Mann–Whitney U / (n m) of each column,
  P(X > Y) + ½ P(X = Y) over runs, averaged over columns;
- :func:`stratified_bootstrap_ci` resamples runs with replacement within each column
  (rliable's ``StratifiedBootstrap``) and takes percentile intervals.

:func:`bootstrap_ci` is the plain percentile bootstrap of one sample, and
:func:`hierarchical_bootstrap_ci` resamples runs and then episodes within each run, for a mean
whose uncertainty comes from both.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

N_BOOT = 2000


class Interval(NamedTuple):
    """A point estimate with a percentile bootstrap interval."""

    estimate: float | np.ndarray
    low: float | np.ndarray
    high: float | np.ndarray


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _percentiles(replicates: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    if not 0 < confidence < 1:
        raise ValueError(f"confidence={confidence!r} is invalid: must lie in (0, 1)")
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(replicates, [tail, 100 - tail], axis=0)
    return low, high


def _scalar(value):
    return float(value) if np.ndim(value) == 0 else value


def bootstrap_ci(
    values,
    *,
    stat: Callable[..., np.ndarray] = np.mean,
    confidence: float = 0.95,
    n_boot: int = N_BOOT,
    rng: np.random.Generator | int | None = None,
) -> Interval:
    """Percentile bootstrap interval of ``stat`` over the rows of ``values``.

    ``values`` has shape (n,) or (n, k): rows are resampled with replacement and ``stat`` must
    accept ``axis=0`` (``np.mean``, ``np.median``, ...), so a (n, k) input gives k intervals at once
    (e.g. one per point of a learning curve over n seeds).
    """
    values = np.asarray(values, dtype=np.float64)
    if values.shape[0] < 1:
        raise ValueError("bootstrap_ci needs at least one value")
    generator = _rng(rng)
    index = generator.integers(0, values.shape[0], size=(n_boot, values.shape[0]))
    replicates = stat(values[index], axis=1)
    low, high = _percentiles(replicates, confidence)
    return Interval(_scalar(stat(values, axis=0)), _scalar(low), _scalar(high))


def hierarchical_bootstrap_ci(
    scores,
    *,
    confidence: float = 0.95,
    n_boot: int = N_BOOT,
    rng: np.random.Generator | int | None = None,
) -> Interval:
    """Interval of the mean of a (runs, episodes) matrix: resample runs, then episodes within each.

    With one run it is the bootstrap over episodes; with one episode per run, over runs.
    """
    scores = np.atleast_2d(np.asarray(scores, dtype=np.float64))
    n_runs, n_episodes = scores.shape
    generator = _rng(rng)
    runs = generator.integers(0, n_runs, size=(n_boot, n_runs, 1))
    episodes = generator.integers(0, n_episodes, size=(n_boot, n_runs, n_episodes))
    replicates = scores[runs, episodes].mean(axis=(1, 2))
    low, high = _percentiles(replicates, confidence)
    return Interval(float(scores.mean()), float(low), float(high))


def iqm(scores) -> float:
    """Interquartile mean of all entries: the mean of the middle 50 % after sorting, dropping
    ⌊n/4⌋ values at each end (rliable's ``aggregate_iqm``; IQM(1..8) = mean(3..6) = 4.5)."""
    flat = np.sort(np.asarray(scores, dtype=np.float64).ravel())
    if flat.size == 0:
        raise ValueError("iqm needs at least one score")
    cut = int(0.25 * flat.size)
    return float(flat[cut : flat.size - cut].mean())


def _as_matrix(scores) -> np.ndarray:
    """(runs,) → (runs, 1); (runs, tasks) stays."""
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim == 1:
        return scores[:, None]
    if scores.ndim != 2:
        raise ValueError(f"scores must be (runs,) or (runs, tasks), got shape {scores.shape}")
    return scores


def probability_of_improvement(scores_x, scores_y) -> float:
    """P(X > Y) + ½ P(X = Y) between runs of two policies, averaged over tasks (columns).

    Per column it is the Mann–Whitney U statistic of X over Y divided by n_x n_y (rliable's
    ``probability_of_improvement``). Inputs are (runs,) or (runs, tasks) with equal task counts.
    """
    x, y = _as_matrix(scores_x), _as_matrix(scores_y)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"scores_x has {x.shape[1]} tasks but scores_y has {y.shape[1]}")
    greater = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    ties = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return float((greater + 0.5 * ties).mean())


def stratified_bootstrap_ci(
    *score_matrices,
    stat: Callable[..., float],
    confidence: float = 0.95,
    n_boot: int = N_BOOT,
    rng: np.random.Generator | int | None = None,
) -> Interval:
    """Percentile interval of ``stat(*score_matrices)`` under rliable's stratified bootstrap.

    Each matrix is (runs, tasks) (or (runs,), one task); its runs are resampled with replacement
    independently within every task column and independently of the other matrices, e.g.
    ``stratified_bootstrap_ci(scores, stat=iqm)`` or
    ``stratified_bootstrap_ci(x, y, stat=probability_of_improvement)``.
    """
    matrices = [_as_matrix(m) for m in score_matrices]
    if not matrices:
        raise ValueError("stratified_bootstrap_ci needs at least one score matrix")
    generator = _rng(rng)
    samples = []
    for matrix in matrices:
        n_runs, n_tasks = matrix.shape
        index = generator.integers(0, n_runs, size=(n_boot, n_runs, n_tasks))
        samples.append(matrix[index, np.arange(n_tasks)])  # (n_boot, runs, tasks)
    replicates = np.array([stat(*(sample[b] for sample in samples)) for b in range(n_boot)])
    low, high = _percentiles(replicates, confidence)
    return Interval(float(stat(*matrices)), float(low), float(high))
