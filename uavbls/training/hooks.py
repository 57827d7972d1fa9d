"""Hooks into the training loop's phases (``uavbls.training.loop.Training``): watch or extend a run
without copying its loop.

Per collected batch the loop runs *collect → learn → evaluate (when due) → log → checkpoint
(when due)*, calling each hook (in the order given) after collect (``on_collected``), learn
(``on_learned``) and evaluate (``on_evaluated``), just before log (``on_metrics``: the last
chance to add to what is logged) and after each checkpoint (``on_checkpoint``). Every method is
a no-op here: override the ones you need.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Protocol

import torch

if TYPE_CHECKING:
    from tensordict import TensorDictBase

    from uavbls.algos import Algorithm
    from uavbls.config.schema import Config


class Training(Protocol):
    """What a hook reads of the run that calls it (``uavbls.training.loop.Training`` is one): named
    here so that the hooks need not import the loop that imports them."""

    config: Config  # the run's typed config
    device: torch.device
    agent: Algorithm  # frames, updates, its policies and optimisers
    eval_s: float  # seconds spent evaluating so far, kept out of the training clock
    last_eval: dict[str, float]  # the latest held-out evaluation's eval/ metrics


class TrainingHook:
    """Called by ``Training`` after each phase; ``metrics`` is the batch's dict being built."""

    def on_start(self, training: Training) -> None:
        """Before the first batch is collected (also on a resumed run)."""

    def on_collected(self, training: Training, batch: TensorDictBase) -> None:
        """After the collector delivered ``batch`` (shape [envs, steps]), before the agent learns from it."""

    def on_learned(self, training: Training, batch: TensorDictBase, metrics: dict[str, float]) -> None:
        """After the agent learned from ``batch``; ``metrics`` holds its train/ and time/ entries."""

    def on_evaluated(self, training: Training, evaluation: dict[str, float]) -> None:
        """After a held-out evaluation (its eval/ metrics)."""

    def on_metrics(self, training: Training, metrics: dict[str, float]) -> None:
        """Before the batch's metrics are logged: the last chance to read or add to them."""

    def on_checkpoint(self, training: Training, name: str) -> None:
        """After the checkpoint ``name`` (latest | best | diagnostic_nonfinite) was saved."""

    def on_end(self, training: Training) -> None:
        """After training stopped and its last checkpoint was saved, before the final report."""


class Stopwatch(TrainingHook):
    """Times the loop, collection and learning, from the first batch that reaches
    ``start_frames`` to the first that reaches ``start_frames + timed_frames`` (or the run's last
    batch), with the agent's update count at both ends. Evaluations inside the span are taken
    out; on CUDA each stamp synchronises first, so queued kernels are inside it. The benchmarks
    time training through it."""

    def __init__(self, start_frames: int, timed_frames: int | None = None):
        self.start_frames, self.timed_frames = start_frames, timed_frames
        self.started: tuple[float, int, int] | None = None  # (training seconds, frames, updates)
        self.stopped: tuple[float, int, int] | None = None
        self._last: tuple[float, int, int] | None = None

    def _stamp(self, training: Training) -> tuple[float, int, int]:
        if training.device.type == "cuda":
            torch.cuda.synchronize(training.device)
        return time.perf_counter() - training.eval_s, training.agent.frames, training.agent.updates

    def on_learned(self, training: Training, batch: TensorDictBase, metrics: dict[str, float]) -> None:
        if self.stopped is not None:
            return
        if self.started is None:
            if training.agent.frames >= self.start_frames:
                self.started = self._stamp(training)
            return
        self._last = self._stamp(training)
        if self.timed_frames is not None and self._last[1] - self.started[1] >= self.timed_frames:
            self.stopped = self._last

    def on_end(self, training: Training) -> None:
        if self.stopped is None:
            self.stopped = self._last

    def span(self) -> dict[str, float | int]:
        """``seconds``, ``frames`` and ``updates`` between the two stamps."""
        if self.started is None or self.stopped is None:
            raise RuntimeError(f"the run never went past {self.start_frames} frames: nothing was timed")
        (t0, f0, u0), (t1, f1, u1) = self.started, self.stopped
        return {"seconds": t1 - t0, "frames": f1 - f0, "updates": u1 - u0}
