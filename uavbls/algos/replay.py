"""Replay: uniform or prioritized buffers (PER, Schaul et al. 2016) on TorchRL's sum-tree, PER's
annealed β, and n-step returns across collected batches."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer, TensorDictReplayBuffer
from torchrl.data.postprocs import MultiStep

from uavbls.config.schema import ReplayConfig


def make_replay_buffer(
    replay: ReplayConfig, kind: str, *, batch_size: int, device: torch.device
) -> TensorDictReplayBuffer:
    """A buffer of ``replay.capacity`` transitions on ``device``; ``kind="prioritized"`` samples
    by the TD error that TorchRL's losses write as ``td_error`` and returns the importance
    weights as ``priority_weight``, which those losses apply."""
    storage = LazyTensorStorage(replay.capacity, device=device)
    if kind == "uniform":
        return TensorDictReplayBuffer(storage=storage, batch_size=batch_size)
    return TensorDictPrioritizedReplayBuffer(
        alpha=replay.alpha,
        beta=replay.beta_init,
        eps=replay.eps,
        priority_key="td_error",
        storage=storage,
        batch_size=batch_size,
    )


def annealed_beta(replay: ReplayConfig, frames: int, total_frames: int) -> float:
    """PER's importance-sampling exponent β, annealed linearly from ``beta_init`` to
    ``beta_final`` over the run's frames (Schaul et al. 2016, §3.4)."""
    progress = min(1.0, frames / total_frames)
    return replay.beta_init + progress * (replay.beta_final - replay.beta_init)


def mean_priority(buffer: TensorDictPrioritizedReplayBuffer) -> float:
    """Mean stored PER priority (|δ| + ε)^α over the filled buffer: the sum tree's total over
    ``[0, filled)``, read from the sampler's public ``state_dict``, divided by ``filled``. That
    copies the trees (O(capacity), once per collected batch): TorchRL has no public reader of
    the total, and its private tree is not ours to reach into."""
    filled = len(buffer)
    if filled == 0:
        return float("nan")
    return float(buffer.sampler.state_dict()["_sum_tree"].query(0, filled)) / filled


class NStepReturns:
    """n-step returns over consecutive collected (B, T) batches: TorchRL's ``MultiStep`` applied
    to each env's last ``n`` held-back steps followed by the new batch, emitting the steps whose
    next ``n`` are known (the same arithmetic as TorchRL's ``MultiStepTransform``, which keeps its
    window private). ``held`` is public so that a checkpoint carries it and a resumed run
    continues bit for bit."""

    def __init__(self, n_steps: int, gamma: float, reward_key: str | tuple[str, ...] = "reward"):
        self.n_steps = n_steps
        self.multi_step = MultiStep(gamma, n_steps)
        self.multi_step.mask_key = "mask"  # MultiStepTransform's default; our batches carry no mask
        # a fleet's rewards are the UAVs' ("agents", "reward"), [..., K, 1]: summed per UAV, the
        # episode's end read from the fleet's shared done flags at the root
        self.multi_step.reward_keys = (reward_key,)
        self.held: TensorDictBase | None = None  # each env's last n steps, their futures unknown yet

    def __call__(self, batch: TensorDictBase) -> TensorDictBase | None:
        """The transitions of ``batch`` (and of the held steps) that are complete, with n-step
        rewards, ``gamma`` and ``steps_to_next_obs``; None while fewer than ``n + 1`` steps are seen."""
        batch = batch.clone(recurse=False)
        window = batch if self.held is None else torch.cat([self.held, batch], -1)
        self.held = window[..., -self.n_steps :].copy()
        if window.shape[-1] <= self.n_steps:
            return None
        return self.multi_step(window)[..., : -self.n_steps]

    def state_dict(self) -> dict | None:
        return None if self.held is None else self.held.to_dict()

    def load_state_dict(self, state: dict | None, device: torch.device) -> None:
        if state is None:
            self.held = None
            return
        # (B, n) from any leaf: a fleet's window holds only nested groups ("agents", "next") at its top
        leaf = next(iter(TensorDict(state, batch_size=[]).values(include_nested=True, leaves_only=True)))
        self.held = TensorDict(state, batch_size=leaf.shape[:2], device=device)
