"""MASAC and ISAC for a fleet of UAVs: SAC on TorchRL's ``SACLoss`` over the ``("agents", ...)``
keys (as BenchMARL's ``masac`` and ``isac``), every UAV's policy one shared MLP, twin Q critics
that read every UAV's observation and action (MASAC: centralised training, decentralised
execution) or each UAV's own (ISAC). The temperature's target entropy is per UAV (−3, the
dimension of one UAV's action). Everything else, and every hyperparameter, is SAC's
(``uavbls.algos.sac``); uniform replay by default, or ``replay=prioritized`` (a fleet transition's
priority is its largest UAV TD error); n-step returns (``algo.n_step``) sum each UAV's rewards up to
the fleet's shared episode end. ``replay=prioritized model.actor=performer
model.tokens=sensors`` is the paper's SAC-PP per UAV."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from uavbls.algos.fleet import FleetAlgorithm
from uavbls.algos.sac import Sac, SacConfig
from uavbls.models.fleet import ACTION, LOG_PROB, Q_VALUE, REWARD, make_fleet_actor, make_fleet_q

STEPS_TO_NEXT_OBS = ("agents", "steps_to_next_obs")  # n-step returns: the slots to each UAV's bootstrap


class Masac(FleetAlgorithm, Sac):
    name = "masac"
    config_class = SacConfig
    replay_kinds = ("uniform", "prioritized")  # prioritized: SAC-PP's replay, a transition by its largest UAV TD error
    centralised_critic = True
    reward_key = REWARD  # the n-step window sums each UAV's reward

    def build(self) -> None:
        model = self.config.model
        self.actor = make_fleet_actor(self.layout, self.action_spec, model, self.n_agents, self.actor_kind).to(
            self.device
        )
        self.collector_policy = self.eval_policy = self.actor
        critic = make_fleet_q(
            self.layout, self.action_spec, model, self.n_agents, centralised=self.centralised_critic
        ).to(self.device)
        self.loss_module = self.make_loss(critic)
        self.loss_module.set_keys(action=ACTION, state_action_value=Q_VALUE, log_prob=LOG_PROB, **self.agent_keys())
        self.loss_module.make_value_estimator(gamma=self.algo.gamma)
        # n-step returns: γ^(slots to the bootstrap) per UAV, beside the UAV's reward
        self.loss_module.value_estimator.set_keys(steps_to_next_obs=STEPS_TO_NEXT_OBS)
        self.compute_losses = self.compile_loss(self.loss_module)

    @staticmethod
    def transition_td_error(td_error: torch.Tensor) -> torch.Tensor:
        """A fleet transition's priority is its largest UAV's TD error (TorchRL's sampler reduces
        a multi-dimensional priority the same way, by its max)."""
        return td_error.flatten(1).amax(dim=1)

    def update(self, sample: TensorDictBase) -> dict[str, torch.Tensor]:
        """SAC's update, with a prioritized sample's importance weight given to every UAV's loss
        term (TorchRL's losses want it in the loss's shape, [batch, K])."""
        weight = sample.get("priority_weight", None)
        if weight is not None:
            sample.set("priority_weight", weight.unsqueeze(-1).expand(*weight.shape, self.n_agents))
        return super().update(sample)

    def n_step_transitions(self, transitions: TensorDictBase) -> TensorDictBase:
        """The transition with its ``steps_to_next_obs`` beside each UAV's reward, ``[..., K, 1]``
        (where the loss's value estimator reads it, ``STEPS_TO_NEXT_OBS``)."""
        reward = transitions.get(("next", *REWARD))
        steps = transitions.get("steps_to_next_obs")
        transitions.set(STEPS_TO_NEXT_OBS, steps.reshape(*steps.shape, 1, 1).expand(reward.shape))
        return transitions.select(*self.transition_keys, STEPS_TO_NEXT_OBS)

    def temperature_kwargs(self) -> dict:
        kwargs = super().temperature_kwargs()
        if kwargs["target_entropy"] == "auto":  # TorchRL's "auto" would count every UAV's action: −3K
            kwargs["target_entropy"] = -float(self.action_spec[ACTION].shape[-1])
        return kwargs


class Isac(Masac):
    name = "isac"
    centralised_critic = False
