"""TQC (Kuznetsov et al. 2020) on TorchRL's ``TQCLoss``: an ensemble of quantile critics whose
pooled top atoms are dropped from the target, which controls overestimation.

Hyperparameters from the TQC paper (section 5): 5 critics × 25 quantiles, 2 atoms dropped per
critic, Adam 3e-4, batch 256, γ = 0.99, τ = 0.005, 256×256 networks (the paper uses 512×512×512
critics for MuJoCo; we keep SAC's widths so every learner gets the same capacity).
"""

from __future__ import annotations

from dataclasses import dataclass

from torchrl.objectives import TQCLoss

from uavbls.algos.sac import Sac, SacConfig
from uavbls.models.networks import make_q_network
from uavbls.validation import require


@dataclass
class TqcConfig(SacConfig):
    """TQC's own fields."""

    num_qvalue_nets: int = 5  # critics in the ensemble
    n_quantiles: int = 25  # return atoms per critic
    top_quantiles_to_drop_per_net: int = 2  # d in the paper

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self.n_quantiles >= 1, "algo.n_quantiles", self.n_quantiles, "must be an integer >= 1")
        dropped = self.top_quantiles_to_drop_per_net
        require(
            0 <= dropped < self.n_quantiles,
            "algo.top_quantiles_to_drop_per_net",
            dropped,
            f"must lie in [0, algo.n_quantiles={self.n_quantiles})",
        )


class Tqc(Sac):
    name = "tqc"
    config_class = TqcConfig

    def make_critic(self):
        return make_q_network(
            self.layout, self.action_spec, self.config.model, self.actor_kind, out_features=self.algo.n_quantiles
        )

    def make_loss(self, critic) -> TQCLoss:
        algo = self.algo
        return TQCLoss(
            self.actor,
            critic,
            num_qvalue_nets=algo.num_qvalue_nets,
            top_quantiles_to_drop_per_net=algo.top_quantiles_to_drop_per_net,
            **self.temperature_kwargs(),
        )
