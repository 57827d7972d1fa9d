"""TD3 (Fujimoto et al. 2018) on TorchRL's ``TD3Loss``: a deterministic actor, twin critics,
target-policy smoothing and delayed actor and target updates.

Hyperparameters from Fujimoto et al. (2018, section 6.1 and Table 3): exploration noise
N(0, 0.1), target smoothing noise 0.2 clipped at 0.5, policy delay 2, τ = 0.005, γ = 0.99; Adam
3e-4 and batch 256 as in TorchRL's reference ``sota-implementations/td3/config.yaml`` (the
paper's later version of its code uses the same).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import TD3Loss

from uavbls.algos.base import LossFunction, OffPolicyAlgorithm, OffPolicyConfig
from uavbls.config.validation import convert_choices, require
from uavbls.models.networks import make_deterministic_actor, make_q_network


@dataclass
class Td3Config(OffPolicyConfig):
    """TD3's own fields."""

    exploration_noise: float = 0.1  # std of the Gaussian noise added to collected actions
    policy_noise: float = 0.2  # std of the target-policy smoothing noise
    noise_clip: float = 0.5  # clip of the smoothing noise
    policy_delay: int = 2  # critic updates per actor (and target) update
    num_qvalue_nets: int = 2
    loss_function: LossFunction = LossFunction.l2  # critic regression loss: "l2" | "smooth_l1"

    def __post_init__(self) -> None:
        super().__post_init__()
        convert_choices(self, "algo")
        for name in ("exploration_noise", "policy_noise", "noise_clip"):
            require(getattr(self, name) >= 0, f"algo.{name}", getattr(self, name), "must be >= 0")
        require(self.policy_delay >= 1, "algo.policy_delay", self.policy_delay, "must be an integer >= 1")


class Td3(OffPolicyAlgorithm):
    name = "td3"
    config_class = Td3Config

    def build(self) -> None:
        algo, model = self.algo, self.config.model
        self.actor = make_deterministic_actor(self.layout, self.action_spec, model, self.actor_kind).to(self.device)
        noise = AdditiveGaussianModule(
            spec=self.action_spec,
            sigma_init=algo.exploration_noise,
            sigma_end=algo.exploration_noise,
            device=self.device,
        )
        self.collector_policy = TensorDictSequential(self.actor, noise)
        self.eval_policy = self.actor
        critic = make_q_network(self.layout, self.action_spec, model, self.actor_kind).to(self.device)
        self.loss_module = TD3Loss(
            self.actor,
            critic,
            action_spec=self.action_spec,
            num_qvalue_nets=algo.num_qvalue_nets,
            policy_noise=algo.policy_noise,
            noise_clip=algo.noise_clip,
            loss_function=algo.loss_function.value,
        )
        self.loss_module.make_value_estimator(gamma=algo.gamma)
        self.value_loss = self.compile_loss(self.loss_module.value_loss)
        self.actor_loss = self.compile_loss(self.loss_module.actor_loss)

    def param_groups(self) -> dict[str, tuple[Iterable[torch.Tensor], float]]:
        loss, algo = self.loss_module, self.algo
        return {
            "actor": (loss.actor_network_params.flatten_keys().values(), algo.lr_actor),
            "critic": (loss.qvalue_network_params.flatten_keys().values(), algo.lr_critic),
        }

    def update(self, sample: TensorDictBase) -> dict[str, torch.Tensor]:
        loss_q, meta = self.value_loss(sample)
        sample.set("td_error", meta["td_error"].detach().max(0)[0])
        self.optimize(loss_q, "critic")
        metrics = {"loss_qvalue": loss_q.detach()}
        if (self.updates + 1) % self.algo.policy_delay == 0:
            loss_actor, _ = self.actor_loss(sample)
            self.optimize(loss_actor, "actor")
            self.target_updater.step()
            metrics["loss_actor"] = loss_actor.detach()
        return metrics
