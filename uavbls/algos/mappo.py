"""MAPPO and IPPO (Yu et al., NeurIPS 2022; de Witt et al. 2020) for a fleet of UAVs: PPO on
TorchRL's ``ClipPPOLoss`` and GAE over the ``("agents", ...)`` keys, every UAV's policy one shared
MLP (``uavbls.models.fleet``). MAPPO's critic reads every UAV's observation (centralised training,
decentralised execution); IPPO's reads each UAV's own. Everything else, and every
hyperparameter, is PPO's (``uavbls.algos.ppo``)."""

from __future__ import annotations

from torch import nn

from uavbls.algos.fleet import FleetAlgorithm
from uavbls.algos.ppo import Ppo, PpoConfig
from uavbls.models.fleet import LOG_PROB, VALUE, make_fleet_actor, make_fleet_value


class Mappo(FleetAlgorithm, Ppo):
    name = "mappo"
    config_class = PpoConfig
    centralised_critic = True

    def make_actor(self) -> nn.Module:
        return make_fleet_actor(self.layout, self.action_spec, self.config.model, self.n_agents, self.actor_kind)

    def make_value(self) -> nn.Module:
        return make_fleet_value(self.layout, self.config.model, self.n_agents, centralised=self.centralised_critic)

    def set_keys(self) -> None:
        keys = self.agent_keys()
        self.advantage.set_keys(value=VALUE, **keys)
        self.loss_module.set_keys(value=VALUE, sample_log_prob=LOG_PROB, **keys)
        # advantages normalised per UAV (the agent dim, [..., K, 1]), as TorchRL advises for multi-agent PPO
        self.loss_module.normalize_advantage_exclude_dims = (-2,)


class Ippo(Mappo):
    name = "ippo"
    centralised_critic = False
