"""Actor and critic networks, sized from the env specs and the model config.

The actor is a *backbone* (an MLP over the observation, or the Performer over tokens built from
it) followed by a head; ``model.actor`` picks the backbone for every algorithm, so SAC+Performer
and TD3+Performer are one override away.
"""

from __future__ import annotations

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import Tensor, nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

from uavbls.config import ModelConfig
from uavbls.envs.uav_bls import ObservationLayout
from uavbls.models.performer import PerformerEncoder

ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def mlp(in_features: int, out_features: int, hidden: list[int], activation: str, layer_norm: bool = False) -> MLP:
    """An MLP; ``layer_norm`` puts a LayerNorm after each hidden linear layer, before its activation."""
    norm = {"norm_class": nn.LayerNorm, "norm_kwargs": [{"normalized_shape": w} for w in hidden]} if layer_norm else {}
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(hidden),
        activation_class=ACTIVATIONS[activation],
        **norm,
    )


class SensorTokens(nn.Module):
    """One token per sensor (position relative to the UAV, flag, and queue/energy share when
    rich) plus a UAV token (its position, and time left when rich): (..., obs) → (..., N+1, F)."""

    def __init__(self, layout: ObservationLayout):
        super().__init__()
        self.layout = layout
        self.token_dim = layout.per_sensor_features + 1  # + "is UAV" indicator

    def forward(self, observation: Tensor) -> Tensor:
        lay = self.layout
        uav = observation[..., lay.uav]
        sensors = observation[..., lay.sensors].unflatten(-1, (lay.n_sensors, 2))
        per_sensor = [sensors - uav.unsqueeze(-2), observation[..., lay.flags].unsqueeze(-1)]
        if lay.rich:
            per_sensor += [
                observation[..., lay.queues].unsqueeze(-1),
                observation[..., lay.energy_shares].unsqueeze(-1),
            ]
        sensor_tokens = torch.cat([*per_sensor, torch.zeros_like(per_sensor[1])], dim=-1)
        uav_token = torch.zeros(*uav.shape[:-1], 1, self.token_dim, dtype=observation.dtype, device=observation.device)
        uav_token[..., 0, :2] = uav
        if lay.rich:
            uav_token[..., 0, 2] = observation[..., lay.time_left].squeeze(-1)
        uav_token[..., 0, -1] = 1.0
        return torch.cat([sensor_tokens, uav_token], dim=-2)


class TemporalTokens(nn.Module):
    """The last K observations stacked by ``CatFrames`` as K tokens: (..., K·obs) → (..., K, obs)."""

    def __init__(self, layout: ObservationLayout, history: int):
        super().__init__()
        self.history = history
        self.token_dim = layout.size

    def forward(self, observation: Tensor) -> Tensor:
        return observation.unflatten(-1, (self.history, self.token_dim))


class PerformerBackbone(nn.Module):
    """Tokens → Performer encoder (mean-pooled), concatenated with the current observation, so the
    attention features add to what an MLP actor sees rather than replace it."""

    def __init__(self, layout: ObservationLayout, model: ModelConfig):
        super().__init__()
        self.layout = layout
        self.tokenizer: SensorTokens | TemporalTokens
        if model.tokens == "temporal":
            self.tokenizer = TemporalTokens(layout, model.history)
        else:
            self.tokenizer = SensorTokens(layout)
        self.encoder = PerformerEncoder(
            self.tokenizer.token_dim,
            d_model=model.d_model,
            n_heads=model.n_heads,
            n_layers=model.n_layers,
            kernel=model.attention,
            n_features=model.n_features,
        )
        self.out_features = model.d_model + layout.size

    def forward(self, observation: Tensor) -> Tensor:
        current = observation[..., -self.layout.size :]  # the newest frame (the whole obs in sensor mode)
        return torch.cat([self.encoder(self.tokenizer(observation)), current], dim=-1)


def observation_width(layout: ObservationLayout, model: ModelConfig, actor_kind: str) -> int:
    """Width of the (possibly frame-stacked) observation the networks receive."""
    return layout.size * history_length(model, actor_kind)


def history_length(model: ModelConfig, actor_kind: str) -> int:
    """Frames stacked into the observation: K for the temporal Performer, 1 otherwise."""
    return model.history if actor_kind == "performer" and model.tokens == "temporal" else 1


def actor_trunk(layout: ObservationLayout, model: ModelConfig, actor_kind: str, out_features: int) -> nn.Module:
    """Backbone + MLP head mapping the observation to ``out_features`` numbers."""
    if actor_kind == "mlp":
        return mlp(observation_width(layout, model, actor_kind), out_features, model.actor_hidden, model.activation)
    backbone = PerformerBackbone(layout, model)
    return nn.Sequential(backbone, mlp(backbone.out_features, out_features, model.actor_hidden, model.activation))


def make_stochastic_actor(
    layout: ObservationLayout, action_spec, model: ModelConfig, actor_kind: str
) -> ProbabilisticActor:
    """Tanh-Gaussian policy (SAC, TQC, PPO): observation → (loc, scale) → TanhNormal on the action box."""
    action_dim = action_spec.shape[-1]
    trunk = nn.Sequential(
        actor_trunk(layout, model, actor_kind, 2 * action_dim),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0"),
    )
    module = TensorDictModule(trunk, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=True,
        default_interaction_type="random",
    )


def make_deterministic_actor(
    layout: ObservationLayout, action_spec, model: ModelConfig, actor_kind: str
) -> TensorDictModule:
    """Deterministic policy (TD3): observation → tanh → action in [-1, 1]."""
    trunk = nn.Sequential(actor_trunk(layout, model, actor_kind, action_spec.shape[-1]), nn.Tanh())
    return TensorDictModule(trunk, in_keys=["observation"], out_keys=["action"])


def make_q_network(
    layout: ObservationLayout, action_spec, model: ModelConfig, actor_kind: str, out_features: int = 1
) -> ValueOperator:
    """Q(s, a) MLP (``out_features`` > 1 gives TQC's quantiles)."""
    width = observation_width(layout, model, actor_kind) + action_spec.shape[-1]
    return ValueOperator(
        mlp(width, out_features, model.critic_hidden, model.activation, model.critic_norm == "layer"),
        in_keys=["observation", "action"],
    )


def make_value_network(layout: ObservationLayout, model: ModelConfig, actor_kind: str) -> ValueOperator:
    """State value V(s) MLP (PPO)."""
    return ValueOperator(
        mlp(
            observation_width(layout, model, actor_kind),
            1,
            model.critic_hidden,
            model.activation,
            model.critic_norm == "layer",
        ),
        in_keys=["observation"],
    )
