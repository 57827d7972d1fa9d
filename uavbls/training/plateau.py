"""The plateau rule: when a run's held-out evaluation curve has flattened (``train.plateau_window``,
``train.plateau_tolerance``). Budgets count evaluations, never seconds."""

from __future__ import annotations

import numpy as np


def plateau_reached(values, window: int, tolerance: float) -> bool:
    """Whether a learning curve has flattened: the mean of its last ``window`` values exceeds the
    mean of the ``window`` values before them by less than ``tolerance`` (a fall counts too), and
    those last values stay close together (standard deviation below ``tolerance``), so that a
    curve that swings is not taken for flat on average. False while the curve has fewer than
    ``2 · window`` values."""
    if window < 1:
        raise ValueError(f"window={window!r} must be an integer >= 1")
    values = np.asarray(values, dtype=float)
    if len(values) < 2 * window:
        return False
    last, before = values[-window:], values[-2 * window : -window]
    return bool(last.mean() - before.mean() < tolerance and last.std() < tolerance)
