"""What every algorithm shares: its config fields, the one optimiser step, the off-policy
learning step and checkpoints.

The contract: an algorithm supplies its networks, policies and loss (:meth:`Algorithm.build`),
its parameter groups (:meth:`Algorithm.param_groups`, one Adam each) and how it learns from a
collected batch; the base builds the optimisers and does every optimiser step
(:meth:`Algorithm.optimize`). Off-policy algorithms store the batch in a replay buffer and run
``utd_ratio`` gradient updates per collected frame, each saying only how one update combines its
loss terms (:meth:`OffPolicyAlgorithm.update`). The training loop in ``uavbls.train`` is the same
for all of them; whether an algorithm replays is its ``uses_replay``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import EnvBase
from torchrl.objectives import LossModule, SoftUpdate

from uavbls.algos.compiling import compile_loss
from uavbls.algos.replay import NStepReturns, annealed_beta, make_replay_buffer, mean_priority
from uavbls.config.validation import Choice, require
from uavbls.models.networks import ObservationLayout
from uavbls.models.performer import FeatureRedraw

if TYPE_CHECKING:
    from uavbls.config.schema import Config

# algo.warmup_policy's choices: uniform actions, or a baseline of uavbls.policies.baselines (BASELINES and
# "mpc"; tests/test_warmup.py checks the two lists agree).
WARMUP_POLICIES = ("random", "hover", "sweep", "greedy", "tour", "mpc")

# What a transition keeps in the replay buffer: the per-slot metrics stay out of it.
TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
)
# The episode-end flags the n-step window reads (TorchRL's ``MultiStep`` takes them at the root),
# besides a transition's own: a fleet's transitions keep only the per-UAV copies.
N_STEP_FLAGS = (("next", "done"), ("next", "terminated"))


class LossFunction(Choice):
    """``algo.loss_function`` of the critic-based learners: the critic's regression loss (TorchRL's ``loss_function``)."""

    l2 = "l2"
    smooth_l1 = "smooth_l1"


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
    init_random_frames: int = 2048  # warm-up frames (uniformly random actions by default) before learning starts
    # The policy of those warm-up frames: "random" (uniform actions, the papers' warm-up) or a
    # baseline of uavbls.policies.baselines ("tour", "greedy", "mpc", ...), whose whole episodes, with
    # Gaussian action noise of std warmup_noise_std, go into the replay buffer as demonstrations
    # (uavbls.training.warmup). A labelled exploration variant of [PLANNER], never a default.
    warmup_policy: str = "random"
    warmup_noise_std: float = 0.3  # in the [-1, 1] action box, clipped to it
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
        require(
            self.warmup_policy in WARMUP_POLICIES,
            "algo.warmup_policy",
            self.warmup_policy,
            f"must be one of {', '.join(WARMUP_POLICIES)}",
        )
        require(self.warmup_noise_std >= 0, "algo.warmup_noise_std", self.warmup_noise_std, "must be >= 0")
        for name in ("lr_actor", "lr_critic"):
            require(getattr(self, name) > 0, f"algo.{name}", getattr(self, name), "must be > 0")
        require(0 < self.tau <= 1, "algo.tau", self.tau, "must lie in (0, 1]")
        require(self.n_step >= 1, "algo.n_step", self.n_step, "must be an integer >= 1")


def adam(params, lr: float) -> torch.optim.Optimizer:
    """Adam with PyTorch's fused kernel: one call updates every parameter (measured 5–12% faster
    SAC updates on CPU than the per-tensor loop, the profile_update benchmark)."""
    return torch.optim.Adam(params, lr=lr, fused=True)


class Algorithm(ABC):
    """An RL algorithm over the batched env: policies for collection and evaluation, and learning."""

    name: ClassVar[str]
    config_class: ClassVar[type[AlgoConfig]]
    default_actor: ClassVar[str] = "mlp"
    default_replay: ClassVar[str] = "uniform"
    uses_replay: ClassVar[bool] = True  # stores transitions in a replay buffer (``self.buffer``)
    replay_kinds: ClassVar[tuple[str, ...]] = ("uniform", "prioritized")  # the buffers it can learn from

    actor: nn.Module  # the policy network (its FAVOR+ features get redrawn)
    collector_policy: TensorDictModule  # explores
    eval_policy: TensorDictModule  # run under ExplorationType.DETERMINISTIC
    loss_module: LossModule

    def __init__(
        self,
        config: Config,
        env: EnvBase,
        layout: ObservationLayout,
        actor_kind: str,
        replay_kind: str,
        device: torch.device,
    ):
        self.config = config
        self.algo = config.algo
        self.device = device
        self.layout = layout
        self.actor_kind = actor_kind
        self.replay_kind = replay_kind  # "none" for an algorithm that does not replay
        self.action_spec = env.action_spec_unbatched.to(device)
        self.frames = 0
        self.updates = 0
        self.build()
        self.optimizers = {name: adam(params, lr=lr) for name, (params, lr) in self.param_groups().items()}
        redraw_every = config.model.redraw_every
        self.feature_redraw = FeatureRedraw(self.actor, redraw_every) if actor_kind == "performer" else None

    @abstractmethod
    def build(self) -> None:
        """Set ``actor``, ``collector_policy``, ``eval_policy`` and ``loss_module``."""

    @abstractmethod
    def param_groups(self) -> dict[str, tuple[Iterable[torch.Tensor], float]]:
        """The parameters each optimiser steps and its learning rate, by name."""

    @abstractmethod
    def learn(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """Use one collected batch (shape [B, T]); return metrics as 0-d tensors (no host sync)."""

    def prepare(self, batch: TensorDictBase) -> TensorDictBase:
        """The collected batch as the loss reads it (the fleet learners add per-UAV done flags)."""
        return batch

    def compile_loss(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` under ``torch.compile`` when ``compile.enabled`` (``uavbls.algos.compiling``)."""
        return compile_loss(fn, self.config.compile, self.device)

    def optimize(self, loss: torch.Tensor, *groups: str) -> None:
        """The one optimiser step: zero the gradients of the named parameter groups (all when
        none is named), backpropagate ``loss``, clip their global gradient norm to
        ``algo.max_grad_norm`` when it is set, and step their optimisers."""
        optimizers = [self.optimizers[name] for name in groups] if groups else list(self.optimizers.values())
        for optimizer in optimizers:
            optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.algo.max_grad_norm is not None:
            parameters = [p for optimizer in optimizers for group in optimizer.param_groups for p in group["params"]]
            torch.nn.utils.clip_grad_norm_(parameters, self.algo.max_grad_norm)
        for optimizer in optimizers:
            optimizer.step()

    def after_update(self) -> None:
        """Count a gradient update (and redraw the FAVOR+ features when their schedule says so)."""
        self.updates += 1
        if self.feature_redraw is not None:
            self.feature_redraw.after_update(self.updates)

    def modules(self) -> dict[str, Any]:
        """Everything with a state_dict that a checkpoint must hold: the loss module (every
        network) and each optimiser, ``optimizer_<group>``, or ``optimizer`` when there is one."""
        if len(self.optimizers) == 1:
            return {"loss_module": self.loss_module, "optimizer": next(iter(self.optimizers.values()))}
        return {"loss_module": self.loss_module, **{f"optimizer_{name}": opt for name, opt in self.optimizers.items()}}

    def state_dict(self) -> dict[str, Any]:
        state = {name: module.state_dict() for name, module in self.modules().items()}
        state["counters"] = {"frames": self.frames, "updates": self.updates}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name, module in self.modules().items():
            module.load_state_dict(state[name])
        self.frames = int(state["counters"]["frames"])
        self.updates = int(state["counters"]["updates"])


