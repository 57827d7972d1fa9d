"""Actor and critic networks, sized from the env specs and the model config.

The actor is a *backbone* (an MLP over the observation, or the Performer over tokens built from
it) followed by a head; ``model.actor`` picks the backbone for every algorithm, so SAC+Performer
and TD3+Performer are one override away.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import Tensor, nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

from uavbls.config.schema import ModelConfig
from uavbls.envs.uav_bls import ObservationLayout
from uavbls.models.performer import PerformerEncoder

ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


class SplitInputMLP(MLP):
    """TorchRL's MLP over several inputs, with its first linear layer applied to each input's
    slice of the weight instead of to their concatenation (the Performer actor's head).

    The same parameters, state dict and function (W [x, y] + b = W_x x + W_y y + b, summed in
    another order); what it saves is the concatenation and the gradient of the inputs that need
    none (the head's observation columns: the actor loss only uses the encoder's).
    """

    def forward(self, *inputs: Tensor) -> Tensor:
        first = self[0]
        if len(inputs) < 2 or type(first) is not nn.Linear:
            return super().forward(*inputs)
        # split (not slicing): its backward assembles the weight's gradient with one cat
        weights = first.weight.split([x.shape[-1] for x in inputs], dim=-1)
        out = F.linear(inputs[0], weights[0], first.bias)
        for x, weight in zip(inputs[1:], weights[1:], strict=True):
            out = out + F.linear(x, weight)
        for layer in list(self)[1:]:
            out = layer(out)
        if self._reshape_out:
            out = out.view(*out.shape[:-1], *self.out_features)
        return out


def mlp(
    in_features: int,
    out_features: int,
    hidden: list[int],
    activation: str,
    layer_norm: bool = False,
    cls: type[MLP] = MLP,
) -> MLP:
    """An MLP; ``layer_norm`` puts a LayerNorm after each hidden linear layer, before its activation."""
    norm = {"norm_class": nn.LayerNorm, "norm_kwargs": [{"normalized_shape": w} for w in hidden]} if layer_norm else {}
    return cls(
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
        # [x, y, time left (rich) or 0, zeros, "is UAV" = 1], built out of place so vmap (TorchRL's
        # critic ensembles) can batch it.
        zero = torch.zeros_like(uav[..., :1])
        third = observation[..., lay.time_left] if lay.rich else zero
        padding = zero.expand(*zero.shape[:-1], lay.per_sensor_features + 1 - 4)
        uav_token = torch.cat([uav, third, padding, torch.ones_like(zero)], dim=-1).unsqueeze(-2)
        return torch.cat([sensor_tokens, uav_token], dim=-2)


class FleetTokens(SensorTokens):
    """One UAV's view in a fleet as tokens, for any K and N: its sensors (as :class:`SensorTokens`),
    the other UAVs (position relative to it, "is another UAV" = 1) and itself last (its position,
    time left when rich, "is UAV" = 1): (..., obs) → (..., N + K, F), F one wider than one UAV's."""

    def __init__(self, layout: ObservationLayout):
        super().__init__(layout)
        self.token_dim = layout.per_sensor_features + 2  # + "is UAV" and "is another UAV" indicators

    def forward(self, observation: Tensor) -> Tensor:
        lay = self.layout
        single = super().forward(observation)  # (..., N + 1, F - 1): the sensors, then this UAV
        zero = torch.zeros_like(single[..., :1])
        single = torch.cat([single, zero], dim=-1)  # "is another UAV" = 0 for the sensors and itself
        uav = observation[..., lay.uav]
        others = observation[..., lay.others].unflatten(-1, (lay.n_uavs - 1, 2)) - uav.unsqueeze(-2)
        padding = torch.zeros(*others.shape[:-1], self.token_dim - 3, dtype=others.dtype, device=others.device)
        other_tokens = torch.cat([others, padding, torch.ones_like(others[..., :1])], dim=-1)
        return torch.cat([single[..., :-1, :], other_tokens, single[..., -1:, :]], dim=-2)


class TemporalTokens(nn.Module):
    """The last K observations stacked by ``CatFrames`` as K tokens: (..., K·obs) → (..., K, obs)."""

    def __init__(self, layout: ObservationLayout, history: int):
        super().__init__()
        self.history = history
        self.token_dim = layout.size

    def forward(self, observation: Tensor) -> Tensor:
        return observation.unflatten(-1, (self.history, self.token_dim))


def global_features(layout: ObservationLayout, frame: Tensor) -> Tensor:
    """What one frame says beyond its sensors, the same width for any N: the UAV position, and the
    time left when rich."""
    parts = [frame[..., layout.uav]] + ([frame[..., layout.time_left]] if layout.rich else [])
    return torch.cat(parts, dim=-1)


def global_width(layout: ObservationLayout) -> int:
    return 2 + (1 if layout.rich else 0)


class PerformerBackbone(nn.Module):
    """Tokens → Performer encoder (mean-pooled), with what the attention cannot pool away.

    ``tokens="temporal"``: concatenated with the current observation, so the attention features
    add to what an MLP actor sees. ``tokens="sensors"``: concatenated with the UAV token's own
    output and the global features only, so no parameter depends on the number of sensors and a
    policy trained at one N runs at any other (docs/generalisation.md).
    """

    def __init__(self, layout: ObservationLayout, model: ModelConfig, *, fleet: bool = False):
        super().__init__()
        self.layout = layout
        self.tokenizer: SensorTokens | TemporalTokens
        if model.tokens == "temporal":
            self.tokenizer = TemporalTokens(layout, model.history)
        else:  # a fleet's UAV also sees the other UAVs as tokens, so its parameters fit any K
            self.tokenizer = FleetTokens(layout) if fleet else SensorTokens(layout)
        self.encoder = PerformerEncoder(
            self.tokenizer.token_dim,
            d_model=model.d_model,
            n_heads=model.n_heads,
            n_layers=model.n_layers,
            kernel=model.attention,
            n_features=model.n_features,
        )
        self.per_sensor = model.tokens == "sensors"
        if self.per_sensor:
            self.out_features = 2 * model.d_model + global_width(layout)
        else:
            self.out_features = model.d_model + layout.size

    def parts(self, observation: Tensor) -> list[Tensor]:
        """The pieces :meth:`forward` concatenates, in order (:class:`PerformerTrunk` feeds them
        to its head without concatenating them)."""
        current = observation[..., -self.layout.size :]  # the newest frame (the whole obs in sensor mode)
        if not self.per_sensor:
            return [self.encoder(self.tokenizer(observation)), current]
        encoded = self.encoder.encode(self.tokenizer(current))  # (..., N + 1, d): the UAV token is last
        return [encoded.mean(dim=-2), encoded[..., -1, :], global_features(self.layout, current)]

    def forward(self, observation: Tensor) -> Tensor:
        return torch.cat(self.parts(observation), dim=-1)


class PerformerTrunk(nn.Sequential):
    """``nn.Sequential(backbone, head)`` whose head's first layer takes the backbone's parts one
    by one (:class:`SplitInputMLP`): the same function, without the concatenation, and without
    the gradient of the observation's columns, which the actor's loss never uses."""

    def forward(self, observation: Tensor) -> Tensor:
        backbone, head = self
        return head(*backbone.parts(observation))


def observation_width(layout: ObservationLayout, model: ModelConfig, actor_kind: str) -> int:
    """Width of the (possibly frame-stacked) observation the networks receive."""
    return layout.size * history_length(model, actor_kind)


def history_length(model: ModelConfig, actor_kind: str) -> int:
    """Frames stacked into the observation: K for the temporal Performer, 1 otherwise."""
    return model.history if actor_kind == "performer" and model.tokens == "temporal" else 1


def actor_trunk(
    layout: ObservationLayout, model: ModelConfig, actor_kind: str, out_features: int, *, fleet: bool = False
) -> nn.Module:
    """Backbone + MLP head mapping the observation to ``out_features`` numbers (``fleet``: one UAV's
    of a fleet, the other UAVs as tokens)."""
    if actor_kind == "mlp":
        return mlp(observation_width(layout, model, actor_kind), out_features, model.actor_hidden, model.activation)
    backbone = PerformerBackbone(layout, model, fleet=fleet)
    head = mlp(backbone.out_features, out_features, model.actor_hidden, model.activation, cls=SplitInputMLP)
    return PerformerTrunk(backbone, head)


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


class TokenEmbedding(nn.Module):
    """φ of the set critic: each token, with the action appended, → ``width`` features.

    Its first layer is split into a token part and an action part, which is the same linear map
    as one layer over [token, action] but computes the action's share once per sample instead of
    once per token, and never materialises the (..., N+1, token + action) concatenation.
    """

    def __init__(self, token_dim: int, action_dim: int, width: int, activation: str, layer_norm: bool):
        super().__init__()
        self.token_in = nn.Linear(token_dim, width)
        self.action_in = nn.Linear(action_dim, width, bias=False) if action_dim else None
        self.norm = nn.LayerNorm(width) if layer_norm else nn.Identity()
        self.activation = ACTIVATIONS[activation]()
        self.out = nn.Linear(width, width)

    def forward(self, tokens: Tensor, action: Tensor | None) -> Tensor:
        hidden = self.token_in(tokens)
        if self.action_in is not None and action is not None:
            hidden = hidden + self.action_in(action).unsqueeze(-2)
        return self.out(self.activation(self.norm(hidden)))


class SetCritic(nn.Module):
    """Q(s, a), or V(s) without an action, over the sensor tokens: a DeepSets set encoder.

    φ embeds each token (a sensor's, or the UAV's; with the action appended) in
    ``model.set_width`` features, mean and max pool the embeddings over tokens, and ρ (the
    ``model.critic_hidden`` MLP) maps the pooled features, the global features and the action to
    the value. Pooling makes it invariant to the order of the sensors and independent of their
    number; it reads the newest frame of a stacked observation.
    """

    def __init__(self, layout: ObservationLayout, model: ModelConfig, action_dim: int, out_features: int):
        super().__init__()
        self.layout = layout
        self.tokenizer = SensorTokens(layout)
        layer_norm = model.critic_norm == "layer"
        self.phi = TokenEmbedding(self.tokenizer.token_dim, action_dim, model.set_width, model.activation, layer_norm)
        self.rho = mlp(
            2 * model.set_width + global_width(layout) + action_dim,
            out_features,
            model.critic_hidden,
            model.activation,
            layer_norm,
        )

    def forward(self, observation: Tensor, action: Tensor | None = None) -> Tensor:
        frame = observation[..., -self.layout.size :]
        embedded = self.phi(self.tokenizer(frame), action)
        context = [global_features(self.layout, frame)] + ([action] if action is not None else [])
        return self.rho(torch.cat([embedded.mean(dim=-2), embedded.amax(dim=-2), *context], dim=-1))


def make_q_network(
    layout: ObservationLayout, action_spec, model: ModelConfig, actor_kind: str, out_features: int = 1
) -> ValueOperator:
    """Q(s, a): an MLP, or the set critic when ``model.critic="set"`` (``out_features`` > 1 gives
    TQC's quantiles)."""
    action_dim = action_spec.shape[-1]
    if model.critic == "set":
        network: nn.Module = SetCritic(layout, model, action_dim, out_features)
    else:
        width = observation_width(layout, model, actor_kind) + action_dim
        network = mlp(width, out_features, model.critic_hidden, model.activation, model.critic_norm == "layer")
    return ValueOperator(network, in_keys=["observation", "action"])


def make_value_network(layout: ObservationLayout, model: ModelConfig, actor_kind: str) -> ValueOperator:
    """State value V(s) (PPO): an MLP, or the set critic without an action."""
    if model.critic == "set":
        network: nn.Module = SetCritic(layout, model, 0, 1)
    else:
        width = observation_width(layout, model, actor_kind)
        network = mlp(width, 1, model.critic_hidden, model.activation, model.critic_norm == "layer")
    return ValueOperator(network, in_keys=["observation"])


def sensor_count_dependence(model: ModelConfig, actor_kind: str) -> str | None:
    """Why this model's networks are tied to the number of sensors, or None when none is."""
    if actor_kind != "performer" or model.tokens != "sensors":
        return (
            f"its actor (model.actor={actor_kind}, model.tokens={model.tokens}) reads the flat observation, "
            "whose width grows with N; only model.actor=performer model.tokens=sensors is independent of N"
        )
    if model.critic != "set":
        return "its critic (model.critic=mlp) reads the flat observation; model.critic=set is independent of N"
    return None
