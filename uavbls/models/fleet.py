"""Networks of the multi-agent learners (a fleet of UAVs, :class:`~uavbls.envs.fleet.FleetEnv`),
on TorchRL's ``MultiAgentMLP``: every UAV's policy shares one set of parameters (the UAVs are
interchangeable, and one policy then flies any K), critics are centralised (each UAV's value
reads every UAV's observation, and for Q every UAV's action: MAPPO, MASAC) or decentralised
(its own only: IPPO, ISAC). Keys are the env's: ``("agents", "observation")`` in,
``("agents", "action")`` out."""

from __future__ import annotations

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal

from uavbls.config.schema import ModelConfig
from uavbls.envs.fleet import GROUP
from uavbls.envs.uav_bls import ObservationLayout
from uavbls.models.networks import ACTIVATIONS, actor_trunk

OBSERVATION, ACTION = (GROUP, "observation"), (GROUP, "action")
LOG_PROB, VALUE, Q_VALUE = (GROUP, "action_log_prob"), (GROUP, "state_value"), (GROUP, "state_action_value")
REWARD, DONE, TERMINATED = (GROUP, "reward"), (GROUP, "done"), (GROUP, "terminated")


def fleet_mlp(inputs: int, outputs: int, n_agents: int, hidden: list[int], model: ModelConfig, *, centralised: bool):
    return MultiAgentMLP(
        inputs,
        outputs,
        n_agents,
        centralized=centralised,
        share_params=True,
        num_cells=list(hidden),
        activation_class=ACTIVATIONS[model.activation],
    )


def make_fleet_actor(
    layout: ObservationLayout, action_spec, model: ModelConfig, n_agents: int, actor_kind: str = "mlp"
) -> ProbabilisticActor:
    """Each UAV's Tanh-Gaussian policy, one set of parameters shared by all: its observation →
    (loc, scale) → TanhNormal on the action box, log-probabilities under ``("agents",
    "action_log_prob")``. ``mlp``: the multi-agent MLP; ``performer``: the paper's Performer over
    the sensors and the other UAVs as tokens (:class:`~uavbls.models.networks.FleetTokens`), whose
    parameters fit any number of UAVs and sensors."""
    box = action_spec[ACTION]
    if actor_kind == "performer":
        body = actor_trunk(layout, model, "performer", 2 * box.shape[-1], fleet=True)  # acts on [..., K, O]
    else:
        body = fleet_mlp(layout.size, 2 * box.shape[-1], n_agents, model.actor_hidden, model, centralised=False)
    trunk = nn.Sequential(body, NormalParamExtractor(scale_mapping="biased_softplus_1.0"))
    module = TensorDictModule(trunk, in_keys=[OBSERVATION], out_keys=[(GROUP, "loc"), (GROUP, "scale")])
    return ProbabilisticActor(
        module,
        in_keys={"loc": (GROUP, "loc"), "scale": (GROUP, "scale")},
        out_keys=[ACTION],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": box.space.low, "high": box.space.high},
        return_log_prob=True,
        log_prob_key=LOG_PROB,
        default_interaction_type="random",
    )


def make_fleet_value(layout: ObservationLayout, model: ModelConfig, n_agents: int, *, centralised: bool):
    """Each UAV's state value V (MAPPO: from every UAV's observation; IPPO: from its own)."""
    network = fleet_mlp(layout.size, 1, n_agents, model.critic_hidden, model, centralised=centralised)
    return TensorDictModule(network, in_keys=[OBSERVATION], out_keys=[VALUE])


class ObservationAction(nn.Module):
    """[observation, action] per UAV, then the multi-agent MLP."""

    def __init__(self, network: nn.Module):
        super().__init__()
        self.network = network

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.network(torch.cat([observation, action], dim=-1))


def make_fleet_q(layout: ObservationLayout, action_spec, model: ModelConfig, n_agents: int, *, centralised: bool):
    """Each UAV's Q (MASAC: from every UAV's observation and action; ISAC: from its own)."""
    inputs = layout.size + action_spec[ACTION].shape[-1]
    network = ObservationAction(fleet_mlp(inputs, 1, n_agents, model.critic_hidden, model, centralised=centralised))
    return TensorDictModule(network, in_keys=[OBSERVATION, ACTION], out_keys=[Q_VALUE])
