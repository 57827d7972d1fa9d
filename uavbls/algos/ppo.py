"""PPO (Schulman et al. 2017) on TorchRL's ``ClipPPOLoss`` with GAE (Schulman et al. 2016).

Hyperparameters from the PPO paper's MuJoCo setting (Table 3) as used in TorchRL's reference
``sota-implementations/ppo/config_mujoco.yaml``: 2048-frame rollouts, 10 epochs of 64-sample
minibatches, Adam 3e-4 annealed linearly to 0, γ = 0.99, λ = 0.95, clip 0.2, no entropy bonus,
critic coefficient 0.25, gradient-norm clip 0.5.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from uavbls.algos.base import AlgoConfig, Algorithm
from uavbls.config.validation import require
from uavbls.models.networks import make_stochastic_actor, make_value_network


@dataclass
class PpoConfig(AlgoConfig):
    """PPO's own fields."""

    frames_per_batch: int = 2048  # rollout length summed over envs
    epochs: int = 10  # passes over each rollout
    minibatch_size: int = 64
    lr: float = 3e-4
    anneal_lr: bool = True  # decay the learning rate linearly to 0 over train.total_frames
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coef: float = 0.0
    critic_coef: float = 0.25
    max_grad_norm: float | None = 0.5
    normalize_advantage: bool = True  # per-minibatch advantage normalisation

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self.epochs >= 1, "algo.epochs", self.epochs, "must be an integer >= 1")
        require(
            1 <= self.minibatch_size <= self.frames_per_batch,
            "algo.minibatch_size",
            self.minibatch_size,
            f"must lie in [1, algo.frames_per_batch={self.frames_per_batch}]",
        )
        require(self.lr > 0, "algo.lr", self.lr, "must be > 0")
        require(0 <= self.gae_lambda <= 1, "algo.gae_lambda", self.gae_lambda, "must lie in [0, 1]")
        require(self.clip_epsilon > 0, "algo.clip_epsilon", self.clip_epsilon, "must be > 0")
        require(self.entropy_coef >= 0, "algo.entropy_coef", self.entropy_coef, "must be >= 0")
        require(self.critic_coef >= 0, "algo.critic_coef", self.critic_coef, "must be >= 0")


# What each minibatch update reports (the loss terms TorchRL's ClipPPOLoss returns, when present).
LOGGED_LOSSES = ("loss_objective", "loss_critic", "loss_entropy", "entropy", "kl_approx", "clip_fraction")


class Ppo(Algorithm):
    name = "ppo"
    config_class = PpoConfig
    uses_replay = False

    def make_actor(self) -> nn.Module:
        return make_stochastic_actor(self.layout, self.action_spec, self.config.model, self.actor_kind)

    def make_value(self) -> nn.Module:
        return make_value_network(self.layout, self.config.model, self.actor_kind)

    def build(self) -> None:
        algo = self.algo
        self.actor = self.make_actor().to(self.device)
        self.collector_policy = self.eval_policy = self.actor
        critic = self.make_value().to(self.device)
        self.advantage = GAE(
            gamma=algo.gamma, lmbda=algo.gae_lambda, value_network=critic, average_gae=False, device=self.device
        )
        self.loss_module = ClipPPOLoss(
            self.actor,
            critic,
            clip_epsilon=algo.clip_epsilon,
            entropy_bonus=algo.entropy_coef > 0,
            entropy_coeff=algo.entropy_coef,
            critic_coeff=algo.critic_coef,
            loss_critic_type="l2",
            normalize_advantage=algo.normalize_advantage,
        )
        self.set_keys()
        self.compute_losses = self.compile_loss(self.loss_module)
        keys = self.loss_module.tensor_keys
        self.update_keys = sorted(
            {key for key in self.loss_module.in_keys if not (isinstance(key, tuple) and key[0] == "next")}
            | {keys.advantage, keys.value_target, keys.value},
            key=str,
        )

    def set_keys(self) -> None:
        """Point the advantage and the loss at the env's keys (the defaults: a single UAV's)."""

    def param_groups(self) -> dict[str, tuple[Iterable[torch.Tensor], float]]:
        return {"policy": (self.loss_module.parameters(), self.algo.lr)}  # actor and critic, one Adam

    def gradient_step(self, minibatch: TensorDictBase) -> dict[str, torch.Tensor]:
        """One clipped-surrogate update on ``minibatch`` (its advantages already computed): the
        counterpart of the off-policy ``gradient_step``."""
        losses = self.compute_losses(minibatch)
        self.optimize(sum(value for key, value in losses.items() if key.startswith("loss_")))
        self.after_update()
        return {key: losses[key].detach().float().mean() for key in LOGGED_LOSSES if key in losses.keys()}

    def learn(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """Advantages of the rollout ``batch``, then ``epochs`` passes of minibatch updates."""
        algo = self.algo
        self.frames += batch.numel()
        batch = self.prepare(batch)
        with torch.no_grad():
            self.advantage(batch)
        # Only what the loss reads: indexing every env metric and the whole "next" step for each
        # minibatch of 64 cost about a tenth of an update.
        flat = batch.reshape(-1).select(*self.update_keys)
        if algo.anneal_lr:
            for group in self.optimizers["policy"].param_groups:
                group["lr"] = algo.lr * max(0.0, 1.0 - self.frames / self.config.train.total_frames)
        totals: dict[str, torch.Tensor] = {}
        n_steps = 0
        for _ in range(algo.epochs):
            for index in torch.randperm(flat.numel(), device=flat.device).split(algo.minibatch_size):
                for key, value in self.gradient_step(flat[index]).items():
                    totals[key] = totals.get(key, 0.0) + value
                n_steps += 1
        return {key: value / n_steps for key, value in totals.items()}
