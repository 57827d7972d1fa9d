"""TQC (Kuznetsov et al. 2020) on TorchRL's ``TQCLoss``: an ensemble of quantile critics whose
pooled top atoms are dropped from the target, which controls overestimation.

Hyperparameters from the TQC paper (section 5): 5 critics × 25 quantiles, 2 atoms dropped per
critic, Adam 3e-4, batch 256, γ = 0.99, τ = 0.005, 256×256 networks (the paper uses 512×512×512
critics for MuJoCo; we keep SAC's widths so every learner gets the same capacity).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torchrl.objectives import TQCLoss

from uavbls.algos.sac import Sac, SacConfig
from uavbls.config.validation import require
from uavbls.models.networks import make_q_network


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


# Elements of one chunk of the pairwise (critic, sample, quantile, atom) differences: small enough
# to stay in a CPU core's L2 cache, large enough that the Python loop over chunks costs little.
CHUNK_ELEMENTS = 2**17


class QuantileHuberLoss(torch.autograd.Function):
    """TQC's quantile Huber loss (Kuznetsov et al. 2020, eq. 9, κ = 1) of every predicted quantile
    against every target atom, per critic and sample, and the mean |TD error|, with its gradient
    computed in the same pass over batch chunks. TorchRL's ``TQCLoss`` builds the full
    critics × batch × quantiles × atoms tensor a dozen times over (14.7 M elements at batch 1024)
    and lets autograd keep them all; this is the same arithmetic, 6.9× faster for the critic loss and
    5.4× for the whole update at batch 1024 on one CPU thread (the bench_tqc_loss benchmark), and
    equal to it to float rounding (tests/test_algorithms.py). On a GPU, where memory traffic is
    cheap and every kernel launch costs, it runs as one chunk."""

    @staticmethod
    def forward(ctx, quantiles: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """quantiles [critics, batch, I], target [batch, J] → (loss, mean |δ|), each [critics, batch]."""
        critics, batch, n_quantiles = quantiles.shape
        n_atoms = target.shape[-1]
        tau = (torch.arange(n_quantiles, device=quantiles.device, dtype=quantiles.dtype) + 0.5) / n_quantiles
        tau = tau.unsqueeze(-1)  # the quantile fraction of each predicted atom, against every target atom
        loss = quantiles.new_empty(critics, batch)
        mean_abs = quantiles.new_empty(critics, batch)
        grad_quantiles = quantiles.new_empty(critics, batch, n_quantiles)
        grad_target = quantiles.new_empty(critics, batch, n_atoms) if ctx.needs_input_grad[1] else None
        quantiles, target = quantiles.detach(), target.detach()
        chunk = batch if quantiles.is_cuda else max(1, CHUNK_ELEMENTS // (critics * n_quantiles * n_atoms))
        for start in range(0, batch, chunk):
            rows = slice(start, start + chunk)
            delta = target[rows].unsqueeze(0).unsqueeze(-2) - quantiles[:, rows].unsqueeze(-1)
            weight = torch.where(delta < 0, 1 - tau, tau)  # |τ_i − 1{δ < 0}|
            clipped = delta.clamp(-1.0, 1.0)  # the Huber loss's derivative at κ = 1
            weighted = weight * clipped
            loss[:, rows] = (weighted * (delta - 0.5 * clipped)).mean((-1, -2))  # c·(δ − c/2) is Huber(δ)
            mean_abs[:, rows] = delta.abs_().mean((-1, -2))
            grad_quantiles[:, rows] = weighted.sum(-1)
            if grad_target is not None:
                grad_target[:, rows] = weighted.sum(-2)
        scale = 1.0 / (n_quantiles * n_atoms)
        ctx.save_for_backward(
            grad_quantiles.mul_(-scale), *([grad_target.mul_(scale)] if grad_target is not None else [])
        )
        ctx.mark_non_differentiable(mean_abs)
        return loss, mean_abs

    @staticmethod
    def backward(ctx, grad_loss: torch.Tensor, _grad_mean_abs: torch.Tensor):
        grad_quantiles, *grad_target = ctx.saved_tensors
        target = (grad_loss.unsqueeze(-1) * grad_target[0]).sum(0) if grad_target else None
        return grad_loss.unsqueeze(-1) * grad_quantiles, target


class FusedTQCLoss(TQCLoss):
    """TorchRL's ``TQCLoss`` with its critic loss computed by ``QuantileHuberLoss``: the target,
    the actor and temperature losses, PER weights and the reduction are TorchRL's own."""

    def qvalue_v2_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        weights = self._maybe_get_priority_weight(tensordict)
        target_quantiles = self.compute_target(tensordict)
        critic_input = tensordict.select(*self.qvalue_network.in_keys, strict=False)
        critic_output = self._vmap_qnetworkN0(critic_input, self.qvalue_network_params)
        quantiles = critic_output.get(self.tensor_keys.state_action_value)
        if quantiles.ndim != 3 or target_quantiles.ndim != 2 or target_quantiles.shape[0] != quantiles.shape[1]:
            raise RuntimeError(
                "FusedTQCLoss expects critic quantiles [critics, batch, quantiles] and target atoms "
                f"[batch, atoms], got {tuple(quantiles.shape)} and {tuple(target_quantiles.shape)}"
            )
        loss, mean_abs = QuantileHuberLoss.apply(quantiles, target_quantiles)
        loss_qvalue = self._reduce_loss(loss.sum(0), tensordict=tensordict, weights=weights)
        return loss_qvalue, {"td_error": mean_abs.max(0).values}


class Tqc(Sac):
    name = "tqc"
    config_class = TqcConfig

    def make_critic(self):
        return make_q_network(
            self.layout, self.action_spec, self.config.model, self.actor_kind, out_features=self.algo.n_quantiles
        )

    def make_loss(self, critic) -> TQCLoss:
        algo = self.algo
        return FusedTQCLoss(
            self.actor,
            critic,
            num_qvalue_nets=algo.num_qvalue_nets,
            top_quantiles_to_drop_per_net=algo.top_quantiles_to_drop_per_net,
            **self.temperature_kwargs(),
        )
