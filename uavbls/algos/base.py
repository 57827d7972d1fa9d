"""What every algorithm shares: its config fields, the off-policy learning step and checkpoints.

An algorithm turns collected batches into parameter updates through :meth:`Algorithm.learn`; the
training loop in ``uavbls.train`` is the same for all of them. Off-policy algorithms store the
batch in a replay buffer and run ``utd_ratio`` gradient updates per collected frame; subclasses
only say how to build their networks and loss and how one update uses the loss terms.
"""

from __future__ import annotations

import os
import shutil
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import EnvBase, MultiStepTransform
from torchrl.objectives import LossModule, SoftUpdate

from uavbls.models.networks import ObservationLayout
from uavbls.models.performer import redraw_favor_features
from uavbls.replay import make_replay_buffer, mean_priority
from uavbls.validation import ConfigError, require

if TYPE_CHECKING:
    from uavbls.config import Config

# What a transition keeps in the replay buffer: the per-slot metrics stay out of it.
TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
)


@dataclass
class AlgoConfig:
    """Fields every algorithm has."""

    name: str = "?"  # registry name, fixed by each algorithm's YAML
    gamma: float = 0.99  # discount factor
    frames_per_batch: int = 64  # frames collected (over all envs) between learning steps
    max_grad_norm: float | None = None  # clip the global gradient norm (None = no clipping)

    def __post_init__(self) -> None:
        require(0 < self.gamma <= 1, "algo.gamma", self.gamma, "must lie in (0, 1]")
        require(self.frames_per_batch >= 1, "algo.frames_per_batch", self.frames_per_batch, "must be an integer >= 1")
        if self.max_grad_norm is not None:
            require(self.max_grad_norm > 0, "algo.max_grad_norm", self.max_grad_norm, "must be > 0 or null")


@dataclass
class OffPolicyConfig(AlgoConfig):
    """Fields of the replay-based algorithms (SAC, SAC-PP, TD3, TQC)."""

    batch_size: int = 256  # transitions per gradient update
    utd_ratio: float = 0.5  # gradient updates per collected frame
    init_random_frames: int = 2048  # uniformly random actions before learning starts
    lr_actor: float = 3e-4
    lr_critic: float = 3e-4
    tau: float = 0.005  # soft target update rate: θ' ← τ θ + (1 − τ) θ'
    # n-step returns (TorchRL's MultiStepTransform): the critic's target sums n discounted rewards
    # and bootstraps with γ^n, cut at episode ends. 1 = the one-step target of the papers.
    n_step: int = 1

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self.batch_size >= 1, "algo.batch_size", self.batch_size, "must be an integer >= 1")
        require(self.utd_ratio > 0, "algo.utd_ratio", self.utd_ratio, "must be > 0")
        require(self.init_random_frames >= 0, "algo.init_random_frames", self.init_random_frames, "must be >= 0")
        for name in ("lr_actor", "lr_critic"):
            require(getattr(self, name) > 0, f"algo.{name}", getattr(self, name), "must be > 0")
        require(0 < self.tau <= 1, "algo.tau", self.tau, "must lie in (0, 1]")
        require(self.n_step >= 1, "algo.n_step", self.n_step, "must be an integer >= 1")


def cpp_compiler() -> str | None:
    """The C++ compiler inductor would use on CPU: $CXX, else the first of g++, c++, clang++ on PATH."""
    candidates = [os.environ["CXX"]] if os.environ.get("CXX") else ["g++", "c++", "clang++"]
    return next((path for path in map(shutil.which, candidates) if path), None)


def adam(params, lr: float) -> torch.optim.Optimizer:
    """Adam with PyTorch's fused kernel: one call updates every parameter (measured 5–12% faster
    SAC updates on CPU than the per-tensor loop, experiments/profile_update.py)."""
    return torch.optim.Adam(params, lr=lr, fused=True)


