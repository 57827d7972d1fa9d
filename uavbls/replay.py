"""Replay buffers: uniform, or prioritized (PER) on TorchRL's sum-tree with a plain-torch fallback."""

from __future__ import annotations

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from uavbls.config import ReplayConfig
from uavbls.replay_sampler import make_prioritized_sampler


def make_replay_buffer(replay: ReplayConfig, kind: str, *, batch_size: int, device: torch.device) -> TensorDictReplayBuffer:
    """A buffer of ``replay.capacity`` transitions on ``device``.

    ``kind="prioritized"`` is what ``TensorDictPrioritizedReplayBuffer`` builds (a
    ``TensorDictReplayBuffer`` around TorchRL's ``PrioritizedSampler``, priority key ``td_error``),
    with the sampler chosen by ``replay.sum_tree`` so that a machine where TorchRL's compiled
    sum-tree does not load falls back to the plain-torch sampler. Samples carry the importance
    weights as ``priority_weight``, which TorchRL's losses apply.
    """
    storage = LazyTensorStorage(replay.capacity, device=device)
    if kind == "uniform":
        return TensorDictReplayBuffer(storage=storage, batch_size=batch_size)
    sampler = make_prioritized_sampler(replay.capacity, replay.alpha, replay.beta_init, replay.eps, backend=replay.sum_tree)
    return TensorDictReplayBuffer(storage=storage, sampler=sampler, priority_key="td_error", batch_size=batch_size)


def mean_priority(buffer: TensorDictReplayBuffer) -> float:
    """Mean stored PER priority (|δ| + ε)^α over the filled buffer, for either sampler backend."""
    sampler, filled = buffer.sampler, len(buffer)
    if filled == 0:
        return float("nan")
    if hasattr(sampler, "_priority"):  # uavbls.replay_sampler.TorchPrioritizedSampler
        return float(sampler._priority[:filled].double().mean())
    return float(sampler._sum_tree.query(0, filled)) / filled