class OffPolicyAlgorithm(Algorithm):
    """Replay buffer → loss → optimizers → target update → priority update."""

    target_updater: SoftUpdate
    transition_keys: ClassVar[tuple] = TRANSITION_KEYS  # what the replay buffer keeps of a step
    reward_key: ClassVar[str | tuple[str, ...]] = "reward"  # under "next": what the n-step window sums

    def __init__(
        self,
        config: Config,
        env: EnvBase,
        layout: ObservationLayout,
        actor_kind: str,
        replay_kind: str,
        device: torch.device,
    ):
        super().__init__(config, env, layout, actor_kind, replay_kind, device)
        self.target_updater = SoftUpdate(self.loss_module, tau=self.algo.tau)
        self.buffer = make_replay_buffer(config.replay, replay_kind, batch_size=self.algo.batch_size, device=device)
        # n-step windows span collected batches: each env's last n steps are held back until
        # their future is known, so the buffer lags the collector by n steps per env.
        self.n_step = (
            NStepReturns(self.algo.n_step, self.algo.gamma, reward_key=self.reward_key)
            if self.algo.n_step > 1
            else None
        )
        self.stored = 0  # transitions written to the buffer (frames minus what n-step holds back)

    @abstractmethod
    def update(self, sample: TensorDictBase) -> dict[str, torch.Tensor]:
        """One gradient update on a sampled batch; must leave ``td_error`` in ``sample``."""

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["counters"]["stored"] = self.stored
        # The steps the n-step window holds back belong to the buffer's future: a resumed run
        # must get them back.
        state["n_step_held"] = self.n_step.state_dict() if self.n_step is not None else None
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.stored = int(state["counters"].get("stored", self.frames))
        if self.n_step is not None:
            self.n_step.load_state_dict(state.get("n_step_held"), self.device)

    def store(self, batch: TensorDictBase) -> None:
        """Add a collected (B, T) batch to the replay buffer (through the n-step transform) and count its frames."""
        if self.n_step is None:
            transitions = self.prepare(batch).select(*self.transition_keys)
        else:  # (B, T) in, (B, T') out: n-step rewards and steps_to_next_obs
            transitions = self.n_step(self.prepare(batch).select(*self.transition_keys, *N_STEP_FLAGS))
            transitions = None if transitions is None else self.n_step_transitions(transitions)
        if transitions is not None and transitions.numel():
            self.buffer.extend(transitions.reshape(-1))
            self.stored += transitions.numel()
        self.frames += batch.numel()

    def n_step_transitions(self, transitions: TensorDictBase) -> TensorDictBase:
        """What the buffer keeps of the n-step transform's output: the transition and its
        ``steps_to_next_obs`` (the value estimator discounts the bootstrap by γ to that power)."""
        return transitions.select(*self.transition_keys, "steps_to_next_obs")

    def gradient_step(self) -> dict[str, torch.Tensor]:
        """One update: sample → loss → optimizers and targets → priorities → counters (and FAVOR+ redraws)."""
        sample = self.buffer.sample().to(self.device)
        metrics = self.update(sample)
        raw_td_error = sample.get("td_error").detach()  # a fleet's: one per UAV
        td_error = self.transition_td_error(raw_td_error)
        if self.replay_kind == "prioritized":
            # A non-finite TD error must not reach the sum tree (its sampling would fail before
            # the run's non-finite check could stop it); the mean below stays non-finite, and
            # that check names it after the batch.
            sample.set("td_error", torch.where(torch.isfinite(td_error), td_error, torch.zeros_like(td_error)))
            self.buffer.update_tensordict_priority(sample)
        metrics["td_error"] = raw_td_error.mean()
        self.after_update()
        return metrics

    @staticmethod
    def transition_td_error(td_error: torch.Tensor) -> torch.Tensor:
        """One TD error per sampled transition, the priority PER stores ([batch])."""
        return td_error

    def train(self, gradient_steps: int) -> dict[str, torch.Tensor]:
        """``gradient_steps`` updates (Stable-Baselines3's ``train(gradient_steps)``); returns each
        metric averaged over the steps that reported it, as device tensors (no host sync)."""
        prioritized = self.replay_kind == "prioritized"
        if prioritized:
            self.buffer.sampler.beta = annealed_beta(self.config.replay, self.frames, self.config.train.total_frames)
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