class Algorithm(ABC):
    """An RL algorithm over the batched env: policies for collection and evaluation, and learning."""

    name: ClassVar[str]
    config_class: ClassVar[type[AlgoConfig]]
    default_actor: ClassVar[str] = "mlp"
    default_replay: ClassVar[str] = "uniform"
    uses_replay: ClassVar[bool] = True

    collector_policy: TensorDictModule  # explores
    eval_policy: TensorDictModule  # run under ExplorationType.DETERMINISTIC
    actor: nn.Module  # the network whose FAVOR+ features get redrawn

    def __init__(self, config: Config, env: EnvBase, layout: ObservationLayout, actor_kind: str, device: torch.device):
        self.config = config
        self.algo = config.algo
        self.device = device
        self.layout = layout
        self.actor_kind = actor_kind
        self.action_spec = env.action_spec_unbatched.to(device)
        self.frames = 0
        self.updates = 0

    @abstractmethod
    def learn(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """Use one collected batch (shape [B, T]); return metrics as 0-d tensors (no host sync)."""

    @abstractmethod
    def modules(self) -> dict[str, Any]:
        """Everything with a state_dict that a checkpoint must hold."""

    def state_dict(self) -> dict[str, Any]:
        state = {name: module.state_dict() for name, module in self.modules().items()}
        state["counters"] = {"frames": self.frames, "updates": self.updates}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name, module in self.modules().items():
            module.load_state_dict(state[name])
        self.frames = int(state["counters"]["frames"])
        self.updates = int(state["counters"]["updates"])

    def compiled(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` under ``torch.compile`` when ``compile.enabled``, else ``fn`` itself.

        Only loss computations go through here: their backward is compiled with them, while the
        optimizer steps and the collector's and evaluation's policy calls stay eager (they recompile
        on every change of batch shape or grad mode and gain little).
        """
        settings = self.config.compile
        if not settings.enabled:
            return fn
        if self.device.type == "cpu" and not cpp_compiler():
            raise ConfigError(
                "compile.enabled=true is invalid here: on CPU torch.compile's inductor needs a C++ compiler, "
                "and none was found (CXX, g++, c++, clang++); install one or set compile.enabled=false"
            )
        import torch._inductor.config as inductor_config

        # Process-wide settings, read when a call compiles (the backward's at its first backward):
        # set from this agent's config each time, so the agent built last decides.
        inductor_config.fallback_random = settings.fallback_random
        if self.device.type == "cpu":
            inductor_config.cpp.simdlen = settings.cpu_simdlen
        compiled = torch.compile(fn, mode=settings.mode.value)
        if self.device.type != "cuda" or settings.mode not in ("reduce-overhead", "max-autotune"):
            return compiled

        def new_step(*args: Any, **kwargs: Any) -> Any:
            # CUDA graphs replay into the memory of their previous outputs: each call starts a new
            # step, whose outputs may overwrite the last update's (already consumed) ones.
            torch.compiler.cudagraph_mark_step_begin()
            return compiled(*args, **kwargs)

        return new_step

    def _after_update(self) -> None:
        self.updates += 1
        redraw_every = self.config.model.redraw_every
        if self.actor_kind == "performer" and redraw_every and self.updates % redraw_every == 0:
            redraw_favor_features(self.actor)  # in place: the collector's policy is this very module

    def _clip_and_step(self, optimizers: list[torch.optim.Optimizer]) -> None:
        """Clip the gradient norm of the optimizers' parameters (when configured), then step them."""
        if self.algo.max_grad_norm is not None:
            parameters = [p for optimizer in optimizers for group in optimizer.param_groups for p in group["params"]]
            torch.nn.utils.clip_grad_norm_(parameters, self.algo.max_grad_norm)
        for optimizer in optimizers:
            optimizer.step()


class OffPolicyAlgorithm(Algorithm):
    """Replay buffer → loss → optimizers → target update → priority update."""

    loss_module: LossModule
    target_updater: SoftUpdate

    def __init__(
        self,
        config: Config,
        env: EnvBase,
        layout: ObservationLayout,
        actor_kind: str,
        replay_kind: str,
        device: torch.device,
    ):
        super().__init__(config, env, layout, actor_kind, device)
        self.replay_kind = replay_kind
        self.build()
        self.target_updater = SoftUpdate(self.loss_module, tau=self.algo.tau)
        self.buffer = make_replay_buffer(config.replay, replay_kind, batch_size=self.algo.batch_size, device=device)
        self.optimizers = self.make_optimizers()
        # n-step windows span collected batches: the transform holds each env's last n steps back
        # until their future is known, so the buffer lags the collector by n steps per env.
        self.n_step = MultiStepTransform(self.algo.n_step, self.algo.gamma) if self.algo.n_step > 1 else None
        self.stored = 0  # transitions written to the buffer (frames minus what n-step holds back)

    @abstractmethod
    def build(self) -> None:
        """Set ``actor``, ``collector_policy``, ``eval_policy`` and ``loss_module``."""

    @abstractmethod
    def make_optimizers(self) -> dict[str, torch.optim.Optimizer]: ...

    @abstractmethod
    def update(self, sample: TensorDictBase) -> dict[str, torch.Tensor]:
        """One gradient update on a sampled batch; must leave ``td_error`` in ``sample``."""

    def modules(self) -> dict[str, Any]:
        return {"loss_module": self.loss_module, **{f"optimizer_{name}": opt for name, opt in self.optimizers.items()}}

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["counters"]["stored"] = self.stored
        # The steps the n-step transform holds back belong to the buffer's future: a resumed run
        # must get them back (TorchRL keeps them in the transform's ``_buffer``).
        held = getattr(self.n_step, "_buffer", None)
        state["n_step_held"] = held.to_dict() if held is not None else None
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.stored = int(state["counters"].get("stored", self.frames))
        if self.n_step is not None and state.get("n_step_held") is not None:
            held = state["n_step_held"]
            batch = next(iter(v for v in held.values() if isinstance(v, torch.Tensor))).shape[:2]
            self.n_step._buffer = TensorDict(held, batch_size=batch, device=self.device)

    def per_beta(self) -> float:
        """PER β annealed linearly from beta_init to beta_final over the run's frames."""
        replay = self.config.replay
        progress = min(1.0, self.frames / self.config.train.total_frames)
        return replay.beta_init + progress * (replay.beta_final - replay.beta_init)

    def store(self, batch: TensorDictBase) -> None:
        """Add a collected (B, T) batch to the replay buffer (through the n-step transform) and count its frames."""
        transitions = batch.select(*TRANSITION_KEYS)
        if self.n_step is not None:  # (B, T) in, (B, T') out: n-step rewards and steps_to_next_obs
            transitions = self.n_step.inv(transitions)
            transitions = None if transitions is None else transitions.select(*TRANSITION_KEYS, "steps_to_next_obs")
        if transitions is not None and transitions.numel():
            self.buffer.extend(transitions.reshape(-1))
            self.stored += transitions.numel()
        self.frames += batch.numel()

    def gradient_step(self) -> dict[str, torch.Tensor]:
        """One update: sample → loss → optimizers and targets → priorities → counters (and FAVOR+ redraws)."""
        sample = self.buffer.sample().to(self.device)
        metrics = self.update(sample)
        td_error = sample.get("td_error").detach()
        if self.replay_kind == "prioritized":
            # A non-finite TD error must not reach the sum tree (its sampling would fail before
            # the run's non-finite check could stop it); the mean below stays non-finite, and
            # that check names it after the batch.
            sample.set("td_error", torch.where(torch.isfinite(td_error), td_error, torch.zeros_like(td_error)))
            self.buffer.update_tensordict_priority(sample)
        metrics["td_error"] = td_error.mean()
        self._after_update()
        return metrics

    def train(self, gradient_steps: int) -> dict[str, torch.Tensor]:
        """``gradient_steps`` updates (Stable-Baselines3's ``train(gradient_steps)``); returns each
        metric averaged over the steps that reported it, as device tensors (no host sync)."""
        prioritized = self.replay_kind == "prioritized"
        if prioritized:
            self.buffer.sampler.beta = self.per_beta()
        totals: dict[str, torch.Tensor] = {}
        counts: dict[str, int] = {}
        for _ in range(gradient_steps):
            for key, value in self.gradient_step().items():  # TD3 reports its actor loss only on delayed steps
                totals[key] = totals.get(key, 0.0) + value.detach()
                counts[key] = counts.get(key, 0) + 1
        out = {key: value / counts[key] for key, value in totals.items()}
        if prioritized:
            out["per_beta"] = torch.tensor(self.buffer.sampler.beta)
            out["per_mean_priority"] = torch.tensor(mean_priority(self.buffer))
        return out

    def learn(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        self.store(batch)
        if self.frames < self.algo.init_random_frames or len(self.buffer) < self.algo.batch_size:
            return {}
        return self.train(max(1, round(batch.numel() * self.algo.utd_ratio)))
