"""SAC (Haarnoja et al. 2018) on TorchRL's ``SACLoss``: twin Q-networks, learned temperature.

Hyperparameters follow Haarnoja et al. (2018b, "SAC: Algorithms and Applications", Table 1) and
TorchRL's reference ``sota-implementations/sac/config.yaml``: Adam 3e-4, batch 256, γ = 0.99,
τ = 0.005, target entropy −dim(A), 256×256 ReLU networks.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torchrl.objectives import SACLoss

from uavbls.algos.base import LossFunction, OffPolicyAlgorithm, OffPolicyConfig
from uavbls.config.validation import convert_choices, require
from uavbls.models.networks import make_q_network, make_stochastic_actor


@dataclass
class SacConfig(OffPolicyConfig):
    """SAC's own fields."""

    lr_alpha: float = 3e-4  # temperature learning rate
    alpha_init: float = 1.0  # initial entropy temperature α
    target_entropy: str = "auto"  # "auto" = −dim(A), or a number as a string, e.g. "-1.5"
    num_qvalue_nets: int = 2  # clipped double-Q
    loss_function: LossFunction = LossFunction.l2  # critic regression loss: "l2" | "smooth_l1"

    def __post_init__(self) -> None:
        super().__post_init__()
        convert_choices(self, "algo")
        require(self.lr_alpha > 0, "algo.lr_alpha", self.lr_alpha, "must be > 0")
        require(self.alpha_init > 0, "algo.alpha_init", self.alpha_init, "must be > 0")
        require(self.num_qvalue_nets >= 1, "algo.num_qvalue_nets", self.num_qvalue_nets, "must be an integer >= 1")
        self.parsed_target_entropy()  # refuses a value that is neither "auto" nor a number

    def parsed_target_entropy(self) -> float | str:
        """``"auto"`` (TorchRL's −dim(A)) or the number ``target_entropy`` spells."""
        if self.target_entropy == "auto":
            return "auto"
        try:
            return float(self.target_entropy)
        except ValueError:
            raise ValueError(
                f"algo.target_entropy={self.target_entropy!r} is invalid: must be 'auto' or a number"
            ) from None


class Sac(OffPolicyAlgorithm):
    name = "sac"
    config_class = SacConfig

    def build(self) -> None:
        model = self.config.model
        self.actor = make_stochastic_actor(self.layout, self.action_spec, model, self.actor_kind).to(self.device)
        self.collector_policy = self.eval_policy = self.actor
        critic = self.make_critic().to(self.device)
        self.loss_module = self.make_loss(critic)
        self.loss_module.make_value_estimator(gamma=self.algo.gamma)
        self.compute_losses = self.compile_loss(self.loss_module)

    def make_critic(self):
        return make_q_network(self.layout, self.action_spec, self.config.model, self.actor_kind)

    def temperature_kwargs(self) -> dict:
        """The entropy-temperature arguments SACLoss and TQCLoss share."""
        algo = self.algo
        return {
            "alpha_init": algo.alpha_init,
            "target_entropy": algo.parsed_target_entropy(),
            "action_spec": self.action_spec,
        }

    def make_loss(self, critic) -> SACLoss:
        algo = self.algo
        return SACLoss(
            self.actor,
            critic,
            num_qvalue_nets=algo.num_qvalue_nets,
            loss_function=algo.loss_function.value,
            **self.temperature_kwargs(),
        )

    def param_groups(self) -> dict[str, tuple[Iterable[torch.Tensor], float]]:
        loss, algo = self.loss_module, self.algo
        return {
            "actor": (loss.actor_network_params.flatten_keys().values(), algo.lr_actor),
            "critic": (loss.qvalue_network_params.flatten_keys().values(), algo.lr_critic),
            "alpha": ([loss.log_alpha], algo.lr_alpha),
        }

    def update(self, sample: TensorDictBase) -> dict[str, torch.Tensor]:
        # One backward for all three terms: SACLoss detaches Q in the actor term and the actor in
        # the critic target, so the sum's gradients are each term's own.
        losses = self.compute_losses(sample)
        self.optimize(losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"])
        self.target_updater.step()
        return {key: losses[key].detach() for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")}
